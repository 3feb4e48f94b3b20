//! Passivity of a mass-spring-damper impedance: Theorem 1 (4.50)–(4.57) for
//! `Z(s) = M·s + B + K/s` with real 2×2 M, B, K, and the scalar case.
//!
//! Derivation (from the definition of positive realness, which is what "passive" means here):
//! Z is analytic in Re s > 0 and real for real s, so Z is PR iff `Z(s) + Z(s)ᴴ ⪰ 0` for every
//! Re s > 0. With `s = σ + jω`, the Hermitian part is
//! `σ·sym(M) + sym(B) + σ/|s|²·sym(K) + j·(ω·skew(M) − ω/|s|²·skew(K))`; letting σ → ∞, σ → 0
//! and scanning ω shows that this holds for every such s iff
//! - M and K are symmetric (the skew terms are Hermitian with eigenvalues ±ω·|skew|, which are
//!   indefinite): (4.50), (4.55);
//! - M ⪰ 0 and K ⪰ 0 (the residues at s = ∞ and s = 0): (4.51)–(4.52), (4.56)–(4.57);
//! - sym(B) = (B + Bᵀ)/2 ⪰ 0: `b_xx ≥ 0`, `b_yy ≥ 0` and **`4·b_xx·b_yy ≥ (b_xy + b_yx)²`**.
//!
//! The printed (4.54) `4b_xx b_yy ≥ (b_xx + b_yy)²` is garbled (it would force b_xx = b_yy and
//! ignore the off-diagonal terms); the condition above is the one positive realness gives, and
//! is what is checked under the label "4.54". B itself need not be symmetric (its skew part is
//! lossless).
//!
//! The printed list is also incomplete on the boundary: with `m_xx = 0`, (4.51)–(4.52) allow
//! `m_yy < 0` (e.g. M = diag(0, −1)); the same holds for B and K. The report therefore adds the
//! `yy` diagonal conditions under the labels "4.51 (yy)", "4.53 (yy)", "4.56 (yy)" (implied by
//! the printed ones whenever the xx entry is > 0).

use nalgebra::Matrix2;
use serde::Serialize;

/// The outcome of Theorem 1: each condition by equation label, and their conjunction.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PassivityReport {
    pub passive: bool,
    pub conditions: Vec<(&'static str, bool)>,
}

/// Relative tolerance for the equalities (4.50), (4.55): entries computed in floating point are
/// symmetric only to rounding.
const SYMMETRY_REL_TOL: f64 = 1e-9;

fn symmetric(a: &Matrix2<f64>) -> bool {
    let scale = a.abs().max();
    (a[(0, 1)] - a[(1, 0)]).abs() <= SYMMETRY_REL_TOL * scale
}

/// Theorem 1 (4.50)–(4.57) for `Z(s) = M·s + B + K/s`, with (4.54) read as
/// `4·b_xx·b_yy ≥ (b_xy + b_yx)²` and the boundary `yy` conditions added (module doc).
/// Non-finite entries fail their conditions.
pub fn passivity_2x2(m: &Matrix2<f64>, b: &Matrix2<f64>, k: &Matrix2<f64>) -> PassivityReport {
    let (mxx, mxy, myx, myy) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    let (bxx, bxy, byx, byy) = (b[(0, 0)], b[(0, 1)], b[(1, 0)], b[(1, 1)]);
    let (kxx, kxy, kyx, kyy) = (k[(0, 0)], k[(0, 1)], k[(1, 0)], k[(1, 1)]);
    let finite = m
        .iter()
        .chain(b.iter())
        .chain(k.iter())
        .all(|v| v.is_finite());
    let conditions = vec![
        ("4.50", finite && symmetric(m)),
        ("4.51", mxx >= 0.0),
        ("4.51 (yy)", myy >= 0.0),
        ("4.52", mxx * myy >= mxy * myx),
        ("4.53", bxx >= 0.0),
        ("4.53 (yy)", byy >= 0.0),
        ("4.54", 4.0 * bxx * byy >= (bxy + byx).powi(2)),
        ("4.55", finite && symmetric(k)),
        ("4.56", kxx >= 0.0),
        ("4.56 (yy)", kyy >= 0.0),
        ("4.57", kxx * kyy >= kxy * kyx),
    ];
    PassivityReport {
        passive: conditions.iter().all(|(_, ok)| *ok),
        conditions,
    }
}

