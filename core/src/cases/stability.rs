//! The case of `lar stability --input CASE.json` and `POST /api/v1/analysis/stability`: absolute stability of a teleoperator with passive, active
//! or strictly passive terminations (thesis chapter 5). Parses the case JSON into a
//! [`StabilityCase`] (or build one in Rust, e.g. [`StabilityCase::dfr_1dof_passive`]),
//! [`analyze_case`] calls [`crate::stability::analyze`] and returns the typed
//! [`StabilityReport`], whose serialisation is the JSON report; [`evaluate`] does both from text.
//!
//! Input (`?` marks optional fields):
//! ```text
//! {"network": {"kind": "bilateral-peb", "master": {"m","b"}, "slave": {"m","b"},
//!              "gains": {"kvm","kpm","kvs","kps"}}
//!           | {"kind": "trilateral-peb", "masses": [m1,m2,ms], "dampings"?: [b1,b2,bs],
//!              "alpha": α, "gains": {"kvm1","kpm1","kvm2","kpm2","kvs","kps"}}
//!           | {"kind": "impedance-matrix", "z": [[{"num": [...], "den": [...]}, ...], ...]}
//!           | {"kind": "dfr-1dof", "mm"?, "ms"?, "bs"?, "lm_m"?, "ls_m"?, "kf"?, "kv"?, "kp"?},
//!  "terminations": [{"kind": "passive"|"ISP"|"OSP"|"INP"|"ONP"|"DNP", "value": x}
//!                 | {"kind": "transfer-function", "num": [...], "den": [...], "side"?: "input"}
//!                 | {"kind": "record", "force_n": [...], "velocity_m_s": [...], "dt_s": x,
//!                    "initial_energy_j"?: 0, "settle_s"?: 0, "side"?: "input"}, ...],
//!  "omega_rad_s"?: {"min", "max", "points"},
//!  "closed_loop_terminations"?: [{"num": [...], "den": [...]}, ...]}
//! ```
//! Coefficients are descending. `dfr-1dof` fields default to Table 3.2. One termination per
//! port; `value` is the EOP/SOP (ρ for DNP); `side` is `input` (ISP/INP), `output` (OSP/ONP) or
//! `disc` (DNP); a transfer function is classified from its Nyquist locus on the grid, a record
//! by Definition 1. The grid defaults to 10⁻³ … 10⁴ rad/s, 2000 points.
//! `closed_loop_terminations` (specific impedances, one per port) adds `"closed_loop":
//! {poles, max_real_part, stable}`, the coupled system's poles.
//!
//! The report is `{llewellyn, series_shunt, series_shunt_consistent_branch, terminations,
//! closed_form, symmetrization, closed_loop, warnings}` (`null` where a part does not apply).
//! Each verdict ([`VerdictReport`]: `llewellyn`, `series_shunt`,
//! `series_shunt_consistent_branch`) has `stable, margin, worst_omega, failed_condition, conditions[]` and `"curve": {"omega_rad_s":
//! [...], "conditions": {"<name>": [...]}}`: every condition's value (impedance units) on a log
//! grid of at most 400 frequencies over `omega_rad_s`, for plotting. Its minimum is at least
//! `margin` (which comes from the finer, refined sweep) and within the curve's grid step of it.

use super::CaseError;
use crate::LarError;
use crate::poly::Rational;
use crate::stability::criteria::{ConditionReport, Curve};
use crate::stability::{
    Analysis, BilateralPebGains, ClosedFormVerdict, ClosedLoop, FrequencyGrid, MassDamper, Network,
    NetworkSpec, Side, Symmetrization, Termination, TrilateralPebGains, Verdict, analyze,
    classify_transfer_function, closed_loop_poles, energy_indices,
};
use crate::teleop::OneDofTeleoperator;
use serde::Serialize;
use serde_json::{Map, Value};

/// A stability case: the network, one classified termination per port, the frequency grid and,
/// optionally, specific termination impedances whose closed-loop poles are reported.
#[derive(Clone, Debug, PartialEq)]
pub struct StabilityCase {
    pub network: NetworkSpec,
    /// One per port (a transfer function or record is already classified on `grid`).
    pub terminations: Vec<Termination>,
    pub grid: FrequencyGrid,
    /// `closed_loop_terminations`: one impedance per port (adds the report's `closed_loop`).
    pub closed_loop_terminations: Option<Vec<Rational>>,
}

