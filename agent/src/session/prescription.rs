//! Prescriptions the agent accepts and validates again before any use: `--impedance M,B,K`
//! (1-DOF, or `Mx,Bx,Kx,My,By,Ky` for a diagonal 2-DOF) or a JSON file — the output of
//! `lar desired-impedance` (`{"desired": {"m","b","k"}}` or `{"desired": {"x": {…}, "y": {…}}}`)
//! or a bare `{"m","b","k"}`.
//!
//! Validation is [`validate_impedance1`] / [`validate_impedance2`] with
//! [`ImpedanceBounds::THESIS`] (finite, within (4.59), passive by Theorem 1, ζ ≥ 0.6); errors
//! name the field. This runs off the 1 kHz loop (it may allocate its error message).

use lar_core::LarError;
use lar_core::control::{Impedance1, Impedance2};
use lar_core::safety::{ImpedanceBounds, validate_impedance1, validate_impedance2};
use serde_json::Value;

/// A validated prescription for the TOOL phase.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prescription {
    One(Impedance1),
    Two(Impedance2),
}

impl Prescription {
    pub fn n_dof(&self) -> usize {
        match self {
            Self::One(_) => 1,
            Self::Two(_) => 2,
        }
    }

    /// Validate (again): finite, bounds (4.59), Theorem 1, ζ ≥ `bounds.zeta_min`.
    pub fn validate(&self, bounds: &ImpedanceBounds) -> Result<(), LarError> {
        match self {
            Self::One(z) => validate_impedance1(z, bounds),
            Self::Two(z) => validate_impedance2(z, bounds),
        }
    }

    /// Parse `M,B,K` (1-DOF) or `Mx,Bx,Kx,My,By,Ky` (diagonal 2-DOF). Not validated.
    pub fn parse_triplets(text: &str) -> Result<Self, LarError> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| LarError::invalid("impedance", format!("not a number list: {e}")))?;
        match v.len() {
            3 => Ok(Self::One(Impedance1 {
                mass_kg: v[0],
                damping_n_s_m: v[1],
                stiffness_n_m: v[2],
            })),
            6 => Ok(Self::Two(Impedance2::diagonal(
                [v[0], v[3]],
                [v[1], v[4]],
                [v[2], v[5]],
            ))),
            n => Err(LarError::invalid(
                "impedance",
                format!("expected M,B,K or Mx,Bx,Kx,My,By,Ky, got {n} values"),
            )),
        }
    }

    /// Parse a prescription JSON (see the module docs). Not validated.
    pub fn parse_json(text: &str) -> Result<Self, LarError> {
        let v: Value = serde_json::from_str(text)
            .map_err(|e| LarError::invalid("prescription", format!("not JSON: {e}")))?;
        let d = v.get("desired").unwrap_or(&v);
        let triple = |o: &Value, at: &str| -> Result<[f64; 3], LarError> {
            let mut out = [0.0; 3];
            for (i, k) in ["m", "b", "k"].iter().enumerate() {
                out[i] = o.get(*k).and_then(Value::as_f64).ok_or_else(|| {
                    LarError::invalid(format!("{at}.{k}"), "missing or not a number")
                })?;
            }
            Ok(out)
        };
        if let (Some(x), Some(y)) = (d.get("x"), d.get("y")) {
            let x = triple(x, "desired.x")?;
            let y = triple(y, "desired.y")?;
            return Ok(Self::Two(Impedance2::diagonal(
                [x[0], y[0]],
                [x[1], y[1]],
                [x[2], y[2]],
            )));
        }
        let [m, b, k] = triple(d, "desired")?;
        Ok(Self::One(Impedance1 {
            mass_kg: m,
            damping_n_s_m: b,
            stiffness_n_m: k,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_validates() {
        let p = Prescription::parse_triplets("3.89,160.14,3467.36").expect("parses");
        p.validate(&ImpedanceBounds::THESIS)
            .expect("thesis impedance is valid");
        let low_zeta = Prescription::parse_triplets("3.89,50,3467.36").expect("parses");
        let e = low_zeta
            .validate(&ImpedanceBounds::THESIS)
            .expect_err("ζ < 0.6");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m"));
        let j = r#"{"dof":2,"desired":{"x":{"m":9.77,"b":180.56,"k":2316.2},"y":{"m":1.23,"b":60.82,"k":360.2}}}"#;
        assert_eq!(Prescription::parse_json(j).expect("parses").n_dof(), 2);
        let e = Prescription::parse_json(r#"{"desired":{"m":1,"k":2}}"#).expect_err("no b");
        assert_eq!(e.field(), Some("desired.b"));
    }
}
