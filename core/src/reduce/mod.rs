//! Reduction of the desired impedance Z_d to a passive mass-spring-damper `m·s + b + k/s`, and
//! the passivity tests the result must pass.
//!
//! Owns: the coefficient L1 fit (3.26)–(3.29) as a linear program ([`coefficients_l1`]), the
//! frequency-magnitude fit (4.58)–(4.59) with ζ ≥ ζ_min ([`magnitude_fit`] and friends),
//! Theorem 1 (4.50)–(4.57) ([`passivity_2x2`], [`is_passive_msd`]) and the damping ratio (4.49).
//! Must not: build Z_d (that is [`crate::teleop`]) or do any I/O.

pub mod l1;
pub mod magnitude;
pub mod passivity;

pub use l1::coefficients_l1;
pub use magnitude::{
    DiagonalFit, FrequencyGrid, MagnitudeFitOptions, magnitude_fit, magnitude_fit_diagonal,
    magnitude_fit_rational, magnitude_fit_samples,
};
pub use passivity::{PassivityReport, is_passive_msd, passivity_2x2};

use crate::error::finite;
use crate::{LarError, Result};
use serde::{Deserialize, Serialize};

/// A reduced desired impedance `m·s + b + k/s` (kg, N·s/m, N/m) with its damping ratio and the
/// value of the cost that produced it. Serialises as `{"m","b","k","zeta","cost"}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Desired {
    pub m: f64,
    pub b: f64,
    pub k: f64,
    /// ζ = b / (2√(k·m)) (4.49); `None` (JSON `null`) when k·m = 0 (no oscillatory mode).
    pub zeta: Option<f64>,
    /// The minimised cost: (3.29) per unit |c| for [`coefficients_l1`], (4.58) in N·s/m for the
    /// magnitude fits.
    pub cost: f64,
}

impl Desired {
    fn new(m: f64, b: f64, k: f64, cost: f64) -> Self {
        Self {
            m,
            b,
            k,
            zeta: damping_ratio(m, b, k),
            cost,
        }
    }
}

/// The damping ratio ζ = b / (2√(k·m)) of (4.49); `None` when k·m ≤ 0 or an input is not finite.
pub fn damping_ratio(m: f64, b: f64, k: f64) -> Option<f64> {
    let km = k * m;
    (km > 0.0 && km.is_finite() && b.is_finite()).then(|| b / (2.0 * km.sqrt()))
}

/// A box on the reduced parameters: m ∈ [m_min, m_max], b ∈ [b_min, b_max], k ∈ [k_min, k_max].
/// Passivity needs every lower bound ≥ 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MsdBounds {
    pub m_min: f64,
    pub m_max: f64,
    pub b_min: f64,
    pub b_max: f64,
    pub k_min: f64,
    pub k_max: f64,
}

impl MsdBounds {
    /// `[0, m_max] × [0, b_max] × [0, k_max]`.
    pub fn upper(m_max: f64, b_max: f64, k_max: f64) -> Self {
        Self {
            m_min: 0.0,
            m_max,
            b_min: 0.0,
            b_max,
            k_min: 0.0,
            k_max,
        }
    }

    /// The box of (3.29): M_d ∈ [0, 10], B_d ∈ [0, 1000], K_d ∈ [0, 10000].
    pub fn thesis_3_29() -> Self {
        Self::upper(10.0, 1000.0, 10000.0)
    }

    /// The box of (4.59): m_d ∈ (0, 50), b_d ∈ (0, 1000), k_d ∈ (0, 10000).
    pub fn thesis_4_59() -> Self {
        Self::upper(50.0, 1000.0, 10000.0)
    }

    /// `[(min, max); 3]` in the order m, b, k.
    pub fn ranges(&self) -> [(f64, f64); 3] {
        [
            (self.m_min, self.m_max),
            (self.b_min, self.b_max),
            (self.k_min, self.k_max),
        ]
    }

    /// Finite; a maximum below zero (or below its minimum) excludes every passive value →
    /// `infeasible`; a negative minimum would admit active values → `invalid`.
    pub fn validate(&self) -> Result<()> {
        for (name, (lo, hi)) in ["m", "b", "k"].iter().zip(self.ranges()) {
            let f_lo = format!("bounds.{name}_min");
            let f_hi = format!("bounds.{name}_max");
            finite(&f_lo, lo)?;
            finite(&f_hi, hi)?;
            if hi < 0.0 {
                return Err(LarError::infeasible(
                    f_hi,
                    format!("is {hi} < 0: every passive {name} is >= 0"),
                ));
            }
            if lo < 0.0 {
                return Err(LarError::invalid(
                    f_lo,
                    format!("must be >= 0 (a negative {name} is active), got {lo}"),
                ));
            }
            if hi < lo {
                return Err(LarError::infeasible(
                    f_hi,
                    format!("is {hi} < {name}_min = {lo}: the box is empty"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_ratio_of_4_49() {
        let z = damping_ratio(1.0, 2.0, 1.0).expect("km > 0");
        assert!((z - 1.0).abs() < 1e-15);
        assert_eq!(damping_ratio(0.0, 2.0, 1.0), None);
        assert_eq!(damping_ratio(1.0, 2.0, 0.0), None);
        let d = Desired::new(3.891, 160.13, 3467.4, 0.0);
        let zeta = d.zeta.expect("km > 0");
        assert!((zeta - 160.13 / (2.0 * (3467.4_f64 * 3.891).sqrt())).abs() < 1e-12);
    }

    #[test]
    fn desired_serialises_with_the_cli_field_names() {
        let d = Desired::new(1.0, 2.0, 0.0, 0.5);
        let v = serde_json::to_value(d).expect("serialisable");
        assert_eq!(
            v,
            serde_json::json!({"m": 1.0, "b": 2.0, "k": 0.0, "zeta": null, "cost": 0.5})
        );
    }

    #[test]
    fn bounds_validation_names_the_field() {
        let e = MsdBounds::upper(-1.0, 10.0, 10.0)
            .validate()
            .expect_err("m_max < 0");
        assert!(matches!(e, LarError::Infeasible { .. }));
        assert_eq!(e.field(), Some("bounds.m_max"));
        let b = MsdBounds {
            k_min: 5.0,
            k_max: 4.0,
            ..MsdBounds::thesis_3_29()
        };
        assert_eq!(
            b.validate().expect_err("empty").field(),
            Some("bounds.k_max")
        );
        let b = MsdBounds {
            b_min: -1.0,
            ..MsdBounds::thesis_3_29()
        };
        let e = b.validate().expect_err("negative min");
        assert!(matches!(e, LarError::Invalid { .. }));
        assert_eq!(e.field(), Some("bounds.b_min"));
        let b = MsdBounds {
            b_max: f64::NAN,
            ..MsdBounds::thesis_3_29()
        };
        assert_eq!(b.validate().expect_err("NaN").field(), Some("bounds.b_max"));
    }
}
