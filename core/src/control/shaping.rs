//! Reference shaping: keeps the TOOL reference (the target impedance model the slave follows)
//! inside the robot's joint envelope, so the *controller* keeps the robot within its limits and
//! the safety supervisor trips only on faults.
//!
//! A light, soft prescription driven by a sharp push asks for more joint acceleration than the
//! robot may give (Motoman joint 6: 375 °/s², 20 °/s; Appendix E). The model-following TDE law
//! ([`super::tde`]) integrates its reference `M_d ÿ_r + B_d ẏ_r + K_d y_r = f_p` from the
//! measured force; [`Envelope::shape`] bounds that reference's joint acceleration before it is
//! integrated:
//!
//! - **acceleration:** a soft clip with a knee. Below `knee · A` (A the envelope's acceleration)
//!   the reference is untouched — a prescription that never gets there is *never* shaped — and
//!   above it the acceleration approaches `A` along `A_k + w·tanh((q̈ − A_k)/w)`, `w = (1 − knee)
//!   A`: continuous with a continuous first derivative, so the shaped reference has no jerk step.
//! - **velocity:** the acceleration bound shrinks linearly to zero over the last `velocity_band`
//!   share of the envelope speed `V` (`A · (V − q̇)/(band · V)`), and turns into a deceleration
//!   beyond it, so the reference's speed approaches `V` smoothly instead of being clipped.
//!
//! The envelope is a share of the supervisor's limits (the agent uses 50 % of the acceleration
//! and 70 % of the speed limit: the tracking loop adds its own acceleration on top of the
//! reference's while it breaks stiction; see `agent::session`). The limits themselves are not
//! changed and still trip the supervisor on a fault. Shaping is per joint, in joint space
//! (`q̈ = J⁻¹(p̈ − J̇ q̇)`), with the Jacobian at the measured pose.
//!
//! Owns: the shaping function. Must not touch: the limits (`crate::safety`), I/O.

use nalgebra::{SMatrix, SVector};

use crate::error::{Result, positive};

/// Share of the envelope acceleration below which the reference is not changed.
pub const DEFAULT_KNEE: f64 = 0.8;
/// Share of the envelope speed over which the acceleration bound falls to zero.
pub const DEFAULT_VELOCITY_BAND: f64 = 0.25;

/// Per-joint bounds for the reference (already scaled by the agent's margins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope<const N: usize> {
    pub velocity_rad_s: [f64; N],
    pub accel_rad_s2: [f64; N],
    pub knee: f64,
    pub velocity_band: f64,
}

impl<const N: usize> Envelope<N> {
    /// Bounds with the default knee and velocity band. Errors name
    /// `envelope.velocity_rad_s[i]` / `envelope.accel_rad_s2[i]` (must be finite and > 0).
    pub fn new(velocity_rad_s: [f64; N], accel_rad_s2: [f64; N]) -> Result<Self> {
        for i in 0..N {
            positive(&format!("envelope.velocity_rad_s[{i}]"), velocity_rad_s[i])?;
            positive(&format!("envelope.accel_rad_s2[{i}]"), accel_rad_s2[i])?;
        }
        Ok(Self {
            velocity_rad_s,
            accel_rad_s2,
            knee: DEFAULT_KNEE,
            velocity_band: DEFAULT_VELOCITY_BAND,
        })
    }

    /// The shaped joint acceleration of the reference moving at `qd_rad_s` that asks for
    /// `qdd_rad_s2`, and whether any joint was changed. Non-finite inputs pass unchanged (the
    /// controller's own checks and the supervisor deal with them). No allocation.
    pub fn shape(&self, qd_rad_s: [f64; N], qdd_rad_s2: [f64; N]) -> ([f64; N], bool) {
        let mut out = qdd_rad_s2;
        let mut shaped = false;
        for i in 0..N {
            let (v_lim, a_lim) = (self.velocity_rad_s[i], self.accel_rad_s2[i]);
            let (qd, x) = (qd_rad_s[i], qdd_rad_s2[i]);
            if !(qd.is_finite() && x.is_finite()) {
                continue;
            }
            let band = self.velocity_band * v_lim;
            let hi_v = a_lim * (v_lim - qd) / band;
            let lo_v = -a_lim * (v_lim + qd) / band;
            let mut hi = a_lim.min(hi_v);
            let lo = (-a_lim).max(lo_v);
            if hi < lo {
                hi = lo;
            }
            let w = (1.0 - self.knee) * a_lim;
            let y = soft_clip(x, lo, hi, w);
            if (y - x).abs() > 1e-12 * a_lim {
                shaped = true;
            }
            out[i] = y;
        }
        (out, shaped)
    }
}