impl StabilityCase {
    /// A case without closed-loop terminations.
    pub fn new(network: NetworkSpec, terminations: Vec<Termination>, grid: FrequencyGrid) -> Self {
        Self {
            network,
            terminations,
            grid,
            closed_loop_terminations: None,
        }
    }

    /// Chapter 3's DFR teleoperator at Table 3.2 with two merely passive terminations on the
    /// default grid: the case `{"network": {"kind": "dfr-1dof"}, "terminations": [{"kind":
    /// "passive"}, {"kind": "passive"}]}`.
    pub fn dfr_1dof_passive() -> Self {
        Self::new(
            NetworkSpec::Dfr1Dof(OneDofTeleoperator::table_3_2()),
            vec![Termination::Passive, Termination::Passive],
            FrequencyGrid::wide(),
        )
    }

    /// Parse the case JSON (the format of the module docs). Syntax errors are
    /// [`CaseError::Malformed`]; a missing, mistyped or out-of-range value is
    /// [`CaseError::Lar`] naming its JSON path (e.g. `network.gains.kvm`,
    /// `terminations[1].value`). The network's own checks (e.g. a negative gain) are
    /// [`analyze_case`]'s.
    pub fn parse(text: &str) -> Result<Self, CaseError> {
        let value = super::parse_value(text)?;
        let (mut case, closed_loop) = parse_case(&value)?;
        case.closed_loop_terminations = closed_loop.map(closed_loop_terminations).transpose()?;
        Ok(case)
    }
}

/// One criterion's verdict as reported: `{stable, margin, worst_omega, failed_condition,
/// conditions, curve}` (a [`Verdict`] without its pole checks).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VerdictReport {
    pub stable: bool,
    /// Smallest condition value over the grid (impedance units).
    pub margin: f64,
    /// rad/s.
    pub worst_omega: f64,
    pub failed_condition: Option<String>,
    pub conditions: Vec<ConditionReport>,
    pub curve: Curve,
}

impl From<Verdict> for VerdictReport {
    fn from(v: Verdict) -> Self {
        Self {
            stable: v.stable,
            margin: v.margin,
            worst_omega: v.worst_omega_rad_s,
            failed_condition: v.failed_condition,
            conditions: v.conditions,
            curve: v.curve,
        }
    }
}

/// The report of a case (see the module docs for its JSON).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StabilityReport {
    /// Every termination taken as merely passive.
    pub llewellyn: VerdictReport,
    /// The given termination classes absorbed into the network.
    pub series_shunt: VerdictReport,
    /// Three-port only.
    pub series_shunt_consistent_branch: Option<VerdictReport>,
    pub terminations: Vec<Termination>,
    pub closed_form: Option<ClosedFormVerdict>,
    /// Three-port only.
    pub symmetrization: Option<Symmetrization>,
    /// Only with `closed_loop_terminations`.
    pub closed_loop: Option<ClosedLoop>,
    pub warnings: Vec<String>,
}

fn obj<'a>(v: &'a Value, path: &str) -> Result<&'a Map<String, Value>, LarError> {
    v.as_object()
        .ok_or_else(|| LarError::invalid(path, "must be a JSON object"))
}

fn field<'a>(m: &'a Map<String, Value>, key: &str, path: &str) -> Result<&'a Value, LarError> {
    m.get(key)
        .ok_or_else(|| LarError::invalid(format!("{path}.{key}"), "is required"))
}

fn num(v: &Value, path: &str) -> Result<f64, LarError> {
    v.as_f64()
        .ok_or_else(|| LarError::invalid(path, "must be a number"))
}

fn num_field(m: &Map<String, Value>, key: &str, path: &str) -> Result<f64, LarError> {
    num(field(m, key, path)?, &format!("{path}.{key}"))
}

fn num_array(v: &Value, path: &str) -> Result<Vec<f64>, LarError> {
    let a = v
        .as_array()
        .ok_or_else(|| LarError::invalid(path, "must be an array of numbers"))?;
    a.iter()
        .enumerate()
        .map(|(i, x)| num(x, &format!("{path}[{i}]")))
        .collect()
}

fn array3(m: &Map<String, Value>, key: &str, path: &str) -> Result<[f64; 3], LarError> {
    let p = format!("{path}.{key}");
    let v = num_array(field(m, key, path)?, &p)?;
    <[f64; 3]>::try_from(v.as_slice())
        .map_err(|_| LarError::invalid(p, format!("must have 3 entries, got {}", v.len())))
}