/// A scalar `m·s + b + k/s` is positive real iff m, b, k are all ≥ 0 (and finite).
pub fn is_passive_msd(m: f64, b: f64, k: f64) -> bool {
    [m, b, k].iter().all(|v| v.is_finite() && *v >= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_complex::Complex64;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cond(r: &PassivityReport, label: &str) -> bool {
        r.conditions
            .iter()
            .find(|(l, _)| *l == label)
            .map(|(_, ok)| *ok)
            .expect("label present")
    }

    /// Numerical positive realness: min eigenvalue of the Hermitian part of Z(s) over a grid of
    /// the open right half-plane (σ from 1e-4 to 1e4, ω from 0 to ±1e4). The jω axis alone is
    /// not enough: there sym(M) and sym(K) drop out of the Hermitian part.
    fn numerically_positive_real(m: &Matrix2<f64>, b: &Matrix2<f64>, k: &Matrix2<f64>) -> bool {
        let decades: Vec<f64> = (-8..=8).map(|e| 10f64.powf(e as f64 / 2.0)).collect();
        let mut omegas = vec![0.0];
        for &w in &decades {
            omegas.push(w);
            omegas.push(-w);
        }
        let c = |a: &Matrix2<f64>| a.map(Complex64::from);
        for &sigma in &decades {
            for &w in &omegas {
                let s = Complex64::new(sigma, w);
                let z = c(m) * s + c(b) + c(k) / s;
                let h = (z + z.adjoint()).map(|v| v * 0.5);
                let (a, d, off): (f64, f64, Complex64) = (h[(0, 0)].re, h[(1, 1)].re, h[(0, 1)]);
                let lambda_min = 0.5 * (a + d) - (0.25 * (a - d).powi(2) + off.norm_sqr()).sqrt();
                let scale = h.iter().fold(1e-12_f64, |x, v| x.max(v.norm()));
                if lambda_min < -1e-9 * scale {
                    return false;
                }
            }
        }
        true
    }

    #[test]
    fn diagonal_non_negative_msd_is_passive() {
        let r = passivity_2x2(
            &Matrix2::new(9.77, 0.0, 0.0, 1.23),
            &Matrix2::new(180.56, 0.0, 0.0, 60.82),
            &Matrix2::new(2316.2, 0.0, 0.0, 360.233),
        );
        assert!(r.passive, "{r:?}");
        assert_eq!(r.conditions.len(), 11);
        assert!(is_passive_msd(3.891, 160.13, 3467.4));
        assert!(!is_passive_msd(3.891, -1.0, 3467.4));
        assert!(!is_passive_msd(f64::NAN, 1.0, 1.0));
    }

    #[test]
    fn each_violation_is_reported_by_its_label() {
        let i = Matrix2::identity();
        let r = passivity_2x2(&Matrix2::new(1.0, 0.5, 0.2, 1.0), &i, &i);
        assert!(!r.passive && !cond(&r, "4.50"));
        let r = passivity_2x2(&Matrix2::new(1.0, 2.0, 2.0, 1.0), &i, &i);
        assert!(!r.passive && !cond(&r, "4.52") && cond(&r, "4.50"));
        // sym(B) = [[1, 1.5], [1.5, 1]] is indefinite although B's diagonal is positive.
        let r = passivity_2x2(&i, &Matrix2::new(1.0, 2.0, 1.0, 1.0), &i);
        assert!(!r.passive && !cond(&r, "4.54"));
        // The printed (4.54) would reject this passive B (b_xx ≠ b_yy); the corrected one does not.
        let r = passivity_2x2(&i, &Matrix2::new(4.0, 3.0, -3.0, 1.0), &i);
        assert!(r.passive, "{r:?}");
        let r = passivity_2x2(&i, &i, &Matrix2::new(-1.0, 0.0, 0.0, 1.0));
        assert!(!r.passive && !cond(&r, "4.56"));
        // Boundary case the printed list misses: m_xx = 0, m_yy < 0.
        let m = Matrix2::new(0.0, 0.0, 0.0, -1.0);
        let r = passivity_2x2(&m, &i, &i);
        assert!(cond(&r, "4.51") && cond(&r, "4.52") && !cond(&r, "4.51 (yy)"));
        assert!(!r.passive && !numerically_positive_real(&m, &i, &i));
    }

    /// A random symmetric 2×2 with eigenvalues of magnitude in [0.05, 2], each negative with
    /// probability `p_neg`.
    fn random_symmetric(rng: &mut ChaCha8Rng, p_neg: f64) -> Matrix2<f64> {
        let mut eig = || {
            let mag = rng.random_range(0.05..2.0);
            if rng.random_bool(p_neg) { -mag } else { mag }
        };
        let d = Matrix2::new(eig(), 0.0, 0.0, eig());
        let phi: f64 = rng.random_range(0.0..std::f64::consts::PI);
        let r = Matrix2::new(phi.cos(), -phi.sin(), phi.sin(), phi.cos());
        r * d * r.transpose()
    }

    fn random_skew(rng: &mut ChaCha8Rng, lo: f64) -> Matrix2<f64> {
        let mag = rng.random_range(lo..1.0);
        let s = if rng.random_bool(0.5) { mag } else { -mag };
        Matrix2::new(0.0, s, -s, 0.0)
    }

    #[test]
    fn theorem_agrees_with_numerical_positive_realness_on_random_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x7a11_0e1e);
        let (mut n_passive, mut n_active) = (0, 0);
        for trial in 0..400 {
            let mut m = random_symmetric(&mut rng, 0.1);
            let mut k = random_symmetric(&mut rng, 0.1);
            if rng.random_bool(0.1) {
                m += random_skew(&mut rng, 0.1);
            }
            if rng.random_bool(0.1) {
                k += random_skew(&mut rng, 0.1);
            }
            // B's skew part is lossless and always allowed.
            let b = random_symmetric(&mut rng, 0.1) + random_skew(&mut rng, 0.0);
            let theorem = passivity_2x2(&m, &b, &k).passive;
            let numeric = numerically_positive_real(&m, &b, &k);
            assert_eq!(theorem, numeric, "trial {trial}: M={m} B={b} K={k}");
            if theorem {
                n_passive += 1;
            } else {
                n_active += 1;
            }
        }
        assert!(
            n_passive > 50 && n_active > 50,
            "{n_passive} passive, {n_active} active"
        );
    }
}
