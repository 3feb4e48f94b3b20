//! The 1-DOF screwdriving teleoperator of Chapter 3: hybrid matrix (3.6) and desired
//! impedance Z_d (3.23), both as exact rational functions of `s`.

use crate::error::{finite, non_negative, positive};
use crate::poly::{Poly, Rational};
use crate::{LarError, Result};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

pub use crate::model::Msd;

/// Parameters of the 1-DOF DFR teleoperator of Fig. 3.3 / Table 3.2.
///
/// Joint-space robot models: master `Z_m = M_m·s`, slave `Z_s = M_s·s + B_s`; slave PD position
/// controller acting on velocity error `C_s = K_v + K_p/s`; force reflection gain `K_f`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OneDofTeleoperator {
    /// M_m, master inertia about its joint (kg·m²).
    pub master_inertia_kg_m2: f64,
    /// L_m, master link length (m).
    pub master_link_m: f64,
    /// M_s, slave inertia about its joint (kg·m²).
    pub slave_inertia_kg_m2: f64,
    /// B_s, slave joint damping (N·m·s/rad).
    pub slave_damping_nms_rad: f64,
    /// L_s, slave link length (m).
    pub slave_link_m: f64,
    /// K_f, force reflection gain (dimensionless).
    pub kf: f64,
    /// K_v, derivative gain of C_s (N·m·s/rad).
    pub kv: f64,
    /// K_p, proportional gain of C_s (N·m/rad).
    pub kp: f64,
}

impl OneDofTeleoperator {
    /// Table 3.2, with the gains read as NOTES.md establishes: `C_s = K_v + K_p/s` with
    /// K_v = 36.72 N·m·s/rad and K_p = 1285.03 N·m/rad (the table's labels suggest the opposite;
    /// only this reading reproduces (3.25)).
    pub fn table_3_2() -> Self {
        Self {
            master_inertia_kg_m2: 0.052,
            master_link_m: 0.267,
            slave_inertia_kg_m2: 0.072,
            slave_damping_nms_rad: 7.92,
            slave_link_m: 0.267,
            kf: 0.5,
            kv: 36.72,
            kp: 1285.03,
        }
    }

    /// Check the parameters: inertias, links, `kf` and `kp` finite and > 0; damping and `kv`
    /// finite and ≥ 0. Errors name `teleoperator.<field>`.
    pub fn validate(&self) -> Result<()> {
        positive(
            "teleoperator.master_inertia_kg_m2",
            self.master_inertia_kg_m2,
        )?;
        positive("teleoperator.master_link_m", self.master_link_m)?;
        positive("teleoperator.slave_inertia_kg_m2", self.slave_inertia_kg_m2)?;
        non_negative(
            "teleoperator.slave_damping_nms_rad",
            self.slave_damping_nms_rad,
        )?;
        positive("teleoperator.slave_link_m", self.slave_link_m)?;
        positive("teleoperator.kf", self.kf)?;
        non_negative("teleoperator.kv", self.kv)?;
        positive("teleoperator.kp", self.kp)?;
        Ok(())
    }

    /// `s·(C_s + Z_s) = M_s·s² + (B_s + K_v)·s + K_p`, the common denominator of h21 and h22.
    fn slave_loop_poly(&self) -> Poly {
        Poly::new(vec![
            self.kp,
            self.slave_damping_nms_rad + self.kv,
            self.slave_inertia_kg_m2,
        ])
    }

    /// The hybrid matrix (3.6), `[F_th; −Ẏ_s] = H·[Ẏ_m; F_p]`:
    /// h11 = Z_m/L_m², h12 = −K_f, h21 = −C_s/(C_s+Z_s), h22 = −L_s²/(C_s+Z_s).
    ///
    /// h21 and h22 are returned with numerator and denominator multiplied by `s`, i.e. over
    /// the common denominator `M_s·s² + (B_s+K_v)·s + K_p` (same functions, no spurious `s`).
    pub fn hybrid(&self) -> [[Rational; 2]; 2] {
        let lm2 = self.master_link_m * self.master_link_m;
        let ls2 = self.slave_link_m * self.slave_link_m;
        let loop_poly = self.slave_loop_poly();
        let h11 = Rational::from_poly(Poly::monomial(self.master_inertia_kg_m2 / lm2, 1));
        let h12 = Rational::constant(-self.kf);
        let h21 = Rational::new(Poly::new(vec![-self.kp, -self.kv]), loop_poly.clone());
        let h22 = Rational::new(Poly::monomial(-ls2, 1), loop_poly);
        [[h11, h12], [h21, h22]]
    }
}

