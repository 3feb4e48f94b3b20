//! Termination classes (Definitions 1–3, Lemmas 5.1–5.3) and their series-shunt decomposition
//! (Fig. 5.2, section 5.3.1).
//!
//! A termination impedance `Z_a` of known class is written as a passive but otherwise arbitrary
//! `Z_p` in parallel with a real `Z_1`, the pair in series with a real `Z_2`:
//! `Z_a = Z_2 + (Z_p ‖ Z_1)`. We store the shunt as a conductance `g = 1/Z_1` so that "no shunt"
//! is `g = 0` rather than `Z_1 = ∞`.

use crate::error::{LarError, Result};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// The class of a one-port termination impedance, with its excess (EOP) or shortage (SOP) of
/// passivity. All values are in impedance units (N·s/m, or N·m·s/rad in joint space), except
/// the OSP/ONP values, which are in admittance units (their reciprocal is an impedance).
/// Deserialised values are unchecked: call [`Termination::validated`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "value")]
pub enum Termination {
    /// Lemma 5.1: `Re Z(jω) ≥ 0`.
    #[serde(rename = "passive")]
    Passive,
    /// Lemma 5.2: input strictly passive with EOP δ, `Re Z(jω) ≥ δ`.
    #[serde(rename = "ISP")]
    Isp(f64),
    /// Lemma 5.3: output strictly passive with EOP ε, `Re Z(jω) ≥ ε|Z(jω)|²` (the disc of centre
    /// and radius 1/2ε; the thesis prints `|G|` for `|G|²`).
    #[serde(rename = "OSP")]
    Osp(f64),
    /// Definition 2: input non-passive with SOP η, `Re Z(jω) ≥ −η`.
    #[serde(rename = "INP")]
    Inp(f64),
    /// Definition 2: output non-passive with SOP μ, `Re Z(jω) ≥ −μ|Z(jω)|²` (outside the disc of
    /// centre −1/2μ and radius 1/2μ).
    #[serde(rename = "ONP")]
    Onp(f64),
    /// Definition 3: disc-like non-passive with SOP ρ, `|Z(jω)| ≤ 1/2ρ`.
    #[serde(rename = "DNP")]
    Dnp(f64),
}

/// The real series element `Z_2` and shunt conductance `g = 1/Z_1` of Fig. 5.2.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeriesShunt {
    /// `Z_2`, added to the port's driving-point impedance `Z_ii`.
    pub series: f64,
    /// `1/Z_1`, added to the port's driving-point admittance `Y_ii` (0: no shunt).
    pub shunt_conductance: f64,
}

impl Termination {
    /// Validate the class parameter (`field` names it in errors): finite, and strictly positive
    /// for OSP, ONP and DNP (whose decomposition divides by it), non-negative otherwise.
    pub fn validated(self, field: &str) -> Result<Self> {
        match self {
            Self::Passive => Ok(self),
            Self::Isp(v) | Self::Inp(v) => crate::error::non_negative(field, v).map(|_| self),
            Self::Osp(v) | Self::Onp(v) | Self::Dnp(v) => {
                crate::error::positive(field, v).map(|_| self)
            }
        }
    }

    /// Parse the CLI / JSON spelling (`"passive"`, `"ISP"`, …, case-insensitive).
    pub fn from_kind(kind: &str, value: Option<f64>, field: &str) -> Result<Self> {
        let need = || {
            value.ok_or_else(|| {
                LarError::invalid(
                    format!("{field}.value"),
                    format!("required for a {kind} termination"),
                )
            })
        };
        let t = match kind.to_ascii_uppercase().as_str() {
            "PASSIVE" => Self::Passive,
            "ISP" => Self::Isp(need()?),
            "OSP" => Self::Osp(need()?),
            "INP" => Self::Inp(need()?),
            "ONP" => Self::Onp(need()?),
            "DNP" => Self::Dnp(need()?),
            other => {
                return Err(LarError::invalid(
                    format!("{field}.kind"),
                    format!(
                        "unknown termination class `{other}` (passive, ISP, OSP, INP, ONP, DNP)"
                    ),
                ));
            }
        };
        t.validated(&format!("{field}.value"))
    }