fn mass_damper(m: &Map<String, Value>, key: &str) -> Result<MassDamper, LarError> {
    let p = format!("network.{key}");
    let o = obj(field(m, key, "network")?, &p)?;
    Ok(MassDamper {
        m: num_field(o, "m", &p)?,
        b: num_field(o, "b", &p)?,
    })
}

fn network(v: &Value) -> Result<NetworkSpec, LarError> {
    let m = obj(v, "network")?;
    let kind = field(m, "kind", "network")?
        .as_str()
        .ok_or_else(|| LarError::invalid("network.kind", "must be a string"))?;
    match kind {
        "bilateral-peb" => {
            let g = obj(field(m, "gains", "network")?, "network.gains")?;
            let p = "network.gains";
            Ok(NetworkSpec::BilateralPeb {
                master: mass_damper(m, "master")?,
                slave: mass_damper(m, "slave")?,
                gains: BilateralPebGains {
                    kvm: num_field(g, "kvm", p)?,
                    kpm: num_field(g, "kpm", p)?,
                    kvs: num_field(g, "kvs", p)?,
                    kps: num_field(g, "kps", p)?,
                },
            })
        }
        "trilateral-peb" => {
            let g = obj(field(m, "gains", "network")?, "network.gains")?;
            let p = "network.gains";
            Ok(NetworkSpec::TrilateralPeb {
                masses: array3(m, "masses", "network")?,
                dampings: if m.contains_key("dampings") {
                    array3(m, "dampings", "network")?
                } else {
                    [0.0; 3]
                },
                alpha: num_field(m, "alpha", "network")?,
                gains: TrilateralPebGains {
                    kvm1: num_field(g, "kvm1", p)?,
                    kpm1: num_field(g, "kpm1", p)?,
                    kvm2: num_field(g, "kvm2", p)?,
                    kpm2: num_field(g, "kpm2", p)?,
                    kvs: num_field(g, "kvs", p)?,
                    kps: num_field(g, "kps", p)?,
                },
            })
        }
        "impedance-matrix" => {
            let rows = field(m, "z", "network")?
                .as_array()
                .ok_or_else(|| LarError::invalid("network.z", "must be an array of rows"))?;
            let mut entries = Vec::with_capacity(rows.len());
            for (i, row) in rows.iter().enumerate() {
                let rp = format!("network.z[{i}]");
                let row = row
                    .as_array()
                    .ok_or_else(|| LarError::invalid(&rp, "must be an array of entries"))?;
                let mut out = Vec::with_capacity(row.len());
                for (j, e) in row.iter().enumerate() {
                    let ep = format!("{rp}[{j}]");
                    let e = obj(e, &ep)?;
                    let n = num_array(field(e, "num", &ep)?, &format!("{ep}.num"))?;
                    let d = num_array(field(e, "den", &ep)?, &format!("{ep}.den"))?;
                    out.push((n, d));
                }
                entries.push(out);
            }
            // Re-prefix field names from `z…` to `network.z…`.
            Network::from_coefficients(&entries)
                .map(NetworkSpec::Matrix)
                .map_err(|e| match e {
                    LarError::Invalid { field, reason } => {
                        LarError::invalid(format!("network.{field}"), reason)
                    }
                    other => other,
                })
        }
        "dfr-1dof" => {
            let d = OneDofTeleoperator::table_3_2();
            let get = |k: &str, default: f64| -> Result<f64, LarError> {
                m.get(k)
                    .map_or(Ok(default), |v| num(v, &format!("network.{k}")))
            };
            Ok(NetworkSpec::Dfr1Dof(OneDofTeleoperator {
                master_inertia_kg_m2: get("mm", d.master_inertia_kg_m2)?,
                slave_inertia_kg_m2: get("ms", d.slave_inertia_kg_m2)?,
                slave_damping_nms_rad: get("bs", d.slave_damping_nms_rad)?,
                master_link_m: get("lm_m", d.master_link_m)?,
                slave_link_m: get("ls_m", d.slave_link_m)?,
                kf: get("kf", d.kf)?,
                kv: get("kv", d.kv)?,
                kp: get("kp", d.kp)?,
            }))
        }
        other => Err(LarError::invalid(
            "network.kind",
            format!(
                "unknown network `{other}` (bilateral-peb, trilateral-peb, impedance-matrix, dfr-1dof)"
            ),
        )),
    }
}

