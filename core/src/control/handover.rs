//! Smooth handover between controller outputs: when a phase starts (e.g. DFR → TDE, hold → TDE)
//! or a new prescription replaces the running impedance, the commanded torque is ramped from
//! the old controller's output to the new one's with a cosine weight
//! `w(t) = ½ (1 − cos(π t / T))`, both controllers running in parallel meanwhile.
//!
//! Per-cycle bound: `|Δτ| ≤ max(|Δτ_old|, |Δτ_new|) + (π dt / 2T) · max|τ_new − τ_old|` — the
//! outputs' own changes plus at most `π dt/(2T)` (0.31 % per ms for T = 0.5 s) of their gap.
//! Blending *outputs* rather than *parameters* keeps every torque a convex combination of two
//! validated controllers (a parameter blend of two ζ ≥ 0.6 impedances can dip below 0.6).

use super::impedance::Impedance;
use super::tde::{TdeImpedance, TdeInput};
use crate::error::{LarError, Result};
use crate::kinematics::task::{Dof, TaskArm};

/// Default handover duration (s).
pub const DEFAULT_BLEND_S: f64 = 0.5;

/// A cosine ramp of the new output's weight from 0 to 1 over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosineBlend {
    duration_s: f64,
    elapsed_s: f64,
    active: bool,
}

impl CosineBlend {
    /// `duration_s` finite and > 0 (errors name `handover.duration_s`). Starts inactive (w = 1).
    pub fn new(duration_s: f64) -> Result<Self> {
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(LarError::invalid(
                "handover.duration_s",
                format!("must be finite and > 0, got {duration_s}"),
            ));
        }
        Ok(Self {
            duration_s,
            elapsed_s: 0.0,
            active: false,
        })
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }
    /// Begin a ramp (w = 0 now).
    pub fn start(&mut self) {
        self.elapsed_s = 0.0;
        self.active = true;
    }
    pub fn is_active(&self) -> bool {
        self.active
    }
    /// Abandon the ramp (w = 1).
    pub fn reset(&mut self) {
        self.active = false;
        self.elapsed_s = 0.0;
    }

    /// Current weight of the new output in [0, 1].
    pub fn weight(&self) -> f64 {
        if !self.active {
            return 1.0;
        }
        let x = (self.elapsed_s / self.duration_s).clamp(0.0, 1.0);
        0.5 * (1.0 - (std::f64::consts::PI * x).cos())
    }

    /// Advance by `dt_s` and return the weight of the new output for this cycle; the ramp ends
    /// (inactive, w = 1) once `duration_s` has elapsed.
    pub fn advance(&mut self, dt_s: f64) -> f64 {
        if self.active {
            self.elapsed_s += dt_s.max(0.0);
            if self.elapsed_s >= self.duration_s {
                self.active = false;
            }
        }
        self.weight()
    }

    /// `(1 − w) old + w new` for this cycle (advances the ramp).
    pub fn step(&mut self, dt_s: f64, old: f64, new: f64) -> f64 {
        let w = self.advance(dt_s);
        old + w * (new - old)
    }

    /// [`Self::step`] on every joint.
    pub fn step_joints<const N: usize>(
        &mut self,
        dt_s: f64,
        old: [f64; N],
        new: [f64; N],
    ) -> [f64; N] {
        let w = self.advance(dt_s);
        std::array::from_fn(|i| old[i] + w * (new[i] - old[i]))
    }
}

/// A TDE controller whose impedance can be changed without a torque step: the incoming
/// controller is a clone of the running one (same filter state and history) with the new
/// impedance, and the outputs are cosine-blended. A request during a blend is queued and starts
/// when the running blend ends.
#[derive(Debug, Clone, PartialEq)]
pub struct TdeSwitch<const N: usize> {
    active: TdeImpedance<N>,
    incoming: Option<TdeImpedance<N>>,
    pending: Option<Impedance<N>>,
    blend: CosineBlend,
}

