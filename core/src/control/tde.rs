//! Time-delay-estimation (TDE) impedance control of the slave in TOOL.
//!
//! 1-DOF, (3.11)–(3.22): the slave `M_s θ̈ + f − J f_p = τ_s` is written with a nominal inertia
//! `M̄_s` and the lumped unknown `N = (M_s − M̄_s) θ̈ + f` (3.13), estimated from the previous
//! sample (L = 1), `N̂ = τ̃_s + L_s cos(θ̃_s) f̃_p − M̄_s θ̈̃_s` (NOTES.md's corrected (3.22)). With
//! the target `M_d ÿ + B_d ẏ + K_d (y − y_sd) = f_p` (3.16) the torque is
//! `τ_s = M̄_s/(L cos θ) {ÿ_sd − M_d⁻¹[B_d(L cos θ θ̇ − ẏ_sd) + K_d(L sin θ − y_sd) − f_p]
//!        + L sin θ θ̇²} + N̂ − L cos θ f_p` (3.21)/(3.22).
//!
//! 2-DOF, (4.39)–(4.43): `τ_s = M̄_s J_s⁻¹ {p̈_sd − M_d⁻¹[B_d(ṗ_s − ṗ_sd) + K_d(p_s − p_sd) − f_p]
//!        − J̇_s θ̇_s} + N̂ − J_sᵀ f_p`, `N̂ = τ̃_s + J̃_sᵀ f̃_p − M̄_s θ̈̃_s` (4.41).
//!
//! Implementation choices (thesis-consistent):
//! - `f_p` is low-passed (Butterworth, order 2 by default, 5 Hz, section 4.4.1) and the *filtered*
//!   force is used everywhere in the law, current and delayed.
//! - `θ̈̃_s` is the backward difference of the supplied velocities, `(θ̇_k − θ̇_{k−1})/dt`: the
//!   acceleration produced by the previous torque, which is what `N(t − L)` needs.
//! - `τ̃_s` is the torque **actually applied** last cycle: call [`TdeImpedance::set_applied_torque`]
//!   when a blend or the safety layer changed it (otherwise the controller's own output is used).
//! - The set-point is constant (`ẏ_sd = ÿ_sd = 0`), as in both thesis tasks.
//! - [`Estimation::ModelOnly`] drops `N̂` (plain model-based impedance control with only `M̄_s`),
//!   the baseline the thesis's TDE is compared against.
//!
//! **Model-following form (the replay law the agent runs).** With [`TdeConfig::error_dynamics`] the target impedance is integrated inside the controller as
//! a reference `y_r` ([`super::shaping::ShapedReference`], from the same filtered force) and the
//! commanded task acceleration is `ÿ_r + 2ζω (ẏ_r − ẏ) + ω² (y_r − y)`: the time-delay control
//! of Youcef-Toumi and Ito (reference model plus desired error dynamics, TDE cancelling the
//! unknown dynamics; "A time delay controller for systems with unknown dynamics", ASME J. Dyn.
//! Syst. Meas. Control 112, 1990), applied to robot impedance as in Hsia and Gao (1990) and,
//! with friction, Jin, Kang and Chang ("Robust compliant motion control of robot with nonlinear
//! friction using time-delay estimation", IEEE Trans. Ind. Electron. 55, 2008). With `ω² = K/M`,
//! `2ζω = B/M` it *is* the printed law (tested); a faster error decay is what follows a stiction
//! breakaway: while the joint is stuck the TDE term integrates `M̄·θ̈_des` each sample, so the
//! torque that breaks the joint loose builds with `ω²·e` instead of the impedance's own `K/M·e`,
//! and the post-breakaway error is removed at `ω` instead of 30 rad/s. Chosen from these runs
//! (`agent simulate --phase tool --seconds 60`, thesis impedance, simulated Motoman joint 6 with
//! 9 N·m stiction, max tracking error):
//!
//! | law | M̄ (kg·m²) | seeds | max error |
//! |---|---|---|---|
//! | (3.22) as printed | 0.3 (thesis) | 1, 3, 7 | 1.35, 1.92, 1.99 mm |
//! | (3.22) as printed | 0.1 / 0.14 | 1, 3, 7 | 0.55–0.56 / 0.41–0.42 mm |
//! | model-following, ω = 60 | 0.1 | 1–20 | median 0.174, worst 0.187 mm |
//! | model-following, ω = 100 (agent default) | 0.1 | 1–20 | median 0.103, worst 0.119 mm |
//! | model-following, ω = 150 | 0.1 | 1–20 | median 0.069, worst 0.075 mm |
//! | model-following, ω = 60–150 | 0.3 | 1, 3, 7 | trips the 375 °/s² limit |
//!
//! A switching (sliding-mode) term was not needed to reach these figures and would add torque
//! chatter; ω = 100 leaves a 1.7× margin to the 0.2 mm floor with moderate gains.
//!
//! **Stability note.** For a plant of inertia `M` the delayed-estimate loop is stable only for
//! `0 < M̄ < 2M` (the error recursion has the pole `1 − M̄/M`). The thesis's `M̄_s = 0.3 kg·m²`
//! exceeds `2 × 0.072` of Table 3.2: on the simulated joint-6 plant it is held in check by the
//! stiction (the motion becomes micro stick–slip, the "noisy response" section 3.4.1 tunes
//! up to), and without dry friction it diverges. Smaller `M̄_s` is smooth but slower to break
//! stiction. See `core/tests/tool_replay.rs` for the measured trade-off.
//!
//! In 2-DOF the condition is on the coupled inertia: the error recursion's matrix is
//! `I − M_s⁻¹ M̄_s` and needs spectral radius < 1 ([`tde_contraction`]). A diagonal `M̄_s` that
//! is stable per joint can still violate it through the off-diagonal `M_s12`: on the (4.65)
//! slave at the task zero (`M_s = [[1.35, 0.086], [0.086, 0.086]]`), (4.70)'s (2.5, 0.3) gives
//! 2.7 and (2.5, 0.2) gives 1.8 (held only by stick–slip, torque chatter while sliding);
//! (1.35, 0.12) gives 0.66.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use super::impedance::Impedance;
use super::shaping::{Envelope, PoseJacobian, ShapedReference};
use crate::error::{LarError, Result, finite, positive};
use crate::kinematics::task::{Dof, TaskArm, indexed};
use crate::kinematics::{one_dof, planar};
use crate::signal::{Butterworth, ButterworthState};

