//! Real polynomials and rational functions in the Laplace variable `s`.
//!
//! Owns exact (symbolic-coefficient) arithmetic on transfer functions: the hybrid-matrix entries,
//! the desired impedance Z_d (3.23) and the stability networks are all built from these.
//! Coefficients are stored in **ascending** powers (`c[i]·sⁱ`); the CLI and JSON use descending
//! powers, converted with [`Poly::from_descending`] / [`Poly::descending`].
//! Must not do any I/O or allocate on a hot path (these are analysis-time types).
//!
//! Written by hand because the operations needed (exact add/mul/div of rational functions and
//! complex evaluation) are a few dozen lines, smaller than any general CAS dependency.

use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A real polynomial `Σ c[i]·sⁱ` (ascending coefficients).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Poly {
    coeffs: Vec<f64>,
}

impl Poly {
    /// From ascending coefficients (`c[0] + c[1]s + …`). Trailing zeros are trimmed.
    pub fn new(ascending: Vec<f64>) -> Self {
        let mut p = Self { coeffs: ascending };
        p.trim();
        p
    }

    /// From descending coefficients (`c[0]sⁿ + … + c[n]`), the order the thesis and the CLI use.
    pub fn from_descending(descending: &[f64]) -> Self {
        Self::new(descending.iter().rev().copied().collect())
    }

    /// The constant polynomial `c`.
    pub fn constant(c: f64) -> Self {
        Self::new(vec![c])
    }

    /// The monomial `c·sⁿ`.
    pub fn monomial(c: f64, n: usize) -> Self {
        let mut v = vec![0.0; n + 1];
        v[n] = c;
        Self::new(v)
    }

    /// The variable `s`.
    pub fn s() -> Self {
        Self::monomial(1.0, 1)
    }

    /// The zero polynomial.
    pub fn zero() -> Self {
        Self { coeffs: Vec::new() }
    }

    fn trim(&mut self) {
        while self.coeffs.last() == Some(&0.0) {
            self.coeffs.pop();
        }
    }

    /// Ascending coefficients (empty for the zero polynomial).
    pub fn ascending(&self) -> &[f64] {
        &self.coeffs
    }

    /// Descending coefficients (`[0.0]` for the zero polynomial).
    pub fn descending(&self) -> Vec<f64> {
        if self.coeffs.is_empty() {
            return vec![0.0];
        }
        self.coeffs.iter().rev().copied().collect()
    }

    /// Coefficient of `sⁿ` (0 beyond the degree).
    pub fn coeff(&self, n: usize) -> f64 {
        self.coeffs.get(n).copied().unwrap_or(0.0)
    }

    /// Degree; `None` for the zero polynomial.
    pub fn degree(&self) -> Option<usize> {
        self.coeffs.len().checked_sub(1)
    }

    pub fn is_zero(&self) -> bool {
        self.coeffs.is_empty()
    }

    /// Evaluate at a complex point by Horner's rule.
    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.coeffs
            .iter()
            .rev()
            .fold(Complex64::new(0.0, 0.0), |acc, &c| acc * s + c)
    }

    /// Evaluate at `s = jω`.
    pub fn eval_jw(&self, omega_rad_s: f64) -> Complex64 {
        self.eval(Complex64::new(0.0, omega_rad_s))
    }

    /// Multiply every coefficient by `k`.
    pub fn scale(&self, k: f64) -> Self {
        Self::new(self.coeffs.iter().map(|c| c * k).collect())
    }

    /// The derivative d/ds.
    pub fn derivative(&self) -> Self {
        Self::new(
            self.coeffs
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, c)| c * i as f64)
                .collect(),
        )
    }

    /// Largest absolute coefficient (0 for the zero polynomial).
    pub fn max_abs_coeff(&self) -> f64 {
        self.coeffs.iter().fold(0.0_f64, |m, c| m.max(c.abs()))
    }

    /// True if every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.coeffs.iter().all(|c| c.is_finite())
    }
}

impl Add for &Poly {
    type Output = Poly;
    fn add(self, rhs: &Poly) -> Poly {
        let n = self.coeffs.len().max(rhs.coeffs.len());
        Poly::new((0..n).map(|i| self.coeff(i) + rhs.coeff(i)).collect())
    }
}

impl Sub for &Poly {
    type Output = Poly;
    fn sub(self, rhs: &Poly) -> Poly {
        let n = self.coeffs.len().max(rhs.coeffs.len());
        Poly::new((0..n).map(|i| self.coeff(i) - rhs.coeff(i)).collect())
    }
}

