//! The 2-DOF peg-in-the-hole teleoperator of Chapter 4: H-matrices (4.30)–(4.33) and desired
//! impedance Z_d (4.46), evaluated numerically as complex 2×2 matrices at `s = jω`.
//!
//! The thesis expands these symbolically (37th-order entries, Maple); evaluating them on the
//! frequency grid the magnitude fit (4.58) needs is exact up to rounding and far better
//! conditioned than the expanded polynomials.

use crate::dynamics::LinearImpedance;
use crate::error::{finite, non_negative, positive};
use crate::{LarError, Result};
use nalgebra::{Matrix2, Vector2};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// The therapist arm of (4.60), a Cartesian 2×2 impedance `M·s + B + K/s` (4.47) in kg, N·s/m, N/m.
pub fn therapist_4_60() -> LinearImpedance {
    LinearImpedance::diagonal([3.379, 25.15, 980.552], [0.518, 12.96, 112.617])
}

/// The four 2×2 blocks of the hybrid matrix (4.29) at one frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hybrid2 {
    pub h11: Matrix2<Complex64>,
    pub h12: Matrix2<Complex64>,
    pub h21: Matrix2<Complex64>,
    pub h22: Matrix2<Complex64>,
}

/// Parameters of the 2-DOF DFR teleoperator of Fig. 4.4 at one operating point.
///
/// The Jacobians (4.6), (4.8) are inputs (computed by the caller at the task's zero position),
/// so the operating point is explicit. Gains: `K_s = diag(K_v + K_p/s)` (4.19),
/// `K_f = diag(kf)` (4.20).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TwoDofTeleoperator {
    /// J_m (4.6), master joint velocity → Cartesian velocity (m/rad).
    pub master_jacobian: Matrix2<f64>,
    /// J_s (4.8), slave joint velocity → Cartesian velocity (m/rad).
    pub slave_jacobian: Matrix2<f64>,
    /// Z_m, the linearised master (4.64).
    pub master: LinearImpedance,
    /// Z_s, the linearised slave (4.66).
    pub slave: LinearImpedance,
    /// K_f1, K_f2 force reflection gains.
    pub kf: Vector2<f64>,
    /// K_v1, K_v2 (N·m·s/rad).
    pub kv: Vector2<f64>,
    /// K_p1, K_p2 (N·m/rad).
    pub kp: Vector2<f64>,
    /// Q (4.18), master joints → slave joint references.
    pub q: Matrix2<f64>,
}

fn cplx(m: &Matrix2<f64>) -> Matrix2<Complex64> {
    m.map(Complex64::from)
}

fn inverse(m: &Matrix2<Complex64>, field: &str, omega_rad_s: f64) -> Result<Matrix2<Complex64>> {
    let scale = m.iter().fold(0.0_f64, |a, z| a.max(z.norm()));
    let det = m.determinant().norm();
    let Some(inv) = (det > 1e-13 * scale * scale)
        .then(|| m.try_inverse())
        .flatten()
    else {
        return Err(LarError::infeasible(
            field,
            format!("singular at ω = {omega_rad_s} rad/s"),
        ));
    };
    Ok(inv)
}

impl TwoDofTeleoperator {
    /// Check every entry is finite, the Jacobians invertible and the gains admissible
    /// (kf > 0, kv ≥ 0, kp > 0). Errors name `teleoperator.<field>`.
    pub fn validate(&self) -> Result<()> {
        let mats = [
            ("teleoperator.master_jacobian", &self.master_jacobian),
            ("teleoperator.slave_jacobian", &self.slave_jacobian),
            ("teleoperator.master.mass", &self.master.mass),
            ("teleoperator.master.damping", &self.master.damping),
            ("teleoperator.slave.mass", &self.slave.mass),
            ("teleoperator.slave.damping", &self.slave.damping),
            ("teleoperator.q", &self.q),
        ];
        for (field, m) in mats {
            for v in m.iter() {
                finite(field, *v)?;
            }
        }
        for (field, j) in [
            ("teleoperator.master_jacobian", &self.master_jacobian),
            ("teleoperator.slave_jacobian", &self.slave_jacobian),
        ] {
            let scale = j.abs().max();
            if j.determinant().abs() <= 1e-12 * scale * scale {
                return Err(LarError::invalid(
                    field,
                    "is singular at this operating point (det ≈ 0)",
                ));
            }
        }
        for i in 0..2 {
            positive(&format!("teleoperator.kf[{i}]"), self.kf[i])?;
            non_negative(&format!("teleoperator.kv[{i}]"), self.kv[i])?;
            positive(&format!("teleoperator.kp[{i}]"), self.kp[i])?;
        }
        Ok(())
    }

