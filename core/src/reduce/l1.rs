//! The coefficient fit of Chapter 3: match `M_d·s + B_d + K_d/s` to
//! `Z_d = (A s⁴ + B s³ + C s² + D s + E) / (a s³ + b s² + c s)` (3.25)–(3.26) by minimising the
//! L1 residual of the five coefficient equations (3.28), cost (3.29), over a box.
//!
//! `Σ|Eq_i|` is piecewise linear, so the problem is solved exactly as the linear program
//! `min Σ t_i  s.t.  −t_i ≤ Eq_i(p) ≤ t_i,  p ∈ box` with `clarabel`.
//!
//! **Normalisation.** Every Eq_i is linear in the coefficients, so multiplying numerator and
//! denominator by a common factor λ ≠ 0 multiplies the cost by |λ| and leaves the minimiser
//! unchanged. The cost *value* is therefore only meaningful for a fixed normalisation; this
//! module divides all coefficients by |c| (the denominator's s¹ coefficient) before solving and
//! reports the cost per unit |c|. That is the thesis's cost (with c = −143.766) divided by
//! 143.766, and it is the same whatever scale the caller's Z_d carries (e.g. the unnormalised
//! output of [`crate::teleop::desired_impedance_1dof`]).

use super::{Desired, MsdBounds};
use crate::poly::Rational;
use crate::{LarError, Result};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};

/// The L1 residuals (3.28) of `(m, b, k)` for normalised coefficients.
struct Equations {
    /// [A, B, C, D, E] / |c|.
    rhs: [f64; 5],
    /// Row i: the coefficients of (M_d, B_d, K_d) in Eq_i, so that Eq = rhs − G·p.
    g: [[f64; 3]; 5],
}

impl Equations {
    fn new(zd: &Rational) -> Result<Self> {
        if !zd.is_finite() {
            return Err(LarError::invalid("zd", "coefficients must be finite"));
        }
        if zd.num.degree().is_some_and(|d| d > 4) {
            return Err(LarError::invalid(
                "zd.num",
                "degree must be <= 4 (form of (3.25))",
            ));
        }
        if zd.den.degree().is_some_and(|d| d > 3) {
            return Err(LarError::invalid(
                "zd.den",
                "degree must be <= 3 (form a·s³ + b·s² + c·s of (3.25))",
            ));
        }
        if zd.den.coeff(0) != 0.0 {
            return Err(LarError::invalid(
                "zd.den",
                "must have no constant term (form a·s³ + b·s² + c·s of (3.25))",
            ));
        }
        let c_raw = zd.den.coeff(1);
        if c_raw == 0.0 {
            return Err(LarError::invalid(
                "zd.den",
                "the s¹ coefficient c must be non-zero (it fixes the normalisation)",
            ));
        }
        let n = |i: usize| zd.num.coeff(i) / c_raw.abs();
        let (a, b, c) = (
            zd.den.coeff(3) / c_raw.abs(),
            zd.den.coeff(2) / c_raw.abs(),
            c_raw / c_raw.abs(),
        );
        Ok(Self {
            rhs: [n(4), n(3), n(2), n(1), n(0)],
            g: [
                [a, 0.0, 0.0],
                [b, a, 0.0],
                [c, b, a],
                [0.0, c, b],
                [0.0, 0.0, c],
            ],
        })
    }

    fn cost(&self, p: [f64; 3]) -> f64 {
        self.rhs
            .iter()
            .zip(&self.g)
            .map(|(r, g)| (r - g[0] * p[0] - g[1] * p[1] - g[2] * p[2]).abs())
            .sum()
    }
}

