//! The case of `lar desired-impedance` and `POST /api/v1/analysis/desired-impedance`: the
//! therapist's identified impedance → the desired impedance Z_d the slave displayed in TIL
//! ((3.23) 1-DOF, (4.46) 2-DOF) → a passive, well-damped mass-spring-damper for TOOL replay
//! ((3.29) or (4.58)–(4.59)). Parsing, validation and the typed result ([`OneDofDesired`],
//! [`TwoDofDesired`], either as [`DesiredImpedance`]), whose serialisation is the result JSON;
//! every formula lives in `crate::{teleop, reduce, kinematics}`.

use super::{CaseError, parse_json};
use crate::LarError;
use crate::dynamics::LinearImpedance;
use crate::error::{finite, positive};
use crate::kinematics::{master_jacobian, slave_jacobian, slave_joint_from_master_joint};
use crate::poly::Rational;
use crate::reduce::{
    Desired, FrequencyGrid, MagnitudeFitOptions, MsdBounds, coefficients_l1, is_passive_msd,
    magnitude_fit_diagonal, magnitude_fit_rational, passivity_2x2,
};
use crate::teleop::{
    Msd, OneDofTeleoperator, TwoDofTeleoperator, desired_impedance_1dof, frequency_response_hz,
};
use nalgebra::{Matrix2, Vector2};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reduction {
    pub method: ReductionMethod,
    pub f_start_hz: f64,
    pub f_stop_hz: f64,
    pub f_step_hz: f64,
    pub zeta_min: f64,
    pub m_max: f64,
    pub b_max: f64,
    pub k_max: f64,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "kebab-case")]
pub enum ReductionMethod {
    MagnitudeFit,
    CoefficientsL1,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Coefficients {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Dof {
    dof: u8,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OneDofCase {
    pub dof: u8,
    pub therapist: Msd,
    pub master: Master1Dof,
    pub slave: Slave1Dof,
    pub controller: Controller1Dof,
    pub reduction: Reduction,
    #[serde(default)]
    pub report_hz: Vec<f64>,
    pub coefficients: Option<Coefficients>,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Master1Dof {
    pub inertia: f64,
    pub link: f64,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Slave1Dof {
    pub inertia: f64,
    pub damping: f64,
    pub link: f64,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Controller1Dof {
    pub kf: f64,
    pub kv: f64,
    pub kp: f64,
}

pub type Mat = [[f64; 2]; 2];

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoDofCase {
    pub dof: u8,
    pub therapist: Therapist2Dof,
    pub master: Robot2Dof,
    pub slave: Robot2Dof,
    pub controller: Controller2Dof,
    pub reduction: Reduction,
    #[serde(default)]
    pub report_hz: Vec<f64>,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Therapist2Dof {
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<f64>>))]
    pub m: Mat,
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<f64>>))]
    pub b: Mat,
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<f64>>))]
    pub k: Mat,
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot2Dof {
    pub links: [f64; 2],
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<f64>>))]
    pub mass_matrix: Mat,
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<f64>>))]
    pub damping: Mat,
    pub joint_angles_deg: [f64; 2],
}

#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Controller2Dof {
    pub kf: [f64; 2],
    pub kv: [f64; 2],
    pub kp: [f64; 2],
}

/// The body of a `lar desired-impedance` case, for the REST document: a 1-DOF or a 2-DOF case,
/// told apart by `dof` (the parser, [`evaluate`], reads `dof` first and then the whole case).
#[cfg(feature = "openapi")]
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum DesiredImpedanceCase {
    One(OneDofCase),
    Two(TwoDofCase),
}

/// A complex value as JSON `[re, im]`.
pub type ComplexPair = [f64; 2];

/// A reduced desired impedance `m·s + b + k/s` as reported: `{"m", "b", "k", "zeta", "cost",
/// "meets_zeta_min"}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReducedMsd {
    /// kg.
    pub m: f64,
    /// N·s/m.
    pub b: f64,
    /// N/m.
    pub k: f64,
    /// ζ (4.49); `None` (JSON `null`) when k·m = 0.
    pub zeta: Option<f64>,
    /// The minimised cost of the reduction.
    pub cost: f64,
    /// ζ ≥ `reduction.zeta_min` (to 1e-9).
    pub meets_zeta_min: bool,
}

impl ReducedMsd {
    fn new(d: &Desired, zeta_min: f64) -> Self {
        Self {
            m: d.m,
            b: d.b,
            k: d.k,
            zeta: d.zeta,
            cost: d.cost,
            meets_zeta_min: d.zeta.is_some_and(|z| z >= zeta_min - 1e-9),
        }
    }