/// Prefix a builder's field name (e.g. `gains.kvm`, `masses[0]`) with `network.`.
fn in_network(e: LarError) -> LarError {
    match e {
        LarError::Invalid { field, reason } if !field.starts_with("network") => {
            LarError::invalid(format!("network.{field}"), reason)
        }
        other => other,
    }
}

fn terminations(v: &Value, grid: &FrequencyGrid) -> Result<Vec<Termination>, LarError> {
    let a = v
        .as_array()
        .ok_or_else(|| LarError::invalid("terminations", "must be an array"))?;
    a.iter()
        .enumerate()
        .map(|(i, t)| {
            let p = format!("terminations[{i}]");
            let o = obj(t, &p)?;
            let kind = field(o, "kind", &p)?
                .as_str()
                .ok_or_else(|| LarError::invalid(format!("{p}.kind"), "must be a string"))?;
            let side = |default: &str| -> Result<Side, LarError> {
                let s = match o.get("side") {
                    None => default,
                    Some(v) => v.as_str().ok_or_else(|| {
                        LarError::invalid(format!("{p}.side"), "must be a string")
                    })?,
                };
                Side::parse(s, &format!("{p}.side"))
            };
            match kind {
                "transfer-function" => {
                    let n = num_array(field(o, "num", &p)?, &format!("{p}.num"))?;
                    let d = num_array(field(o, "den", &p)?, &format!("{p}.den"))?;
                    let g = Rational::from_descending(&n, &d);
                    classify_transfer_function(&g, grid, side("input")?, &p)
                }
                "record" => {
                    let f = num_array(field(o, "force_n", &p)?, &format!("{p}.force_n"))?;
                    let v = num_array(field(o, "velocity_m_s", &p)?, &format!("{p}.velocity_m_s"))?;
                    let opt = |k: &str| o.get(k).map_or(Ok(0.0), |x| num(x, &format!("{p}.{k}")));
                    let e = energy_indices(
                        &f,
                        &v,
                        num_field(o, "dt_s", &p)?,
                        opt("initial_energy_j")?,
                        opt("settle_s")?,
                    )
                    .map_err(|e| match e {
                        LarError::Invalid { field, reason } => {
                            LarError::invalid(format!("{p}.{field}"), reason)
                        }
                        LarError::Infeasible { field, reason } => {
                            LarError::infeasible(format!("{p}.{field}"), reason)
                        }
                        other => other,
                    })?;
                    match side("input")? {
                        Side::Input => Ok(e.input_class()),
                        Side::Output => Ok(e.output_class()),
                        Side::Disc => Ok(Termination::Dnp(e.dnp_sop)),
                    }
                }
                _ => {
                    let value = o
                        .get("value")
                        .map(|x| num(x, &format!("{p}.value")))
                        .transpose()?;
                    Termination::from_kind(kind, value, &p)
                }
            }
        })
        .collect()
}

fn grid(v: Option<&Value>) -> Result<FrequencyGrid, LarError> {
    let Some(v) = v else {
        return Ok(FrequencyGrid::wide());
    };
    let o = obj(v, "omega_rad_s")?;
    let points = num_field(o, "points", "omega_rad_s")?;
    if points.fract() != 0.0 || points < 0.0 {
        return Err(LarError::invalid(
            "omega_rad_s.points",
            format!("must be a whole number, got {points}"),
        ));
    }
    FrequencyGrid::new(
        num_field(o, "min", "omega_rad_s")?,
        num_field(o, "max", "omega_rad_s")?,
        points as usize,
    )
}

/// The case without its `closed_loop_terminations`, and their JSON if given.
fn parse_case(case: &Value) -> Result<(StabilityCase, Option<&Value>), LarError> {
    let root = obj(case, "case")?;
    let spec = network(
        field(root, "network", "case").map_err(|_| LarError::invalid("network", "is required"))?,
    )?;
    let grid = grid(root.get("omega_rad_s"))?;
    let terms = terminations(
        root.get("terminations")
            .ok_or_else(|| LarError::invalid("terminations", "is required (one per port)"))?,
        &grid,
    )?;
    Ok((
        StabilityCase::new(spec, terms, grid),
        root.get("closed_loop_terminations"),
    ))
}