/// The reference the model-following TDE law tracks: the target impedance
/// `M_d p̈_r + B_d ṗ_r + K_d (p_r − p_sd) = f_p` integrated from the filtered force (RK4, force
/// held over `dt`), its joint acceleration shaped by an optional [`Envelope`]. Without an
/// envelope it is exactly [`super::TargetModel`]. `N` task axes on an
/// `N`-joint arm; the kinematics come in with each step (Jacobian at the measured pose).
#[derive(Debug, Clone, PartialEq)]
pub struct ShapedReference<const N: usize> {
    mass_inv: SMatrix<f64, N, N>,
    damping: SMatrix<f64, N, N>,
    stiffness: SMatrix<f64, N, N>,
    envelope: Option<Envelope<N>>,
    /// Position relative to the set-point, m.
    x_m: SVector<f64, N>,
    v_m_s: SVector<f64, N>,
    a_m_s2: SVector<f64, N>,
    shaped: bool,
}

/// The kinematics a [`ShapedReference`] step needs: `J`, `J⁻¹`, `J̇` at the measured pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseJacobian<const N: usize> {
    pub j: SMatrix<f64, N, N>,
    pub j_inv: SMatrix<f64, N, N>,
    pub j_dot: SMatrix<f64, N, N>,
}

impl<const N: usize> ShapedReference<N> {
    /// At rest at the set-point. `mass_inv` is `M_d⁻¹`.
    pub fn new(
        mass_inv: SMatrix<f64, N, N>,
        damping: SMatrix<f64, N, N>,
        stiffness: SMatrix<f64, N, N>,
        envelope: Option<Envelope<N>>,
    ) -> Self {
        Self {
            mass_inv,
            damping,
            stiffness,
            envelope,
            x_m: SVector::zeros(),
            v_m_s: SVector::zeros(),
            a_m_s2: SVector::zeros(),
            shaped: false,
        }
    }

    /// New impedance, same state.
    pub fn set_impedance(
        &mut self,
        mass_inv: SMatrix<f64, N, N>,
        damping: SMatrix<f64, N, N>,
        stiffness: SMatrix<f64, N, N>,
    ) {
        self.mass_inv = mass_inv;
        self.damping = damping;
        self.stiffness = stiffness;
    }

    pub fn envelope(&self) -> Option<&Envelope<N>> {
        self.envelope.as_ref()
    }

    /// Restart at `x_m` (relative to the set-point) moving at `v_m_s`.
    pub fn reset(&mut self, x_m: SVector<f64, N>, v_m_s: SVector<f64, N>) {
        self.x_m = x_m;
        self.v_m_s = v_m_s;
        self.a_m_s2 = SVector::zeros();
        self.shaped = false;
    }

    fn accel(
        &self,
        x: &SVector<f64, N>,
        v: &SVector<f64, N>,
        f: &SVector<f64, N>,
        k: &PoseJacobian<N>,
    ) -> (SVector<f64, N>, bool) {
        let raw = self.mass_inv * (f - self.damping * v - self.stiffness * x);
        let Some(env) = self.envelope.as_ref() else {
            return (raw, false);
        };
        let qd = k.j_inv * v;
        let qdd = k.j_inv * (raw - k.j_dot * qd);
        let (qdd_s, shaped) = env.shape(qd.into(), qdd.into());
        if !shaped {
            return (raw, false);
        }
        (k.j * SVector::from(qdd_s) + k.j_dot * qd, true)
    }