/// Minimise (3.29) `|Eq_1| + … + |Eq_5|` over `bounds` (the thesis uses
/// [`MsdBounds::thesis_3_29`]). `zd` must have the form of (3.25): numerator degree ≤ 4,
/// denominator `a s³ + b s² + c s` with c ≠ 0. The returned `cost` is per unit |c| (module doc).
pub fn coefficients_l1(zd: &Rational, bounds: &MsdBounds) -> Result<Desired> {
    bounds.validate()?;
    let eq = Equations::new(zd)?;
    let ranges = bounds.ranges();
    // Scale each variable by its upper bound so that the LP is well conditioned.
    let scale: [f64; 3] =
        std::array::from_fn(|j| if ranges[j].1 > 0.0 { ranges[j].1 } else { 1.0 });

    // x = [u_m, u_b, u_k, t_1..t_5], p_j = scale_j·u_j.
    let mut rows: Vec<[f64; 8]> = Vec::with_capacity(16);
    let mut rhs: Vec<f64> = Vec::with_capacity(16);
    for i in 0..5 {
        for sign in [1.0, -1.0] {
            // sign = +1:  Eq_i − t_i ≤ 0  ⇔  −G_i·p − t_i ≤ −r_i
            // sign = −1: −Eq_i − t_i ≤ 0  ⇔   G_i·p − t_i ≤  r_i
            let mut row = [0.0; 8];
            for j in 0..3 {
                row[j] = -sign * eq.g[i][j] * scale[j];
            }
            row[3 + i] = -1.0;
            rows.push(row);
            rhs.push(-sign * eq.rhs[i]);
        }
    }
    for j in 0..3 {
        let mut upper = [0.0; 8];
        upper[j] = 1.0;
        rows.push(upper);
        rhs.push(ranges[j].1 / scale[j]);
        let mut lower = [0.0; 8];
        lower[j] = -1.0;
        rows.push(lower);
        rhs.push(-ranges[j].0 / scale[j]);
    }
    let a = CscMatrix::from(rows.iter());
    let p = CscMatrix::<f64>::zeros((8, 8));
    let q = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let cones = [NonnegativeConeT(rows.len())];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| LarError::Solver(format!("clarabel settings: {e:?}")))?;
    let mut solver = DefaultSolver::new(&p, &q, &a, &rhs, &cones, settings)
        .map_err(|e| LarError::Solver(format!("clarabel setup: {e:?}")))?;
    solver.solve();
    let status = solver.solution.status;
    if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        return Err(LarError::Solver(format!(
            "L1 fit (3.29): clarabel {status:?}"
        )));
    }
    let x = &solver.solution.x;
    let p: [f64; 3] = std::array::from_fn(|j| (x[j] * scale[j]).clamp(ranges[j].0, ranges[j].1));
    Ok(Desired::new(p[0], p[1], p[2], eq.cost(p)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::teleop::{Msd, OneDofTeleoperator, desired_impedance_1dof};

    fn printed_3_25() -> Rational {
        Rational::from_descending(
            &[-0.0229, -15.220, -1096.453, -36346.370, -4.985e5],
            &[0.0226, -3.843, -143.766, 0.0],
        )
    }

    #[test]
    fn reproduces_the_thesis_reduction_from_printed_coefficients() {
        let d = coefficients_l1(&printed_3_25(), &MsdBounds::thesis_3_29()).expect("solvable");
        // NOTES.md: LP optimum M_d=3.891, B_d=160.13, K_d=3467.4 (thesis 3.89, 160.14, 3467.36).
        assert!((d.m - 3.891).abs() < 5e-4, "{d:?}");
        assert!((d.b - 160.13).abs() < 5e-3, "{d:?}");
        assert!((d.k - 3467.4).abs() < 5e-2, "{d:?}");
        // The minimum is a global one: no box vertex or random point does better.
        let eq = Equations::new(&printed_3_25()).expect("valid");
        assert!((eq.cost([d.m, d.b, d.k]) - d.cost).abs() < 1e-12);
        let mut state = 0x2545_f491_u64;
        for _ in 0..2000 {
            let mut r = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64
            };
            let p = [
                d.m + (r() - 0.5),
                d.b + 20.0 * (r() - 0.5),
                d.k + 200.0 * (r() - 0.5),
            ];
            assert!(eq.cost(p) >= d.cost - 1e-9);
        }
    }

    #[test]
    fn minimiser_and_reported_cost_do_not_depend_on_the_common_scale() {
        let zd = printed_3_25();
        let a = coefficients_l1(&zd, &MsdBounds::thesis_3_29()).expect("solvable");
        let b = coefficients_l1(&zd.rescale(-7.3e-3), &MsdBounds::thesis_3_29()).expect("solvable");
        assert!((a.m - b.m).abs() < 1e-5 && (a.b - b.b).abs() < 1e-3 && (a.k - b.k).abs() < 1e-2);
        assert!((a.cost - b.cost).abs() < 1e-6 * a.cost.max(1e-9));
    }

    #[test]
    fn exact_msd_is_recovered_with_zero_cost() {
        // Z_d = (m s + b + k/s)·(a s² + b' s + c)/(a s² + b' s + c) satisfies all of (3.28).
        let (m, b, k) = (2.0, 40.0, 900.0);
        let q = crate::poly::Poly::new(vec![-143.0, -3.8, 0.02]);
        let zd = Rational::new(
            &crate::poly::Poly::new(vec![k, b, m]) * &q,
            &crate::poly::Poly::s() * &q,
        );
        let d = coefficients_l1(&zd, &MsdBounds::thesis_3_29()).expect("solvable");
        assert!((d.m - m).abs() < 1e-6 && (d.b - b).abs() < 1e-4 && (d.k - k).abs() < 1e-3);
        assert!(d.cost < 1e-6, "{d:?}");
    }

    #[test]
    fn computed_zd_reduces_close_to_the_thesis() {
        let zd = desired_impedance_1dof(Msd::table_3_1_average(), &OneDofTeleoperator::table_3_2())
            .expect("valid");
        let d = coefficients_l1(&zd, &MsdBounds::thesis_3_29()).expect("solvable");
        assert!((d.m - 3.89).abs() < 0.02 * 3.89, "{d:?}");
        assert!((d.b - 160.14).abs() < 0.02 * 160.14, "{d:?}");
        assert!((d.k - 3467.36).abs() < 0.02 * 3467.36, "{d:?}");
    }

    #[test]
    fn bounds_are_respected_and_wrong_forms_rejected() {
        let d = coefficients_l1(&printed_3_25(), &MsdBounds::upper(10.0, 100.0, 10000.0))
            .expect("solvable");
        assert!(d.b <= 100.0 + 1e-12);
        let e = coefficients_l1(&printed_3_25(), &MsdBounds::upper(10.0, -1.0, 1.0))
            .expect_err("b_max < 0");
        assert_eq!(e.field(), Some("bounds.b_max"));
        let bad = Rational::from_descending(&[1.0, 2.0], &[1.0, 1.0]);
        let e = coefficients_l1(&bad, &MsdBounds::thesis_3_29()).expect_err("constant term");
        assert_eq!(e.field(), Some("zd.den"));
    }
}
