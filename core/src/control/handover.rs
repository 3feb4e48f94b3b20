//! Smooth handover between controller outputs: when a phase starts (e.g. DFR → TDE, hold → TDE)
//! or a new prescription replaces the running impedance, the commanded torque is ramped from
//! the old controller's output to the new one's with a cosine weight
//! `w(t) = ½ (1 − cos(π t / T))`, both controllers running in parallel meanwhile.
//!
//! Per-cycle bound: `|Δτ| ≤ max(|Δτ_old|, |Δτ_new|) + (π dt / 2T) · max|τ_new − τ_old|` — the
//! outputs' own changes plus at most `π dt/(2T)` (0.31 % per ms for T = 0.5 s) of their gap.
//! Blending *outputs* rather than *parameters* keeps every torque a convex combination of two
//! validated controllers (a parameter blend of two ζ ≥ 0.6 impedances can dip below 0.6).

use super::impedance::{Impedance1, Impedance2};
use super::tde::{TdeImpedance1, TdeImpedance2, TdeInput1, TdeInput2};
use crate::error::{LarError, Result};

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

    /// Two-joint [`Self::step`].
    pub fn step2(&mut self, dt_s: f64, old: [f64; 2], new: [f64; 2]) -> [f64; 2] {
        let w = self.advance(dt_s);
        [
            old[0] + w * (new[0] - old[0]),
            old[1] + w * (new[1] - old[1]),
        ]
    }
}

/// A 1-DOF TDE controller whose impedance can be changed without a torque step: the incoming
/// controller is a clone of the running one (same filter state and history) with the new
/// impedance, and the outputs are cosine-blended. A request during a blend is queued and starts
/// when the running blend ends.
#[derive(Debug, Clone, PartialEq)]
pub struct TdeSwitch1 {
    active: TdeImpedance1,
    incoming: Option<TdeImpedance1>,
    pending: Option<Impedance1>,
    blend: CosineBlend,
}

impl TdeSwitch1 {
    pub fn new(controller: TdeImpedance1, blend_s: f64) -> Result<Self> {
        Ok(Self {
            active: controller,
            incoming: None,
            pending: None,
            blend: CosineBlend::new(blend_s)?,
        })
    }

    /// Ask for a new impedance (validate it first with [`crate::safety::validate`]).
    pub fn request(&mut self, impedance: Impedance1) {
        if self.incoming.is_some() {
            self.pending = Some(impedance);
        } else {
            let mut next = self.active.clone();
            next.set_impedance(impedance);
            self.incoming = Some(next);
            self.blend.start();
        }
    }

    pub fn is_blending(&self) -> bool {
        self.incoming.is_some()
    }
    /// The impedance in force (the running one; during a blend, the outgoing one).
    pub fn active(&self) -> &TdeImpedance1 {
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
            self.active.set_impedance(p);
        }
        self.blend.reset();
        self.active.reset();
    }

    /// Forward the torque actually applied (after safety) to every running controller.
    pub fn set_applied_torque(&mut self, torque_n_m: f64) {
        self.active.set_applied_torque(torque_n_m);
        if let Some(c) = self.incoming.as_mut() {
            c.set_applied_torque(torque_n_m);
        }
    }

    /// One cycle: the blended torque (N·m). No allocation.
    pub fn step(&mut self, dt_s: f64, input: TdeInput1) -> f64 {
        let old = self.active.step(dt_s, input);
        let Some(inc) = self.incoming.as_mut() else {
            return old;
        };
        let new = inc.step(dt_s, input);
        let w = self.blend.advance(dt_s);
        let out = old + w * (new - old);
        self.active.set_applied_torque(out);
        inc.set_applied_torque(out);
        if !self.blend.is_active() {
            if let Some(done) = self.incoming.take() {
                self.active = done;
            }
            if let Some(p) = self.pending.take() {
                self.request(p);
            }
        }
        out
    }
}

/// The 2-DOF counterpart of [`TdeSwitch1`].
#[derive(Debug, Clone, PartialEq)]
pub struct TdeSwitch2 {
    active: TdeImpedance2,
    incoming: Option<TdeImpedance2>,
    pending: Option<Impedance2>,
    blend: CosineBlend,
}

impl TdeSwitch2 {
    pub fn new(controller: TdeImpedance2, blend_s: f64) -> Result<Self> {
        Ok(Self {
            active: controller,
            incoming: None,
            pending: None,
            blend: CosineBlend::new(blend_s)?,
        })
    }

    /// Ask for a new impedance; fails (nothing changes) if `M_d` is singular.
    pub fn request(&mut self, impedance: Impedance2) -> Result<()> {
        if self.incoming.is_some() {
            impedance
                .mass()
                .try_inverse()
                .ok_or_else(|| LarError::invalid("impedance.mass_kg", "must be invertible"))?;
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
    pub fn active(&self) -> &TdeImpedance2 {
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

    pub fn set_applied_torque(&mut self, torque_n_m: [f64; 2]) {
        self.active.set_applied_torque(torque_n_m);
        if let Some(c) = self.incoming.as_mut() {
            c.set_applied_torque(torque_n_m);
        }
    }

    pub fn step(&mut self, dt_s: f64, input: TdeInput2) -> [f64; 2] {
        let old = self.active.step(dt_s, input);
        let Some(inc) = self.incoming.as_mut() else {
            return old;
        };
        let new = inc.step(dt_s, input);
        let w = self.blend.advance(dt_s);
        let out = [
            old[0] + w * (new[0] - old[0]),
            old[1] + w * (new[1] - old[1]),
        ];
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