impl Mul for &Poly {
    type Output = Poly;
    fn mul(self, rhs: &Poly) -> Poly {
        if self.is_zero() || rhs.is_zero() {
            return Poly::zero();
        }
        let mut out = vec![0.0; self.coeffs.len() + rhs.coeffs.len() - 1];
        for (i, a) in self.coeffs.iter().enumerate() {
            for (j, b) in rhs.coeffs.iter().enumerate() {
                out[i + j] += a * b;
            }
        }
        Poly::new(out)
    }
}

impl Neg for &Poly {
    type Output = Poly;
    fn neg(self) -> Poly {
        self.scale(-1.0)
    }
}

/// A rational function `num(s) / den(s)`. Not automatically reduced (no pole-zero cancellation):
/// the structure of the thesis's expressions, e.g. (3.25)'s `s` factor in the denominator, is kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rational {
    pub num: Poly,
    pub den: Poly,
}

impl Rational {
    pub fn new(num: Poly, den: Poly) -> Self {
        Self { num, den }
    }

    /// From descending numerator and denominator coefficients.
    pub fn from_descending(num: &[f64], den: &[f64]) -> Self {
        Self::new(Poly::from_descending(num), Poly::from_descending(den))
    }

    pub fn constant(c: f64) -> Self {
        Self::new(Poly::constant(c), Poly::constant(1.0))
    }

    pub fn from_poly(p: Poly) -> Self {
        Self::new(p, Poly::constant(1.0))
    }

    /// `m·s + b + k/s`, the mass-spring-damper impedance (3.9) from velocity to force.
    pub fn msd_impedance(m: f64, b: f64, k: f64) -> Self {
        Self::new(Poly::new(vec![k, b, m]), Poly::s())
    }

    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.num.eval(s) / self.den.eval(s)
    }

    pub fn eval_jw(&self, omega_rad_s: f64) -> Complex64 {
        self.eval(Complex64::new(0.0, omega_rad_s))
    }

    /// Reciprocal `den / num`.
    pub fn recip(&self) -> Self {
        Self::new(self.den.clone(), self.num.clone())
    }

    /// Multiply numerator and denominator by `k` (same function, different normalisation).
    pub fn rescale(&self, k: f64) -> Self {
        Self::new(self.num.scale(k), self.den.scale(k))
    }

    /// Rescale so that the denominator's coefficient of `sⁿ` equals `target`
    /// (the normalisation NOTES.md fixes for (3.25): the s¹ coefficient is −143.766).
    /// Returns `None` if that coefficient is zero.
    pub fn normalised_den(&self, n: usize, target: f64) -> Option<Self> {
        let c = self.den.coeff(n);
        (c != 0.0).then(|| self.rescale(target / c))
    }

    /// Divide numerator and denominator by the common power of `s` they share.
    pub fn cancel_s(&self) -> Self {
        let lead_zeros = |p: &Poly| p.ascending().iter().take_while(|c| **c == 0.0).count();
        let k = lead_zeros(&self.num).min(lead_zeros(&self.den));
        if k == 0 || self.num.is_zero() {
            return self.clone();
        }
        Self::new(
            Poly::new(self.num.ascending()[k..].to_vec()),
            Poly::new(self.den.ascending()[k..].to_vec()),
        )
    }

    pub fn is_finite(&self) -> bool {
        self.num.is_finite() && self.den.is_finite()
    }
}

impl Add for &Rational {
    type Output = Rational;
    fn add(self, rhs: &Rational) -> Rational {
        if self.den == rhs.den {
            return Rational::new(&self.num + &rhs.num, self.den.clone());
        }
        Rational::new(
            &(&self.num * &rhs.den) + &(&rhs.num * &self.den),
            &self.den * &rhs.den,
        )
    }
}

impl Sub for &Rational {
    type Output = Rational;
    fn sub(self, rhs: &Rational) -> Rational {
        self + &(-rhs)
    }
}

impl Mul for &Rational {
    type Output = Rational;
    fn mul(self, rhs: &Rational) -> Rational {
        Rational::new(&self.num * &rhs.num, &self.den * &rhs.den)
    }
}

impl Div for &Rational {
    type Output = Rational;
    fn div(self, rhs: &Rational) -> Rational {
        Rational::new(&self.num * &rhs.den, &self.den * &rhs.num)
    }
}

