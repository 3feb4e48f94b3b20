//! Pole conditions 1–2 of Lemma 5.4 on a driving-point impedance: no right-half-plane poles;
//! poles on the imaginary axis simple with real, positive residues.
//!
//! The rational entries are not reduced (see [`crate::poly::Rational`]), so the roots of the
//! denominator are first matched against those of the numerator and common ones cancelled.
//! Residues are computed by a small contour integral, which is insensitive to any remaining
//! near-cancellation.

use crate::poly::Rational;
use num_complex::Complex64;
use serde::Serialize;

/// Result of the pole conditions on one entry.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoleCheck {
    /// Whether conditions 1 and 2 hold.
    pub ok: bool,
    /// Why not, if not.
    pub reason: Option<String>,
    /// The poles left after cancelling common numerator/denominator roots.
    #[serde(skip)]
    pub poles: Vec<Complex64>,
}

/// The poles of `r` after cancelling common roots of numerator and denominator (relative
/// tolerance `1e-6`).
pub fn reduced_poles(r: &Rational) -> Vec<Complex64> {
    let mut zeros: Vec<Option<Complex64>> = r.num.roots().into_iter().map(Some).collect();
    let mut poles = Vec::new();
    for p in r.den.roots() {
        let tol = 1e-6 * (1.0 + p.norm());
        let hit = zeros
            .iter_mut()
            .filter(|z| z.is_some_and(|z| (z - p).norm() <= tol))
            .min_by(|a, b| {
                let da = a.map_or(f64::INFINITY, |z| (z - p).norm());
                let db = b.map_or(f64::INFINITY, |z| (z - p).norm());
                da.total_cmp(&db)
            });
        match hit {
            Some(z) => *z = None,
            None => poles.push(p),
        }
    }
    poles
}

/// Residue of `r` at `p` by the trapezoidal rule on a circle of radius `radius` (exact for
/// Laurent polynomials of degree below the point count, spectrally accurate otherwise).
fn residue(r: &Rational, p: Complex64, radius: f64) -> Complex64 {
    const N: usize = 64;
    let mut acc = Complex64::new(0.0, 0.0);
    for k in 0..N {
        let th = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / N as f64;
        let d = Complex64::from_polar(radius, th);
        acc += d * r.eval(p + d);
    }
    acc / N as f64
}

/// Lemma 5.4 conditions 1–2 for a driving-point impedance `Z_ii`, plus the same test for the
/// pole at infinity (relative degree at most 1, positive leading ratio), which the printed
/// lemma leaves implicit.
pub fn pole_condition(r: &Rational) -> PoleCheck {
    let poles = reduced_poles(r);
    let fail = |reason: String, poles: Vec<Complex64>| PoleCheck {
        ok: false,
        reason: Some(reason),
        poles,
    };
    for (i, &p) in poles.iter().enumerate() {
        let scale = 1.0 + p.norm();
        if p.re > 1e-8 * scale {
            return fail(format!("right-half-plane pole at {p:.6}"), poles);
        }
        if p.re.abs() <= 1e-8 * scale {
            let others: Vec<Complex64> = poles
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| *q)
                .chain(r.num.roots())
                .collect();
            let nearest = others
                .iter()
                .map(|q| (q - p).norm())
                .fold(f64::INFINITY, f64::min);
            let cluster = poles
                .iter()
                .filter(|q| (*q - p).norm() <= 1e-5 * scale)
                .count();
            if cluster > 1 {
                return fail(
                    format!("repeated pole on the imaginary axis at {p:.6}"),
                    poles,
                );
            }
            let radius = (1e-4 * scale).min(0.3 * nearest);
            let res = residue(r, Complex64::new(0.0, p.im), radius);
            if res.re <= 0.0 || res.im.abs() > 1e-6 * res.norm() + 1e-12 {
                return fail(
                    format!(
                        "imaginary-axis pole at {p:.6} has residue {res:.6}, not real positive"
                    ),
                    poles,
                );
            }
        }
    }
    let (Some(dn), Some(dd)) = (r.num.degree(), r.den.degree()) else {
        return PoleCheck {
            ok: true,
            reason: None,
            poles,
        };
    };
    if dn > dd + 1 {
        return fail(format!("pole of order {} at infinity", dn - dd), poles);
    }
    if dn == dd + 1 && r.num.coeff(dn) / r.den.coeff(dd) <= 0.0 {
        return fail("pole at infinity with a negative residue".to_owned(), poles);
    }
    PoleCheck {
        ok: true,
        reason: None,
        poles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poly::Poly;

    #[test]
    fn msd_impedance_passes_and_bad_poles_fail() {
        // m s + b + k/s: simple pole at 0 with residue k, pole at ∞ with residue m.
        assert!(pole_condition(&Rational::msd_impedance(1.0, 2.0, 3.0)).ok);
        // −k/s: negative residue.
        let neg = Rational::new(Poly::constant(-3.0), Poly::s());
        assert!(!pole_condition(&neg).ok);
        // 1/s²: double pole at 0.
        let dbl = Rational::new(Poly::constant(1.0), Poly::monomial(1.0, 2));
        assert!(!pole_condition(&dbl).ok);
        // 1/(s − 1): RHP pole.
        let rhp = Rational::from_descending(&[1.0], &[1.0, -1.0]);
        assert!(!pole_condition(&rhp).ok);
        // s/(s² + 4): poles ±2j, residues ½ each.
        let lc = Rational::from_descending(&[1.0, 0.0], &[1.0, 0.0, 4.0]);
        assert!(pole_condition(&lc).ok);
        // (s − 1)/((s − 1)(s + 2)): the RHP pole cancels.
        let canc = Rational::new(
            Poly::new(vec![-1.0, 1.0]),
            &Poly::new(vec![-1.0, 1.0]) * &Poly::new(vec![2.0, 1.0]),
        );
        assert!(pole_condition(&canc).ok);
        // s³: second-order pole at infinity.
        assert!(!pole_condition(&Rational::from_poly(Poly::monomial(1.0, 3))).ok);
    }
}
