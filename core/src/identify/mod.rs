//! Arm-impedance identification (3.3, 4.3): absorbed energy, perturbation onsets, per-window
//! least squares, VAF, window sweep and selection, and a pooled estimator with confidence
//! intervals. No I/O.
//!
//! Owns: the thesis method (preprocess → onsets → (3.8) fits over the T_w grid → Fig. 3.5
//! selection), our pooled estimator ([`pooled`]), and the per-axis result type the CLI, the
//! server's jobs and the dashboard serialise. Must not touch: filtering kernels (that is
//! [`crate::signal`]), CSV parsing or any file/network I/O (callers pass plain slices), the
//! desired-impedance derivation that consumes the result ([`crate::teleop`]).
//!
//! Data convention: per axis, the handle position (m) and the force applied **by the
//! therapist on the handle** (N), uniformly sampled. The 2-DOF case is two independent 1-DOF
//! problems (decoupled model 4.38), one per axis, each with its own onsets (4.34–4.35).

pub mod onsets;
pub mod pooled;
pub mod preprocess;
mod scratch;
pub mod stats;
mod sums;
pub mod window;

pub use onsets::{OnsetRule, absorbed_energy_j, absorbed_power_w};
pub use pooled::{PooledConfig, PooledEstimate, pooled_estimate};
pub use preprocess::{Kinematics, Preprocess};
pub use window::{NormalSums, Sweep, SweepRow, WindowFit, WindowGrid, select_window, sweep};

use crate::error::{LarError, Result};
use serde::{Deserialize, Serialize};

/// Which estimator produces the reported M, B, K.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// 3.3 / Fig. 3.5: per-perturbation fits, mean of the all-positive fits at the selected T_w.
    Thesis,
    /// [`pooled`]: one least-squares problem over all perturbation windows, with a delayed
    /// voluntary-correction regressor and cluster-bootstrap confidence intervals.
    #[default]
    Pooled,
}

impl Method {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Thesis => "thesis",
            Self::Pooled => "pooled",
        }
    }
}

/// 95 % confidence intervals `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ci95 {
    pub m: [f64; 2],
    pub b: [f64; 2],
    pub k: [f64; 2],
}

/// The identified impedance of one axis, as the CLI and the server report it.
///
/// - `window_ms`: the selected T_w (thesis) or the pooled window (pooled).
/// - `n_positive`: all-positive fits at T_w (thesis), or perturbation windows pooled (pooled).
/// - `n_total`: detected perturbation onsets.
/// - `vaf`: mean VAF (3.10) of the all-positive fits (thesis) or the VAF of the pooled fit
///   over all pooled samples (pooled), percent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisIdentification {
    pub m: f64,
    pub b: f64,
    pub k: f64,
    pub window_ms: u32,
    pub n_positive: usize,
    pub n_total: usize,
    pub vaf: f64,
    pub onsets_s: Vec<f64>,
    pub ci95: Ci95,
    pub reliable: bool,
}

/// Settings shared by both methods; [`Default`] is the thesis's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct IdentifyConfig {
    pub preprocess: Preprocess,
    pub onsets: OnsetRule,
    pub grid: WindowGrid,
    pub pooled: PooledConfig,
}

/// The thesis method's full output: the sweep table (Fig. 3.6) and the selected window.
#[derive(Debug, Clone, PartialEq)]
pub struct ThesisIdentification {
    pub sweep: Sweep,
    /// Index into `sweep.table` (Fig. 3.5).
    pub selected: usize,
    pub result: AxisIdentification,
}

/// The largest relative CI half-width (of M, B, K) for which an estimate may be `reliable`.
pub const MAX_RELATIVE_HALF_WIDTH: f64 = 0.5;
/// The fewest perturbations for which an estimate may be `reliable` (a confidence interval from
/// fewer than three independent perturbations is not credible).
pub const MIN_RELIABLE_PERTURBATIONS: usize = 3;

fn relative_half_width(ci: &[f64; 2], value: f64) -> f64 {
    0.5 * (ci[1] - ci[0]) / value.abs()
}

pub(crate) fn ci_narrow(ci: &Ci95, m: f64, b: f64, k: f64) -> bool {
    [(ci.m, m), (ci.b, b), (ci.k, k)]
        .iter()
        .all(|(c, v)| relative_half_width(c, *v) <= MAX_RELATIVE_HALF_WIDTH)
}

