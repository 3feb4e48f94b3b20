//! Direct force reflection (DFR) teleoperation (sections 3.2.4, 4.2.3): the slave follows the
//! master's joint position with a PD controller, the master displays the slave's measured
//! end-point force scaled by `K_f`.
//!
//! - 1-DOF: `C_s = K_v + K_p/s` acting on the joint *velocity* error (Table 3.2 as NOTES.md reads
//!   it: K_v = 36.72 N·m·s/rad, K_p = 1285.03 N·m/rad), i.e.
//!   `τ_s = K_p (θ_m − θ_s) + K_v (θ̇_m − θ̇_s)` (3.5); master `τ_m = L_m cos θ_m · K_f f_p` (3.4).
//! - 2-DOF: `T_s = K_s (Q θ̇_m − θ̇_s)` (4.19), (4.26), i.e.
//!   `τ_s = K_p (Q θ_m − θ_s) + K_v (Q θ̇_m − θ̇_s)`; master `τ_m = J_mᵀ K_f f_p` (4.25).
//!
//! Stateless (nothing to reset): the controllers are pure functions of the current sample.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::error::{Result, non_negative, positive};
use crate::kinematics::{one_dof, planar};

/// 1-DOF DFR gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DfrGains1 {
    pub kp_n_m_rad: f64,
    pub kv_n_m_s_rad: f64,
    /// Force reflection gain K_f (dimensionless).
    pub force_gain: f64,
}

impl DfrGains1 {
    /// Table 3.2 (NOTES.md reading) and K_f = 0.5 (section 3.5.1).
    pub const THESIS: Self = Self {
        kp_n_m_rad: 1285.03,
        kv_n_m_s_rad: 36.72,
        force_gain: 0.5,
    };

    /// All finite and ≥ 0. Errors name `dfr.<field>`.
    pub fn validate(&self) -> Result<()> {
        non_negative("dfr.kp_n_m_rad", self.kp_n_m_rad)?;
        non_negative("dfr.kv_n_m_s_rad", self.kv_n_m_s_rad)?;
        non_negative("dfr.force_gain", self.force_gain)?;
        Ok(())
    }
}

/// 1-DOF DFR teleoperation controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dfr1 {
    pub gains: DfrGains1,
    pub master_link_m: f64,
}

impl Dfr1 {
    pub fn new(gains: DfrGains1, master_link_m: f64) -> Result<Self> {
        gains.validate()?;
        positive("dfr.master_link_m", master_link_m)?;
        Ok(Self {
            gains,
            master_link_m,
        })
    }

    /// Thesis gains, L_m = 0.267 m.
    pub fn thesis() -> Self {
        Self {
            gains: DfrGains1::THESIS,
            master_link_m: one_dof::THESIS_LINK_M,
        }
    }

    /// Slave joint torque `K_p (θ_m − θ_s) + K_v (θ̇_m − θ̇_s)` (3.5). Pure math.
    pub fn slave_torque(
        &self,
        theta_m_rad: f64,
        theta_dot_m_rad_s: f64,
        theta_s_rad: f64,
        theta_dot_s_rad_s: f64,
    ) -> f64 {
        self.gains.kp_n_m_rad * (theta_m_rad - theta_s_rad)
            + self.gains.kv_n_m_s_rad * (theta_dot_m_rad_s - theta_dot_s_rad_s)
    }

    /// Master joint torque reflecting the slave's measured end-point force,
    /// `τ_m = L_m cos θ_m · K_f f_p` (3.4). Pure math.
    pub fn master_torque(&self, theta_m_rad: f64, force_p_n: f64) -> f64 {
        one_dof::joint_torque_from_cart_force(
            self.master_link_m,
            theta_m_rad,
            self.gains.force_gain * force_p_n,
        )
    }
}

/// 2-DOF DFR gains (section 4.5.1: K_p = (4629.50, 1468.61) N·m/rad, K_v = (57.87, 18.36)
/// N·m·s/rad, K_f = (0.3, 0.3)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DfrGains2 {
    pub kp_n_m_rad: [f64; 2],
    pub kv_n_m_s_rad: [f64; 2],
    pub force_gain: [f64; 2],
}

