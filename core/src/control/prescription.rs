//! The prescription: the desired impedance a home robot replays in TOOL, one type for the
//! agent (CLI, link, loop), the server (REST, identification job) and the tests — one [`Msd`]
//! per task axis (the diagonal form the reduction produces, section 4.4.2), 1 to
//! [`MAX_AXES`] axes. It is plain data until [`Prescription::validate`] has passed — with the
//! one rule set of [`crate::safety::validate`] and [`ImpedanceBounds`] — which both the server
//! (before it stores or approves one) and the agent (before its loop may use one) run. The loop
//! takes it as the matrix form [`Impedance<N>`] of its task ([`Prescription::impedance`]).
//!
//! `Copy` and fixed-size, so it crosses into the real-time loop without allocating.
//!
//! Owns: the type, its parsing from the CLI forms, its validation entry point. Must not touch:
//! the rules themselves (`crate::safety::validate`), I/O.

use super::impedance::Impedance;
use crate::error::{LarError, Result};
use crate::model::Msd;
use crate::safety::validate::{ImpedanceBounds, validate_impedance};

/// The most task axes a prescription has (peg-in-hole's X and Y).
pub const MAX_AXES: usize = 2;

/// A diagonal desired impedance for the TOOL phase, one [`Msd`] per task axis (1-DOF
/// screwdriving: Y; 2-DOF peg-in-hole: X and Y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prescription {
    axes: [Msd; MAX_AXES],
    n_axes: usize,
}

impl Prescription {
    /// From one [`Msd`] per axis. Not validated; errors name `axes` for 0 or more than
    /// [`MAX_AXES`] axes.
    pub fn new(axes: &[Msd]) -> Result<Self> {
        if axes.is_empty() || axes.len() > MAX_AXES {
            return Err(LarError::invalid(
                "axes",
                format!("expected 1 to {MAX_AXES} axes, got {}", axes.len()),
            ));
        }
        let mut out = [Msd::new(0.0, 0.0, 0.0); MAX_AXES];
        out[..axes.len()].copy_from_slice(axes);
        Ok(Self {
            axes: out,
            n_axes: axes.len(),
        })
    }

    /// A diagonal prescription from per-axis `[m, b, k]`. Not validated.
    pub fn from_axes(axes: &[[f64; 3]]) -> Result<Self> {
        let v: Vec<Msd> = axes.iter().map(|a| Msd::from_array(*a)).collect();
        Self::new(&v)
    }

    pub fn n_dof(&self) -> usize {
        self.n_axes
    }

    /// One [`Msd`] per axis.
    pub fn axes(&self) -> &[Msd] {
        &self.axes[..self.n_axes]
    }

    /// The matrix form for an `N`-axis loop; errors name `prescription` when the axis count
    /// is not `N`.
    pub fn impedance<const N: usize>(&self) -> Result<Impedance<N>> {
        if self.n_axes != N {
            return Err(LarError::invalid(
                "prescription",
                format!("is {}-DOF but the robot runs {N}-DOF", self.n_axes),
            ));
        }
        Ok(Impedance::diagonal(std::array::from_fn(|i| self.axes[i])))
    }

    /// Validate (again): finite, the bounds of (4.59), passive (Theorem 1), ζ ≥
    /// `bounds.zeta_min` per axis. Errors name `impedance.<field>` (`impedance.<field>[i][i]`
    /// in 2-DOF) and the limit.
    pub fn validate(&self, bounds: &ImpedanceBounds) -> Result<()> {
        match self.n_axes {
            1 => validate_impedance(&self.impedance::<1>()?, bounds),
            _ => validate_impedance(&self.impedance::<2>()?, bounds),
        }
    }

    /// The smallest damping ratio over the axes (4.49).
    pub fn zeta_min(&self) -> f64 {
        self.axes()
            .iter()
            .map(Msd::damping_ratio)
            .fold(f64::INFINITY, f64::min)
    }

    /// Parse `M,B,K` (1-DOF) or `Mx,Bx,Kx,My,By,Ky` (diagonal 2-DOF). Not validated.
    pub fn parse_triplets(text: &str) -> Result<Self> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| LarError::invalid("impedance", format!("not a number list: {e}")))?;
        if v.is_empty() || !v.len().is_multiple_of(3) || v.len() > 3 * MAX_AXES {
            return Err(LarError::invalid(
                "impedance",
                format!(
                    "expected M,B,K or Mx,Bx,Kx,My,By,Ky, got {} values",
                    v.len()
                ),
            ));
        }
        let axes: Vec<[f64; 3]> = v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        Self::from_axes(&axes)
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
        assert_eq!(a.impedance::<1>().expect("1-DOF"), Impedance::THESIS);
        let two = Prescription::parse_json(
            r#"{"desired": {"x": {"m": 10.35, "b": 226, "k": 3419}, "y": {"m": 2.98, "b": 49.05, "k": 386}}}"#,
        )
        .expect("2-DOF");
        assert_eq!(two.n_dof(), 2);
        assert_eq!(two.axes()[1], Msd::new(2.98, 49.05, 386.0));
        assert!((two.zeta_min() - 0.6007).abs() < 1e-3);
        assert_eq!(
            two.impedance::<1>().expect_err("2 axes").field(),
            Some("prescription")
        );
        assert_eq!(
            Prescription::parse_triplets("10.35,226,3419,2.98,49.05,386").expect("six"),
            two
        );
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
        let e = Prescription::parse_triplets("1,2,3,4,5,6,7,8,9").expect_err("three axes");
        assert_eq!(e.field(), Some("impedance"));
        let e = Prescription::parse_json("{\"desired\": {\"m\": 1}}").expect_err("no b, k");
        assert_eq!(e.field(), Some("desired.b"));
        let e = Prescription::parse_json("{").expect_err("not JSON");
        assert_eq!(e.field(), Some("prescription"));
        assert!(Prescription::from_axes(&[]).is_err());
    }
}
