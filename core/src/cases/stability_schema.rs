//! The JSON Schema of a `lar stability` case for the server's OpenAPI document (feature
//! `openapi`): serde/utoipa types that mirror the format [`super::stability`] parses (its module
//! docs). The parser itself reads the case by hand so that every refusal names its JSON path;
//! these types only describe it, and a test deserialises every bundled example
//! (`examples/stability/*.json`) and the parser's own documented forms into them, so the two
//! cannot drift apart unnoticed.

use serde::Deserialize;
use utoipa::ToSchema;

/// A `lar stability` case: a two- or three-port teleoperator network, one classified
/// termination per port, the frequency grid, and optional specific terminations whose
/// closed-loop poles are reported.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StabilityCaseBody {
    pub network: NetworkBody,
    /// One per port.
    pub terminations: Vec<TerminationBody>,
    pub omega_rad_s: Option<GridBody>,
    /// One impedance per port (adds `closed_loop` to the report).
    pub closed_loop_terminations: Option<Vec<RationalBody>>,
}

/// The teleoperator network, by `kind`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum NetworkBody {
    /// Position-error-based bilateral teleoperator (thesis 5.4.1).
    BilateralPeb {
        master: MassDamperBody,
        slave: MassDamperBody,
        gains: BilateralGainsBody,
    },
    /// Position-error-based trilateral teleoperator (thesis 5.4.2), dominance `alpha`.
    TrilateralPeb {
        masses: [f64; 3],
        dampings: Option<[f64; 3]>,
        alpha: f64,
        gains: TrilateralGainsBody,
    },
    /// A network given by its impedance matrix, one rational function per entry.
    ImpedanceMatrix { z: Vec<Vec<RationalBody>> },
    /// Chapter 3's DFR teleoperator; every field defaults to Table 3.2.
    #[serde(rename = "dfr-1dof")]
    Dfr1Dof {
        mm: Option<f64>,
        ms: Option<f64>,
        bs: Option<f64>,
        lm_m: Option<f64>,
        ls_m: Option<f64>,
        kf: Option<f64>,
        kv: Option<f64>,
        kp: Option<f64>,
    },
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MassDamperBody {
    pub m: f64,
    pub b: f64,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BilateralGainsBody {
    pub kvm: f64,
    pub kpm: f64,
    pub kvs: f64,
    pub kps: f64,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrilateralGainsBody {
    pub kvm1: f64,
    pub kpm1: f64,
    pub kvm2: f64,
    pub kpm2: f64,
    pub kvs: f64,
    pub kps: f64,
}

/// A rational function by its descending coefficients.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RationalBody {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

/// The frequency grid (default 10⁻³ … 10⁴ rad/s, 2000 points).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GridBody {
    pub min: f64,
    pub max: f64,
    pub points: u32,
}

/// One port's termination: a passivity class with its excess/shortage (`value`; ρ for DNP), a
/// transfer function classified on the grid, or a recorded force/velocity pair classified by
/// Definition 1. Class names are case-insensitive.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(tag = "kind", deny_unknown_fields)]
pub enum TerminationBody {
    #[serde(rename = "passive", alias = "PASSIVE")]
    Passive { value: Option<f64> },
    #[serde(rename = "ISP", alias = "isp")]
    Isp { value: f64 },
    #[serde(rename = "OSP", alias = "osp")]
    Osp { value: f64 },
    #[serde(rename = "INP", alias = "inp")]
    Inp { value: f64 },
    #[serde(rename = "ONP", alias = "onp")]
    Onp { value: f64 },
    #[serde(rename = "DNP", alias = "dnp")]
    Dnp { value: f64 },
    #[serde(rename = "transfer-function")]
    TransferFunction {
        num: Vec<f64>,
        den: Vec<f64>,
        side: Option<SideBody>,
    },
    #[serde(rename = "record")]
    Record {
        force_n: Vec<f64>,
        velocity_m_s: Vec<f64>,
        dt_s: f64,
        initial_energy_j: Option<f64>,
        settle_s: Option<f64>,
        side: Option<SideBody>,
    },
}

/// Which side of a port a classified termination's index is taken on.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SideBody {
    Input,
    Output,
    Disc,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_cases_and_the_documented_forms_fit_the_schema_types() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/stability");
        let mut n = 0;
        for e in std::fs::read_dir(dir).expect("examples/stability") {
            let path = e.expect("entry").path();
            let text = std::fs::read_to_string(&path).expect("read");
            let body: Result<StabilityCaseBody, _> = serde_json::from_str(&text);
            assert!(body.is_ok(), "{}: {body:?}", path.display());
            assert!(
                super::super::stability::evaluate(&text).is_ok(),
                "{}",
                path.display()
            );
            n += 1;
        }
        assert!(n >= 3);
        let forms = [
            r#"{"network": {"kind": "dfr-1dof"}, "terminations": [{"kind": "passive"}, {"kind": "passive"}]}"#,
            r#"{"network": {"kind": "impedance-matrix", "z": [[{"num": [1, 0], "den": [1]}, {"num": [1], "den": [1]}], [{"num": [-1], "den": [1]}, {"num": [1, 1], "den": [1]}]]},
                "terminations": [{"kind": "transfer-function", "num": [1], "den": [1], "side": "input"},
                                 {"kind": "record", "force_n": [0, 1, 0], "velocity_m_s": [0, 1, 0], "dt_s": 0.001}],
                "closed_loop_terminations": [{"num": [1], "den": [1]}, {"num": [1], "den": [1]}]}"#,
        ];
        for f in forms {
            let body: Result<StabilityCaseBody, _> = serde_json::from_str(f);
            assert!(body.is_ok(), "{f}: {body:?}");
            assert!(
                super::super::stability::StabilityCase::parse(f).is_ok(),
                "{f}"
            );
        }
        // What the schema refuses, the parser refuses too.
        let bad = r#"{"network": {"kind": "bilateral-peb"}, "terminations": []}"#;
        assert!(serde_json::from_str::<StabilityCaseBody>(bad).is_err());
        assert!(super::super::stability::evaluate(bad).is_err());
    }
}
