//! Central-difference derivative with `numpy.gradient` semantics (thesis 3.3: "velocity and
//! acceleration by central differencing").

use super::check_finite_samples;
use crate::{LarError, Result};

/// Derivative of uniformly sampled `x` (sample period `dt_s`), exactly `numpy.gradient(x, dt_s)`
/// with `edge_order=1`: `(x[i+1] - x[i-1]) / (2 dt)` inside, first-order one-sided differences
/// `(x[1] - x[0]) / dt` and `(x[n-1] - x[n-2]) / dt` at the two ends.
///
/// Total, so that it can be chained without error plumbing: for fewer than two samples (where
/// numpy raises) it returns zeros of the same length (no slope information). It does not check
/// `dt_s` or the samples; use [`gradient_checked`] on untrusted input.
pub fn gradient(x: &[f64], dt_s: f64) -> Vec<f64> {
    let mut out = vec![0.0; x.len()];
    gradient_into(x, dt_s, &mut out);
    out
}

/// [`gradient`] into a caller-provided buffer (no allocation). `out` must have `x.len()`
/// elements; extra elements are left untouched, missing ones are not written.
pub fn gradient_into(x: &[f64], dt_s: f64, out: &mut [f64]) {
    let n = x.len().min(out.len());
    if n < 2 {
        out[..n].fill(0.0);
        return;
    }
    let inv_dt = 1.0 / dt_s;
    let inv_2dt = 0.5 / dt_s;
    out[0] = (x[1] - x[0]) * inv_dt;
    for i in 1..n - 1 {
        out[i] = (x[i + 1] - x[i - 1]) * inv_2dt;
    }
    out[n - 1] = (x[n - 1] - x[n - 2]) * inv_dt;
}

/// [`gradient`] with validation: `dt_s` finite and > 0, at least two samples, all finite.
pub fn gradient_checked(x: &[f64], dt_s: f64) -> Result<Vec<f64>> {
    crate::error::positive("dt_s", dt_s)?;
    if x.len() < 2 {
        return Err(LarError::invalid(
            "x",
            format!("needs at least 2 samples for a derivative, got {}", x.len()),
        ));
    }
    check_finite_samples("x", x)?;
    Ok(gradient(x, dt_s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_quadratics_inside_and_first_order_at_edges() {
        let dt_s = 0.001;
        let f = |t: f64| 3.0 - 2.0 * t + 40.0 * t * t;
        let x: Vec<f64> = (0..50).map(|i| f(i as f64 * dt_s)).collect();
        let g = gradient(&x, dt_s);
        for i in 1..49 {
            let t = i as f64 * dt_s;
            let exact = -2.0 + 80.0 * t;
            assert!((g[i] - exact).abs() < 1e-9, "i={i}: {} vs {exact}", g[i]);
        }
        // One-sided: slope of the chord, i.e. the derivative at the midpoint.
        assert!((g[0] - (-2.0 + 80.0 * 0.5 * dt_s)).abs() < 1e-9);
        let t_mid = 48.5 * dt_s;
        assert!((g[49] - (-2.0 + 80.0 * t_mid)).abs() < 1e-9);
    }

    #[test]
    fn short_inputs() {
        assert!(gradient(&[], 0.1).is_empty());
        assert_eq!(gradient(&[5.0], 0.1), vec![0.0]);
        let g = gradient(&[1.0, 3.0], 0.5);
        assert_eq!(g, vec![4.0, 4.0]);
    }

    #[test]
    fn checked_rejects_bad_input_naming_the_field() {
        let e = gradient_checked(&[1.0, 2.0], 0.0).expect_err("dt 0");
        assert_eq!(e.field(), Some("dt_s"));
        let e = gradient_checked(&[1.0], 0.1).expect_err("one sample");
        assert_eq!(e.field(), Some("x"));
        let e = gradient_checked(&[1.0, f64::NAN], 0.1).expect_err("nan");
        assert_eq!(e.field(), Some("x"));
        assert!(gradient_checked(&[1.0, 2.0, 4.0], 0.1).is_ok());
    }
}
