//! Absolute-stability criteria evaluated on a frequency sweep: Llewellyn's two-port conditions
//! (Lemma 5.4, (5.5)) and the three-port conditions (Lemma 5.5, (5.6)–(5.11)), applied to a
//! network that may already be augmented by its terminations (section 5.3.2), so the same code
//! gives (5.14), (5.17)–(5.18) and every other combination.
//!
//! Margins are reported in impedance units so that conditions can be compared: a product
//! condition `x ≥ 0` of two impedances is reported as `sign(x)·√(|x|/2)`, of three as
//! `sign(x)·∛(|x|/2)`; the overall margin is the smallest of them.
//!
//! Each verdict also carries a [`Curve`]: every condition's value on a log grid of at most
//! [`CURVE_POINTS`] frequencies over the same range, for plotting (the margin itself comes
//! from the finer, refined sweep, so the curve's minimum is never below it).

use super::network::Network;
use super::poles::{PoleCheck, pole_condition};
use crate::error::{LarError, Result, positive};
use nalgebra::DMatrix;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A logarithmic frequency grid `[min, max]` rad/s with `points` samples, refined by the sweep
/// near each condition's worst point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrequencyGrid {
    pub min_rad_s: f64,
    pub max_rad_s: f64,
    pub points: usize,
}

impl FrequencyGrid {
    /// Validated grid: `0 < min < max`, `points ≥ 2` (and at most 10⁶).
    pub fn new(min_rad_s: f64, max_rad_s: f64, points: usize) -> Result<Self> {
        positive("omega_rad_s.min", min_rad_s)?;
        positive("omega_rad_s.max", max_rad_s)?;
        if max_rad_s <= min_rad_s {
            return Err(LarError::invalid(
                "omega_rad_s.max",
                format!("must exceed omega_rad_s.min = {min_rad_s}, got {max_rad_s}"),
            ));
        }
        if !(2..=1_000_000).contains(&points) {
            return Err(LarError::invalid(
                "omega_rad_s.points",
                format!("must be in [2, 1000000], got {points}"),
            ));
        }
        Ok(Self {
            min_rad_s,
            max_rad_s,
            points,
        })
    }

    /// A wide default, 10⁻³ … 10⁴ rad/s, 2000 points.
    pub fn wide() -> Self {
        Self {
            min_rad_s: 1e-3,
            max_rad_s: 1e4,
            points: 2000,
        }
    }

    /// The grid's frequencies, log-spaced.
    pub fn omegas(&self) -> Vec<f64> {
        log_space(self.min_rad_s, self.max_rad_s, self.points)
    }
}

fn log_space(a: f64, b: f64, n: usize) -> Vec<f64> {
    let (la, lb) = (a.ln(), b.ln());
    (0..n)
        .map(|i| (la + (lb - la) * i as f64 / (n - 1) as f64).exp())
        .collect()
}

/// Minimise each of several functions of ω over `grid`, refining around each one's worst grid
/// point (four rounds of 33 log-spaced points between its neighbours). Returns `(min, argmin)`
/// per function.
pub fn sweep_minima<const K: usize>(
    grid: &FrequencyGrid,
    f: impl Fn(f64) -> [f64; K],
) -> [(f64, f64); K] {
    let argmin = |v: &[f64]| {
        v.iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i)
    };
    let omegas = grid.omegas();
    let values: Vec<[f64; K]> = omegas.iter().map(|&w| f(w)).collect();
    std::array::from_fn(|k| {
        let column: Vec<f64> = values.iter().map(|v| v[k]).collect();
        let mut i = argmin(&column);
        let (mut best, mut best_w) = (column[i], omegas[i]);
        let mut sub = omegas.clone();
        for _ in 0..4 {
            let lo = sub[i.saturating_sub(1)];
            let hi = sub[(i + 1).min(sub.len() - 1)];
            if hi <= lo {
                break;
            }
            sub = log_space(lo, hi, 33);
            let vals: Vec<f64> = sub.iter().map(|&w| f(w)[k]).collect();
            i = argmin(&vals);
            if vals[i] < best {
                best = vals[i];
                best_w = sub[i];
            }
        }
        (best, best_w)
    })
}

/// How the square roots `√(Z_ij Z_ji)` of (5.11) are taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Branch {
    /// Principal roots, each `Re√· ≥ 0`: the literal reading of (5.11), and the one from which
    /// the closed form (5.20) follows exactly.
    Principal,
    /// Roots of the symmetrised matrix `D·Z·D⁻¹` (`z_ij = Z_ij·d_i/d_j`), whose product must
    /// satisfy `z12·z23·z31 = Z12·Z23·Z31`. Then (5.10)–(5.11) are the leading minors of
    /// `Re(D Z D⁻¹)`, i.e. passivity of the symmetrised network, which is equivalent to
    /// absolute stability. Stricter than [`Branch::Principal`] whenever `Re(Z12 Z23 Z31)`
    /// is negative.
    Consistent,
}