    /// The H-matrices (4.30)–(4.33) at `s = jω`:
    /// H11 = J_m⁻ᵀ Z_m J_m⁻¹, H12 = −K_f,
    /// H21 = −(J_s Z_s⁻¹ K_s J_s⁻¹ + I)⁻¹ J_s Z_s⁻¹ K_s Q J_m⁻¹,
    /// H22 = −(J_s Z_s⁻¹ K_s J_s⁻¹ + I)⁻¹ J_s Z_s⁻¹ J_sᵀ.
    pub fn hybrid_at(&self, omega_rad_s: f64) -> Result<Hybrid2> {
        self.validate()?;
        self.hybrid_unchecked(omega_rad_s)
    }

    fn hybrid_unchecked(&self, omega_rad_s: f64) -> Result<Hybrid2> {
        finite("omega_rad_s", omega_rad_s)?;
        if omega_rad_s == 0.0 {
            return Err(LarError::invalid(
                "omega_rad_s",
                "must be non-zero (K_s and Z_th have a pole at s = 0)",
            ));
        }
        let jw = Complex64::new(0.0, omega_rad_s);
        let jm = cplx(&self.master_jacobian);
        let js = cplx(&self.slave_jacobian);
        let jm_inv = inverse(&jm, "teleoperator.master_jacobian", omega_rad_s)?;
        let js_inv = inverse(&js, "teleoperator.slave_jacobian", omega_rad_s)?;
        let zm = self.master.eval(jw);
        let zs_inv = inverse(&self.slave.eval(jw), "teleoperator.slave", omega_rad_s)?;
        let ks = Matrix2::new(
            self.kv[0] + self.kp[0] / jw,
            Complex64::new(0.0, 0.0),
            Complex64::new(0.0, 0.0),
            self.kv[1] + self.kp[1] / jw,
        );
        let kf = Matrix2::from_diagonal(&self.kf.map(Complex64::from));
        let q = cplx(&self.q);
        let loop_inv = inverse(
            &(js * zs_inv * ks * js_inv + Matrix2::identity()),
            "teleoperator.slave",
            omega_rad_s,
        )?;
        Ok(Hybrid2 {
            h11: jm_inv.transpose() * zm * jm_inv,
            h12: -kf,
            h21: -(loop_inv * js * zs_inv * ks * q * jm_inv),
            h22: -(loop_inv * js * zs_inv * js.transpose()),
        })
    }

    /// Z_d (4.46) at `s = jω`: `Z_d = [H21 (Z_th − H11)⁻¹ H12 + H22]⁻¹`, implemented as
    /// published (see the module note on the sign convention).
    pub fn desired_impedance_at(
        &self,
        therapist: &LinearImpedance,
        omega_rad_s: f64,
    ) -> Result<Matrix2<Complex64>> {
        self.validate()?;
        therapist.validate("therapist")?;
        self.desired_unchecked(therapist, omega_rad_s)
    }

    fn desired_unchecked(
        &self,
        therapist: &LinearImpedance,
        omega_rad_s: f64,
    ) -> Result<Matrix2<Complex64>> {
        let h = self.hybrid_unchecked(omega_rad_s)?;
        let x_inv = inverse(
            &(therapist.eval(Complex64::new(0.0, omega_rad_s)) - h.h11),
            "therapist",
            omega_rad_s,
        )?;
        inverse(&(h.h21 * x_inv * h.h12 + h.h22), "therapist", omega_rad_s)
    }