    /// The mass, damping and stiffness.
    pub fn msd(&self) -> Msd {
        Msd {
            m_kg: self.m,
            b_n_s_m: self.b,
            k_n_m: self.k,
        }
    }
}

/// A rational function's descending coefficients, `{"num": [...], "den": [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RationalCoefficients {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

/// The result of a 1-DOF case: `{"dof": 1, "report_hz", "response", "reduced_response", "zd",
/// "desired", "passive"}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OneDofDesired {
    /// Always 1.
    pub dof: u8,
    pub report_hz: Vec<f64>,
    /// Z_d(j2πf) at each `report_hz`, `[re, im]`.
    pub response: Vec<ComplexPair>,
    /// The reduced MSD's impedance at each `report_hz`, `[re, im]`.
    pub reduced_response: Vec<ComplexPair>,
    /// Z_d (3.23).
    pub zd: RationalCoefficients,
    /// The reduced MSD.
    pub desired: ReducedMsd,
    /// m, b, k all ≥ 0 (and finite).
    pub passive: bool,
}

/// The 2×2 Z_d(j2πf) at one report frequency, each entry `[re, im]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ResponseMatrix {
    pub xx: ComplexPair,
    pub xy: ComplexPair,
    pub yx: ComplexPair,
    pub yy: ComplexPair,
}

/// The diagonal reduced MSD of a 2-DOF case, one per task axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DiagonalMsd {
    pub x: ReducedMsd,
    pub y: ReducedMsd,
}

/// Theorem 1's conditions by equation label; serialises as a JSON object label → holds, in
/// the order of [`crate::reduce::PassivityReport::conditions`].
#[derive(Debug, Clone, PartialEq)]
pub struct PassivityConditions(pub Vec<(&'static str, bool)>);

impl Serialize for PassivityConditions {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(name, ok)| (*name, *ok)))
    }
}

/// The result of a 2-DOF case: `{"dof": 2, "report_hz", "response", "desired": {"x", "y"},
/// "passive", "passivity_conditions"}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TwoDofDesired {
    /// Always 2.
    pub dof: u8,
    pub report_hz: Vec<f64>,
    /// Z_d (4.46) at each `report_hz`.
    pub response: Vec<ResponseMatrix>,
    /// The diagonal magnitude fit.
    pub desired: DiagonalMsd,
    /// Theorem 1 holds for the reduced MSD.
    pub passive: bool,
    pub passivity_conditions: PassivityConditions,
}

/// The result of [`evaluate`]: the 1-DOF or 2-DOF layout (serialised as the layout itself,
/// untagged; its `dof` tells them apart). `Display` is the compact JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum DesiredImpedance {
    OneDof(OneDofDesired),
    TwoDof(TwoDofDesired),
}

impl DesiredImpedance {
    /// 1 or 2.
    pub fn dof(&self) -> u8 {
        match self {
            Self::OneDof(r) => r.dof,
            Self::TwoDof(r) => r.dof,
        }
    }

    /// The reduced MSD per task axis, in axis order (`[desired]` for 1-DOF, `[x, y]` for 2-DOF).
    pub fn reduced(&self) -> Vec<&ReducedMsd> {
        match self {
            Self::OneDof(r) => vec![&r.desired],
            Self::TwoDof(r) => vec![&r.desired.x, &r.desired.y],
        }
    }
}

impl From<OneDofDesired> for DesiredImpedance {
    fn from(r: OneDofDesired) -> Self {
        Self::OneDof(r)
    }
}

impl From<TwoDofDesired> for DesiredImpedance {
    fn from(r: TwoDofDesired) -> Self {
        Self::TwoDof(r)
    }
}

impl std::fmt::Display for DesiredImpedance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let text = serde_json::to_string(self).map_err(|_| std::fmt::Error)?;
        f.write_str(&text)
    }
}

/// Parse and evaluate a case (`"dof": 1 | 2` selects the layout).
pub fn evaluate(text: &str) -> Result<DesiredImpedance, CaseError> {
    let head: Dof = parse_json(text)?;
    match head.dof {
        1 => Ok(one_dof(&parse_json(text)?)?.into()),
        2 => Ok(two_dof(&parse_json(text)?)?.into()),
        n => Err(LarError::invalid("dof", format!("must be 1 or 2, got {n}")).into()),
    }
}

