//! Rigid-body dynamics of the slave's effective 2-DOF (Motoman SIA5F joints 1 and 6), (4.17)
//! with the numbers of (4.65), and its linearisation (4.66).
//!
//! Joint angles follow [`crate::kinematics::planar`] (θ1s, θ2s zero at the effective home,
//! links perpendicular). With p1 = 1.35, p2 = 0.11, p3 = 0.086 kg·m² the printed model is
//! `M_s = [[p1 + 2p2 sin θ2, p3 + p2 sin θ2], [p3 + p2 sin θ2, p3]]`,
//! `C_s = p2 cos θ2 · [[θ̇2, θ̇1 + θ̇2], [−θ̇1, 0]]` (consistent with M_s: `Ṁ − 2C` is
//! skew-symmetric), and `M_s θ̈ + C_s θ̇ + D = τ_s + τ_p`.
//!
//! **(4.65) vs (4.66):** (4.65) prints the diagonal [15.3, 9.5] multiplying θ_s (a spring), but
//! (4.66) — the linear impedance from joint velocity to torque — places it as the constant part
//! of `Z_s`, i.e. a viscous damping on θ̇_s (it is close to chapter 3's B_s = 7.92 N·m·s/rad for
//! joint 6). Reproducing (4.46) as published requires (4.66), so [`SlaveDynamics::THESIS`] reads
//! the term as **damping** `diag(15.3, 9.5) θ̇_s`. The literal (4.65) reading is available as
//! [`SlaveDynamics::thesis_4_65_literal`] (stiffness, no damping; its `Z_s` has a `K/s` term).
//!
//! **Linearisation point:** (4.66) evaluates M_s at sin θ2s = 0 (the effective home). At the
//! task zero of section 4.3 (θ2s = +9°) the exact M_s is `[[1.384, 0.103], [0.103, 0.086]]`;
//! [`SlaveDynamics::linearise`] takes the operating point explicitly.
//!
//! [`SlaveDynamics::new`] and [`SlaveDynamics::linearise`] validate; the other methods are pure
//! math on already-validated numbers.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::linear::LinearImpedance;
use crate::error::{LarError, Result, finite, non_negative, positive};
use crate::kinematics::validate_angles;

/// Slave dynamics of (4.65)/(4.66).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlaveDynamics {
    /// p1: constant part of M11 (kg·m²); 1.35 in (4.65).
    pub base_inertia_kg_m2: f64,
    /// p2: coupling inertia (kg·m²), M11 = p1 + 2 p2 sin θ2, M12 = p3 + p2 sin θ2; 0.11.
    pub coupling_inertia_kg_m2: f64,
    /// p3: M22 and constant part of M12 (kg·m²); 0.086.
    pub distal_inertia_kg_m2: f64,
    /// Viscous joint damping (N·m·s/rad); [15.3, 9.5] in the (4.66) reading.
    pub damping_n_m_s_rad: [f64; 2],
    /// Joint stiffness (N·m/rad); zero in the (4.66) reading, [15.3, 9.5] in the literal (4.65).
    pub stiffness_n_m_rad: [f64; 2],
}

impl SlaveDynamics {
    /// The thesis's slave, diag[15.3, 9.5] read as damping so that it linearises to (4.66).
    pub const THESIS: Self = Self {
        base_inertia_kg_m2: 1.35,
        coupling_inertia_kg_m2: 0.11,
        distal_inertia_kg_m2: 0.086,
        damping_n_m_s_rad: [15.3, 9.5],
        stiffness_n_m_rad: [0.0, 0.0],
    };

    /// (4.65) read literally: diag[15.3, 9.5] multiplies θ_s (stiffness), no viscous term.
    pub fn thesis_4_65_literal() -> Self {
        Self {
            damping_n_m_s_rad: [0.0, 0.0],
            stiffness_n_m_rad: [15.3, 9.5],
            ..Self::THESIS
        }
    }

    /// Validated parameters: p1, p3 > 0, p2 finite, damping and stiffness ≥ 0, and M_s positive
    /// definite for every θ2 (`det M_s = p1 p3 − p3² − p2² sin²θ2 > 0`, i.e.
    /// `p1 p3 − p3² − p2² > 0`). Errors name `slave.<field>`.
    pub fn new(
        base_inertia_kg_m2: f64,
        coupling_inertia_kg_m2: f64,
        distal_inertia_kg_m2: f64,
        damping_n_m_s_rad: [f64; 2],
        stiffness_n_m_rad: [f64; 2],
    ) -> Result<Self> {
        let d = Self {
            base_inertia_kg_m2,
            coupling_inertia_kg_m2,
            distal_inertia_kg_m2,
            damping_n_m_s_rad,
            stiffness_n_m_rad,
        };
        d.validate()?;
        Ok(d)
    }

