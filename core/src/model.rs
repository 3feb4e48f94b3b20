//! The domain's mass-spring-damper triple, [`Msd`]: one axis of an arm impedance (the
//! therapist's, identified in TIL), of a desired impedance (derived, prescribed and replayed in
//! TOOL) or of a simulated person. Every M/B/K in the workspace is this type or a matrix of it
//! ([`crate::control::Impedance`]).
//!
//! Owns: the triple, its JSON vocabulary `{"m","b","k"}` and the checks that need nothing
//! else. Must not touch: the prescription bounds (`crate::safety::validate`), I/O.

use serde::{Deserialize, Serialize};

use crate::error::{Result, non_negative, positive};
use crate::poly::Rational;

/// A mass-spring-damper impedance `Z(s) = m·s + b + k/s` (3.9), (3.24), velocity → force,
/// along one Cartesian axis: mass (kg), damping (N·s/m), stiffness (N/m). JSON `{"m","b","k"}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Msd {
    #[serde(rename = "m")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0.0))]
    pub m_kg: f64,
    #[serde(rename = "b")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0.0))]
    pub b_n_s_m: f64,
    #[serde(rename = "k")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0.0))]
    pub k_n_m: f64,
}

impl Msd {
    /// Plain data (no checks); see [`Msd::arm`] and [`Msd::validate`].
    pub const fn new(m_kg: f64, b_n_s_m: f64, k_n_m: f64) -> Self {
        Self {
            m_kg,
            b_n_s_m,
            k_n_m,
        }
    }

    /// A passive arm: m > 0, b ≥ 0, k ≥ 0, all finite. Errors name `arm.m_kg`, `arm.b_n_s_m`,
    /// `arm.k_n_m`.
    pub fn arm(m_kg: f64, b_n_s_m: f64, k_n_m: f64) -> Result<Self> {
        Ok(Self {
            m_kg: positive("arm.m_kg", m_kg)?,
            b_n_s_m: non_negative("arm.b_n_s_m", b_n_s_m)?,
            k_n_m: non_negative("arm.k_n_m", k_n_m)?,
        })
    }

    /// The averaged therapist arm of Table 3.1 (M=1.92 kg, B=55.54 N·s/m, K=1454.52 N/m).
    pub const fn table_3_1_average() -> Self {
        Self::new(1.92, 55.54, 1454.52)
    }

    /// The reduced desired impedance of (3.29): M_d = 3.89 kg, B_d = 160.14 N·s/m,
    /// K_d = 3467.36 N/m.
    pub const THESIS_DESIRED: Self = Self::new(3.89, 160.14, 3467.36);

    /// Every parameter finite and non-negative (a passive arm), naming `{prefix}.m` etc.
    pub fn validate(&self, prefix: &str) -> Result<()> {
        non_negative(&format!("{prefix}.m"), self.m_kg)?;
        non_negative(&format!("{prefix}.b"), self.b_n_s_m)?;
        non_negative(&format!("{prefix}.k"), self.k_n_m)?;
        Ok(())
    }

    /// Damping ratio `ζ = b / (2 √(k m))` (4.49); `+∞` for k·m ≤ 0 (no oscillation possible).
    pub fn damping_ratio(&self) -> f64 {
        let km = self.k_n_m * self.m_kg;
        if km > 0.0 {
            self.b_n_s_m / (2.0 * km.sqrt())
        } else {
            f64::INFINITY
        }
    }

    /// `[m, b, k]`.
    pub const fn to_array(&self) -> [f64; 3] {
        [self.m_kg, self.b_n_s_m, self.k_n_m]
    }

    /// From `[m, b, k]`.
    pub const fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// `m·s + b + k/s` as a rational function (denominator `s`).
    pub fn impedance(&self) -> Rational {
        Rational::msd_impedance(self.m_kg, self.b_n_s_m, self.k_n_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_vocabulary_and_checks() {
        let z: Msd =
            serde_json::from_str(r#"{"m": 3.89, "b": 160.14, "k": 3467.36}"#).expect("m,b,k");
        assert_eq!(z, Msd::THESIS_DESIRED);
        assert_eq!(
            serde_json::to_string(&Msd::new(1.0, 2.0, 3.0)).expect("json"),
            r#"{"m":1.0,"b":2.0,"k":3.0}"#
        );
        assert!(serde_json::from_str::<Msd>(r#"{"m":1,"b":2,"k":3,"x":4}"#).is_err());
        assert!((z.damping_ratio() - 160.14 / (2.0 * (3467.36f64 * 3.89).sqrt())).abs() < 1e-12);
        assert_eq!(Msd::new(1.0, 1.0, 0.0).damping_ratio(), f64::INFINITY);
        assert_eq!(
            Msd::arm(0.0, 1.0, 1.0).expect_err("m = 0").field(),
            Some("arm.m_kg")
        );
        assert_eq!(
            Msd::new(1.0, -1.0, 1.0)
                .validate("therapist")
                .expect_err("b < 0")
                .field(),
            Some("therapist.b")
        );
    }
}