fn closed_loop_terminations(v: &Value) -> Result<Vec<Rational>, LarError> {
    let p = "closed_loop_terminations";
    let arr = v
        .as_array()
        .ok_or_else(|| LarError::invalid(p, "must be an array of {num, den}"))?;
    let mut zt = Vec::with_capacity(arr.len());
    for (i, e) in arr.iter().enumerate() {
        let ep = format!("{p}[{i}]");
        let o = obj(e, &ep)?;
        let n = num_array(field(o, "num", &ep)?, &format!("{ep}.num"))?;
        let d = num_array(field(o, "den", &ep)?, &format!("{ep}.den"))?;
        zt.push(Rational::from_descending(&n, &d));
    }
    Ok(zt)
}

/// The criteria on the case's network and terminations (closed-loop poles aside).
fn analysis(case: &StabilityCase) -> Result<Analysis, LarError> {
    // Build once here so that builder errors are reported under `network.…`.
    case.network.build().map_err(in_network)?;
    analyze(&case.network, &case.terminations, &case.grid)
}

fn closed_loop(spec: &NetworkSpec, zt: &[Rational]) -> Result<ClosedLoop, LarError> {
    let net = spec.build()?;
    closed_loop_poles(&net, zt).map_err(|e| match e {
        LarError::Invalid { field, reason } => LarError::invalid(
            field.replacen("terminations", "closed_loop_terminations", 1),
            reason,
        ),
        other => other,
    })
}

fn report(
    terminations: Vec<Termination>,
    a: Analysis,
    closed_loop: Option<ClosedLoop>,
) -> StabilityReport {
    StabilityReport {
        llewellyn: a.llewellyn.into(),
        series_shunt: a.series_shunt.into(),
        series_shunt_consistent_branch: a.series_shunt_consistent_branch.map(Into::into),
        terminations,
        closed_form: a.closed_form,
        symmetrization: a.symmetrization,
        closed_loop,
        warnings: a.warnings,
    }
}

/// Analyse a case: the criteria, and the closed-loop poles when the case gives specific
/// terminations. Builder errors name `network.…`, closed-loop errors
/// `closed_loop_terminations…`.
pub fn analyze_case(case: &StabilityCase) -> Result<StabilityReport, LarError> {
    let a = analysis(case)?;
    let closed_loop = case
        .closed_loop_terminations
        .as_deref()
        .map(|zt| closed_loop(&case.network, zt))
        .transpose()?;
    Ok(report(case.terminations.clone(), a, closed_loop))
}

