//! `lar desired-impedance --input CASE.json`: the therapist's identified impedance → the desired
//! impedance Z_d the slave displayed in TIL ((3.23) 1-DOF, (4.46) 2-DOF) → a passive,
//! well-damped mass-spring-damper for TOOL replay (3.29 or 4.58–4.59).
//!
//! Parsing and glue only: every formula lives in `lar_core::{teleop, reduce, kinematics}`.

use crate::{CliError, parse_json, read_input};
use lar_core::LarError;
use lar_core::dynamics::LinearImpedance;
use lar_core::error::{finite, positive};
use lar_core::kinematics::{master_jacobian, slave_jacobian, slave_joint_from_master_joint};
use lar_core::poly::Rational;
use lar_core::reduce::{
    Desired, FrequencyGrid, MagnitudeFitOptions, MsdBounds, coefficients_l1, is_passive_msd,
    magnitude_fit_diagonal, magnitude_fit_rational, passivity_2x2,
};
use lar_core::teleop::{
    Msd, OneDofTeleoperator, TwoDofTeleoperator, desired_impedance_1dof, frequency_response_hz,
};
use nalgebra::{Matrix2, Vector2};
use num_complex::Complex64;
use serde::Deserialize;
use serde_json::{Value, json};
use std::f64::consts::PI;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The case, as JSON (see README: `lar desired-impedance`).
    #[arg(long)]
    input: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Reduction {
    method: Method,
    f_start_hz: f64,
    f_stop_hz: f64,
    f_step_hz: f64,
    zeta_min: f64,
    m_max: f64,
    b_max: f64,
    k_max: f64,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "kebab-case")]
enum Method {
    MagnitudeFit,
    CoefficientsL1,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Coefficients {
    num: Vec<f64>,
    den: Vec<f64>,
}

#[derive(Debug, Deserialize)]
struct Dof {
    dof: u8,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case1 {
    #[allow(dead_code)]
    dof: u8,
    therapist: Msd,
    master: Master1,
    slave: Slave1,
    controller: Controller1,
    reduction: Reduction,
    #[serde(default)]
    report_hz: Vec<f64>,
    coefficients: Option<Coefficients>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Master1 {
    inertia: f64,
    link: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Slave1 {
    inertia: f64,
    damping: f64,
    link: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Controller1 {
    kf: f64,
    kv: f64,
    kp: f64,
}

type Mat = [[f64; 2]; 2];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case2 {
    #[allow(dead_code)]
    dof: u8,
    therapist: Therapist2,
    master: Robot2,
    slave: Robot2,
    controller: Controller2,
    reduction: Reduction,
    #[serde(default)]
    report_hz: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Therapist2 {
    m: Mat,
    b: Mat,
    k: Mat,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Robot2 {
    links: [f64; 2],
    mass_matrix: Mat,
    damping: Mat,
    joint_angles_deg: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Controller2 {
    kf: [f64; 2],
    kv: [f64; 2],
    kp: [f64; 2],
}

pub fn run(args: &Args) -> Result<Value, CliError> {
    let text = read_input(&args.input)?;
    let head: Dof = parse_json(&args.input, &text)?;
    match head.dof {
        1 => one_dof(&parse_json(&args.input, &text)?),
        2 => two_dof(&parse_json(&args.input, &text)?),
        n => Err(LarError::invalid("dof", format!("must be 1 or 2, got {n}")).into()),
    }
}

fn matrix(m: &Mat) -> Matrix2<f64> {
    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
}

fn cplx(z: Complex64) -> Value {
    json!([z.re, z.im])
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

fn desired_json(d: &Desired, zeta_min: f64) -> Value {
    json!({
        "m": d.m, "b": d.b, "k": d.k, "zeta": d.zeta, "cost": d.cost,
        "meets_zeta_min": d.zeta.is_some_and(|z| z >= zeta_min - 1e-9),
    })
}

fn one_dof(case: &Case1) -> Result<Value, CliError> {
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
    let zd = desired_impedance_1dof(case.therapist, &tele)?;
    let desired = match (case.reduction.method, &case.coefficients) {
        (Method::CoefficientsL1, Some(c)) => {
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
        (Method::CoefficientsL1, None) => {
            coefficients_l1(&zd, &opts.bounds).map_err(in_reduction)?
        }
        (Method::MagnitudeFit, Some(_)) => {
            return Err(LarError::invalid(
                "coefficients",
                "only applies to reduction.method = \"coefficients-l1\"",
            )
            .into());
        }
        (Method::MagnitudeFit, None) => magnitude_fit_rational(&zd, &opts).map_err(in_reduction)?,
    };
    let response = frequency_response_hz(&zd, &case.report_hz)?;
    let reduced = Rational::msd_impedance(desired.m, desired.b, desired.k);
    let reduced_response = frequency_response_hz(&reduced, &case.report_hz)?;
    Ok(json!({
        "dof": 1,
        "report_hz": case.report_hz,
        "response": response.into_iter().map(cplx).collect::<Vec<_>>(),
        "reduced_response": reduced_response.into_iter().map(cplx).collect::<Vec<_>>(),
        "zd": { "num": zd.num.descending(), "den": zd.den.descending() },
        "desired": desired_json(&desired, opts.zeta_min),
        "passive": is_passive_msd(desired.m, desired.b, desired.k),
    }))
}

fn robot(field: &str, r: &Robot2) -> Result<([f64; 2], LinearImpedance), LarError> {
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

fn two_dof(case: &Case2) -> Result<Value, CliError> {
    report_freqs(&case.report_hz)?;
    if case.reduction.method != Method::MagnitudeFit {
        return Err(LarError::invalid(
            "reduction.method",
            "2-DOF Z_d (4.46) has no closed-form coefficients: use \"magnitude-fit\"",
        )
        .into());
    }
    let opts = options(&case.reduction)?;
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
        response.push(json!({
            "xx": cplx(z[(0, 0)]), "xy": cplx(z[(0, 1)]),
            "yx": cplx(z[(1, 0)]), "yy": cplx(z[(1, 1)]),
        }));
    }
    let reduced = fit.to_impedance();
    let passivity = passivity_2x2(&reduced.mass, &reduced.damping, &reduced.stiffness);
    Ok(json!({
        "dof": 2,
        "report_hz": case.report_hz,
        "response": response,
        "desired": {
            "x": desired_json(&fit.xx, opts.zeta_min),
            "y": desired_json(&fit.yy, opts.zeta_min),
        },
        "passive": passivity.passive,
        "passivity_conditions": passivity
            .conditions
            .iter()
            .map(|(name, ok)| ((*name).to_owned(), Value::Bool(*ok)))
            .collect::<serde_json::Map<_, _>>(),
    }))
}