impl<const N: usize> TdeSwitch<N>
where
    Dof<N>: TaskArm<N>,
{
    pub fn new(controller: TdeImpedance<N>, blend_s: f64) -> Result<Self> {
        Ok(Self {
            active: controller,
            incoming: None,
            pending: None,
            blend: CosineBlend::new(blend_s)?,
        })
    }

    /// Ask for a new impedance (validate it first with [`crate::safety::validate`]); fails
    /// (nothing changes) if `M_d` is singular.
    pub fn request(&mut self, impedance: Impedance<N>) -> Result<()> {
        if self.incoming.is_some() {
            impedance.mass_inverse()?;
            self.pending = Some(impedance);
        } else {
            let mut next = self.active.clone();
            next.set_impedance(impedance)?;
            self.incoming = Some(next);
            self.blend.start();
        }
        Ok(())
    }

    pub fn is_blending(&self) -> bool {
        self.incoming.is_some()
    }
    /// The impedance in force (the running one; during a blend, the outgoing one).
    pub fn active(&self) -> &TdeImpedance<N> {
        &self.active
    }

    pub fn reset(&mut self) {
        self.active.reset();
        self.incoming = None;
        self.pending = None;
        self.blend.reset();
    }

    /// A phase start (first drive, or after a reset): the newest requested impedance takes
    /// over at once — the caller ramps the output up from zero, so there is nothing to blend
    /// from — and the controller forgets its history and reference.
    pub fn restart(&mut self) {
        if let Some(inc) = self.incoming.take() {
            self.active = inc;
        }
        if let Some(p) = self.pending.take() {
            // Checked invertible by `request`; on failure the previous impedance stays.
            let _ = self.active.set_impedance(p);
        }
        self.blend.reset();
        self.active.reset();
    }

    /// Forward the torque actually applied (after safety) to every running controller.
    pub fn set_applied_torque(&mut self, torque_n_m: [f64; N]) {
        self.active.set_applied_torque(torque_n_m);
        if let Some(c) = self.incoming.as_mut() {
            c.set_applied_torque(torque_n_m);
        }
    }

    /// One cycle: the blended torque (N·m). No allocation.
    pub fn step(&mut self, dt_s: f64, input: TdeInput<N>) -> [f64; N] {
        let old = self.active.step(dt_s, input);
        let Some(inc) = self.incoming.as_mut() else {
            return old;
        };
        let new = inc.step(dt_s, input);
        let w = self.blend.advance(dt_s);
        let out: [f64; N] = std::array::from_fn(|i| old[i] + w * (new[i] - old[i]));
        self.active.set_applied_torque(out);
        inc.set_applied_torque(out);
        if !self.blend.is_active() {
            if let Some(done) = self.incoming.take() {
                self.active = done;
            }
            if let Some(p) = self.pending.take() {
                // Validated when queued.
                let _ = self.request(p);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_weight_is_monotone_and_rate_bounded() {
        let dt = 1e-3;
        let mut b = CosineBlend::new(0.5).expect("ok");
        assert_eq!(b.weight(), 1.0);
        b.start();
        let mut prev = b.weight();
        assert_eq!(prev, 0.0);
        let bound = std::f64::consts::PI * dt / (2.0 * 0.5) + 1e-12;
        for _ in 0..600 {
            let w = b.advance(dt);
            assert!(w >= prev && w - prev <= bound);
            prev = w;
        }
        assert_eq!(prev, 1.0);
        assert!(!b.is_active());
        assert!(CosineBlend::new(0.0).is_err());
        // Phase start from zero torque to a 10 N·m controller: no step above the bound.
        b.start();
        let mut last = 0.0;
        for _ in 0..600 {
            let t = b.step(dt, 0.0, 10.0);
            assert!((t - last).abs() <= 10.0 * bound);
            last = t;
        }
    }
}
