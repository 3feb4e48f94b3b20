//! Rigid-body dynamics of the master, the Quanser 2-DOF planar rehabilitation robot,
//! (4.13)–(4.16), parameterised by α1..α5, and its linearisation about an operating point
//! (4.61)–(4.64).
//!
//! Joint angles follow [`crate::kinematics::planar`] (θ1m from the Y axis, θ2m from the X axis,
//! both absolute). The equation of motion (4.13) is
//! `M_m(θ) θ̈ + C_m(θ, θ̇) θ̇ + f_rm(θ̇) = τ_m + τ_th`.
//!
//! **Deviation from the printed (4.15):** the printed Coriolis matrix has `+½ α2 cos(θ1−θ2) θ̇1`
//! in entry (2, 1). With the mass matrix (4.14) the Christoffel symbols give
//! `−½ α2 cos(θ1−θ2) θ̇1` there; only that sign makes `Ṁ − 2C` skew-symmetric, i.e. makes the
//! unforced frictionless robot conserve kinetic energy (with the printed sign a simulated robot
//! gains or loses energy on its own). [`MasterDynamics::coriolis`] uses the consistent sign. The
//! linearisation is unaffected (the Coriolis term is quadratic in θ̇ and drops out, (4.63)).
//!
//! Construction through [`MasterDynamics::new`] validates α; the evaluation methods are pure
//! math on already-validated numbers (they run in the 1 kHz simulator loop), except
//! [`MasterDynamics::linearise`], which validates the operating point.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::linear::LinearImpedance;
use crate::error::{LarError, Result, finite, non_negative, positive};
use crate::kinematics::validate_angles;

/// α1..α5 identified in section 4.5.1.2: α1 = 0.0556, α2 = 0.0969, α3 = 0.0687 (kg·m²),
/// α4 = 0.0942, α5 = 0.0731 (N·m·s/rad).
pub const THESIS_ALPHA: [f64; 5] = [0.0556, 0.0969, 0.0687, 0.0942, 0.0731];

/// Master dynamics (4.13)–(4.16). α1, α3: link inertias (kg·m²); α2: coupling inertia (kg·m²);
/// α4, α5: viscous friction of joints 1 and 2 (N·m·s/rad).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MasterDynamics {
    pub alpha: [f64; 5],
}

impl MasterDynamics {
    /// The thesis's identified master, [`THESIS_ALPHA`].
    pub const THESIS: Self = Self {
        alpha: THESIS_ALPHA,
    };

    /// Validated parameters: α1, α3 > 0, α2 finite, α4, α5 ≥ 0, and `M_m(θ)` positive definite
    /// for every θ, i.e. `α1 α3 > α2²/4`. Errors name `master.alpha[i]`.
    pub fn new(alpha: [f64; 5]) -> Result<Self> {
        let d = Self { alpha };
        d.validate()?;
        Ok(d)
    }

    /// The checks of [`Self::new`], for values built directly or deserialised.
    pub fn validate(&self) -> Result<()> {
        let [a1, a2, a3, a4, a5] = self.alpha;
        positive("master.alpha[0]", a1)?;
        finite("master.alpha[1]", a2)?;
        positive("master.alpha[2]", a3)?;
        non_negative("master.alpha[3]", a4)?;
        non_negative("master.alpha[4]", a5)?;
        if a1 * a3 <= 0.25 * a2 * a2 {
            return Err(LarError::invalid(
                "master.alpha[1]",
                format!(
                    "mass matrix not positive definite: α2²/4 = {} must be < α1·α3 = {}",
                    0.25 * a2 * a2,
                    a1 * a3
                ),
            ));
        }
        Ok(())
    }

    /// Mass matrix (4.14): `[[α1, −½α2 sin(θ1−θ2)], [−½α2 sin(θ1−θ2), α3]]`. Pure math.
    pub fn mass_matrix(&self, theta_rad: [f64; 2]) -> Matrix2<f64> {
        let [a1, a2, a3, _, _] = self.alpha;
        let m12 = -0.5 * a2 * (theta_rad[0] - theta_rad[1]).sin();
        Matrix2::new(a1, m12, m12, a3)
    }

    /// Coriolis/centrifugal matrix `C_m(θ, θ̇)`, (4.15) with the sign of entry (2, 1) corrected
    /// (see the module note): `[[0, h θ̇2], [−h θ̇1, 0]]`, `h = ½ α2 cos(θ1−θ2)`. Pure math.
    pub fn coriolis(&self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) -> Matrix2<f64> {
        let h = 0.5 * self.alpha[1] * (theta_rad[0] - theta_rad[1]).cos();
        Matrix2::new(0.0, h * theta_dot_rad_s[1], -h * theta_dot_rad_s[0], 0.0)
    }