/// Spectral radius of `I − M⁻¹ M̄` for the slave inertia `mass_matrix` and a diagonal nominal
/// inertia `M̄ = diag(nominal_inertia_kg_m2)`: the factor by which the delayed-estimate error
/// shrinks per sample. The TDE loop is stable (without relying on friction) iff this is < 1.
/// `+∞` if `mass_matrix` is singular.
pub fn tde_contraction(mass_matrix: &Matrix2<f64>, nominal_inertia_kg_m2: [f64; 2]) -> f64 {
    let Some(inv) = mass_matrix.try_inverse() else {
        return f64::INFINITY;
    };
    let a =
        Matrix2::identity() - inv * Matrix2::from_diagonal(&Vector2::from(nominal_inertia_kg_m2));
    let (tr, det) = (a.trace(), a.determinant());
    let disc = tr * tr - 4.0 * det;
    if disc >= 0.0 {
        let r = disc.sqrt();
        ((tr + r) * 0.5).abs().max(((tr - r) * 0.5).abs())
    } else {
        det.abs().sqrt()
    }
}

/// Whether the controller adds the time-delay estimate `N̂`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimation {
    /// (3.21)/(4.43) with `N̂` from the previous sample.
    Tde,
    /// `N̂ = 0`: model-based impedance control with only the nominal inertia.
    ModelOnly,
}

