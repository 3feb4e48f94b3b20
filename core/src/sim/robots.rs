//! Physically faithful simulated robots and loop sensors, deterministic under a seed, for the
//! agent's simulated driver and for closed-loop tests of [`crate::control`] and
//! [`crate::safety`].
//!
//! - [`OneDofRobot`]: chapter 3's 1-DOF master (Quanser motor 1, `M_m = 0.052 kg·m²`, small
//!   viscous friction) and slave (Motoman joint 6, `M_s = 0.072 kg·m²`, `B_s = 7.92 N·m·s/rad`,
//!   Table 3.2) with the **strong stiction of order 9 N·m** that section 3.4.1 reports.
//! - [`PlanarMaster`] ([`MasterDynamics::THESIS`], (4.13)–(4.16)) and [`PlanarSlave`]
//!   ([`SlaveDynamics::THESIS`], (4.65)/(4.66), plus stiction on both joints).
//! - Sensors (re-exported from [`crate::sim::sensors`]): [`JointEncoder`] (quantisation), [`ForceSensor`] (ATI Gamma-like noise, quantisation and
//!   range, seeded [`ChaCha8Rng`]), [`TorqueSaturation`].
//!
//! **Friction model: Karnopp with a velocity dead-band and a Stribeck curve**
//! ([`StribeckFriction`]). While `|θ̇| < stick_velocity_rad_s` the joint is *stuck*: friction
//! takes whatever value (up to the static level) holds it, and the sub-step drives θ̇ to exactly
//! zero; otherwise friction is `sign(θ̇)·(F_c + (F_s − F_c)·exp(−(θ̇/v_s)²))` and a sub-step that
//! would carry θ̇ through zero stops at zero. Chosen over LuGre because it has no internal
//! bristle state with stiffness ~1e5 N·m/rad (which needs sub-microsecond steps or an implicit
//! integrator to stay stable — the numerical fragility section 3.4.1 itself warns about), it is
//! exact at rest (no creep under a holding torque below stiction), and it is cheap. It omits
//! presliding displacement, which is far below the encoder resolution here.
//!
//! Integration: `substeps` semi-implicit (symplectic) Euler sub-steps per call of `step(dt, …)`
//! (default 10, i.e. 10 kHz under the 1 kHz loop), torques held constant over the call (the
//! zero-order hold of a real amplifier). No allocation in `step`.
//!
//! Owns: plant equations of motion with friction, sensor models. Must not touch: session
//! generators, simplified plants (`sim::plant`), simulated people, control laws, I/O.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::dynamics::{MasterDynamics, OneDofJoint, SlaveDynamics};
use crate::error::{LarError, Result, non_negative, positive};
use crate::kinematics::{one_dof, planar};
pub use crate::sim::sensors::{ForceSensor, JointEncoder, TorqueSaturation};

/// Default number of integration sub-steps per `step` call (10 kHz under a 1 kHz loop).
pub const DEFAULT_SUBSTEPS: usize = 10;

/// Viscous friction of the 1-DOF master (Quanser motor 1): the 2-DOF master's α4 = 0.0942
/// N·m·s/rad (section 4.5.1.2). Table 3.2 models the master as a pure inertia; this small term
/// is the "small viscous friction" of a haptic device.
pub const MASTER_1DOF_DAMPING_N_M_S_RAD: f64 = 0.0942;

/// Karnopp stick–slip friction with a Stribeck curve (see the module docs), one joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StribeckFriction {
    /// Static (breakaway) friction `F_s` (N·m).
    pub static_n_m: f64,
    /// Coulomb (kinetic) friction `F_c ≤ F_s` (N·m).
    pub coulomb_n_m: f64,
    /// Stribeck velocity `v_s` (rad/s): friction falls from `F_s` to `F_c` over ~`v_s`.
    pub stribeck_velocity_rad_s: f64,
    /// Dead-band `|θ̇| < this` in which the joint is treated as stuck (rad/s).
    pub stick_velocity_rad_s: f64,
}