impl OneDofCase {
    /// The screwdriving operating point of the thesis: Table 3.2 robots and DFR gains, the
    /// (3.29) box M ≤ 10, B ≤ 1000, K ≤ 10 000, reduced by the magnitude fit (4.58)–(4.59) over
    /// 0.005–20 Hz with ζ ≥ `zeta_min` (the fit that enforces the damping floor).
    pub fn thesis_screwdriving(therapist: Msd, zeta_min: f64) -> Self {
        let t = OneDofTeleoperator::table_3_2();
        Self {
            dof: 1,
            therapist,
            master: Master1Dof {
                inertia: t.master_inertia_kg_m2,
                link: t.master_link_m,
            },
            slave: Slave1Dof {
                inertia: t.slave_inertia_kg_m2,
                damping: t.slave_damping_nms_rad,
                link: t.slave_link_m,
            },
            controller: Controller1Dof {
                kf: t.kf,
                kv: t.kv,
                kp: t.kp,
            },
            reduction: Reduction::thesis(zeta_min, 20.0),
            report_hz: vec![0.1, 1.0, 2.0, 5.0, 10.0],
            coefficients: None,
        }
    }
}

impl TwoDofCase {
    /// The peg-in-hole operating point of section 4.5.1: task zero (master θ = (−9°, 0°), slave
    /// (−9°, +9°)), Z_m (4.64), Z_s (4.66), gains (4.65) as in `examples/desired_impedance_2dof.json`,
    /// diagonal therapist impedance, magnitude fit over 0.005–20 Hz with ζ ≥ `zeta_min`.
    pub fn thesis_peg_in_hole(therapist_x: Msd, therapist_y: Msd, zeta_min: f64) -> Self {
        let diag = |a: f64, b: f64| [[a, 0.0], [0.0, b]];
        Self {
            dof: 2,
            therapist: Therapist2Dof {
                m: diag(therapist_x.m_kg, therapist_y.m_kg),
                b: diag(therapist_x.b_n_s_m, therapist_y.b_n_s_m),
                k: diag(therapist_x.k_n_m, therapist_y.k_n_m),
            },
            master: Robot2Dof {
                links: [0.254, 0.2667],
                mass_matrix: [[0.0556, 0.0077], [0.0077, 0.0687]],
                damping: diag(0.0942, 0.0731),
                joint_angles_deg: [-9.0, 0.0],
            },
            slave: Robot2Dof {
                links: [0.254, 0.2667],
                mass_matrix: [[1.35, 0.086], [0.086, 0.086]],
                damping: diag(15.3, 9.5),
                joint_angles_deg: [-9.0, 9.0],
            },
            controller: Controller2Dof {
                kf: [0.3, 0.3],
                kv: [57.87, 18.36],
                kp: [4629.50, 1468.61],
            },
            reduction: Reduction::thesis(zeta_min, 20.0),
            report_hz: vec![0.1, 1.0, 5.0],
        }
    }
}

impl Reduction {
    /// Magnitude fit over 0.005–20 Hz in 0.005 Hz steps, M ≤ `m_max`, B ≤ 1000, K ≤ 10 000.
    pub fn thesis(zeta_min: f64, m_max: f64) -> Self {
        Self {
            method: ReductionMethod::MagnitudeFit,
            f_start_hz: 0.005,
            f_stop_hz: 20.0,
            f_step_hz: 0.005,
            zeta_min,
            m_max,
            b_max: 1000.0,
            k_max: 10000.0,
        }
    }
}

fn matrix(m: &Mat) -> Matrix2<f64> {
    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
}

fn cplx(z: Complex64) -> ComplexPair {
    [z.re, z.im]
}

/// Rename a library field (`bounds.m_max`, `grid.f_step_hz`) to the JSON path of this case.
fn in_reduction(err: LarError) -> LarError {
    let rename = |field: &str| {
        field
            .strip_prefix("bounds.")
            .or_else(|| field.strip_prefix("grid."))
            .map_or_else(|| field.to_owned(), |f| format!("reduction.{f}"))
    };
    match err {
        LarError::Invalid { field, reason } => LarError::Invalid {
            field: rename(&field),
            reason,
        },
        LarError::Infeasible { field, reason } => LarError::Infeasible {
            field: if field == "zeta_min" {
                "reduction.zeta_min".to_owned()
            } else {
                rename(&field)
            },
            reason,
        },
        other => other,
    }
}

