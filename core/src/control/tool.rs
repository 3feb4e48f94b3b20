//! The home robot's TOOL law **as the agent builds it**: the nominal inertia M̄_s, the
//! model-following error dynamics, the reference envelope share and the home robot's limits
//! and task zero, and [`tool_law`], which turns a prescription's impedance into the
//! [`TdeSwitch`] and [`TargetModel`] the agent's loop runs. One definition for the home agent
//! (`agent::session`, which re-exports these constants) and for the counterfactual preview of
//! a prescription ([`crate::sim::replay`]), so the preview replays exactly the law and
//! configuration the patient's robot would run.
//!
//! Owns: the TOOL law's construction constants and the home robot's limits as the TOOL law
//! and the supervisor use them. Must not touch: the law's equations ([`super::tde`],
//! [`super::shaping`]), enforcement of the limits (the supervisor's), I/O. The limits are read
//! here only to size the reference envelope and to hand them to whoever builds the supervisor.

use super::handover::{DEFAULT_BLEND_S as HANDOVER_S, TdeSwitch};
use super::impedance::{Impedance, TargetModel};
use super::shaping::Envelope;
use super::tde::{ErrorDynamics, Estimation, TdeConfig, TdeImpedance};
use crate::error::{LarError, Result};
use crate::kinematics::planar;
use crate::kinematics::task::{Dof, TaskArm};
use crate::safety::SafetyLimits;

/// M̄_s of the 2-DOF TOOL replay, chosen by the TDE stability condition on the *coupled*
/// slave inertia (4.65) at the task zero, `ρ(I − M_s⁻¹ M̄_s) < 1`
/// ([`super::tde::tde_contraction`] = 0.66 here): joint 1 at M_s11 = 1.35, joint 2
/// at 1.4 × M_s22. The thesis's (2.5, 0.3) (4.70) was tuned on the real arm "until jerky"; on
/// the simulated slave it diverges, and (2.5, 0.2) (contraction 1.8) only survives on stick–
/// slip with torque chatter (see `core/tests/tool_replay.rs`).
pub const MBAR_2DOF: [f64; 2] = [1.35, 0.12];

/// M̄_s of the 1-DOF TOOL replay: 1.4 × the joint-6 inertia M_s = 0.072 kg·m² (Table 3.2),
/// contraction |1 − M̄/M_s| = 0.39, the same rule as joint 2 of [`MBAR_2DOF`]. The thesis's
/// 0.3 (section 3.5.2) is outside the TDE bound 0 < M̄ < 2 M_s and survives only on stick–slip:
/// on the simulated joint it overshoots every breakaway (1.3–2.0 mm on seeds 1–7) and, with
/// the model-following form below, trips the acceleration limit.
pub const MBAR_1DOF: f64 = 0.1;

/// Error dynamics of the TOOL law ([`ErrorDynamics`], the model-following form of
/// time-delay control): ω = 100 rad/s, ζ = 1 on every axis (the thesis impedance's own error
/// poles are 30 rad/s in 1-DOF, 18 and 11 rad/s for the NOTES 2-DOF one). Measured over seeds
/// 1–20 of 60 s sessions (`agent/tests/tool_sweep.rs`, README "TOOL replay").
pub const ERROR_DYNAMICS: ErrorDynamics = ErrorDynamics {
    natural_frequency_rad_s: 100.0,
    damping_ratio: 1.0,
};

/// The 2-DOF master's task zero (4.3): θ_m = (−9°, 0).
pub const MASTER_ZERO_RAD: [f64; 2] = planar::TASK_ZERO_MASTER_NOMINAL_RAD;

/// The 2-DOF slave's (home robot's) task zero, `Q θ_m0`.
pub fn slave_zero_rad() -> [f64; 2] {
    planar::slave_angles_from_master_angles(MASTER_ZERO_RAD)
}

/// The share of the robot's joint limits the TOOL reference is kept in (see
/// [`super::shaping`]). The rest is the tracking loop's room: breaking stiction,
/// the slave accelerates ahead of its reference for a few milliseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeShare {
    pub velocity: f64,
    pub accel: f64,
}

impl EnvelopeShare {
    /// 70 % of the speed limit, 50 % of the acceleration limit.
    pub const DEFAULT: Self = Self {
        velocity: 0.7,
        accel: 0.5,
    };

    /// The envelope for `limits`. Errors name `envelope.*` (shares in (0, 1]).
    pub fn envelope<const N: usize>(&self, limits: &SafetyLimits<N>) -> Result<Envelope<N>> {
        for (name, v) in [("velocity", self.velocity), ("accel", self.accel)] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(LarError::invalid(
                    format!("envelope.{name}_share"),
                    format!("must be in (0, 1], got {v}"),
                ));
            }
        }
        Envelope::new(
            limits.joints.map(|j| self.velocity * j.velocity_rad_s),
            limits.joints.map(|j| self.accel * j.accel_rad_s2),
        )
    }
}

