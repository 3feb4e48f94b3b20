//! The prescription: the desired impedance a home robot replays in TOOL, one type for the
//! agent (CLI, link, loop), the server (REST, identification job) and the tests. It is plain
//! data until [`Prescription::validate`] has passed — with the one rule set of
//! [`crate::safety::validate`] and [`ImpedanceBounds`] — which both the server (before it
//! stores or approves one) and the agent (before its loop may use one) run.
//!
//! Owns: the type, its parsing from the CLI forms, its validation entry point. Must not touch:
//! the rules themselves (`crate::safety::validate`), I/O.

use super::impedance::{Impedance1, Impedance2};
use crate::error::{LarError, Result};
use crate::safety::validate::{ImpedanceBounds, validate_impedance1, validate_impedance2};

/// A desired impedance for the TOOL phase: 1-DOF (screwdriving, the Y axis) or 2-DOF
/// (peg-in-hole, X and Y).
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

    /// Validate (again): finite, the bounds of (4.59), passive (Theorem 1 in 2-DOF),
    /// ζ ≥ `bounds.zeta_min` per axis. Errors name `impedance.<field>` and the limit.
    pub fn validate(&self, bounds: &ImpedanceBounds) -> Result<()> {
        match self {
            Self::One(z) => validate_impedance1(z, bounds),
            Self::Two(z) => validate_impedance2(z, bounds),
        }
    }

    /// A diagonal prescription from per-axis `[m, b, k]` (1 axis: 1-DOF, 2: X and Y). Not
    /// validated; errors name `axes` for any other count.
    pub fn from_axes(axes: &[[f64; 3]]) -> Result<Self> {
        match axes {
            [[m, b, k]] => Ok(Self::One(Impedance1 {
                mass_kg: *m,
                damping_n_s_m: *b,
                stiffness_n_m: *k,
            })),
            [x, y] => Ok(Self::Two(Impedance2::diagonal(
                [x[0], y[0]],
                [x[1], y[1]],
                [x[2], y[2]],
            ))),
            other => Err(LarError::invalid(
                "axes",
                format!("expected 1 or 2 axes, got {}", other.len()),
            )),
        }
    }

    /// The diagonal `[m, b, k]` per axis (1 or 2 entries).
    pub fn axes(&self) -> Vec<[f64; 3]> {
        match self {
            Self::One(z) => vec![[z.mass_kg, z.damping_n_s_m, z.stiffness_n_m]],
            Self::Two(z) => (0..2)
                .map(|i| {
                    [
                        z.mass_kg[i][i],
                        z.damping_n_s_m[i][i],
                        z.stiffness_n_m[i][i],
                    ]
                })
                .collect(),
        }
    }

    /// The smallest damping ratio over the axes (4.49).
    pub fn zeta_min(&self) -> f64 {
        match self {
            Self::One(z) => z.damping_ratio(),
            Self::Two(z) => {
                let r = z.damping_ratio();
                r[0].min(r[1])
            }
        }
    }

    /// Parse `M,B,K` (1-DOF) or `Mx,Bx,Kx,My,By,Ky` (diagonal 2-DOF). Not validated.
    pub fn parse_triplets(text: &str) -> Result<Self> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| LarError::invalid("impedance", format!("not a number list: {e}")))?;
        match v.len() {
            3 => Self::from_axes(&[[v[0], v[1], v[2]]]),
            6 => Self::from_axes(&[[v[0], v[1], v[2]], [v[3], v[4], v[5]]]),
            n => Err(LarError::invalid(
                "impedance",
                format!("expected M,B,K or Mx,Bx,Kx,My,By,Ky, got {n} values"),
            )),
        }
    }

    /// Parse a prescription JSON: the output of `lar desired-impedance`
    /// (`{"desired": {"m","b","k"}}` or `{"desired": {"x": {…}, "y": {…}}}`) or the bare inner
    /// object. Not validated; errors name the field (`desired.x.b`).
    pub fn parse_json(text: &str) -> Result<Self> {
        use serde_json::Value;
        let v: Value = serde_json::from_str(text)
            .map_err(|e| LarError::invalid("prescription", format!("not JSON: {e}")))?;
        let d = v.get("desired").unwrap_or(&v);
        let triple = |o: &Value, at: &str| -> Result<[f64; 3]> {
            let mut out = [0.0; 3];
            for (i, k) in ["m", "b", "k"].iter().enumerate() {
                out[i] = o.get(*k).and_then(Value::as_f64).ok_or_else(|| {
                    LarError::invalid(format!("{at}.{k}"), "missing or not a number")
                })?;
            }
            Ok(out)
        };
        if let (Some(x), Some(y)) = (d.get("x"), d.get("y")) {
            return Self::from_axes(&[triple(x, "desired.x")?, triple(y, "desired.y")?]);
        }
        Self::from_axes(&[triple(d, "desired")?])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forms_parse_to_the_same_prescription() {
        let a = Prescription::parse_triplets("3.89,160.14,3467.36").expect("triplets");
        let b = Prescription::parse_json(r#"{"desired": {"m": 3.89, "b": 160.14, "k": 3467.36}}"#)
            .expect("wrapped");
        let c =
            Prescription::parse_json(r#"{"m": 3.89, "b": 160.14, "k": 3467.36}"#).expect("bare");
        assert_eq!(a, b);
        assert_eq!(b, c);
        a.validate(&ImpedanceBounds::THESIS)
            .expect("thesis impedance is valid");
        let two = Prescription::parse_json(
            r#"{"desired": {"x": {"m": 10.35, "b": 226, "k": 3419}, "y": {"m": 2.98, "b": 49.05, "k": 386}}}"#,
        )
        .expect("2-DOF");
        assert_eq!(two.n_dof(), 2);
        assert_eq!(two.axes()[1], [2.98, 49.05, 386.0]);
        assert!((two.zeta_min() - 0.6007).abs() < 1e-3);
    }

    #[test]
    fn the_one_rule_set_names_the_field_and_limit() {
        // Passive, ζ ≈ 1.0, but k above the (4.59) box: what the server refuses and the agent
        // would refuse alike.
        let p = Prescription::from_axes(&[[10.0, 900.0, 20_000.0]]).expect("one axis");
        let e = p.validate(&ImpedanceBounds::THESIS).expect_err("k > 10000");
        assert_eq!(e.field(), Some("impedance.stiffness_n_m"));
        assert!(e.to_string().contains("must be <= 10000"), "{e}");
        let e = Prescription::parse_triplets("1,2").expect_err("two values");
        assert_eq!(e.field(), Some("impedance"));
        let e = Prescription::parse_json("{\"desired\": {\"m\": 1}}").expect_err("no b, k");
        assert_eq!(e.field(), Some("desired.b"));
        let e = Prescription::parse_json("{").expect_err("not JSON");
        assert_eq!(e.field(), Some("prescription"));
        assert!(Prescription::from_axes(&[]).is_err());
    }
}