fn options(r: &Reduction) -> Result<MagnitudeFitOptions, LarError> {
    finite("reduction.zeta_min", r.zeta_min)?;
    if r.zeta_min < 0.0 {
        return Err(LarError::invalid(
            "reduction.zeta_min",
            format!("must be >= 0, got {}", r.zeta_min),
        ));
    }
    let opts = MagnitudeFitOptions {
        bounds: MsdBounds::upper(r.m_max, r.b_max, r.k_max),
        zeta_min: r.zeta_min,
        grid: FrequencyGrid {
            f_start_hz: r.f_start_hz,
            f_stop_hz: r.f_stop_hz,
            f_step_hz: r.f_step_hz,
        },
    };
    opts.bounds.validate().map_err(in_reduction)?;
    opts.grid.freqs_hz().map_err(in_reduction)?;
    Ok(opts)
}

fn report_freqs(report_hz: &[f64]) -> Result<(), LarError> {
    for (i, f) in report_hz.iter().enumerate() {
        positive(&format!("report_hz[{i}]"), *f)?;
    }
    Ok(())
}

/// Evaluate a 1-DOF case: Z_d (3.23), its reduction, responses at `report_hz`.
/// The case's name (`controller.kf`) of a 1-DOF teleoperator field (`teleoperator.kf`).
fn case_field_1dof(field: &str) -> Option<&'static str> {
    let name = field.strip_prefix("teleoperator.")?;
    Some(match name {
        "master_inertia_kg_m2" => "master.inertia",
        "master_link_m" => "master.link",
        "slave_inertia_kg_m2" => "slave.inertia",
        "slave_damping_nms_rad" => "slave.damping",
        "slave_link_m" => "slave.link",
        "kf" => "controller.kf",
        "kv" => "controller.kv",
        "kp" => "controller.kp",
        _ => return None,
    })
}

pub fn one_dof(case: &OneDofCase) -> Result<OneDofDesired, LarError> {
    report_freqs(&case.report_hz)?;
    let opts = options(&case.reduction)?;
    let tele = OneDofTeleoperator {
        master_inertia_kg_m2: case.master.inertia,
        master_link_m: case.master.link,
        slave_inertia_kg_m2: case.slave.inertia,
        slave_damping_nms_rad: case.slave.damping,
        slave_link_m: case.slave.link,
        kf: case.controller.kf,
        kv: case.controller.kv,
        kp: case.controller.kp,
    };
    // The teleoperator's checks name its own fields; the case's user wrote these.
    let zd = desired_impedance_1dof(case.therapist, &tele).map_err(|e| match e {
        LarError::Invalid { field, reason } => LarError::Invalid {
            field: case_field_1dof(&field).map_or(field, str::to_owned),
            reason,
        },
        e => e,
    })?;
    let desired = match (case.reduction.method, &case.coefficients) {
        (ReductionMethod::CoefficientsL1, Some(c)) => {
            for (name, v) in [("num", &c.num), ("den", &c.den)] {
                for (i, x) in v.iter().enumerate() {
                    finite(&format!("coefficients.{name}[{i}]"), *x)?;
                }
            }
            let given = Rational::from_descending(&c.num, &c.den);
            coefficients_l1(&given, &opts.bounds).map_err(|e| match e {
                LarError::Invalid { field, reason } if field.starts_with("zd") => {
                    LarError::Invalid {
                        field: field.replacen("zd", "coefficients", 1),
                        reason,
                    }
                }
                e => in_reduction(e),
            })?
        }
        (ReductionMethod::CoefficientsL1, None) => {
            coefficients_l1(&zd, &opts.bounds).map_err(in_reduction)?
        }
        (ReductionMethod::MagnitudeFit, Some(_)) => {
            return Err(LarError::invalid(
                "coefficients",
                "only applies to reduction.method = \"coefficients-l1\"",
            ));
        }
        (ReductionMethod::MagnitudeFit, None) => {
            magnitude_fit_rational(&zd, &opts).map_err(in_reduction)?
        }
    };
    let response = frequency_response_hz(&zd, &case.report_hz)?;
    let reduced = Rational::msd_impedance(desired.m, desired.b, desired.k);
    let reduced_response = frequency_response_hz(&reduced, &case.report_hz)?;
    Ok(OneDofDesired {
        dof: 1,
        report_hz: case.report_hz.clone(),
        response: response.into_iter().map(cplx).collect(),
        reduced_response: reduced_response.into_iter().map(cplx).collect(),
        zd: RationalCoefficients {
            num: zd.num.descending(),
            den: zd.den.descending(),
        },
        desired: ReducedMsd::new(&desired, opts.zeta_min),
        passive: is_passive_msd(desired.m, desired.b, desired.k),
    })
}