impl StribeckFriction {
    /// No dry friction.
    pub const NONE: Self = Self {
        static_n_m: 0.0,
        coulomb_n_m: 0.0,
        stribeck_velocity_rad_s: 0.01,
        stick_velocity_rad_s: 1e-4,
    };

    /// Motoman SIA5F joint 6: stiction 9 N·m ("in the order of 9 N·m", section 3.4.1), kinetic
    /// 6 N·m, Stribeck velocity 0.02 rad/s (about 0.3 mm/s at the handle).
    pub const MOTOMAN_JOINT6: Self = Self {
        static_n_m: 9.0,
        coulomb_n_m: 6.0,
        stribeck_velocity_rad_s: 0.02,
        stick_velocity_rad_s: 1e-4,
    };

    /// Motoman SIA5F joint 1 (S axis, the effective joint 1 of chapter 4): larger gear,
    /// stiction 12 N·m, kinetic 9 N·m (the thesis gives no number; same order as joint 6).
    pub const MOTOMAN_JOINT1: Self = Self {
        static_n_m: 12.0,
        coulomb_n_m: 9.0,
        stribeck_velocity_rad_s: 0.02,
        stick_velocity_rad_s: 1e-4,
    };

    /// Checks: all finite, `0 ≤ F_c ≤ F_s`, `v_s > 0`, dead-band > 0. Errors name
    /// `<field>.<name>`.
    pub fn validate(&self, field: &str) -> Result<()> {
        non_negative(&format!("{field}.static_n_m"), self.static_n_m)?;
        non_negative(&format!("{field}.coulomb_n_m"), self.coulomb_n_m)?;
        positive(
            &format!("{field}.stribeck_velocity_rad_s"),
            self.stribeck_velocity_rad_s,
        )?;
        positive(
            &format!("{field}.stick_velocity_rad_s"),
            self.stick_velocity_rad_s,
        )?;
        if self.coulomb_n_m > self.static_n_m {
            return Err(LarError::invalid(
                format!("{field}.coulomb_n_m"),
                format!(
                    "must be <= static_n_m = {}, got {}",
                    self.static_n_m, self.coulomb_n_m
                ),
            ));
        }
        Ok(())
    }

    /// Sliding friction magnitude on the Stribeck curve, `F_c + (F_s − F_c) exp(−(v/v_s)²)`.
    pub fn sliding_n_m(&self, speed_rad_s: f64) -> f64 {
        let r = speed_rad_s / self.stribeck_velocity_rad_s;
        self.coulomb_n_m + (self.static_n_m - self.coulomb_n_m) * (-r * r).exp()
    }
}

/// True joint state of a 1-DOF robot.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState1 {
    pub theta_rad: f64,
    pub theta_dot_rad_s: f64,
    /// Mean acceleration over the last `step` call.
    pub theta_ddot_rad_s2: f64,
}

/// True joint state of a 2-DOF robot.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState2 {
    pub theta_rad: [f64; 2],
    pub theta_dot_rad_s: [f64; 2],
    /// Mean acceleration over the last `step` call.
    pub theta_ddot_rad_s2: [f64; 2],
}

/// A 1-DOF rotary robot `M θ̈ + B θ̇ + f_friction = τ_cmd + τ_ext` ((3.4)/(3.5)/(3.11)).
#[derive(Debug, Clone, PartialEq)]
pub struct OneDofRobot {
    pub joint: OneDofJoint,
    pub friction: StribeckFriction,
    pub link_m: f64,
    substeps: usize,
    theta_rad: f64,
    theta_dot_rad_s: f64,
    theta_ddot_rad_s2: f64,
}