/// The home robot of an `N`-axis task as the TOOL law and its supervisor see it (the thesis's
/// Motoman SIA5F, 1-DOF joint 6 or the 2-DOF effective joints 1 and 6).
pub trait ToolRobot<const N: usize>: TaskArm<N> {
    /// The home robot's limits: Appendix E joint speed and acceleration, 20 N, workspace
    /// ±40 mm (1-DOF) / ±60 mm (2-DOF) about the task zero.
    fn home_limits() -> SafetyLimits<N>;
    /// The home robot's joint angles at the task zero.
    fn home_zero_rad() -> [f64; N];
    /// The TOOL law's thesis configuration (M̄_s replaced by [`ToolRobot::MBAR`]).
    const TDE: TdeConfig<N>;
    /// The agent's M̄_s ([`MBAR_1DOF`], [`MBAR_2DOF`]).
    const MBAR: [f64; N];
}

impl ToolRobot<1> for Dof<1> {
    fn home_limits() -> SafetyLimits<1> {
        SafetyLimits::motoman_1dof()
    }
    fn home_zero_rad() -> [f64; 1] {
        [0.0]
    }
    const TDE: TdeConfig<1> = TdeConfig::<1>::THESIS;
    const MBAR: [f64; 1] = [MBAR_1DOF];
}

impl ToolRobot<2> for Dof<2> {
    fn home_limits() -> SafetyLimits<2> {
        let p0: [f64; 2] =
            planar::slave_position_m(planar::THESIS_LINKS_M, slave_zero_rad()).into();
        SafetyLimits::motoman_2dof(p0)
    }
    fn home_zero_rad() -> [f64; 2] {
        slave_zero_rad()
    }
    const TDE: TdeConfig<2> = TdeConfig::<2>::THESIS;
    const MBAR: [f64; 2] = MBAR_2DOF;
}

/// The choices of the TOOL law the agent's configuration exposes; [`ToolLawConfig::DEFAULT`]
/// is what the home agent runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolLawConfig {
    /// `Tde` (3.22/4.43) or `ModelOnly` (no TDE term, for comparison).
    pub estimation: Estimation,
    /// Nominal inertia M̄_s (first `N` entries); `None` → [`ToolRobot::MBAR`].
    pub nominal_inertia: Option<[f64; 2]>,
    /// `None` runs (3.22)/(4.43) exactly as printed. Default [`ERROR_DYNAMICS`].
    pub error_dynamics: Option<ErrorDynamics>,
    /// `None` never shapes the reference. Default [`EnvelopeShare::DEFAULT`].
    pub envelope: Option<EnvelopeShare>,
}

impl ToolLawConfig {
    pub const DEFAULT: Self = Self {
        estimation: Estimation::Tde,
        nominal_inertia: None,
        error_dynamics: Some(ERROR_DYNAMICS),
        envelope: Some(EnvelopeShare::DEFAULT),
    };
}

impl Default for ToolLawConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The TOOL law for impedance `z` on the home robot of the `N`-axis task: the TDE controller
/// (set-point at the task zero, the configured M̄_s, error dynamics and envelope, validated
/// by [`crate::safety::validate::validate_tde_config`]) behind a [`TdeSwitch`] with the
/// [`HANDOVER_S`] blend, and the target model it is measured against. Errors name the field.
pub fn tool_law<const N: usize>(
    z: Impedance<N>,
    c: &ToolLawConfig,
) -> Result<(TdeSwitch<N>, TargetModel<N>)>
where
    Dof<N>: ToolRobot<N>,
{
    let envelope = match c.envelope {
        Some(share) => Some(share.envelope(&Dof::<N>::home_limits())?),
        None => None,
    };
    let zero = Dof::<N>::home_zero_rad();
    let p0: [f64; N] = Dof::<N>::slave_position_m(Dof::<N>::THESIS_LINKS_M, zero).into();
    let cfg = TdeConfig {
        setpoint_m: p0,
        nominal_inertia_kg_m2: c
            .nominal_inertia
            .map_or(Dof::<N>::MBAR, |m| std::array::from_fn(|i| m[i])),
        estimation: c.estimation,
        error_dynamics: c.error_dynamics,
        envelope,
        ..Dof::<N>::TDE
    };
    crate::safety::validate::validate_tde_config(&cfg)?;
    let ctrl = TdeImpedance::new(cfg, z)?;
    Ok((TdeSwitch::new(ctrl, HANDOVER_S)?, TargetModel::new(z, p0)?))
}