    /// The checks of [`Self::new`], for values built directly or deserialised.
    pub fn validate(&self) -> Result<()> {
        let p1 = positive("slave.base_inertia_kg_m2", self.base_inertia_kg_m2)?;
        let p2 = finite("slave.coupling_inertia_kg_m2", self.coupling_inertia_kg_m2)?;
        let p3 = positive("slave.distal_inertia_kg_m2", self.distal_inertia_kg_m2)?;
        for i in 0..2 {
            let b = self.damping_n_m_s_rad[i];
            non_negative(&format!("slave.damping_n_m_s_rad[{i}]"), b)?;
            let k = self.stiffness_n_m_rad[i];
            non_negative(&format!("slave.stiffness_n_m_rad[{i}]"), k)?;
        }
        let det_min = p1 * p3 - p3 * p3 - p2 * p2;
        if det_min <= 0.0 {
            return Err(LarError::invalid(
                "slave.coupling_inertia_kg_m2",
                format!(
                    "mass matrix not positive definite for all θ2: p1·p3 − p3² − p2² = {det_min}"
                ),
            ));
        }
        Ok(())
    }

    /// Mass matrix of (4.65). Pure math.
    pub fn mass_matrix(&self, theta_rad: [f64; 2]) -> Matrix2<f64> {
        let s2 = theta_rad[1].sin();
        let (p1, p2, p3) = (
            self.base_inertia_kg_m2,
            self.coupling_inertia_kg_m2,
            self.distal_inertia_kg_m2,
        );
        let m12 = p3 + p2 * s2;
        Matrix2::new(p1 + 2.0 * p2 * s2, m12, m12, p3)
    }

    /// Coriolis/centrifugal matrix of (4.65): `p2 cos θ2 · [[θ̇2, θ̇1 + θ̇2], [−θ̇1, 0]]`. Pure math.
    pub fn coriolis(&self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) -> Matrix2<f64> {
        let h = self.coupling_inertia_kg_m2 * theta_rad[1].cos();
        let [w1, w2] = theta_dot_rad_s;
        Matrix2::new(h * w2, h * (w1 + w2), -h * w1, 0.0)
    }

    /// The joint-wise linear term: `diag(B) θ̇ + diag(K) θ` (the diag[15.3, 9.5] term of
    /// (4.65), as damping in the (4.66) reading). Pure math.
    pub fn friction(&self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) -> Vector2<f64> {
        Vector2::from_fn(|i, _| {
            self.damping_n_m_s_rad[i] * theta_dot_rad_s[i]
                + self.stiffness_n_m_rad[i] * theta_rad[i]
        })
    }

    /// Inverse dynamics (4.17): the total joint torque `τ_s + τ_p` producing the motion. Pure math.
    pub fn torque(
        &self,
        theta_rad: [f64; 2],
        theta_dot_rad_s: [f64; 2],
        theta_ddot_rad_s2: [f64; 2],
    ) -> Vector2<f64> {
        self.mass_matrix(theta_rad) * Vector2::from(theta_ddot_rad_s2)
            + self.coriolis(theta_rad, theta_dot_rad_s) * Vector2::from(theta_dot_rad_s)
            + self.friction(theta_rad, theta_dot_rad_s)
    }

    /// Forward dynamics (4.17): θ̈ for the total joint torque `τ = τ_s + τ_p`. Fails with
    /// `Solver` only for unvalidated parameters whose M_s is not positive definite.
    pub fn acceleration(
        &self,
        theta_rad: [f64; 2],
        theta_dot_rad_s: [f64; 2],
        torque_n_m: Vector2<f64>,
    ) -> Result<Vector2<f64>> {
        super::joint_acceleration(
            "slave",
            self.mass_matrix(theta_rad),
            self.coriolis(theta_rad, theta_dot_rad_s),
            self.friction(theta_rad, theta_dot_rad_s),
            theta_dot_rad_s,
            torque_n_m,
        )
    }

    /// Kinetic energy `½ θ̇ᵀ M_s θ̇` (J). Pure math.
    pub fn kinetic_energy_j(&self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) -> f64 {
        super::kinetic_energy_j(self.mass_matrix(theta_rad), theta_dot_rad_s)
    }

    /// Linearisation about a rest point (4.66): `Z_s(s) = M_s(θ_op) s + diag(B) + diag(K)/s`.
    /// At θ_op = (0, 0) and [`Self::THESIS`] this is (4.66) exactly.
    pub fn linearise(&self, theta_op_rad: [f64; 2]) -> Result<LinearImpedance> {
        validate_angles("slave.theta_op_rad", theta_op_rad)?;
        let [b1, b2] = self.damping_n_m_s_rad;
        let [k1, k2] = self.stiffness_n_m_rad;
        Ok(LinearImpedance {
            mass: self.mass_matrix(theta_op_rad),
            damping: Matrix2::new(b1, 0.0, 0.0, b2),
            stiffness: Matrix2::new(k1, 0.0, 0.0, k2),
        })
    }
}