impl DfrGains2 {
    pub const THESIS: Self = Self {
        kp_n_m_rad: [4629.50, 1468.61],
        kv_n_m_s_rad: [57.87, 18.36],
        force_gain: [0.3, 0.3],
    };

    /// All finite and ≥ 0. Errors name `dfr.<field>[i]`.
    pub fn validate(&self) -> Result<()> {
        for i in 0..2 {
            non_negative(&format!("dfr.kp_n_m_rad[{i}]"), self.kp_n_m_rad[i])?;
            non_negative(&format!("dfr.kv_n_m_s_rad[{i}]"), self.kv_n_m_s_rad[i])?;
            non_negative(&format!("dfr.force_gain[{i}]"), self.force_gain[i])?;
        }
        Ok(())
    }
}

/// 2-DOF DFR teleoperation controller (4.25)–(4.26).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dfr2 {
    pub gains: DfrGains2,
    pub master_links_m: [f64; 2],
}

impl Dfr2 {
    pub fn new(gains: DfrGains2, master_links_m: [f64; 2]) -> Result<Self> {
        gains.validate()?;
        planar::validate_links("dfr.master_links_m", master_links_m)?;
        Ok(Self {
            gains,
            master_links_m,
        })
    }

    pub fn thesis() -> Self {
        Self {
            gains: DfrGains2::THESIS,
            master_links_m: planar::THESIS_LINKS_M,
        }
    }

    /// Slave joint torques `K_p (Q θ_m − θ_s) + K_v (Q θ̇_m − θ̇_s)` (4.26). Pure math.
    pub fn slave_torque(
        &self,
        theta_m_rad: [f64; 2],
        theta_dot_m_rad_s: [f64; 2],
        theta_s_rad: [f64; 2],
        theta_dot_s_rad_s: [f64; 2],
    ) -> [f64; 2] {
        let r = planar::slave_angles_from_master_angles(theta_m_rad);
        let rv = planar::slave_angles_from_master_angles(theta_dot_m_rad_s);
        [0, 1].map(|i| {
            self.gains.kp_n_m_rad[i] * (r[i] - theta_s_rad[i])
                + self.gains.kv_n_m_s_rad[i] * (rv[i] - theta_dot_s_rad_s[i])
        })
    }

    /// Master joint torques `J_mᵀ K_f f_p` (4.25). Pure math.
    pub fn master_torque(&self, theta_m_rad: [f64; 2], force_p_n: [f64; 2]) -> [f64; 2] {
        let j = planar::master_jacobian(self.master_links_m, theta_m_rad);
        let kf = Matrix2::from_diagonal(&Vector2::from(self.gains.force_gain));
        (j.transpose() * kf * Vector2::from(force_p_n)).into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_dof_laws() {
        let d = Dfr1::thesis();
        let t = d.slave_torque(0.01, 0.1, 0.0, 0.0);
        assert!((t - (12.8503 + 3.672)).abs() < 1e-9);
        assert!((d.master_torque(0.0, 10.0) - 0.5 * 10.0 * 0.267).abs() < 1e-12);
        assert!(
            Dfr1::new(
                DfrGains1 {
                    kp_n_m_rad: -1.0,
                    ..DfrGains1::THESIS
                },
                0.267
            )
            .is_err()
        );
    }

    #[test]
    fn two_dof_uses_q_and_jacobian_transpose() {
        let d = Dfr2::thesis();
        // Master at θm = (−9°, 0): the slave reference is Qθm = (−9°, +9°).
        let tm = [-9f64.to_radians(), 0.0];
        let ts = [-9f64.to_radians(), 9f64.to_radians()];
        let t = d.slave_torque(tm, [0.0; 2], ts, [0.0; 2]);
        assert!(t[0].abs() < 1e-9 && t[1].abs() < 1e-9);
        let f = [2.0, -3.0];
        let tau = d.master_torque(tm, f);
        let j = planar::master_jacobian(planar::THESIS_LINKS_M, tm);
        let p = j * Vector2::new(0.3, -0.4); // power: τ·θ̇ = (K_f f)·(J θ̇)
        let lhs = tau[0] * 0.3 + tau[1] * -0.4;
        let rhs = 0.3 * (f[0] * p[0] + f[1] * p[1]);
        assert!((lhs - rhs).abs() < 1e-12);
    }
}