impl OneDofRobot {
    /// Validated robot at rest at θ = 0. Errors name `<field>.*` (`substeps` must be ≥ 1).
    pub fn new(
        field: &str,
        joint: OneDofJoint,
        friction: StribeckFriction,
        link_m: f64,
        substeps: usize,
    ) -> Result<Self> {
        joint.validate(field)?;
        friction.validate(&format!("{field}.friction"))?;
        positive(&format!("{field}.link_m"), link_m)?;
        if substeps == 0 {
            return Err(LarError::invalid(
                format!("{field}.substeps"),
                "must be >= 1",
            ));
        }
        Ok(Self {
            joint,
            friction,
            link_m,
            substeps,
            theta_rad: 0.0,
            theta_dot_rad_s: 0.0,
            theta_ddot_rad_s2: 0.0,
        })
    }

    /// Chapter 3 master: Quanser motor 1, `M_m = 0.052 kg·m²` (Table 3.2), viscous
    /// [`MASTER_1DOF_DAMPING_N_M_S_RAD`], no dry friction, L = 0.267 m.
    pub fn thesis_master() -> Self {
        Self {
            joint: OneDofJoint {
                inertia_kg_m2: OneDofJoint::THESIS_MASTER.inertia_kg_m2,
                damping_n_m_s_rad: MASTER_1DOF_DAMPING_N_M_S_RAD,
            },
            friction: StribeckFriction::NONE,
            link_m: one_dof::THESIS_LINK_M,
            substeps: DEFAULT_SUBSTEPS,
            theta_rad: 0.0,
            theta_dot_rad_s: 0.0,
            theta_ddot_rad_s2: 0.0,
        }
    }

    /// Chapter 3 slave: Motoman joint 6, `M_s = 0.072`, `B_s = 7.92` (Table 3.2) and
    /// [`StribeckFriction::MOTOMAN_JOINT6`], L = 0.267 m.
    pub fn thesis_slave() -> Self {
        Self {
            joint: OneDofJoint::THESIS_SLAVE,
            friction: StribeckFriction::MOTOMAN_JOINT6,
            ..Self::thesis_master()
        }
    }

    /// Place the robot (e.g. at a test's initial condition).
    pub fn set_state(&mut self, theta_rad: f64, theta_dot_rad_s: f64) {
        self.theta_rad = theta_rad;
        self.theta_dot_rad_s = theta_dot_rad_s;
        self.theta_ddot_rad_s2 = 0.0;
    }

    /// True state.
    pub fn state(&self) -> JointState1 {
        JointState1 {
            theta_rad: self.theta_rad,
            theta_dot_rad_s: self.theta_dot_rad_s,
            theta_ddot_rad_s2: self.theta_ddot_rad_s2,
        }
    }

    /// True end-point position `y = L sin θ` (3.1).
    pub fn position_m(&self) -> f64 {
        one_dof::position_m(self.link_m, self.theta_rad)
    }

    /// True Jacobian `L cos θ` (3.2), to turn a Cartesian end-point force into the external
    /// joint torque `τ_p = J f_p` (3.3).
    pub fn jacobian_m(&self) -> f64 {
        one_dof::jacobian(self.link_m, self.theta_rad)
    }

    /// Whether the joint is currently stuck (inside the Karnopp dead-band at zero velocity).
    pub fn is_stuck(&self) -> bool {
        self.theta_dot_rad_s == 0.0
    }

    /// Advance by `dt_s` under motor torque `torque_cmd_n_m` and external joint torque
    /// `external_joint_torque_n_m` (both N·m, held over `dt_s`). Non-finite or non-positive
    /// `dt_s` is ignored (the state is left unchanged).
    pub fn step(&mut self, dt_s: f64, torque_cmd_n_m: f64, external_joint_torque_n_m: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let h = dt_s / self.substeps as f64;
        let m = self.joint.inertia_kg_m2;
        let drive = torque_cmd_n_m + external_joint_torque_n_m;
        let w_start = self.theta_dot_rad_s;
        let fr = self.friction;
        for _ in 0..self.substeps {
            let w = self.theta_dot_rad_s;
            // Everything except dry friction.
            let r = drive - self.joint.damping_n_m_s_rad * w;
            let w_new = if w.abs() < fr.stick_velocity_rad_s {
                if r.abs() <= fr.static_n_m {
                    0.0 // stuck: friction holds, velocity driven to exactly zero
                } else {
                    w + (r - r.signum() * fr.static_n_m) / m * h // breakaway
                }
            } else {
                let candidate = w + (r - w.signum() * fr.sliding_n_m(w.abs())) / m * h;
                // Friction cannot reverse the motion within a sub-step: stop at zero.
                if candidate * w < 0.0 { 0.0 } else { candidate }
            };
            self.theta_dot_rad_s = w_new;
            self.theta_rad += w_new * h;
        }
        self.theta_ddot_rad_s2 = (self.theta_dot_rad_s - w_start) / dt_s;
    }
}