    /// The series-shunt decomposition of section 5.3.1.
    ///
    /// - ISP δ / INP η (5.3.1.1): `Z_1 = ∞`, `Z_2 = δ` or `−η`.
    /// - OSP ε (5.3.1.2, (5.12)): `Z_1 = 1/ε`, `Z_2 = 0`.
    /// - DNP ρ (5.3.1.3): `Z_1 = 1/ρ`, `Z_2 = −1/2ρ`.
    /// - ONP μ: `Z_1 = −1/μ`, `Z_2 = 0`. **Deviation:** 5.3.1.4 prints `Z_1 = 1/μ, Z_2 = −1/μ`,
    ///   which maps the right half-plane onto the *interior* of the disc of centre −1/2μ, a set
    ///   that does not even contain the passive impedances; the ONP region of Definition 2 (the
    ///   exterior of that disc) is the image of the RHP under a negative shunt conductance −μ,
    ///   the output-side counterpart of INP's negative series resistance.
    pub fn series_shunt(&self) -> SeriesShunt {
        let (series, shunt_conductance) = match *self {
            Self::Passive => (0.0, 0.0),
            Self::Isp(d) => (d, 0.0),
            Self::Inp(e) => (-e, 0.0),
            Self::Osp(e) => (0.0, e),
            Self::Onp(m) => (0.0, -m),
            Self::Dnp(r) => (-0.5 / r, r),
        };
        SeriesShunt {
            series,
            shunt_conductance,
        }
    }

    /// `Z_a = Z_2 + (Z_p ‖ Z_1)` for a given passive `Z_p` (the map of Fig. 5.2 / (5.12)).
    pub fn from_passive(&self, z_p: Complex64) -> Complex64 {
        let d = self.series_shunt();
        d.series + z_p / (1.0 + d.shunt_conductance * z_p)
    }

    /// Whether `z` lies in the class's Nyquist region (Fig. 5.1), with relative tolerance `tol`.
    pub fn contains(&self, z: Complex64, tol: f64) -> bool {
        let slack = tol * (1.0 + z.norm_sqr());
        match *self {
            Self::Passive => z.re >= -slack,
            Self::Isp(d) => z.re - d >= -slack,
            Self::Inp(e) => z.re + e >= -slack,
            Self::Osp(e) => z.re - e * z.norm_sqr() >= -slack,
            Self::Onp(m) => z.re + m * z.norm_sqr() >= -slack,
            Self::Dnp(r) => 0.5 / r - z.norm() >= -slack,
        }
    }

    /// The class's short name as the CLI spells it.
    pub fn label(&self) -> &'static str {
        match self {
            Self::Passive => "passive",
            Self::Isp(_) => "ISP",
            Self::Osp(_) => "OSP",
            Self::Inp(_) => "INP",
            Self::Onp(_) => "ONP",
            Self::Dnp(_) => "DNP",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The decomposition maps the boundary and interior of the RHP onto the boundary and
    /// interior of each class's region (Fig. 5.3): sample passive `Z_p` and check membership;
    /// sample the imaginary axis and check the image is on the region's boundary.
    #[test]
    fn decomposition_maps_rhp_onto_each_region() {
        let classes = [
            Termination::Passive,
            Termination::Isp(0.3),
            Termination::Inp(0.3),
            Termination::Osp(2.0),
            Termination::Onp(2.0),
            Termination::Dnp(0.4),
        ];
        for t in classes {
            for re in [0.0, 0.01, 0.5, 3.0, 100.0] {
                for im in [-50.0, -1.0, -0.1, 0.0, 0.2, 2.0, 40.0] {
                    let zp = Complex64::new(re, im);
                    if (1.0 + t.series_shunt().shunt_conductance * zp).norm() < 1e-9 {
                        continue; // Z_a = ∞ (ONP's negative shunt resonates with Z_p).
                    }
                    let z = t.from_passive(zp);
                    assert!(t.contains(z, 1e-9), "{t:?}: image {z} of {re}+{im}j");
                }
            }
            // Boundary of the RHP ↦ boundary of the region: just outside is excluded.
            for im in [-3.0, -0.5, 0.7, 5.0] {
                let z = t.from_passive(Complex64::new(-1e-3, im));
                assert!(!t.contains(z, 1e-12), "{t:?}: LHP point {im} mapped inside");
            }
        }
        // The printed ONP decomposition (Z_1 = 1/μ, Z_2 = −1/μ) maps a passive 1 Ω into the disc
        // of centre −1/2μ, i.e. outside the ONP region: why we use a negative shunt instead.
        let mu = 2.0;
        let printed = -1.0 / mu + 1.0 / (1.0 + mu * 1.0);
        assert!(!Termination::Onp(mu).contains(Complex64::new(printed, 0.0), 1e-12));
    }

    #[test]
    fn parse_and_validate() {
        assert_eq!(
            Termination::from_kind("inp", Some(0.01), "t[0]").expect("valid"),
            Termination::Inp(0.01)
        );
        let e = Termination::from_kind("OSP", Some(0.0), "t[1]").expect_err("zero EOP");
        assert_eq!(e.field(), Some("t[1].value"));
        let e = Termination::from_kind("XYZ", None, "t[2]").expect_err("unknown");
        assert_eq!(e.field(), Some("t[2].kind"));
        let e = Termination::from_kind("DNP", None, "t[3]").expect_err("missing");
        assert_eq!(e.field(), Some("t[3].value"));
    }
}