/// What a physical 2×2 inertia, damping or stiffness must be (finiteness is checked by
/// `LinearImpedance::new`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Definite {
    /// Symmetric positive definite (a mass matrix).
    Positive,
    /// Symmetric positive semidefinite (a damping or stiffness: dissipates or stores, never
    /// supplies energy).
    SemiPositive,
}

/// `m` (named `field`, e.g. `therapist.m`) symmetric and definite as `kind` says; the error names
/// the entry where one does (`therapist.m[0][0]: must be > 0`), else the matrix.
fn physical(field: &str, m: &Mat, kind: Definite) -> Result<(), LarError> {
    for (i, row) in m.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            finite(&format!("{field}[{i}][{j}]"), *v)?;
        }
    }
    let scale = m.iter().flatten().fold(1.0_f64, |a, x| a.max(x.abs()));
    if (m[0][1] - m[1][0]).abs() > 1e-9 * scale {
        return Err(LarError::invalid(
            format!("{field}[0][1]"),
            format!(
                "must equal {field}[1][0] (a symmetric matrix), got {} and {}",
                m[0][1], m[1][0]
            ),
        ));
    }
    for i in 0..2 {
        let d = m[i][i];
        let ok = match kind {
            Definite::Positive => d > 0.0,
            Definite::SemiPositive => d >= 0.0,
        };
        if !ok {
            let rule = if kind == Definite::Positive {
                "> 0"
            } else {
                ">= 0"
            };
            return Err(LarError::invalid(
                format!("{field}[{i}][{i}]"),
                format!("must be {rule}, got {d}"),
            ));
        }
    }
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let ok = match kind {
        Definite::Positive => det > 0.0,
        Definite::SemiPositive => det >= -1e-12 * scale * scale,
    };
    if !ok {
        let (what, rule) = if kind == Definite::Positive {
            ("positive definite", "<= 0")
        } else {
            ("positive semidefinite", "< 0")
        };
        return Err(LarError::invalid(
            field,
            format!(
                "must be {what} (determinant {det} {rule} with {field}[0][1] = {})",
                m[0][1]
            ),
        ));
    }
    Ok(())
}

fn robot(field: &str, r: &Robot2Dof) -> Result<([f64; 2], LinearImpedance), LarError> {
    physical(
        &format!("{field}.mass_matrix"),
        &r.mass_matrix,
        Definite::Positive,
    )?;
    physical(
        &format!("{field}.damping"),
        &r.damping,
        Definite::SemiPositive,
    )?;
    for i in 0..2 {
        positive(&format!("{field}.links[{i}]"), r.links[i])?;
        finite(
            &format!("{field}.joint_angles_deg[{i}]"),
            r.joint_angles_deg[i],
        )?;
    }
    let z = LinearImpedance::new(
        field,
        matrix(&r.mass_matrix),
        matrix(&r.damping),
        Matrix2::zeros(),
    )
    .map_err(|e| match e {
        LarError::Invalid { field, reason } => LarError::Invalid {
            field: field.replace(".mass[", ".mass_matrix["),
            reason,
        },
        e => e,
    })?;
    Ok((r.joint_angles_deg.map(f64::to_radians), z))
}

