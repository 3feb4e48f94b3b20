//! Verification by simulation: the closed-loop poles of a network coupled to specific
//! termination impedances, so a configuration can be seen to go unstable.
//!
//! With terminations `V_i = −Z_ti·I_i`, the coupled system is `(Z + diag Z_t)·I = 0`; its
//! poles are the zeros of `det(Z + diag Z_t)` that its own poles do not cancel.

use super::network::Network;
use super::poles::reduced_poles;
use crate::error::{LarError, Result};
use crate::poly::Rational;
use num_complex::Complex64;
use serde::Serialize;

/// Closed-loop poles and their verdict.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClosedLoop {
    #[serde(serialize_with = "ser_complex")]
    pub poles: Vec<Complex64>,
    /// Largest real part (−∞ when there are no poles).
    pub max_real_part: f64,
    /// All poles strictly in the left half-plane.
    pub stable: bool,
}

fn ser_complex<S: serde::Serializer>(v: &[Complex64], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeSeq;
    let mut seq = s.serialize_seq(Some(v.len()))?;
    for z in v {
        seq.serialize_element(&[z.re, z.im])?;
    }
    seq.end()
}

/// Determinant of a 2×2 or 3×3 rational matrix by cofactor expansion (the sizes Lemma 5.4/5.5
/// need; no general-purpose symbolic determinant crate is warranted for these).
fn det(m: &[Vec<Rational>]) -> Rational {
    let d2 = |a: &Rational, b: &Rational, c: &Rational, d: &Rational| &(a * d) - &(b * c);
    match m.len() {
        2 => d2(&m[0][0], &m[0][1], &m[1][0], &m[1][1]),
        _ => {
            let c0 = &m[0][0] * &d2(&m[1][1], &m[1][2], &m[2][1], &m[2][2]);
            let c1 = &m[0][1] * &d2(&m[1][0], &m[1][2], &m[2][0], &m[2][2]);
            let c2 = &m[0][2] * &d2(&m[1][0], &m[1][1], &m[2][0], &m[2][1]);
            &(&c0 - &c1) + &c2
        }
    }
}

/// The closed-loop poles of `net` terminated by `terminations[i]` at port `i`.
pub fn closed_loop_poles(net: &Network, terminations: &[Rational]) -> Result<ClosedLoop> {
    let n = net.ports();
    if terminations.len() != n {
        return Err(LarError::invalid(
            "terminations",
            format!("need one per port ({n}), got {}", terminations.len()),
        ));
    }
    for (i, t) in terminations.iter().enumerate() {
        if t.den.is_zero() || !t.is_finite() {
            return Err(LarError::invalid(
                format!("terminations[{i}]"),
                "needs a non-zero denominator and finite coefficients",
            ));
        }
    }
    let mut m: Vec<Vec<Rational>> = net.entries().to_vec();
    for (i, t) in terminations.iter().enumerate() {
        m[i][i] = &m[i][i] + t;
    }
    let d = det(&m);
    if d.num.is_zero() {
        return Err(LarError::infeasible(
            "terminations",
            "det(Z + Z_t) ≡ 0: the coupled system is singular",
        ));
    }
    // Zeros of det that are not cancelled by its poles = poles of 1/det.
    let poles = reduced_poles(&d.recip());
    let max_real_part = poles.iter().map(|p| p.re).fold(f64::NEG_INFINITY, f64::max);
    Ok(ClosedLoop {
        stable: poles.iter().all(|p| p.re < 0.0),
        poles,
        max_real_part,
    })
}