/// Preprocess one axis and detect its onsets; errors (`Infeasible`, naming `axis`) when fewer
/// than two perturbations are found.
pub fn prepare_axis(
    axis: &str,
    position_m: &[f64],
    force_n: &[f64],
    sample_rate_hz: f64,
    cfg: &IdentifyConfig,
) -> Result<(Kinematics, Vec<usize>)> {
    let kin = cfg.preprocess.apply(position_m, force_n, sample_rate_hz)?;
    let mut power = scratch::take(kin.len());
    onsets::absorbed_power_into(&kin.f_n, &kin.v_m_s, &mut power);
    let onsets = cfg.onsets.detect(&power, sample_rate_hz);
    scratch::give(power);
    let onsets = onsets?;
    if onsets.len() < 2 {
        return Err(LarError::infeasible(
            axis,
            format!(
                "fewer than two perturbations detected (found {}; an onset needs an absorbed-energy rise of at least {} J within {} s)",
                onsets.len(),
                cfg.onsets.min_rise_j,
                cfg.onsets.look_ahead_s
            ),
        ));
    }
    Ok((kin, onsets))
}

/// The thesis method (3.3, Fig. 3.5) on prepared data.
///
/// Reported M, B, K are the means of the all-positive fits at the selected T_w; the CI is
/// `mean ± t₀.₉₇₅(n−1) · sd/√n` over those fits (the perturbations are independent events, so
/// their estimates are treated as i.i.d.). `reliable` = at least
/// [`MIN_RELIABLE_PERTURBATIONS`] all-positive fits and every relative CI half-width at most
/// [`MAX_RELATIVE_HALF_WIDTH`] (the VAF ≥ 95 constraint holds by construction).
pub fn thesis_method(
    axis: &str,
    kin: &Kinematics,
    onsets: &[usize],
    cfg: &IdentifyConfig,
) -> Result<ThesisIdentification> {
    let sw = sweep(kin, onsets, &cfg.grid);
    let Some(selected) = select_window(&sw.table, cfg.grid.vaf_min) else {
        return Err(LarError::infeasible(
            axis,
            format!(
                "no window in [{}, {}] ms gave all-positive fits with mean VAF >= {}",
                cfg.grid.min_ms, cfg.grid.max_ms, cfg.grid.vaf_min
            ),
        ));
    };
    let row = sw.table[selected];
    let positive: Vec<WindowFit> = sw
        .fits
        .iter()
        .filter_map(|f| f[selected])
        .filter(WindowFit::all_positive)
        .collect();
    let n = positive.len();
    let ci_of = |get: fn(&WindowFit) -> f64| -> [f64; 2] {
        let values: Vec<f64> = positive.iter().map(get).collect();
        if n < 2 {
            return [f64::NEG_INFINITY, f64::INFINITY];
        }
        let (mean, sd) = stats::mean_sd(&values);
        let half = stats::t_975(n - 1) * sd / (n as f64).sqrt();
        [mean - half, mean + half]
    };
    let ci95 = Ci95 {
        m: ci_of(|f| f.m),
        b: ci_of(|f| f.b),
        k: ci_of(|f| f.k),
    };
    let reliable =
        n >= MIN_RELIABLE_PERTURBATIONS && ci_narrow(&ci95, row.mean_m, row.mean_b, row.mean_k);
    let result = AxisIdentification {
        m: row.mean_m,
        b: row.mean_b,
        k: row.mean_k,
        window_ms: row.window_ms,
        n_positive: row.n_positive,
        n_total: onsets.len(),
        vaf: row.mean_vaf,
        onsets_s: onsets_s(onsets, kin.sample_rate_hz),
        ci95,
        reliable,
    };
    Ok(ThesisIdentification {
        sweep: sw,
        selected,
        result,
    })
}

pub(crate) fn onsets_s(onsets: &[usize], sample_rate_hz: f64) -> Vec<f64> {
    onsets.iter().map(|&i| i as f64 / sample_rate_hz).collect()
}

/// Identify one axis from its recorded position and force with `method`.
pub fn identify_axis(
    axis: &str,
    position_m: &[f64],
    force_n: &[f64],
    sample_rate_hz: f64,
    method: Method,
    cfg: &IdentifyConfig,
) -> Result<AxisIdentification> {
    let (kin, onsets) = prepare_axis(axis, position_m, force_n, sample_rate_hz, cfg)?;
    let result = match method {
        Method::Thesis => thesis_method(axis, &kin, &onsets, cfg).map(|t| t.result),
        Method::Pooled => pooled_estimate(axis, &kin, &onsets, &cfg.pooled).map(|p| p.result),
    };
    kin.recycle();
    result
}

#[cfg(test)]
mod tests;