/// The desired impedance (3.23), `Z_d = (Z_th − h11) / (h12·h21 + h22·(Z_th − h11))`, with
/// `Z_th = M·s + B + K/s` (3.24), as an exact rational function in the form of (3.25):
/// numerator of degree 4, denominator `a·s³ + b·s² + c·s`.
///
/// With `N_x(s) = (M − M_m/L_m²)·s² + B·s + K` (so `Z_th − h11 = N_x/s`) and
/// `D(s) = M_s·s² + (B_s+K_v)·s + K_p`, (3.23) simplifies exactly to
/// `Z_d = N_x·D / (s·(K_f·(K_v·s + K_p) − L_s²·N_x))`; no normalisation is applied (the
/// denominator's s¹ coefficient is `K_f·K_p − L_s²·K`). Use [`Rational::normalised_den`] to
/// compare with the printed (3.25) (c = −143.766).
pub fn desired_impedance_1dof(therapist: Msd, tele: &OneDofTeleoperator) -> Result<Rational> {
    therapist.validate("therapist")?;
    tele.validate()?;
    let lm2 = tele.master_link_m * tele.master_link_m;
    let ls2 = tele.slave_link_m * tele.slave_link_m;
    let n_x = Poly::new(vec![
        therapist.k_n_m,
        therapist.b_n_s_m,
        therapist.m_kg - tele.master_inertia_kg_m2 / lm2,
    ]);
    let reflected = Poly::new(vec![tele.kf * tele.kp, tele.kf * tele.kv]);
    let den_quadratic = &reflected - &n_x.scale(ls2);
    if den_quadratic.is_zero() {
        return Err(LarError::infeasible(
            "therapist",
            "h12·h21 + h22·(Z_th − h11) vanishes identically: Z_d is undefined",
        ));
    }
    let num = &n_x * &tele.slave_loop_poly();
    let den = &Poly::s() * &den_quadratic;
    Ok(Rational::new(num, den))
}

