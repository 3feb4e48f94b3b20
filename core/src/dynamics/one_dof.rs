//! 1-DOF master and slave models of chapter 3 (3.4)–(3.5) with Table 3.2's identified values:
//! the master is an inertia, `Z_m = M_m s`; the slave an inertia and a damper,
//! `Z_s = M_s s + B_s` (joint velocity to joint torque).

use crate::error::{Result, non_negative, positive};
use crate::poly::{Poly, Rational};
use serde::{Deserialize, Serialize};

/// Table 3.2: master inertia M_m = 0.052 kg·m².
pub const MASTER_INERTIA_KG_M2: f64 = 0.052;
/// Table 3.2: slave inertia M_s = 0.072 kg·m².
pub const SLAVE_INERTIA_KG_M2: f64 = 0.072;
/// Table 3.2: slave damping B_s = 7.92 N·m·s/rad.
pub const SLAVE_DAMPING_N_M_S_RAD: f64 = 7.92;
/// Table 3.2: link lengths L_m = L_s = 0.267 m (same as [`crate::kinematics::one_dof::THESIS_LINK_M`]).
pub const LINK_M: f64 = crate::kinematics::one_dof::THESIS_LINK_M;

/// A single rotational joint `M θ̈ + B θ̇ = τ` (B = 0 for the master).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OneDofJoint {
    pub inertia_kg_m2: f64,
    pub damping_n_m_s_rad: f64,
}

impl OneDofJoint {
    /// The chapter-3 master (Table 3.2): `Z_m = 0.052 s`.
    pub const THESIS_MASTER: Self = Self {
        inertia_kg_m2: MASTER_INERTIA_KG_M2,
        damping_n_m_s_rad: 0.0,
    };
    /// The chapter-3 slave (Table 3.2): `Z_s = 0.072 s + 7.92`.
    pub const THESIS_SLAVE: Self = Self {
        inertia_kg_m2: SLAVE_INERTIA_KG_M2,
        damping_n_m_s_rad: SLAVE_DAMPING_N_M_S_RAD,
    };

    /// Validated: inertia > 0, damping ≥ 0. `field` prefixes the error (`master.inertia_kg_m2`).
    pub fn new(field: &str, inertia_kg_m2: f64, damping_n_m_s_rad: f64) -> Result<Self> {
        let j = Self {
            inertia_kg_m2,
            damping_n_m_s_rad,
        };
        j.validate(field)?;
        Ok(j)
    }

    /// The checks of [`Self::new`], for values built directly or deserialised.
    pub fn validate(&self, field: &str) -> Result<()> {
        positive(&format!("{field}.inertia_kg_m2"), self.inertia_kg_m2)?;
        non_negative(
            &format!("{field}.damping_n_m_s_rad"),
            self.damping_n_m_s_rad,
        )?;
        Ok(())
    }

    /// `Z(s) = M s + B` as a rational function (for (3.6)'s hybrid matrix).
    pub fn impedance(&self) -> Rational {
        Rational::from_poly(Poly::new(vec![self.damping_n_m_s_rad, self.inertia_kg_m2]))
    }

    /// Joint torque for a motion, `τ = M θ̈ + B θ̇`. Pure math.
    pub fn torque(&self, theta_dot_rad_s: f64, theta_ddot_rad_s2: f64) -> f64 {
        self.inertia_kg_m2 * theta_ddot_rad_s2 + self.damping_n_m_s_rad * theta_dot_rad_s
    }

    /// Joint acceleration under a total joint torque, `θ̈ = (τ − B θ̇) / M`. Pure math on
    /// validated parameters (M > 0).
    pub fn acceleration(&self, theta_dot_rad_s: f64, torque_n_m: f64) -> f64 {
        (torque_n_m - self.damping_n_m_s_rad * theta_dot_rad_s) / self.inertia_kg_m2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn table_3_2_models() {
        let zm = OneDofJoint::THESIS_MASTER.impedance();
        let zs = OneDofJoint::THESIS_SLAVE.impedance();
        let w = 3.0;
        assert_relative_eq!(zm.eval_jw(w).im, 0.052 * w, epsilon = 1e-15);
        assert_relative_eq!(zm.eval_jw(w).re, 0.0);
        assert_relative_eq!(zs.eval_jw(w).im, 0.072 * w, epsilon = 1e-15);
        assert_relative_eq!(zs.eval_jw(w).re, 7.92);
        assert_relative_eq!(LINK_M, 0.267);
    }

    #[test]
    fn forward_and_inverse_dynamics_agree() {
        let j = OneDofJoint::THESIS_SLAVE;
        let a = j.acceleration(0.4, 1.7);
        assert_relative_eq!(j.torque(0.4, a), 1.7, epsilon = 1e-14);
    }

    #[test]
    fn validation_names_the_field() {
        let e = OneDofJoint::new("slave", 0.0, 1.0).expect_err("zero inertia");
        assert_eq!(e.field(), Some("slave.inertia_kg_m2"));
        let e = OneDofJoint::new("slave", 0.1, -1.0).expect_err("negative damping");
        assert_eq!(e.field(), Some("slave.damping_n_m_s_rad"));
    }
}