/// Which lemma to apply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Criterion {
    /// Lemma 5.4 (Llewellyn), two-port.
    TwoPort,
    /// Lemma 5.5, three-port, with the corrected sign of (5.10) (NOTES.md).
    ThreePort(Branch),
}

/// One frequency-domain condition's worst value.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConditionReport {
    /// e.g. `"Re(Z11) >= 0 (5.5)"`.
    pub name: String,
    /// Minimum over the (refined) grid, in impedance units (see the module docs).
    pub min_value: f64,
    pub worst_omega_rad_s: f64,
    pub holds: bool,
}

/// Most frequencies in a [`Curve`].
pub const CURVE_POINTS: usize = 400;

/// The frequency conditions of a verdict sampled over its grid's range, for plotting.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Curve {
    /// Log-spaced, `min(grid.points, CURVE_POINTS)` frequencies from the grid's min to max.
    pub omega_rad_s: Vec<f64>,
    /// Condition name (as in [`ConditionReport::name`]) → its value at each frequency
    /// (impedance units, like `min_value`).
    pub conditions: BTreeMap<String, Vec<f64>>,
}

/// The verdict of one criterion on one (augmented) network.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    pub stable: bool,
    /// Smallest condition value over the grid (impedance units); negative when a frequency
    /// condition fails.
    pub margin: f64,
    pub worst_omega_rad_s: f64,
    /// The first failing pole condition, else the frequency condition with the most negative
    /// value, else `None`.
    pub failed_condition: Option<String>,
    pub conditions: Vec<ConditionReport>,
    /// Pole conditions on `Z_ii` (named `"poles of Z11"`, …).
    pub poles: Vec<(String, PoleCheck)>,
    /// Every frequency condition over the grid's range (at most [`CURVE_POINTS`] points).
    pub curve: Curve,
}

/// The (5.6) check: `max_ω |Z13 Z21 Z32 − Z12 Z23 Z31| / (|Z13 Z21 Z32| + |Z12 Z23 Z31|)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Symmetrization {
    pub holds: bool,
    pub residual: f64,
}

/// Relative residual of the symmetrisation condition (5.6) over the grid.
pub fn symmetrization(net: &Network, grid: &FrequencyGrid) -> Option<Symmetrization> {
    if net.ports() != 3 {
        return None;
    }
    let mut worst = 0.0_f64;
    for w in grid.omegas() {
        let z = net.eval_jw(w);
        let a = z[(0, 2)] * z[(1, 0)] * z[(2, 1)];
        let b = z[(0, 1)] * z[(1, 2)] * z[(2, 0)];
        let scale = a.norm() + b.norm();
        if scale > 0.0 {
            worst = worst.max((a - b).norm() / scale);
        }
    }
    Some(Symmetrization {
        holds: worst <= 1e-9,
        residual: worst,
    })
}

fn signed_root(x: f64, k: i32) -> f64 {
    let m = (x.abs() / 2.0).powf(1.0 / k as f64);
    if x < 0.0 { -m } else { m }
}

/// `(|P| + Re P)/2 = (Re √P)²` for `P = Z_ij Z_ji`, written as `(Im P)²/(2(|P| − Re P))` when
/// `Re P < 0` to avoid cancellation (at low frequency `|P|` and `−Re P` both grow like 1/ω²).
fn pair(z: &DMatrix<Complex64>, i: usize, j: usize) -> f64 {
    let p = z[(i, j)] * z[(j, i)];
    if p.re < 0.0 {
        p.im * p.im / (2.0 * (p.norm() - p.re))
    } else {
        (p.norm() + p.re) / 2.0
    }
}

/// The frequency conditions of the chosen lemma at one `Z(jω)`, normalised to impedance units.
fn two_port_values(z: &DMatrix<Complex64>) -> [f64; 3] {
    let (r11, r22) = (z[(0, 0)].re, z[(1, 1)].re);
    [r11, r22, signed_root(2.0 * (r11 * r22 - pair(z, 0, 1)), 2)]
}

fn three_port_values(z: &DMatrix<Complex64>, branch: Branch) -> [f64; 7] {
    let r = |i: usize| z[(i, i)].re;
    let (r11, r22, r33) = (r(0), r(1), r(2));
    let p12 = z[(0, 1)] * z[(1, 0)];
    let p13 = z[(0, 2)] * z[(2, 0)];
    let p23 = z[(1, 2)] * z[(2, 1)];
    let s12 = p12.sqrt();
    let s13 = p13.sqrt();
    let s23 = match branch {
        Branch::Principal => p23.sqrt(),
        Branch::Consistent => {
            let d = s12 * s13;
            if d.norm() > 0.0 {
                z[(0, 1)] * z[(1, 2)] * z[(2, 0)] / d
            } else {
                p23.sqrt()
            }
        }
    };
    let det2 = r11 * r22 * r33 - r11 * pair(z, 1, 2) - r22 * pair(z, 0, 2) - r33 * pair(z, 0, 1)
        + 2.0 * s12.re * s13.re * s23.re;
    [
        r11,
        r22,
        r33,
        signed_root(2.0 * (r11 * r22 - pair(z, 0, 1)), 2),
        signed_root(2.0 * (r11 * r33 - pair(z, 0, 2)), 2),
        signed_root(2.0 * (r22 * r33 - pair(z, 1, 2)), 2),
        signed_root(2.0 * det2, 3),
    ]
}