    /// Viscous joint friction (4.16): `[α4 θ̇1, α5 θ̇2]`. Pure math.
    pub fn friction(&self, theta_dot_rad_s: [f64; 2]) -> Vector2<f64> {
        Vector2::new(
            self.alpha[3] * theta_dot_rad_s[0],
            self.alpha[4] * theta_dot_rad_s[1],
        )
    }

    /// Inverse dynamics (4.13): the total joint torque `τ_m + τ_th` (N·m) that produces the
    /// motion, `M θ̈ + C θ̇ + f_rm`. Subtract `τ_th = J_mᵀ f_th` (4.11) for the motor torque.
    /// Pure math.
    pub fn torque(
        &self,
        theta_rad: [f64; 2],
        theta_dot_rad_s: [f64; 2],
        theta_ddot_rad_s2: [f64; 2],
    ) -> Vector2<f64> {
        let w = Vector2::from(theta_dot_rad_s);
        self.mass_matrix(theta_rad) * Vector2::from(theta_ddot_rad_s2)
            + self.coriolis(theta_rad, theta_dot_rad_s) * w
            + self.friction(theta_dot_rad_s)
    }

    /// Forward dynamics (4.13): `θ̈ = M⁻¹ (τ − C θ̇ − f_rm)` for the total joint torque
    /// `τ = τ_m + τ_th`. Fails with `Solver` only if the parameters were not validated and M is
    /// not positive definite. Pure math otherwise.
    pub fn acceleration(
        &self,
        theta_rad: [f64; 2],
        theta_dot_rad_s: [f64; 2],
        torque_n_m: Vector2<f64>,
    ) -> Result<Vector2<f64>> {
        super::joint_acceleration(
            "master",
            self.mass_matrix(theta_rad),
            self.coriolis(theta_rad, theta_dot_rad_s),
            self.friction(theta_dot_rad_s),
            theta_dot_rad_s,
            torque_n_m,
        )
    }

    /// Kinetic energy `½ θ̇ᵀ M θ̇` (J). Pure math.
    pub fn kinetic_energy_j(&self, theta_rad: [f64; 2], theta_dot_rad_s: [f64; 2]) -> f64 {
        super::kinetic_energy_j(self.mass_matrix(theta_rad), theta_dot_rad_s)
    }

    /// Linearisation about a rest point `θ_op` (4.61)–(4.64): `Z_m(s) = M_m(θ_op) s + diag(α4, α5)`.
    /// The Coriolis term is quadratic in θ̇ and vanishes to first order (4.62)→(4.63).
    /// At the task zero (−9°, 0°) the coupling is `−½ α2 sin(−9°) = 0.0782 α2 = 0.00758`; the
    /// thesis rounds the factor to 0.079 and prints 0.0077 (see [`thesis_z_m_4_64`]).
    pub fn linearise(&self, theta_op_rad: [f64; 2]) -> Result<LinearImpedance> {
        validate_angles("master.theta_op_rad", theta_op_rad)?;
        Ok(LinearImpedance {
            mass: self.mass_matrix(theta_op_rad),
            damping: Matrix2::new(self.alpha[3], 0.0, 0.0, self.alpha[4]),
            stiffness: Matrix2::zeros(),
        })
    }
}