impl Neg for &Rational {
    type Output = Rational;
    fn neg(self) -> Rational {
        Rational::new(-&self.num, self.den.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_arithmetic_and_evaluation() {
        let p = Poly::from_descending(&[1.0, 2.0, 3.0]); // s² + 2s + 3
        assert_eq!(p.ascending(), &[3.0, 2.0, 1.0]);
        assert_eq!(p.degree(), Some(2));
        let q = Poly::new(vec![-1.0, 1.0]); // s − 1
        let pq = &p * &q; // s³ + s² + s − 3
        assert_eq!(pq.descending(), vec![1.0, 1.0, 1.0, -3.0]);
        let z = pq.eval(Complex64::new(0.0, 2.0));
        assert!((z - Complex64::new(-7.0, -6.0)).norm() < 1e-12);
        assert_eq!((&p - &p).degree(), None);
        assert_eq!(p.derivative().descending(), vec![2.0, 2.0]);
    }

    #[test]
    fn rational_arithmetic_matches_pointwise() {
        let a = Rational::msd_impedance(1.92, 55.54, 1454.52);
        let b = Rational::from_descending(&[1.0, 3.0], &[2.0, 1.0, 5.0]);
        let s = Complex64::new(0.3, 7.0);
        let close = |x: Complex64, y: Complex64| (x - y).norm() <= 1e-9 * y.norm().max(1.0);
        assert!(close((&a + &b).eval(s), a.eval(s) + b.eval(s)));
        assert!(close((&a - &b).eval(s), a.eval(s) - b.eval(s)));
        assert!(close((&a * &b).eval(s), a.eval(s) * b.eval(s)));
        assert!(close((&a / &b).eval(s), a.eval(s) / b.eval(s)));
        assert!(close(a.recip().eval(s), 1.0 / a.eval(s)));
        let n = a.normalised_den(1, -2.0).expect("s¹ coefficient is 1");
        assert_eq!(n.den.coeff(1), -2.0);
        assert!(close(n.eval(s), a.eval(s)));
    }

    #[test]
    fn cancel_common_powers_of_s() {
        let r = Rational::new(Poly::new(vec![0.0, 0.0, 1.0]), Poly::new(vec![0.0, 2.0]));
        let c = r.cancel_s();
        assert_eq!(c.num.ascending(), &[0.0, 1.0]);
        assert_eq!(c.den.ascending(), &[2.0]);
    }
}

impl Poly {
    /// All complex roots, with multiplicity, as the eigenvalues of the companion matrix
    /// (nalgebra's real Schur decomposition). Exact zero roots (trailing ascending zeros) are
    /// returned exactly. Empty for constants and for the zero polynomial.
    pub fn roots(&self) -> Vec<Complex64> {
        let Some(deg) = self.degree() else {
            return Vec::new();
        };
        let zeros = self.coeffs.iter().take_while(|c| **c == 0.0).count();
        let mut out = vec![Complex64::new(0.0, 0.0); zeros];
        let rest = &self.coeffs[zeros..];
        let n = deg - zeros;
        if n == 0 {
            return out;
        }
        let lead = rest[n];
        // Companion matrix of the monic polynomial sⁿ + Σ (rest[i]/lead) sⁱ.
        let companion = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            if i == 0 {
                -rest[n - 1 - j] / lead
            } else if i == j + 1 {
                1.0
            } else {
                0.0
            }
        });
        out.extend(companion.complex_eigenvalues().iter().copied());
        out
    }
}

#[cfg(test)]
mod roots_tests {
    use super::*;

    #[test]
    fn roots_of_known_polynomials() {
        // (s + 1)(s − 2)(s² + 4) s
        let p = &(&Poly::new(vec![1.0, 1.0]) * &Poly::new(vec![-2.0, 1.0]))
            * &(&Poly::new(vec![4.0, 0.0, 1.0]) * &Poly::s());
        let r = p.roots();
        let want = [
            Complex64::new(-1.0, 0.0),
            Complex64::new(0.0, -2.0),
            Complex64::new(0.0, 0.0),
            Complex64::new(0.0, 2.0),
            Complex64::new(2.0, 0.0),
        ];
        assert_eq!(r.len(), want.len());
        for w in want {
            assert!(r.iter().any(|g| (g - w).norm() < 1e-9), "{w} not in {r:?}");
        }
        assert!(Poly::constant(3.0).roots().is_empty());
    }
}