/// Solve `M a + f = r` for one sub-step of a 2-joint Karnopp model: joints with `stuck[i]` have
/// known `a_i = −w_i/h` and unknown friction `f_i`; sliding joints have known friction
/// `f_known[i]` and unknown `a_i`. Returns `(a, f)`; `None` if the system is singular.
fn karnopp_solve2(
    m: &Matrix2<f64>,
    r: &Vector2<f64>,
    w: &[f64; 2],
    h: f64,
    stuck: [bool; 2],
    f_known: [f64; 2],
) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let mut a_mat = Matrix2::zeros();
    let mut rhs = *r;
    for j in 0..2 {
        if stuck[j] {
            let a_j = -w[j] / h;
            rhs -= m.column(j) * a_j;
            a_mat[(j, j)] = 1.0; // unknown f_j enters row j only
        } else {
            a_mat.set_column(j, &m.column(j));
            rhs[j] -= f_known[j];
        }
    }
    let u = a_mat.lu().solve(&rhs)?;
    let mut a = Vector2::zeros();
    let mut f = Vector2::zeros();
    for j in 0..2 {
        if stuck[j] {
            a[j] = -w[j] / h;
            f[j] = u[j];
        } else {
            a[j] = u[j];
            f[j] = f_known[j];
        }
    }
    Some((a, f))
}

/// One sub-step of a 2-joint robot with Karnopp friction on each joint: decide which joints
/// stay stuck (the holding friction they need is within stiction), then integrate
/// semi-implicitly. `r` is every torque except dry friction.
fn karnopp_substep2(
    m: &Matrix2<f64>,
    r: &Vector2<f64>,
    friction: &[StribeckFriction; 2],
    theta: &mut [f64; 2],
    w: &mut [f64; 2],
    h: f64,
) {
    let mut stuck = [false; 2];
    let mut f_known = [0.0; 2];
    for j in 0..2 {
        stuck[j] = w[j].abs() < friction[j].stick_velocity_rad_s;
        if !stuck[j] {
            f_known[j] = w[j].signum() * friction[j].sliding_n_m(w[j].abs());
        }
    }
    // At most two release passes: a stuck joint whose holding torque exceeds stiction breaks
    // away with friction F_s opposing the torque that broke it.
    let mut solved = None;
    for _ in 0..3 {
        let Some((a, f)) = karnopp_solve2(m, r, w, h, stuck, f_known) else {
            return;
        };
        let mut released = false;
        for j in 0..2 {
            if stuck[j] && f[j].abs() > friction[j].static_n_m {
                stuck[j] = false;
                f_known[j] = f[j].signum() * friction[j].static_n_m;
                released = true;
            }
        }
        solved = Some(a);
        if !released {
            break;
        }
    }
    let Some(a) = solved else { return };
    for j in 0..2 {
        let w_old = w[j];
        let mut w_new = w_old + a[j] * h;
        // Stuck joints stop exactly; sliding friction cannot reverse a motion within a step.
        let reverses = w_old.abs() >= friction[j].stick_velocity_rad_s && w_new * w_old < 0.0;
        if stuck[j] || reverses {
            w_new = 0.0;
        }
        w[j] = w_new;
        theta[j] += w_new * h;
    }
}