/// `Z_m` exactly as printed in (4.64):
/// `[[0.0556, 0.0077], [0.0077, 0.0687]] s + diag(0.0942, 0.0731)`.
pub fn thesis_z_m_4_64() -> LinearImpedance {
    LinearImpedance {
        mass: Matrix2::new(0.0556, 0.0077, 0.0077, 0.0687),
        damping: Matrix2::new(0.0942, 0.0, 0.0, 0.0731),
        stiffness: Matrix2::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const DEG: f64 = std::f64::consts::PI / 180.0;
    const D: MasterDynamics = MasterDynamics::THESIS;

    /// dM/dt along θ̇ by central differences.
    fn m_dot(theta: [f64; 2], w: [f64; 2]) -> Matrix2<f64> {
        let h = 1e-6;
        let at = |s: f64| [theta[0] + w[0] * s, theta[1] + w[1] * s];
        (D.mass_matrix(at(h)) - D.mass_matrix(at(-h))) / (2.0 * h)
    }

    #[test]
    fn thesis_alpha_is_valid_and_bad_alpha_is_named() {
        assert_eq!(MasterDynamics::new(THESIS_ALPHA).expect("valid"), D);
        let e = MasterDynamics::new([0.0556, 0.0969, -1.0, 0.0942, 0.0731]).expect_err("neg");
        assert_eq!(e.field(), Some("master.alpha[2]"));
        let e = MasterDynamics::new([0.01, 0.5, 0.01, 0.0, 0.0]).expect_err("not PD");
        assert_eq!(e.field(), Some("master.alpha[1]"));
        let e = MasterDynamics::new([0.05, 0.09, 0.06, f64::NAN, 0.07]).expect_err("nan");
        assert_eq!(e.field(), Some("master.alpha[3]"));
    }

    #[test]
    fn m_dot_minus_two_c_is_skew_symmetric_and_printed_sign_is_not() {
        let theta = [-20.0 * DEG, 35.0 * DEG];
        let w = [0.8, -0.5];
        let s = m_dot(theta, w) - 2.0 * D.coriolis(theta, w);
        assert_relative_eq!(s + s.transpose(), Matrix2::zeros(), epsilon = 1e-9);
        // The printed (4.15) sign of entry (2, 1).
        let h = 0.5 * D.alpha[1] * (theta[0] - theta[1]).cos();
        let printed = Matrix2::new(0.0, h * w[1], h * w[0], 0.0);
        let s = m_dot(theta, w) - 2.0 * printed;
        assert!((s + s.transpose()).norm() > 1e-3);
    }

    #[test]
    fn frictionless_free_motion_conserves_energy() {
        let d = MasterDynamics {
            alpha: [D.alpha[0], D.alpha[1], D.alpha[2], 0.0, 0.0],
        };
        let f = |x: [f64; 4]| -> [f64; 4] {
            let a = d
                .acceleration([x[0], x[1]], [x[2], x[3]], Vector2::zeros())
                .expect("PD");
            [x[2], x[3], a.x, a.y]
        };
        let mut x = [-0.2, 0.1, 2.0, -3.0];
        let e0 = d.kinetic_energy_j([x[0], x[1]], [x[2], x[3]]);
        let dt = 1e-3;
        for _ in 0..2000 {
            // Classical RK4.
            let k1 = f(x);
            let k2 = f(std::array::from_fn(|i| x[i] + 0.5 * dt * k1[i]));
            let k3 = f(std::array::from_fn(|i| x[i] + 0.5 * dt * k2[i]));
            let k4 = f(std::array::from_fn(|i| x[i] + dt * k3[i]));
            x = std::array::from_fn(|i| {
                x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        let e1 = d.kinetic_energy_j([x[0], x[1]], [x[2], x[3]]);
        assert_relative_eq!(e1, e0, max_relative = 1e-8);
    }

    #[test]
    fn inverse_and_forward_dynamics_agree() {
        let (t, w, a) = ([-9.0 * DEG, 3.0 * DEG], [0.4, -0.7], [2.0, 1.0]);
        let tau = D.torque(t, w, a);
        let back = D.acceleration(t, w, tau).expect("PD");
        assert_relative_eq!(back, Vector2::from(a), epsilon = 1e-12);
        // Power balance: τ·θ̇ = dE/dt + friction losses.
        let de = (D.kinetic_energy_j(
            [t[0] + w[0] * 1e-6, t[1] + w[1] * 1e-6],
            [w[0] + a[0] * 1e-6, w[1] + a[1] * 1e-6],
        ) - D.kinetic_energy_j(
            [t[0] - w[0] * 1e-6, t[1] - w[1] * 1e-6],
            [w[0] - a[0] * 1e-6, w[1] - a[1] * 1e-6],
        )) / 2e-6;
        let wv = Vector2::from(w);
        assert_relative_eq!(tau.dot(&wv), de + D.friction(w).dot(&wv), epsilon = 1e-9);
    }

    #[test]
    fn linearisation_reproduces_4_64() {
        let printed = thesis_z_m_4_64();
        let z = D.linearise([-9.0 * DEG, 0.0]).expect("finite");
        assert_eq!(z.damping, printed.damping);
        assert_eq!(z.stiffness, Matrix2::zeros());
        assert_eq!(z.mass[(0, 0)], printed.mass[(0, 0)]);
        assert_eq!(z.mass[(1, 1)], printed.mass[(1, 1)]);
        assert_relative_eq!(z.mass[(0, 1)], z.mass[(1, 0)]);
        // Exact coupling 0.0782·α2 = 0.00758 vs printed 0.0077 (= 0.079·α2 rounded): 1.6 %.
        assert_relative_eq!(
            z.mass[(0, 1)],
            0.5 * 0.0969 * (9.0 * DEG).sin(),
            epsilon = 1e-15
        );
        assert_relative_eq!(z.mass[(0, 1)], printed.mass[(0, 1)], max_relative = 0.02);
        assert_relative_eq!(
            0.079 * THESIS_ALPHA[1],
            printed.mass[(0, 1)],
            epsilon = 5e-5
        );
        assert_eq!(
            D.linearise([f64::NAN, 0.0]).expect_err("nan").field(),
            Some("master.theta_op_rad[0]")
        );
    }
}