/// TDE configuration of the `N`-axis task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdeConfig<const N: usize> {
    /// Diagonal of `M̄_s` (kg·m²); 0.3 in section 3.5.2, (2.5, 0.3) in (4.70).
    pub nominal_inertia_kg_m2: [f64; N],
    /// The slave's link lengths `L_s` (m).
    pub links_m: [f64; N],
    /// Constant set-point `y_sd` / `p_sd` (m, relative to the slave's joint zero).
    pub setpoint_m: [f64; N],
    pub force_filter_order: usize,
    pub force_cutoff_hz: f64,
    /// Loop rate the force filter is designed for; `step`'s `dt_s` must be `1/sample_rate_hz`.
    pub sample_rate_hz: f64,
    pub estimation: Estimation,
    /// `None`: (3.22)/(4.43) as printed. `Some`: the model-following form ([`ErrorDynamics`]).
    pub error_dynamics: Option<ErrorDynamics>,
    /// Reference shaping (model-following form only): keeps the reference inside the joint
    /// envelope ([`super::shaping`]); built by the agent from its limits.
    pub envelope: Option<Envelope<N>>,
}

impl TdeConfig<1> {
    /// Section 3.5.2: M̄_s = 0.3, L_s = 0.267 m, y_sd = 0, 5 Hz order-2 force filter at 1 kHz.
    pub const THESIS: Self = Self {
        nominal_inertia_kg_m2: [0.3],
        links_m: [one_dof::THESIS_LINK_M],
        setpoint_m: [0.0],
        force_filter_order: 2,
        force_cutoff_hz: 5.0,
        sample_rate_hz: 1000.0,
        estimation: Estimation::Tde,
        error_dynamics: None,
        envelope: None,
    };
}

impl TdeConfig<2> {
    /// (4.70) M̄_s = diag(2.5, 0.3), thesis links, p_sd = 0, 5 Hz order-2 filter at 1 kHz,
    /// (4.43) as printed (no [`ErrorDynamics`]). On the simulated slave
    /// ([`crate::sim::robots::PlanarSlave::thesis`], M_s22 = 0.086) the 0.3 on joint 2 diverges
    /// (the safety layer trips on acceleration); (2.5, 0.2) survives on stick–slip only
    /// ([`tde_contraction`] 1.8); the agent uses (1.35, 0.12) (contraction 0.66).
    pub const THESIS: Self = Self {
        nominal_inertia_kg_m2: [2.5, 0.3],
        links_m: planar::THESIS_LINKS_M,
        setpoint_m: [0.0, 0.0],
        force_filter_order: 2,
        force_cutoff_hz: 5.0,
        sample_rate_hz: 1000.0,
        estimation: Estimation::Tde,
        error_dynamics: None,
        envelope: None,
    };
}

/// Model-following form of (4.43). With the target model `M_d p̈_r + B_d ṗ_r + K_d (p_r − p_sd)
/// = f_p` integrated inside the controller from the same filtered force, (4.43) is exactly
/// `a = p̈_r − M_d⁻¹[B_d (ṗ − ṗ_r) + K_d (p − p_r)]`: the tracking error `e = p − p_r` decays
/// with the impedance's own poles (`ω_y = √(K/M) ≈ 11 rad/s` for the NOTES Y axis). Replacing
/// `M_d⁻¹B_d, M_d⁻¹K_d` by `2ζω, ω²` keeps the ideal closed loop (`e = 0` ⇒ the slave *is* the
/// target impedance to the patient) but removes the error left by each stiction breakaway
/// `ω/ω_y` times faster, and the growing error term breaks the joint loose sooner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorDynamics {
    /// Natural frequency of the error dynamics, every task axis (rad/s).
    pub natural_frequency_rad_s: f64,
    pub damping_ratio: f64,
}