/// `Z(j·2πf)` at each frequency `f` in Hz.
pub fn frequency_response_hz(zd: &Rational, freqs_hz: &[f64]) -> Result<Vec<Complex64>> {
    freqs_hz
        .iter()
        .map(|&f| {
            finite("freqs_hz", f)?;
            Ok(zd.eval_jw(2.0 * PI * f))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(x: f64, y: f64) -> f64 {
        (x - y).abs() / y.abs()
    }

    /// (3.23) evaluated pointwise from the hybrid entries, with no algebraic simplification.
    fn zd_pointwise(therapist: Msd, tele: &OneDofTeleoperator, s: Complex64) -> Complex64 {
        let h = tele.hybrid();
        let x = therapist.impedance().eval(s) - h[0][0].eval(s);
        x / (h[0][1].eval(s) * h[1][0].eval(s) + h[1][1].eval(s) * x)
    }

    #[test]
    fn hybrid_entries_match_their_definitions_pointwise() {
        let t = OneDofTeleoperator::table_3_2();
        let h = t.hybrid();
        for s in [Complex64::new(0.0, 3.0), Complex64::new(1.5, -40.0)] {
            let zm = t.master_inertia_kg_m2 * s;
            let zs = t.slave_inertia_kg_m2 * s + t.slave_damping_nms_rad;
            let cs = t.kv + t.kp / s;
            let want = [
                [zm / t.master_link_m.powi(2), Complex64::new(-t.kf, 0.0)],
                [-cs / (cs + zs), -t.slave_link_m.powi(2) / (cs + zs)],
            ];
            for i in 0..2 {
                for j in 0..2 {
                    let got = h[i][j].eval(s);
                    assert!((got - want[i][j]).norm() <= 1e-12 * want[i][j].norm().max(1.0));
                }
            }
        }
    }

    #[test]
    fn desired_impedance_reproduces_3_25() {
        let zd = desired_impedance_1dof(Msd::table_3_1_average(), &OneDofTeleoperator::table_3_2())
            .expect("valid inputs");
        assert_eq!(zd.num.degree(), Some(4));
        assert_eq!(zd.den.degree(), Some(3));
        assert_eq!(zd.den.coeff(0), 0.0);
        let n = zd
            .normalised_den(1, -143.766)
            .expect("non-zero s¹ coefficient");
        let got_num = n.num.descending();
        let got_den = n.den.descending();
        // NOTES.md: exact evaluation of (3.23) with Table 3.1/3.2.
        let notes_num = [-0.0229, -15.247, -1097.66, -36367.0, -4.987e5];
        let notes_den = [0.0226, -3.842, -143.766];
        // The printed (3.25), from rounded inputs.
        let printed_num = [-0.0229, -15.220, -1096.453, -36346.370, -4.985e5];
        let printed_den = [0.0226, -3.843, -143.766];
        for i in 0..5 {
            assert!(
                rel(got_num[i], notes_num[i]) < 5e-3,
                "num[{i}] {}",
                got_num[i]
            );
            assert!(
                rel(got_num[i], printed_num[i]) < 3e-3,
                "num[{i}] {}",
                got_num[i]
            );
        }
        for i in 0..3 {
            assert!(
                rel(got_den[i], notes_den[i]) < 5e-3,
                "den[{i}] {}",
                got_den[i]
            );
            assert!(
                rel(got_den[i], printed_den[i]) < 3e-3,
                "den[{i}] {}",
                got_den[i]
            );
        }
        assert!(got_den[3].abs() < 1e-12);
    }

    #[test]
    fn closed_form_equals_3_23_pointwise() {
        let th = Msd {
            m_kg: 2.5,
            b_n_s_m: 31.0,
            k_n_m: 800.0,
        };
        let t = OneDofTeleoperator {
            kf: 0.8,
            slave_link_m: 0.3,
            ..OneDofTeleoperator::table_3_2()
        };
        let zd = desired_impedance_1dof(th, &t).expect("valid inputs");
        for s in [
            Complex64::new(0.0, 0.2),
            Complex64::new(0.0, 60.0),
            Complex64::new(3.0, 7.0),
        ] {
            let want = zd_pointwise(th, &t, s);
            assert!((zd.eval(s) - want).norm() <= 1e-9 * want.norm());
        }
    }

    #[test]
    fn ideal_teleoperator_displays_the_therapist() {
        // Massless master, unit links and K_f = 1, very stiff slave loop: Z_d → Z_th at low
        // frequency (perfect transparency).
        let th = Msd::table_3_1_average();
        let t = OneDofTeleoperator {
            master_inertia_kg_m2: 1e-9,
            master_link_m: 1.0,
            slave_link_m: 1.0,
            kf: 1.0,
            kv: 1e7,
            kp: 1e9,
            ..OneDofTeleoperator::table_3_2()
        };
        let zd = desired_impedance_1dof(th, &t).expect("valid inputs");
        let resp = frequency_response_hz(&zd, &[0.1, 1.0, 5.0]).expect("finite");
        let want = frequency_response_hz(&th.impedance(), &[0.1, 1.0, 5.0]).expect("finite");
        for (g, w) in resp.iter().zip(&want) {
            assert!((g - w).norm() < 1e-3 * w.norm(), "{g} vs {w}");
        }
    }

    #[test]
    fn magnitude_fit_of_3_25_keeps_the_static_stiffness() {
        // (4.58) is dominated by the low-frequency samples, where |Z_d| ≈ |E/c|/ω: the fitted
        // k must match the static stiffness lim s→0 s·Z_d = E/c.
        use crate::reduce::{MagnitudeFitOptions, magnitude_fit_rational};
        let zd = desired_impedance_1dof(Msd::table_3_1_average(), &OneDofTeleoperator::table_3_2())
            .expect("valid inputs");
        let static_k = zd.num.coeff(0) / zd.den.coeff(1);
        let d = magnitude_fit_rational(&zd, &MagnitudeFitOptions::thesis_4_59()).expect("feasible");
        assert!(rel(d.k, static_k) < 1e-3, "{d:?} vs E/c = {static_k}");
        assert!(d.zeta.expect("k·m > 0") >= 0.6);
    }

    #[test]
    fn bad_parameters_are_rejected_by_name() {
        let t = OneDofTeleoperator {
            slave_link_m: -0.2,
            ..OneDofTeleoperator::table_3_2()
        };
        let err = desired_impedance_1dof(Msd::table_3_1_average(), &t).expect_err("negative link");
        assert_eq!(err.field(), Some("teleoperator.slave_link_m"));
        let th = Msd {
            k_n_m: f64::NAN,
            ..Msd::table_3_1_average()
        };
        let err = desired_impedance_1dof(th, &OneDofTeleoperator::table_3_2()).expect_err("NaN");
        assert_eq!(err.field(), Some("therapist.k"));
        let err = frequency_response_hz(&th.impedance(), &[f64::INFINITY]).expect_err("inf");
        assert_eq!(err.field(), Some("freqs_hz"));
    }
}