    /// Advance by `dt_s` under the force `f_n`; afterwards [`Self::position_m`],
    /// [`Self::velocity_m_s`], [`Self::accel_m_s2`] hold the new state and [`Self::shaped`]
    /// whether the envelope changed this step. No allocation.
    pub fn step(&mut self, dt_s: f64, f_n: &SVector<f64, N>, kin: &PoseJacobian<N>) {
        let (x0, v0) = (self.x_m, self.v_m_s);
        let (a1, s1) = self.accel(&x0, &v0, f_n, kin);
        let (x2, v2) = (x0 + v0 * (0.5 * dt_s), v0 + a1 * (0.5 * dt_s));
        let (a2, s2) = self.accel(&x2, &v2, f_n, kin);
        let (x3, v3) = (x0 + v2 * (0.5 * dt_s), v0 + a2 * (0.5 * dt_s));
        let (a3, s3) = self.accel(&x3, &v3, f_n, kin);
        let (x4, v4) = (x0 + v3 * dt_s, v0 + a3 * dt_s);
        let (a4, s4) = self.accel(&x4, &v4, f_n, kin);
        self.x_m = x0 + (v0 + v2 * 2.0 + v3 * 2.0 + v4) * (dt_s / 6.0);
        self.v_m_s = v0 + (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (dt_s / 6.0);
        let (a, s5) = self.accel(&self.x_m, &self.v_m_s, f_n, kin);
        self.a_m_s2 = a;
        self.shaped = s1 || s2 || s3 || s4 || s5;
    }

    /// Position relative to the set-point, m.
    pub fn position_m(&self) -> SVector<f64, N> {
        self.x_m
    }
    pub fn velocity_m_s(&self) -> SVector<f64, N> {
        self.v_m_s
    }
    /// The (shaped) reference acceleration at the current state, m/s².
    pub fn accel_m_s2(&self) -> SVector<f64, N> {
        self.a_m_s2
    }
    /// Whether the last step's reference was shaped.
    pub fn shaped(&self) -> bool {
        self.shaped
    }
}

/// `x` unchanged inside `[lo + w, hi − w]`, approaching `hi` (`lo`) along a tanh above
/// (below): C¹. A band narrower than `2w` clamps.
fn soft_clip(x: f64, lo: f64, hi: f64, w: f64) -> f64 {
    if hi - lo <= 2.0 * w || w <= 0.0 {
        return x.clamp(lo, hi);
    }
    let (top, bottom) = (hi - w, lo + w);
    if x > top {
        top + w * ((x - top) / w).tanh()
    } else if x < bottom {
        bottom + w * ((x - bottom) / w).tanh()
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env() -> Envelope<1> {
        Envelope::new([0.25], [3.0]).expect("valid")
    }

    #[test]
    fn below_the_knee_nothing_changes() {
        let e = env();
        for &a in &[0.0, 1.0, -2.0, 2.39, -2.39] {
            let (y, s) = e.shape([0.05], [a]);
            assert_eq!(y[0], a);
            assert!(!s);
        }
    }

    #[test]
    fn above_the_knee_it_approaches_the_bound_smoothly() {
        let e = env();
        let (y, s) = e.shape([0.0], [100.0]);
        assert!(s && y[0] <= 3.0 && y[0] > 2.99, "{y:?}");
        // Continuous slope at the knee (C¹): finite differences on both sides agree.
        let k = 0.8 * 3.0;
        let h = 1e-6;
        let d_in = (e.shape([0.0], [k]).0[0] - e.shape([0.0], [k - h]).0[0]) / h;
        let d_out = (e.shape([0.0], [k + h]).0[0] - e.shape([0.0], [k]).0[0]) / h;
        assert!((d_in - 1.0).abs() < 1e-6 && (d_out - 1.0).abs() < 1e-3);
        // Symmetric below.
        let (y, _) = e.shape([0.0], [-100.0]);
        assert!(y[0] >= -3.0 && y[0] < -2.99);
    }

    #[test]
    fn near_the_speed_bound_acceleration_falls_to_zero_then_brakes() {
        let e = env();
        // At 90 % of V (inside the 25 % band) the bound is A·0.1/0.25 = 1.2.
        let (y, s) = e.shape([0.225], [3.0]);
        assert!(s && y[0] <= 1.2 + 1e-12, "{y:?}");
        // At V: no further acceleration.
        let (y, _) = e.shape([0.25], [3.0]);
        assert!(y[0] <= 1e-12);
        // Beyond V: it decelerates even when asked to speed up.
        let (y, _) = e.shape([0.3], [3.0]);
        assert!(y[0] < 0.0);
        // Braking away from the bound is not limited by it.
        let (y, s) = e.shape([0.24], [-1.0]);
        assert_eq!(y[0], -1.0);
        assert!(!s);
    }

    #[test]
    fn a_reference_integrated_under_shaping_stays_inside_the_envelope() {
        // Ask for 10× the acceleration for 1 s: speed and acceleration stay within bounds.
        let e = env();
        let (mut v, dt) = (0.0, 1e-3);
        let mut max_a: f64 = 0.0;
        for _ in 0..1000 {
            let (a, _) = e.shape([v], [30.0]);
            max_a = max_a.max(a[0].abs());
            v += a[0] * dt;
        }
        assert!(max_a <= 3.0 && v <= 0.25 + 1e-9, "a {max_a} v {v}");
        assert!(v > 0.24, "reaches the bound: {v}");
    }

    #[test]
    fn invalid_bounds_name_the_field() {
        let e = Envelope::<2>::new([0.1, 0.0], [1.0, 1.0]).expect_err("zero speed");
        assert_eq!(e.field(), Some("envelope.velocity_rad_s[1]"));
        let e = Envelope::<1>::new([0.1], [f64::NAN]).expect_err("NaN");
        assert_eq!(e.field(), Some("envelope.accel_rad_s2[0]"));
    }
}