/// Evaluate a 2-DOF case: Z_d (4.46) on the grid, the diagonal magnitude fit, Theorem 1.
pub fn two_dof(case: &TwoDofCase) -> Result<TwoDofDesired, LarError> {
    report_freqs(&case.report_hz)?;
    if case.reduction.method != ReductionMethod::MagnitudeFit {
        return Err(LarError::invalid(
            "reduction.method",
            "2-DOF Z_d (4.46) has no closed-form coefficients: use \"magnitude-fit\"",
        ));
    }
    let opts = options(&case.reduction)?;
    let t = &case.therapist;
    physical("therapist.m", &t.m, Definite::Positive)?;
    physical("therapist.b", &t.b, Definite::SemiPositive)?;
    physical("therapist.k", &t.k, Definite::SemiPositive)?;
    let (theta_m, zm) = robot("master", &case.master)?;
    let (theta_s, zs) = robot("slave", &case.slave)?;
    let therapist = LinearImpedance::new(
        "therapist",
        matrix(&case.therapist.m),
        matrix(&case.therapist.b),
        matrix(&case.therapist.k),
    )
    .map_err(|e| match e {
        LarError::Invalid { field, reason } => LarError::Invalid {
            field: field
                .replace(".mass[", ".m[")
                .replace(".damping[", ".b[")
                .replace(".stiffness[", ".k["),
            reason,
        },
        e => e,
    })?;
    let c = &case.controller;
    let tele = TwoDofTeleoperator {
        master_jacobian: master_jacobian(case.master.links, theta_m),
        slave_jacobian: slave_jacobian(case.slave.links, theta_s),
        master: zm,
        slave: zs,
        kf: Vector2::from(c.kf),
        kv: Vector2::from(c.kv),
        kp: Vector2::from(c.kp),
        q: slave_joint_from_master_joint(),
    };
    let rename_controller = |e: LarError| match e {
        LarError::Invalid { field, reason } => LarError::Invalid {
            field: field.replace("teleoperator.", "controller."),
            reason,
        },
        e => e,
    };
    let omegas = opts.grid.omegas_rad_s().map_err(in_reduction)?;
    let zd = tele
        .desired_impedance_on(&therapist, &omegas)
        .map_err(rename_controller)?;
    let fit =
        magnitude_fit_diagonal(&omegas, &zd, &opts.bounds, opts.zeta_min).map_err(in_reduction)?;
    let mut response = Vec::with_capacity(case.report_hz.len());
    for f in &case.report_hz {
        let z = tele
            .desired_impedance_at(&therapist, 2.0 * PI * f)
            .map_err(rename_controller)?;
        response.push(ResponseMatrix {
            xx: cplx(z[(0, 0)]),
            xy: cplx(z[(0, 1)]),
            yx: cplx(z[(1, 0)]),
            yy: cplx(z[(1, 1)]),
        });
    }
    let reduced = fit.to_impedance();
    let passivity = passivity_2x2(&reduced.mass, &reduced.damping, &reduced.stiffness);
    Ok(TwoDofDesired {
        dof: 2,
        report_hz: case.report_hz.clone(),
        response,
        desired: DiagonalMsd {
            x: ReducedMsd::new(&fit.xx, opts.zeta_min),
            y: ReducedMsd::new(&fit.yy, opts.zeta_min),
        },
        passive: passivity.passive,
        passivity_conditions: PassivityConditions(passivity.conditions),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example(name: &str) -> String {
        let path = format!("{}/../examples/{name}", env!("CARGO_MANIFEST_DIR"));
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    fn keys(v: &serde_json::Value) -> Vec<&str> {
        v.as_object()
            .expect("object")
            .keys()
            .map(String::as_str)
            .collect()
    }

    #[test]
    fn one_dof_result_json_keeps_its_keys_and_order() {
        let out = evaluate(&example("desired_impedance_1dof.json")).expect("evaluates");
        let DesiredImpedance::OneDof(r) = &out else {
            panic!("1-DOF case")
        };
        let v = serde_json::to_value(&out).expect("json");
        assert_eq!(
            keys(&v),
            [
                "dof",
                "report_hz",
                "response",
                "reduced_response",
                "zd",
                "desired",
                "passive"
            ]
        );
        assert_eq!(v["dof"], 1);
        assert_eq!(
            keys(&v["desired"]),
            ["m", "b", "k", "zeta", "cost", "meets_zeta_min"]
        );
        assert_eq!(v["response"][0].as_array().map(Vec::len), Some(2));
        assert_eq!(out.reduced(), [&r.desired]);
        assert_eq!(r.desired.msd().k_n_m, r.desired.k);
        assert_eq!(out.to_string(), v.to_string());
    }

    #[test]
    fn two_dof_result_json_keeps_its_keys_and_order() {
        let out = evaluate(&example("desired_impedance_2dof.json")).expect("evaluates");
        let DesiredImpedance::TwoDof(r) = &out else {
            panic!("2-DOF case")
        };
        let v = serde_json::to_value(&out).expect("json");
        assert_eq!(
            keys(&v),
            [
                "dof",
                "report_hz",
                "response",
                "desired",
                "passive",
                "passivity_conditions"
            ]
        );
        assert_eq!(keys(&v["response"][0]), ["xx", "xy", "yx", "yy"]);
        assert_eq!(keys(&v["desired"]), ["x", "y"]);
        let labels: Vec<&str> = r.passivity_conditions.0.iter().map(|(l, _)| *l).collect();
        assert_eq!(keys(&v["passivity_conditions"]), labels);
        assert!(v["passivity_conditions"]["4.50"].is_boolean());
        assert_eq!(out.reduced(), [&r.desired.x, &r.desired.y]);
        assert_eq!(out.dof(), 2);
    }
}