impl ErrorDynamics {
    /// Errors name `tde.error_dynamics.*` (both must be finite and > 0).
    pub fn validate(&self) -> Result<()> {
        positive(
            "tde.error_dynamics.natural_frequency_rad_s",
            self.natural_frequency_rad_s,
        )?;
        positive("tde.error_dynamics.damping_ratio", self.damping_ratio)?;
        Ok(())
    }
    /// `(2ζω, ω²)`.
    fn gains(&self) -> (f64, f64) {
        let w = self.natural_frequency_rad_s;
        (2.0 * self.damping_ratio * w, w * w)
    }
}

/// One loop sample for the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdeInput<const N: usize> {
    pub theta_rad: [f64; N],
    pub theta_dot_rad_s: [f64; N],
    /// Measured Cartesian end-point force `f_p` (N, raw; filtered inside).
    pub force_n: [f64; N],
}

impl<const N: usize> Default for TdeInput<N> {
    fn default() -> Self {
        Self {
            theta_rad: [0.0; N],
            theta_dot_rad_s: [0.0; N],
            force_n: [0.0; N],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct History<const N: usize> {
    torque_n_m: SVector<f64, N>,
    theta_rad: [f64; N],
    theta_dot_rad_s: SVector<f64, N>,
    force_n: SVector<f64, N>,
}

/// TDE impedance controller (3.22)/(4.43) of the `N`-axis task.
#[derive(Debug, Clone, PartialEq)]
pub struct TdeImpedance<const N: usize> {
    config: TdeConfig<N>,
    impedance: Impedance<N>,
    mass_inv: SMatrix<f64, N, N>,
    filters: [ButterworthState; N],
    history: Option<History<N>>,
    filtered_force_n: [f64; N],
    estimate_n_m: [f64; N],
    /// Model-following reference (with [`TdeConfig::error_dynamics`]), relative to the
    /// set-point; started at the measured state on the first step after construction or reset.
    reference: Option<ShapedReference<N>>,
    reference_started: bool,
}

impl<const N: usize> TdeImpedance<N>
where
    Dof<N>: TaskArm<N>,
{
    /// Errors name `tde.<field>` (`tde.<field>[i]` in 2-DOF) or `impedance.mass_kg` (must be
    /// invertible with a positive diagonal; the full prescription check is
    /// [`crate::safety::validate::validate_impedance`]).
    pub fn new(config: TdeConfig<N>, impedance: Impedance<N>) -> Result<Self> {
        for i in 0..N {
            positive(
                &indexed::<N>("tde.nominal_inertia_kg_m2", i),
                config.nominal_inertia_kg_m2[i],
            )?;
            finite(&indexed::<N>("tde.setpoint_m", i), config.setpoint_m[i])?;
        }
        Dof::<N>::validate_links("tde.links_m", config.links_m)?;
        if let Some(e) = config.error_dynamics {
            e.validate()?;
        }
        let mass_inv = impedance.mass_inverse()?;
        let reference = config.error_dynamics.map(|_| {
            ShapedReference::new(
                mass_inv,
                impedance.damping_n_s_m,
                impedance.stiffness_n_m,
                config.envelope,
            )
        });
        let filter = Butterworth::lowpass(
            config.force_filter_order,
            config.force_cutoff_hz,
            config.sample_rate_hz,
        )
        .map_err(|e| LarError::invalid("tde.force_filter", e.to_string()))?
        .state();
        Ok(Self {
            config,
            impedance,
            mass_inv,
            filters: std::array::from_fn(|_| filter.clone()),
            history: None,
            filtered_force_n: [0.0; N],
            estimate_n_m: [0.0; N],
            reference,
            reference_started: false,
        })
    }

    pub fn config(&self) -> &TdeConfig<N> {
        &self.config
    }
    pub fn impedance(&self) -> &Impedance<N> {
        &self.impedance
    }
    /// Replace the impedance immediately (use [`super::TdeSwitch`] for a smooth change).
    /// Fails (and keeps the old one) if `M_d` is singular.
    pub fn set_impedance(&mut self, impedance: Impedance<N>) -> Result<()> {
        let inv = impedance.mass_inverse()?;
        self.impedance = impedance;
        self.mass_inv = inv;
        if let Some(r) = self.reference.as_mut() {
            r.set_impedance(inv, impedance.damping_n_s_m, impedance.stiffness_n_m);
        }
        Ok(())
    }
    /// The low-passed force of the last step (N): the input to feed a
    /// [`super::TargetModel`] when validating the implemented impedance.
    pub fn filtered_force_n(&self) -> [f64; N] {
        self.filtered_force_n
    }
    /// The last `N̂` (N·m).
    pub fn estimate_n_m(&self) -> [f64; N] {
        self.estimate_n_m
    }

    /// Forget history and filter state (next step starts with `N̂ = 0`, the reference at the
    /// measured state).
    pub fn reset(&mut self) {
        self.filters.iter_mut().for_each(ButterworthState::reset);
        self.history = None;
        self.filtered_force_n = [0.0; N];
        self.estimate_n_m = [0.0; N];
        self.reference_started = false;
    }

    /// The model-following reference position (m, absolute like the set-point), if
    /// [`TdeConfig::error_dynamics`] is set: what the slave tracks (the target model, shaped
    /// by the envelope where it would leave it).
    pub fn reference_position_m(&self) -> Option<[f64; N]> {
        let sp = SVector::from(self.config.setpoint_m);
        self.reference
            .as_ref()
            .map(|r| (r.position_m() + sp).into())
    }

    /// Whether the last step shaped the reference ([`super::shaping`]).
    pub fn reference_shaped(&self) -> bool {
        self.reference.as_ref().is_some_and(ShapedReference::shaped)
    }

    /// Overwrite the remembered `τ̃_s` with the torque actually applied this cycle.
    pub fn set_applied_torque(&mut self, torque_n_m: [f64; N]) {
        if let Some(h) = self.history.as_mut() {
            h.torque_n_m = SVector::from(torque_n_m);
        }
    }

    /// One control cycle (3.22)/(4.43). At a singular pose ([`TaskArm::singular`]) the
    /// previous torque is held. No allocation.
    pub fn step(&mut self, dt_s: f64, input: TdeInput<N>) -> [f64; N] {
        let cfg = &self.config;
        let z = &self.impedance;
        let filters = &mut self.filters;
        let f = SVector::<f64, N>::from_fn(|i, _| filters[i].step(input.force_n[i]));
        self.filtered_force_n = f.into();
        let mbar = SMatrix::from_diagonal(&SVector::from(cfg.nominal_inertia_kg_m2));
        let w = SVector::from(input.theta_dot_rad_s);
        let j = Dof::<N>::slave_jacobian(cfg.links_m, input.theta_rad);

        let estimate = match (cfg.estimation, self.history) {
            (Estimation::Tde, Some(h)) if dt_s > 0.0 => {
                let acc_prev = (w - h.theta_dot_rad_s) / dt_s;
                let j_prev = Dof::<N>::slave_jacobian(cfg.links_m, h.theta_rad);
                h.torque_n_m + j_prev.transpose() * h.force_n - mbar * acc_prev
            }
            _ => SVector::zeros(),
        };
        let j_inv = (!Dof::<N>::singular(cfg.links_m, &j))
            .then(|| j.try_inverse())
            .flatten();
        let torque = match j_inv {
            Some(j_inv) => {
                let p = Dof::<N>::slave_position_m(cfg.links_m, input.theta_rad)
                    - SVector::from(cfg.setpoint_m);
                let pdot = j * w;
                let jdot = Dof::<N>::slave_jacobian_dot(
                    cfg.links_m,
                    input.theta_rad,
                    input.theta_dot_rad_s,
                );
                let a_p = match (self.reference.as_mut(), cfg.error_dynamics) {
                    (Some(r), Some(e)) => {
                        if !self.reference_started {
                            r.reset(p, pdot);
                            self.reference_started = true;
                        }
                        let kin = PoseJacobian {
                            j,
                            j_inv,
                            j_dot: jdot,
                        };
                        r.step(dt_s, &f, &kin);
                        let (kv, kp) = e.gains();
                        let (pr, vr, ar) = (r.position_m(), r.velocity_m_s(), r.accel_m_s2());
                        ar + (vr - pdot) * kv + (pr - p) * kp
                    }
                    _ => -self.mass_inv * (z.damping_n_s_m * pdot + z.stiffness_n_m * p - f),
                };
                mbar * j_inv * (a_p - jdot * w) + estimate - j.transpose() * f
            }
            None => self.history.map_or(SVector::zeros(), |h| h.torque_n_m),
        };
        self.estimate_n_m = estimate.into();
        self.history = Some(History {
            torque_n_m: torque,
            theta_rad: input.theta_rad,
            theta_dot_rad_s: w,
            force_n: f,
        });
        torque.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_only_at_rest_is_minus_jf_plus_spring_term() {
        // θ = 0, θ̇ = 0: τ = M̄/L · f/M_d − L f (after the filter has settled on f).
        let cfg = TdeConfig {
            estimation: Estimation::ModelOnly,
            ..TdeConfig::<1>::THESIS
        };
        let mut c = TdeImpedance::new(cfg, Impedance::THESIS).expect("valid");
        let mut t = 0.0;
        for _ in 0..3000 {
            t = c.step(
                1e-3,
                TdeInput {
                    theta_rad: [0.0],
                    theta_dot_rad_s: [0.0],
                    force_n: [10.0],
                },
            )[0];
        }
        let expect = 0.3 / 0.267 * (10.0 / 3.89) - 0.267 * 10.0;
        assert!((t - expect).abs() < 1e-6, "{t} vs {expect}");
    }

    #[test]
    fn tde_estimate_recovers_a_constant_disturbance() {
        // A stuck joint (θ̈ = 0): N̂ = τ̃ + L f̃ is exactly the torque that was holding it.
        let mut c = TdeImpedance::new(TdeConfig::<1>::THESIS, Impedance::THESIS).expect("valid");
        let i = TdeInput::default();
        c.step(1e-3, i);
        c.set_applied_torque([4.0]);
        c.step(1e-3, i);
        assert!((c.estimate_n_m()[0] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn coupled_contraction_of_the_simulated_slave() {
        let m = Matrix2::new(1.35, 0.086, 0.086, 0.086);
        // Joint by joint 2.5 < 2·1.35 but 0.2 > 2·0.086; coupled, both (4.70)-like choices fail.
        assert!(tde_contraction(&m, [2.5, 0.3]) > 2.5);
        assert!((tde_contraction(&m, [2.5, 0.2]) - 1.84).abs() < 0.02);
        let r = tde_contraction(&m, [1.35, 0.12]);
        assert!((r - 0.66).abs() < 0.02, "{r}");
        // M̄ = M (full) would be exact; the identity check on a diagonal plant.
        let d = Matrix2::new(2.0, 0.0, 0.0, 0.5);
        assert!(tde_contraction(&d, [2.0, 0.5]).abs() < 1e-12);
        assert!((tde_contraction(&d, [1.0, 0.75]) - 0.5).abs() < 1e-12);
        assert_eq!(
            tde_contraction(&Matrix2::zeros(), [1.0, 1.0]),
            f64::INFINITY
        );
    }

    #[test]
    fn model_following_with_thesis_gains_equals_the_printed_law() {
        // a = p̈_r − M_d⁻¹[B_d ė + K_d e] with ω² = K/M, 2ζω = B/M on every axis is (4.43).
        let z = Impedance::notes_reduced();
        let (m, b, k) = (z.mass_kg, z.damping_n_s_m, z.stiffness_n_m);
        let wn = (k[(0, 0)] / m[(0, 0)]).sqrt();
        let zeta = b[(0, 0)] / (2.0 * m[(0, 0)] * wn);
        // Same ω and ζ on both axes only if K/M and B/M agree; scale y's K and B to make it so.
        let mut z2 = z;
        z2.stiffness_n_m[(1, 1)] = wn * wn * m[(1, 1)];
        z2.damping_n_s_m[(1, 1)] = zeta * 2.0 * m[(1, 1)] * wn;
        let th0 = [-0.157, 0.157];
        let p0: [f64; 2] = planar::slave_position_m(planar::THESIS_LINKS_M, th0).into();
        let base = TdeConfig {
            setpoint_m: p0,
            nominal_inertia_kg_m2: [1.35, 0.12],
            ..TdeConfig::<2>::THESIS
        };
        let mut printed = TdeImpedance::new(base, z2).expect("valid");
        let mut follow = TdeImpedance::new(
            TdeConfig {
                error_dynamics: Some(ErrorDynamics {
                    natural_frequency_rad_s: wn,
                    damping_ratio: zeta,
                }),
                ..base
            },
            z2,
        )
        .expect("valid");
        // Open loop (a made-up joint trajectory and force, so the reference drifts away from the
        // measured state): the reference terms cancel exactly, whatever its state.
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            let input = TdeInput {
                theta_rad: [
                    th0[0] + 0.01 * (3.0 * t).sin(),
                    th0[1] - 0.02 * (2.0 * t).sin(),
                ],
                theta_dot_rad_s: [0.03 * (3.0 * t).cos(), -0.04 * (2.0 * t).cos()],
                force_n: [4.0 * (1.5 * t).sin(), 2.0],
            };
            let (a, b) = (printed.step(1e-3, input), follow.step(1e-3, input));
            assert!(
                (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6,
                "step {k}: {a:?} vs {b:?}"
            );
        }
        assert!(follow.reference_position_m().is_some());
        assert!(printed.reference_position_m().is_none());
    }

    #[test]
    fn error_dynamics_are_validated() {
        let cfg = TdeConfig {
            error_dynamics: Some(ErrorDynamics {
                natural_frequency_rad_s: 0.0,
                damping_ratio: 1.0,
            }),
            ..TdeConfig::<2>::THESIS
        };
        let e = TdeImpedance::new(cfg, Impedance::notes_reduced()).expect_err("ω = 0");
        assert_eq!(
            e.field(),
            Some("tde.error_dynamics.natural_frequency_rad_s")
        );
        let cfg1 = TdeConfig {
            error_dynamics: Some(ErrorDynamics {
                natural_frequency_rad_s: 60.0,
                damping_ratio: f64::NAN,
            }),
            ..TdeConfig::<1>::THESIS
        };
        let e = TdeImpedance::new(cfg1, Impedance::THESIS).expect_err("NaN ζ");
        assert_eq!(e.field(), Some("tde.error_dynamics.damping_ratio"));
    }

    #[test]
    fn two_dof_reduces_to_jacobian_terms_at_rest() {
        let cfg = TdeConfig {
            estimation: Estimation::ModelOnly,
            ..TdeConfig::<2>::THESIS
        };
        let z = Impedance::notes_reduced();
        let mut c = TdeImpedance::new(cfg, z).expect("valid");
        let th = [-0.15, 0.15];
        let mut t = [0.0; 2];
        for _ in 0..3000 {
            t = c.step(
                1e-3,
                TdeInput {
                    theta_rad: th,
                    theta_dot_rad_s: [0.0; 2],
                    force_n: [2.0, -1.0],
                },
            );
        }
        let j = planar::slave_jacobian(planar::THESIS_LINKS_M, th);
        let p = planar::slave_position_m(planar::THESIS_LINKS_M, th);
        let f = Vector2::new(2.0, -1.0);
        let a = -z.mass_kg.try_inverse().expect("inv") * (z.stiffness_n_m * p - f);
        let mbar = Matrix2::new(2.5, 0.0, 0.0, 0.3);
        let e = mbar * j.try_inverse().expect("inv") * a - j.transpose() * f;
        assert!((t[0] - e[0]).abs() < 1e-6 && (t[1] - e[1]).abs() < 1e-6);
    }
}