/// The integrated state of a planar robot's two joints, and its sub-stepping: what the master
/// and the slave share (their equations of motion differ).
#[derive(Debug, Clone, PartialEq)]
struct Joints2 {
    substeps: usize,
    theta_rad: [f64; 2],
    theta_dot_rad_s: [f64; 2],
    theta_ddot_rad_s2: [f64; 2],
}

impl Joints2 {
    /// At rest at `theta_rad`; errors name `<robot>.theta_rad` and `<robot>.substeps`.
    fn new(robot: &str, theta_rad: [f64; 2], substeps: usize) -> Result<Self> {
        planar::validate_angles(&format!("{robot}.theta_rad"), theta_rad)?;
        if substeps == 0 {
            return Err(LarError::invalid(
                format!("{robot}.substeps"),
                "must be >= 1",
            ));
        }
        Ok(Self::at_rest(theta_rad, substeps))
    }

    fn at_rest(theta_rad: [f64; 2], substeps: usize) -> Self {
        Self {
            substeps,
            theta_rad,
            theta_dot_rad_s: [0.0; 2],
            theta_ddot_rad_s2: [0.0; 2],
        }
    }

    fn set_state(&mut self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) {
        self.theta_rad = theta_rad;
        self.theta_dot_rad_s = theta_dot_rad_s;
        self.theta_ddot_rad_s2 = [0.0; 2];
    }

    fn state(&self) -> JointState2 {
        JointState2 {
            theta_rad: self.theta_rad,
            theta_dot_rad_s: self.theta_dot_rad_s,
            theta_ddot_rad_s2: self.theta_ddot_rad_s2,
        }
    }

    /// Advance by `dt_s` in `substeps` calls of `substep(θ, θ̇, h)`, then record the mean
    /// acceleration over the call. A sub-step that returns `None` stops the call there, the
    /// acceleration left as it was (unreachable for validated parameters). A `dt_s` that is not
    /// finite and positive does nothing.
    fn advance(
        &mut self,
        dt_s: f64,
        mut substep: impl FnMut(&mut [f64; 2], &mut [f64; 2], f64) -> Option<()>,
    ) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let h = dt_s / self.substeps as f64;
        let w_start = self.theta_dot_rad_s;
        for _ in 0..self.substeps {
            if substep(&mut self.theta_rad, &mut self.theta_dot_rad_s, h).is_none() {
                return;
            }
        }
        for j in 0..2 {
            self.theta_ddot_rad_s2[j] = (self.theta_dot_rad_s[j] - w_start[j]) / dt_s;
        }
    }
}

/// The 2-DOF master (Quanser rehabilitation robot), (4.13)–(4.16), viscous friction only.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarMaster {
    pub dynamics: MasterDynamics,
    pub links_m: [f64; 2],
    joints: Joints2,
}

impl PlanarMaster {
    /// Validated master at rest at `theta_rad`. Errors name `master.*`.
    pub fn new(
        dynamics: MasterDynamics,
        links_m: [f64; 2],
        theta_rad: [f64; 2],
        substeps: usize,
    ) -> Result<Self> {
        dynamics.validate()?;
        planar::validate_links("master.links_m", links_m)?;
        Ok(Self {
            dynamics,
            links_m,
            joints: Joints2::new("master", theta_rad, substeps)?,
        })
    }

    /// [`MasterDynamics::THESIS`] with [`planar::THESIS_LINKS_M`], at rest at `theta_rad`.
    pub fn thesis(theta_rad: [f64; 2]) -> Self {
        Self {
            dynamics: MasterDynamics::THESIS,
            links_m: planar::THESIS_LINKS_M,
            joints: Joints2::at_rest(theta_rad, DEFAULT_SUBSTEPS),
        }
    }

    pub fn set_state(&mut self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) {
        self.joints.set_state(theta_rad, theta_dot_rad_s);
    }

    pub fn state(&self) -> JointState2 {
        self.joints.state()
    }

