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
//! One generic body over the task's `N` joints ([`Dfr`], [`DfrGains`]); the kinematics come from
//! [`TaskArm`] (`Q` is the identity in 1-DOF, `J_m = L_m cos θ_m`).
//!
//! Stateless (nothing to reset): the controllers are pure functions of the current sample.

use nalgebra::{SMatrix, SVector};

use crate::error::{Result, non_negative};
use crate::kinematics::task::{Dof, TaskArm, indexed};

/// DFR gains per joint: `K_p` (N·m/rad), `K_v` (N·m·s/rad) and the force reflection gain
/// `K_f` (dimensionless) per task axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DfrGains<const N: usize> {
    pub kp_n_m_rad: [f64; N],
    pub kv_n_m_s_rad: [f64; N],
    pub force_gain: [f64; N],
}

impl DfrGains<1> {
    /// Table 3.2 (NOTES.md reading) and K_f = 0.5 (section 3.5.1).
    pub const THESIS: Self = Self {
        kp_n_m_rad: [1285.03],
        kv_n_m_s_rad: [36.72],
        force_gain: [0.5],
    };
}

impl DfrGains<2> {
    /// Section 4.5.1: K_p = (4629.50, 1468.61) N·m/rad, K_v = (57.87, 18.36) N·m·s/rad,
    /// K_f = (0.3, 0.3).
    pub const THESIS: Self = Self {
        kp_n_m_rad: [4629.50, 1468.61],
        kv_n_m_s_rad: [57.87, 18.36],
        force_gain: [0.3, 0.3],
    };
}

impl<const N: usize> DfrGains<N> {
    /// All finite and ≥ 0. Errors name `dfr.<field>` (`dfr.<field>[i]` in 2-DOF).
    pub fn validate(&self) -> Result<()> {
        for i in 0..N {
            non_negative(&indexed::<N>("dfr.kp_n_m_rad", i), self.kp_n_m_rad[i])?;
            non_negative(&indexed::<N>("dfr.kv_n_m_s_rad", i), self.kv_n_m_s_rad[i])?;
            non_negative(&indexed::<N>("dfr.force_gain", i), self.force_gain[i])?;
        }
        Ok(())
    }
}

/// DFR teleoperation controller (3.4)–(3.5), (4.25)–(4.26).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dfr<const N: usize> {
    pub gains: DfrGains<N>,
    pub master_links_m: [f64; N],
}

impl<const N: usize> Dfr<N>
where
    Dof<N>: TaskArm<N>,
{
    pub fn new(gains: DfrGains<N>, master_links_m: [f64; N]) -> Result<Self> {
        gains.validate()?;
        Dof::<N>::validate_links("dfr.master_links_m", master_links_m)?;
        Ok(Self {
            gains,
            master_links_m,
        })
    }

    /// Slave joint torques `K_p (Q θ_m − θ_s) + K_v (Q θ̇_m − θ̇_s)` (3.5), (4.26). Pure math.
    pub fn slave_torque(
        &self,
        theta_m_rad: [f64; N],
        theta_dot_m_rad_s: [f64; N],
        theta_s_rad: [f64; N],
        theta_dot_s_rad_s: [f64; N],
    ) -> [f64; N] {
        let r = Dof::<N>::slave_angles_from_master_angles(theta_m_rad);
        let rv = Dof::<N>::slave_angles_from_master_angles(theta_dot_m_rad_s);
        std::array::from_fn(|i| {
            self.gains.kp_n_m_rad[i] * (r[i] - theta_s_rad[i])
                + self.gains.kv_n_m_s_rad[i] * (rv[i] - theta_dot_s_rad_s[i])
        })
    }

    /// Master joint torques reflecting the slave's measured end-point force,
    /// `τ_m = J_mᵀ K_f f_p` (3.4), (4.25). Pure math.
    pub fn master_torque(&self, theta_m_rad: [f64; N], force_p_n: [f64; N]) -> [f64; N] {
        let j = Dof::<N>::master_jacobian(self.master_links_m, theta_m_rad);
        let kf = SMatrix::from_diagonal(&SVector::from(self.gains.force_gain));
        (j.transpose() * kf * SVector::from(force_p_n)).into()
    }
}

impl Dfr<1> {
    /// Thesis gains, L_m = 0.267 m.
    pub fn thesis() -> Self {
        Self {
            gains: DfrGains::<1>::THESIS,
            master_links_m: Dof::<1>::THESIS_LINKS_M,
        }
    }
}

impl Dfr<2> {
    /// Section 4.5.1 gains, the thesis links.
    pub fn thesis() -> Self {
        Self {
            gains: DfrGains::<2>::THESIS,
            master_links_m: Dof::<2>::THESIS_LINKS_M,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::planar;
    use nalgebra::Vector2;

    #[test]
    fn one_dof_laws() {
        let d = Dfr::<1>::thesis();
        let t = d.slave_torque([0.01], [0.1], [0.0], [0.0])[0];
        assert!((t - (12.8503 + 3.672)).abs() < 1e-9);
        assert!((d.master_torque([0.0], [10.0])[0] - 0.5 * 10.0 * 0.267).abs() < 1e-12);
        let e = Dfr::new(
            DfrGains {
                kp_n_m_rad: [-1.0],
                ..DfrGains::<1>::THESIS
            },
            [0.267],
        )
        .expect_err("K_p < 0");
        assert_eq!(e.field(), Some("dfr.kp_n_m_rad"));
    }

    #[test]
    fn two_dof_uses_q_and_jacobian_transpose() {
        let d = Dfr::<2>::thesis();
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
        let e = Dfr::new(DfrGains::<2>::THESIS, [0.2, f64::NAN]).expect_err("NaN link");
        assert_eq!(e.field(), Some("dfr.master_links_m[1]"));
    }
}