/// `Z_s` exactly as printed in (4.66): `[[1.35, 0.086], [0.086, 0.086]] s + diag(15.3, 9.5)`.
pub fn thesis_z_s_4_66() -> LinearImpedance {
    LinearImpedance {
        mass: Matrix2::new(1.35, 0.086, 0.086, 0.086),
        damping: Matrix2::new(15.3, 0.0, 0.0, 9.5),
        stiffness: Matrix2::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const DEG: f64 = std::f64::consts::PI / 180.0;
    const D: SlaveDynamics = SlaveDynamics::THESIS;

    #[test]
    fn linearisation_at_home_is_4_66_exactly() {
        let z = D.linearise([0.0, 0.0]).expect("finite");
        assert_eq!(z, thesis_z_s_4_66());
        // At the task zero θ2s = +9° the inertia differs from (4.66).
        let z9 = D.linearise([-9.0 * DEG, 9.0 * DEG]).expect("finite");
        assert_relative_eq!(
            z9.mass[(0, 0)],
            1.35 + 0.22 * (9.0 * DEG).sin(),
            epsilon = 1e-15
        );
        assert_relative_eq!(
            z9.mass[(0, 1)],
            0.086 + 0.11 * (9.0 * DEG).sin(),
            epsilon = 1e-15
        );
        assert!((z9.mass[(0, 0)] - 1.3844).abs() < 1e-4);
        // The literal (4.65) reading gives a spring, not a damper.
        let zl = SlaveDynamics::thesis_4_65_literal()
            .linearise([0.0, 0.0])
            .expect("finite");
        assert_eq!(zl.damping, Matrix2::zeros());
        assert_eq!(zl.stiffness, Matrix2::new(15.3, 0.0, 0.0, 9.5));
    }

    #[test]
    fn coriolis_is_consistent_with_the_mass_matrix() {
        let h = 1e-6;
        for (t, w) in [
            ([0.1, 0.3], [1.0, -0.4]),
            ([-9.0 * DEG, 9.0 * DEG], [-0.3, 0.8]),
        ] {
            let at = |s: f64| [t[0] + w[0] * s, t[1] + w[1] * s];
            let m_dot = (D.mass_matrix(at(h)) - D.mass_matrix(at(-h))) / (2.0 * h);
            let s = m_dot - 2.0 * D.coriolis(t, w);
            assert_relative_eq!(s + s.transpose(), Matrix2::zeros(), epsilon = 1e-9);
        }
    }

    #[test]
    fn forward_inverse_and_power_balance() {
        let (t, w, a) = ([0.2, -0.3], [0.5, 0.9], [-1.0, 2.0]);
        for d in [D, SlaveDynamics::thesis_4_65_literal()] {
            let tau = d.torque(t, w, a);
            let back = d.acceleration(t, w, tau).expect("PD");
            assert_relative_eq!(back, Vector2::from(a), epsilon = 1e-12);
        }
        let h = 1e-6;
        let tau = D.torque(t, w, a);
        let e = |s: f64| {
            D.kinetic_energy_j(
                [t[0] + w[0] * s, t[1] + w[1] * s],
                [w[0] + a[0] * s, w[1] + a[1] * s],
            )
        };
        let de = (e(h) - e(-h)) / (2.0 * h);
        let wv = Vector2::from(w);
        assert_relative_eq!(tau.dot(&wv), de + D.friction(t, w).dot(&wv), epsilon = 1e-8);
    }

    #[test]
    fn validation_names_the_field() {
        let ok = SlaveDynamics::new(1.35, 0.11, 0.086, [15.3, 9.5], [0.0, 0.0]).expect("valid");
        assert_eq!(ok, D);
        let e = SlaveDynamics::new(1.35, 0.11, 0.086, [15.3, -9.5], [0.0, 0.0]).expect_err("neg");
        assert_eq!(e.field(), Some("slave.damping_n_m_s_rad[1]"));
        let e = SlaveDynamics::new(0.1, 0.3, 0.086, [0.0; 2], [0.0; 2]).expect_err("not PD");
        assert_eq!(e.field(), Some("slave.coupling_inertia_kg_m2"));
        let e = D.linearise([0.0, f64::INFINITY]).expect_err("inf");
        assert_eq!(e.field(), Some("slave.theta_op_rad[1]"));
    }
}