    /// End-point position relative to home (4.5).
    pub fn position_m(&self) -> [f64; 2] {
        planar::master_position_m(self.links_m, self.joints.theta_rad).into()
    }

    /// Jacobian (4.6) at the true state (`τ_th = J_mᵀ f_th`, (4.11)).
    pub fn jacobian(&self) -> Matrix2<f64> {
        planar::master_jacobian(self.links_m, self.joints.theta_rad)
    }

    /// Advance by `dt_s` under motor torques and external joint torques (N·m, held).
    pub fn step(
        &mut self,
        dt_s: f64,
        torque_cmd_n_m: [f64; 2],
        external_joint_torque_n_m: [f64; 2],
    ) {
        let tau = Vector2::from(torque_cmd_n_m) + Vector2::from(external_joint_torque_n_m);
        let dynamics = &self.dynamics;
        self.joints.advance(dt_s, |theta, w, h| {
            let a = dynamics.acceleration(*theta, *w, tau).ok()?;
            for j in 0..2 {
                w[j] += a[j] * h;
                theta[j] += w[j] * h;
            }
            Some(())
        });
    }
}

/// The effective 2-DOF slave (Motoman SIA5F joints 1 and 6), (4.17)/(4.65) read as (4.66),
/// plus Karnopp stiction on both joints.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarSlave {
    pub dynamics: SlaveDynamics,
    pub friction: [StribeckFriction; 2],
    pub links_m: [f64; 2],
    joints: Joints2,
}

impl PlanarSlave {
    /// Validated slave at rest at `theta_rad`. Errors name `slave.*`.
    pub fn new(
        dynamics: SlaveDynamics,
        friction: [StribeckFriction; 2],
        links_m: [f64; 2],
        theta_rad: [f64; 2],
        substeps: usize,
    ) -> Result<Self> {
        dynamics.validate()?;
        friction[0].validate("slave.friction[0]")?;
        friction[1].validate("slave.friction[1]")?;
        planar::validate_links("slave.links_m", links_m)?;
        Ok(Self {
            dynamics,
            friction,
            links_m,
            joints: Joints2::new("slave", theta_rad, substeps)?,
        })
    }

    /// [`SlaveDynamics::THESIS`], [`StribeckFriction::MOTOMAN_JOINT1`] on joint 1 and
    /// [`StribeckFriction::MOTOMAN_JOINT6`] on joint 2 (SIA5F joint 6), thesis links, at rest.
    pub fn thesis(theta_rad: [f64; 2]) -> Self {
        Self {
            dynamics: SlaveDynamics::THESIS,
            friction: [
                StribeckFriction::MOTOMAN_JOINT1,
                StribeckFriction::MOTOMAN_JOINT6,
            ],
            links_m: planar::THESIS_LINKS_M,
            joints: Joints2::at_rest(theta_rad, DEFAULT_SUBSTEPS),
        }
    }

    pub fn set_state(&mut self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) {
        self.joints.set_state(theta_rad, theta_dot_rad_s);
    }

    pub fn state(&self) -> JointState2 {
        self.joints.state()
    }

    /// End-point position relative to the effective home (4.7).
    pub fn position_m(&self) -> [f64; 2] {
        planar::slave_position_m(self.links_m, self.joints.theta_rad).into()
    }

    /// Jacobian (4.8) at the true state (`τ_p = J_sᵀ f_p`, (4.12)).
    pub fn jacobian(&self) -> Matrix2<f64> {
        planar::slave_jacobian(self.links_m, self.joints.theta_rad)
    }