const TWO_PORT_NAMES: [&str; 3] = [
    "Re(Z11) >= 0 (5.5)",
    "Re(Z22) >= 0 (5.5)",
    "2Re(Z11)Re(Z22) - Re(Z12Z21) - |Z12Z21| >= 0 (5.5)",
];

const THREE_PORT_NAMES: [&str; 7] = [
    "Re(Z11) >= 0 (5.7)",
    "Re(Z22) >= 0 (5.8)",
    "Re(Z33) >= 0 (5.9)",
    "2Re(Z11)Re(Z22) - |Z12Z21| - Re(Z12Z21) >= 0 (5.10, corrected sign)",
    "2Re(Z11)Re(Z33) - |Z13Z31| - Re(Z13Z31) >= 0 (principal minor 1,3)",
    "2Re(Z22)Re(Z33) - |Z23Z32| - Re(Z23Z32) >= 0 (principal minor 2,3)",
    "three-port determinant condition (5.11)",
];

/// Per condition: (minimum, its ω) of the refined sweep; the names; per curve frequency, every
/// condition's value.
type Sweep = (Vec<(f64, f64)>, &'static [&'static str], Vec<Vec<f64>>);

/// Apply `criterion` to `net` (already augmented if terminations are not merely passive) on
/// `grid`. Lemma 5.5 presumes (5.6); check it separately with [`symmetrization`].
pub fn evaluate(net: &Network, criterion: Criterion, grid: &FrequencyGrid) -> Result<Verdict> {
    let n = net.ports();
    let curve_omegas = log_space(
        grid.min_rad_s,
        grid.max_rad_s,
        grid.points.min(CURVE_POINTS),
    );
    let (minima, names, samples): Sweep = match (criterion, n) {
        (Criterion::TwoPort, 2) => {
            let f = |w| two_port_values(&net.eval_jw(w));
            (
                sweep_minima(grid, f).to_vec(),
                &TWO_PORT_NAMES,
                curve_omegas.iter().map(|&w| f(w).to_vec()).collect(),
            )
        }
        (Criterion::ThreePort(b), 3) => {
            let f = |w| three_port_values(&net.eval_jw(w), b);
            (
                sweep_minima(grid, f).to_vec(),
                &THREE_PORT_NAMES,
                curve_omegas.iter().map(|&w| f(w).to_vec()).collect(),
            )
        }
        _ => {
            return Err(LarError::invalid(
                "network",
                format!("criterion {criterion:?} does not apply to a {n}-port"),
            ));
        }
    };
    let poles: Vec<(String, PoleCheck)> = (0..n)
        .map(|i| {
            (
                format!("poles of Z{0}{0} (Lemma 5.4 conditions 1-2)", i + 1),
                pole_condition(net.entry(i, i)),
            )
        })
        .collect();
    let conditions: Vec<ConditionReport> = minima
        .iter()
        .zip(names.iter())
        .map(|(&(v, w), name)| ConditionReport {
            name: (*name).to_owned(),
            min_value: v,
            worst_omega_rad_s: w,
            holds: v >= 0.0,
        })
        .collect();
    let worst = conditions
        .iter()
        .min_by(|a, b| a.min_value.total_cmp(&b.min_value));
    let (margin, worst_omega_rad_s) =
        worst.map_or((f64::NAN, f64::NAN), |c| (c.min_value, c.worst_omega_rad_s));
    if !margin.is_finite() {
        return Err(LarError::infeasible(
            "network",
            "a condition is not finite on the grid (a pole on the jω axis inside the grid?)",
        ));
    }
    let failed_condition = poles
        .iter()
        .find(|(_, p)| !p.ok)
        .map(|(name, p)| format!("{name}: {}", p.reason.clone().unwrap_or_default()))
        .or_else(|| worst.filter(|c| !c.holds).map(|c| c.name.clone()));
    let curve = Curve {
        conditions: names
            .iter()
            .enumerate()
            .map(|(k, name)| ((*name).to_owned(), samples.iter().map(|v| v[k]).collect()))
            .collect(),
        omega_rad_s: curve_omegas,
    };
    Ok(Verdict {
        stable: failed_condition.is_none(),
        margin,
        worst_omega_rad_s,
        failed_condition,
        conditions,
        poles,
        curve,
    })
}