/// Parse and analyse a case: [`StabilityCase::parse`] then [`analyze_case`], except that
/// `closed_loop_terminations` is read after the criteria ran, so that of several errors the
/// same one is reported first as always.
pub fn evaluate(text: &str) -> Result<StabilityReport, CaseError> {
    let value = super::parse_value(text)?;
    let (case, closed_loop_value) = parse_case(&value)?;
    let a = analysis(&case)?;
    let closed_loop = match closed_loop_value {
        None => None,
        Some(v) => Some(closed_loop(&case.network, &closed_loop_terminations(v)?)?),
    };
    Ok(report(case.terminations, a, closed_loop))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example(name: &str) -> String {
        let path = format!(
            "{}/../examples/stability/{name}",
            env!("CARGO_MANIFEST_DIR")
        );
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    /// The curve's minimum over all conditions is the reported margin up to the curve's grid
    /// resolution: never below it (the margin is the refined minimum), and above it by no more
    /// than the largest step of the binding condition next to its curve minimum.
    fn check_curve(v: &Value, what: &str) {
        let margin = v["margin"].as_f64().expect("margin");
        let curve = &v["curve"];
        let omegas = curve["omega_rad_s"].as_array().expect("omega_rad_s");
        assert!(
            omegas.len() >= 2 && omegas.len() <= 400,
            "{what}: {}",
            omegas.len()
        );
        let conditions = curve["conditions"].as_object().expect("conditions");
        assert_eq!(
            conditions.len(),
            v["conditions"].as_array().expect("conditions").len(),
            "{what}: one series per condition"
        );
        let mut best = (f64::INFINITY, 0.0_f64);
        for (name, series) in conditions {
            let s: Vec<f64> = series
                .as_array()
                .expect("series")
                .iter()
                .map(|x| x.as_f64().expect("finite value"))
                .collect();
            assert_eq!(s.len(), omegas.len(), "{what} {name}");
            let (i, &min) = s
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .expect("non-empty");
            let step = [i.saturating_sub(1), (i + 1).min(s.len() - 1)]
                .iter()
                .map(|&j| (s[j] - min).abs())
                .fold(0.0, f64::max);
            if min < best.0 {
                best = (min, step);
            }
        }
        let (min, step) = best;
        let tol = 1e-9 * margin.abs().max(1.0);
        println!("{what}: margin {margin:.6e}, curve min {min:.6e}, grid step {step:.3e}");
        assert!(
            min >= margin - tol,
            "{what}: curve min {min} below margin {margin}"
        );
        assert!(
            min - margin <= step + tol,
            "{what}: curve min {min} vs margin {margin}, step {step}"
        );
    }

    #[test]
    fn every_verdict_has_a_curve_whose_minimum_is_the_margin_within_grid_resolution() {
        for name in [
            "bilateral_set1.json",
            "bilateral_set2.json",
            "trilateral.json",
        ] {
            let out =
                serde_json::to_value(evaluate(&example(name)).expect("evaluates")).expect("json");
            for key in [
                "llewellyn",
                "series_shunt",
                "series_shunt_consistent_branch",
            ] {
                if out[key].is_null() {
                    continue;
                }
                check_curve(&out[key], &format!("{name} {key}"));
            }
        }
    }

    #[test]
    fn parsing_then_analysing_is_evaluating() {
        for name in [
            "bilateral_set1.json",
            "bilateral_set2.json",
            "trilateral.json",
        ] {
            let text = example(name);
            let case = StabilityCase::parse(&text).expect("parses");
            assert_eq!(
                analyze_case(&case).expect("analyses"),
                evaluate(&text).expect("evaluates"),
                "{name}"
            );
        }
        let text = r#"{"network": {"kind": "dfr-1dof"},
            "terminations": [{"kind": "passive"}, {"kind": "passive"}],
            "closed_loop_terminations": [{"num": [1, 0], "den": [1]}, {"num": [2], "den": [1]}]}"#;
        let case = StabilityCase::parse(text).expect("parses");
        assert_eq!(
            case.closed_loop_terminations.as_ref().map(Vec::len),
            Some(2)
        );
        let report = analyze_case(&case).expect("analyses");
        assert!(report.closed_loop.is_some());
        assert_eq!(report, evaluate(text).expect("evaluates"));
    }

    #[test]
    fn the_dfr_passive_case_is_its_json() {
        let text = r#"{"network": {"kind": "dfr-1dof"},
            "terminations": [{"kind": "passive"}, {"kind": "passive"}]}"#;
        assert_eq!(
            StabilityCase::parse(text).expect("parses"),
            StabilityCase::dfr_1dof_passive()
        );
        let report = analyze_case(&StabilityCase::dfr_1dof_passive()).expect("analyses");
        let json = serde_json::to_value(&report).expect("json");
        let keys: Vec<&str> = json
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(
            keys,
            [
                "llewellyn",
                "series_shunt",
                "series_shunt_consistent_branch",
                "terminations",
                "closed_form",
                "symmetrization",
                "closed_loop",
                "warnings"
            ]
        );
        let verdict: Vec<&str> = json["llewellyn"]
            .as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(
            verdict,
            [
                "stable",
                "margin",
                "worst_omega",
                "failed_condition",
                "conditions",
                "curve"
            ]
        );
    }

    #[test]
    fn a_coarse_grid_gives_a_curve_of_the_grid_itself() {
        let mut case: Value = serde_json::from_str(&example("bilateral_set1.json")).expect("json");
        case["omega_rad_s"] = serde_json::json!({"min": 0.1, "max": 100.0, "points": 50});
        let out =
            serde_json::to_value(evaluate(&case.to_string()).expect("evaluates")).expect("json");
        let omegas = out["llewellyn"]["curve"]["omega_rad_s"]
            .as_array()
            .expect("omegas");
        assert_eq!(omegas.len(), 50);
        assert!((omegas[0].as_f64().expect("num") - 0.1).abs() < 1e-12);
        assert!((omegas[49].as_f64().expect("num") - 100.0).abs() < 1e-9);
        check_curve(&out["llewellyn"], "coarse llewellyn");
    }
}