    /// Advance by `dt_s` under motor torques and external joint torques (N·m, held).
    pub fn step(
        &mut self,
        dt_s: f64,
        torque_cmd_n_m: [f64; 2],
        external_joint_torque_n_m: [f64; 2],
    ) {
        let tau = Vector2::from(torque_cmd_n_m) + Vector2::from(external_joint_torque_n_m);
        let (dynamics, friction) = (&self.dynamics, &self.friction);
        self.joints.advance(dt_s, |theta, w, h| {
            let m = dynamics.mass_matrix(*theta);
            let r = tau
                - dynamics.coriolis(*theta, *w) * Vector2::from(*w)
                - dynamics.friction(*theta, *w);
            karnopp_substep2(&m, &r, friction, theta, w, h);
            Some(())
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    #[test]
    fn slave_holds_below_stiction_and_breaks_away_above() {
        let mut s = OneDofRobot::thesis_slave();
        for _ in 0..500 {
            s.step(DT, 8.9, 0.0);
        }
        assert_eq!(
            s.state().theta_rad,
            0.0,
            "8.9 N·m < 9 N·m stiction must not move"
        );
        assert!(s.is_stuck());
        for _ in 0..200 {
            s.step(DT, 9.2, 0.0);
        }
        assert!(s.state().theta_rad > 0.0 && s.state().theta_dot_rad_s > 0.0);
        // Steady sliding: torque = B w + F(w). At 9.2 N·m, B w + F_c ≈ 9.2 → w ≈ 0.4 rad/s.
        for _ in 0..2000 {
            s.step(DT, 9.2, 0.0);
        }
        let w = s.state().theta_dot_rad_s;
        let balance = 7.92 * w + StribeckFriction::MOTOMAN_JOINT6.sliding_n_m(w);
        assert!((balance - 9.2).abs() < 1e-3, "w = {w}, balance {balance}");
        // Released: it stops (friction cannot reverse motion) and stays put.
        for _ in 0..200 {
            s.step(DT, 0.0, 0.0);
        }
        let th = s.state().theta_rad;
        assert_eq!(s.state().theta_dot_rad_s, 0.0);
        for _ in 0..100 {
            s.step(DT, 0.0, 3.0);
        }
        assert_eq!(s.state().theta_rad, th);
    }

    #[test]
    fn frictionless_master_matches_closed_form() {
        // M θ̈ + B θ̇ = τ: θ̇(t) = τ/B (1 − e^{−Bt/M}).
        let mut m = OneDofRobot::thesis_master();
        let tau = 0.1;
        for _ in 0..1000 {
            m.step(DT, tau, 0.0);
        }
        let (mm, b) = (0.052, MASTER_1DOF_DAMPING_N_M_S_RAD);
        let w = tau / b * (1.0 - (-b / mm).exp());
        assert!((m.state().theta_dot_rad_s - w).abs() < 1e-3 * w);
    }

    #[test]
    fn planar_master_conserves_energy_without_friction() {
        let mut d = MasterDynamics::THESIS;
        d.alpha[3] = 0.0;
        d.alpha[4] = 0.0;
        let mut m = PlanarMaster::new(d, planar::THESIS_LINKS_M, [-0.1, 0.05], 100).expect("ok");
        m.set_state([-0.1, 0.05], [0.5, -0.8]);
        let e0 = d.kinetic_energy_j([-0.1, 0.05], [0.5, -0.8]);
        for _ in 0..500 {
            m.step(DT, [0.0; 2], [0.0; 2]);
        }
        let st = m.state();
        let e1 = d.kinetic_energy_j(st.theta_rad, st.theta_dot_rad_s);
        assert!((e1 - e0).abs() < 2e-3 * e0, "{e0} -> {e1}");
    }

    #[test]
    fn planar_slave_stiction_per_joint() {
        let mut s = PlanarSlave::thesis([0.0; 2]);
        // Below both static levels (joint-space holding torque = applied, the robot is at rest).
        for _ in 0..300 {
            s.step(DT, [11.0, 8.0], [0.0; 2]);
        }
        assert_eq!(s.state().theta_rad, [0.0; 2]);
        // Joint 2 above its 9 N·m: joint 2 moves; joint 1 is held by its stiction.
        for _ in 0..100 {
            s.step(DT, [0.0, 9.5], [0.0; 2]);
        }
        let st = s.state();
        assert!(st.theta_rad[1] > 0.0);
        assert_eq!(st.theta_rad[0], 0.0);
    }
}