    /// Z_d (4.46) at every `ω` of `omegas_rad_s` (e.g. from
    /// [`crate::reduce::FrequencyGrid::omegas_rad_s`]).
    pub fn desired_impedance_on(
        &self,
        therapist: &LinearImpedance,
        omegas_rad_s: &[f64],
    ) -> Result<Vec<Matrix2<Complex64>>> {
        self.validate()?;
        therapist.validate("therapist")?;
        omegas_rad_s
            .iter()
            .map(|&w| self.desired_unchecked(therapist, w))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{master_jacobian, slave_jacobian, slave_joint_from_master_joint};
    use crate::poly::Rational;
    use crate::reduce::{FrequencyGrid, MagnitudeFitOptions, magnitude_fit_diagonal};
    use crate::teleop::{Msd, OneDofTeleoperator, desired_impedance_1dof};

    /// Section 4.5.1 at the task zero position, Z_s following (4.66) (NOTES.md).
    fn thesis_2dof() -> TwoDofTeleoperator {
        let links = [0.254, 0.2667];
        let d = f64::to_radians;
        TwoDofTeleoperator {
            master_jacobian: master_jacobian(links, [d(-9.0), d(0.0)]),
            slave_jacobian: slave_jacobian(links, [d(-9.0), d(9.0)]),
            master: LinearImpedance {
                mass: Matrix2::new(0.0556, 0.0077, 0.0077, 0.0687),
                damping: Matrix2::new(0.0942, 0.0, 0.0, 0.0731),
                stiffness: Matrix2::zeros(),
            },
            slave: LinearImpedance {
                mass: Matrix2::new(1.35, 0.086, 0.086, 0.086),
                damping: Matrix2::new(15.3, 0.0, 0.0, 9.5),
                stiffness: Matrix2::zeros(),
            },
            kf: Vector2::new(0.3, 0.3),
            kv: Vector2::new(57.87, 18.36),
            kp: Vector2::new(4629.50, 1468.61),
            q: slave_joint_from_master_joint(),
        }
    }

    #[test]
    fn decoupled_2dof_reduces_to_the_1dof_formula() {
        // J = L·I, Q = I and diagonal everything: each axis is the 1-DOF system of (3.6).
        let one = OneDofTeleoperator::table_3_2();
        let l = one.master_link_m;
        let two = TwoDofTeleoperator {
            master_jacobian: Matrix2::identity() * l,
            slave_jacobian: Matrix2::identity() * l,
            master: LinearImpedance {
                mass: Matrix2::identity() * one.master_inertia_kg_m2,
                damping: Matrix2::zeros(),
                stiffness: Matrix2::zeros(),
            },
            slave: LinearImpedance {
                mass: Matrix2::identity() * one.slave_inertia_kg_m2,
                damping: Matrix2::identity() * one.slave_damping_nms_rad,
                stiffness: Matrix2::zeros(),
            },
            kf: Vector2::repeat(one.kf),
            kv: Vector2::repeat(one.kv),
            kp: Vector2::repeat(one.kp),
            q: Matrix2::identity(),
        };
        let th = Msd::table_3_1_average();
        let zd1: Rational = desired_impedance_1dof(th, &one).expect("valid");
        let th2 = LinearImpedance::diagonal(
            [th.m_kg, th.b_n_s_m, th.k_n_m],
            [th.m_kg, th.b_n_s_m, th.k_n_m],
        );
        for w in [0.05, 1.0, 30.0, 300.0] {
            let z2 = two.desired_impedance_at(&th2, w).expect("valid");
            let z1 = zd1.eval_jw(w);
            for d in 0..2 {
                assert!((z2[(d, d)] - z1).norm() < 1e-9 * z1.norm());
            }
            assert!(z2[(0, 1)].norm() < 1e-9 * z1.norm());
            let h = two.hybrid_at(w).expect("valid");
            let h1 = one.hybrid();
            assert!((h.h21[(1, 1)] - h1[1][0].eval_jw(w)).norm() < 1e-12);
            assert!((h.h22[(0, 0)] - h1[1][1].eval_jw(w)).norm() < 1e-12);
        }
    }

    #[test]
    fn hybrid_blocks_satisfy_the_system_equations() {
        // (4.27)–(4.28) with arbitrary F_th, F_p must be solved by the (4.29) outputs.
        let t = thesis_2dof();
        let w = 7.0;
        let h = t.hybrid_at(w).expect("valid");
        let jw = Complex64::new(0.0, w);
        let c = |x: f64, y: f64| Complex64::new(x, y);
        let pm = nalgebra::Vector2::new(c(0.3, -0.1), c(-0.2, 0.4));
        let fp = nalgebra::Vector2::new(c(1.5, 0.2), c(-0.7, 0.9));
        let fth = h.h11 * pm + h.h12 * fp;
        let ps = -(h.h21 * pm + h.h22 * fp);
        let jm = cplx(&t.master_jacobian);
        let js = cplx(&t.slave_jacobian);
        let kf = Matrix2::from_diagonal(&t.kf.map(Complex64::from));
        let ks = Matrix2::from_diagonal(&(t.kv.map(Complex64::from) + t.kp.map(|p| p / jw)));
        let zm_inv = t.master.eval(jw).try_inverse().expect("invertible");
        let zs_inv = t.slave.eval(jw).try_inverse().expect("invertible");
        let jm_inv = jm.try_inverse().expect("invertible");
        let lhs27 = jm * zm_inv * jm.transpose() * (fth + kf * fp);
        assert!((lhs27 - pm).norm() < 1e-9);
        let lhs28 = js
            * zs_inv
            * (js.transpose() * fp
                + ks * (cplx(&t.q) * jm_inv * pm - js.try_inverse().expect("inv") * ps));
        assert!((lhs28 - ps).norm() < 1e-9);
    }

    #[test]
    fn thesis_operating_point_fit_matches_notes() {
        // NOTES.md: (4.67)–(4.69) do not reproduce; a correct evaluation gives roughly
        // M_dxx≈10.3, B_dxx≈226, K_dxx≈3.4e3, M_dyy≈3.0, B_dyy≈49, K_dyy≈3.9e2.
        let t = thesis_2dof();
        let opts = MagnitudeFitOptions::thesis_4_59();
        assert_eq!(opts.grid, FrequencyGrid::thesis_4_5_1_4());
        let omegas = opts.grid.omegas_rad_s().expect("valid grid");
        let zd = t
            .desired_impedance_on(&therapist_4_60(), &omegas)
            .expect("regular");
        let fit =
            magnitude_fit_diagonal(&omegas, &zd, &opts.bounds, opts.zeta_min).expect("feasible");
        let close = |got: f64, want: f64| (got - want).abs() <= 0.05 * want;
        for (got, want) in [
            (fit.xx.m, 10.3),
            (fit.xx.b, 226.0),
            (fit.xx.k, 3.4e3),
            (fit.yy.m, 3.0),
            (fit.yy.b, 49.0),
            (fit.yy.k, 3.9e2),
        ] {
            assert!(close(got, want), "got {got}, NOTES {want}; fit {fit:?}");
        }
    }

    #[test]
    fn singular_jacobian_is_rejected() {
        let t = TwoDofTeleoperator {
            master_jacobian: Matrix2::new(1.0, 2.0, 2.0, 4.0),
            ..thesis_2dof()
        };
        let err = t.hybrid_at(1.0).expect_err("singular");
        assert_eq!(err.field(), Some("teleoperator.master_jacobian"));
        let err = thesis_2dof().hybrid_at(0.0).expect_err("ω = 0");
        assert_eq!(err.field(), Some("omega_rad_s"));
    }
}
