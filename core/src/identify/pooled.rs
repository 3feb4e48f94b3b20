//! Our estimator: all perturbation windows pooled into one least-squares problem, with an extra
//! regressor for a delayed voluntary correction, and cluster-bootstrap confidence intervals.
//!
//! Model, on changes from each onset `t_p` (as 3.8) over `[t_p, t_p + T]`:
//! `M Δÿ + B Δẏ + K Δy + K_c Δy_τ = −Δf`, with `Δy_τ(t) = y(t − τ) − y(t_p − τ)`: after a reflex
//! delay `τ` the therapist adds a corrective force proportional to the delayed position error
//! (3.3: voluntary reactions "kick in" after 100–150 ms and bias the passive fit). `τ` is chosen
//! on a grid by minimum pooled residual; the fit without the correction term is used instead
//! when the correction does not reduce the pooled residual by at least
//! [`PooledConfig::min_correction_gain`] or comes out negative (not a correction). The delay is
//! searched on a 10 ms grid, then on a 1 ms grid within one coarse step of the best: the fit is
//! sensitive to `τ` (a 10 ms error moves M by ~10 %, the acceleration regressor being nearly
//! collinear with the delayed position), and a real reflex delay is not a multiple of 10 ms.
//!
//! Postural drift: while holding the zero position the therapist adds a slow, unmeasured
//! postural force (sway, 3.3.2). It is the equation error of the model, it is correlated with the
//! regressors (it moves the handle), and over a window it wanders far more than the sensor noise
//! — without it the estimator is exact to < 1 %. Its spectrum falls steeply above a fraction of
//! a hertz while the pushes excite 1–5 Hz, so the regression is pre-whitened
//! ([`PooledConfig::drift_corner_hz`]; default a random-walk drift, i.e. the time derivative of
//! every signal), which is the generalised least squares for that error model. The per-window
//! intercept of the differenced equation is then a per-window drift rate.
//!
//! Confidence intervals: the residuals are strongly autocorrelated within a window (5 Hz
//! filtering), so the LS covariance `σ²(XᵀX)⁻¹` would be far too narrow. We resample whole
//! perturbation windows with replacement (a cluster/block bootstrap: windows are separated by
//! at least the refractory time and are treated as independent; the autocorrelation inside a
//! window is kept), re-select `τ` in each replicate, and report the 2.5/97.5 % percentiles,
//! widened about the estimate by the small-sample factor `√(n/(n−1))·t₀.₉₇₅(n−1)/z₀.₉₇₅`.
//! Each window's sums are precomputed, so a replicate is a weighted sum of them plus a few
//! small solves; the replicates run in parallel (rayon), each deterministic on its own.

use super::stats::{quantile_sorted, t_975};
use super::window::{WindowGrid, solve_scaled3};
use super::{AxisIdentification, Ci95, Kinematics, MIN_RELIABLE_PERTURBATIONS, ci_narrow, sums};
use crate::error::{LarError, Result, positive};
use nalgebra::{DMatrix, Matrix3, Matrix4, SymmetricEigen, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Settings of the pooled estimator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PooledConfig {
    /// Pooled window after each onset, ms.
    pub window_ms: u32,
    /// Delay grid for the correction regressor, ms (`τ < window_ms`).
    pub delay_min_ms: u32,
    pub delay_max_ms: u32,
    pub delay_step_ms: u32,
    /// Step of the refinement grid searched within one coarse step of the coarse grid's best
    /// delay, ms (0, or not below `delay_step_ms`: no refinement).
    pub delay_refine_step_ms: u32,
    /// Give every window its own intercept (fit the changes about the window's mean instead of
    /// about the single onset sample, whose noise would otherwise offset the whole window).
    pub per_window_intercept: bool,
    /// Also give every window its own linear trend (a slow drift of the postural force).
    pub per_window_trend: bool,
    /// Model the delayed correction at all.
    pub delayed_correction: bool,
    /// Minimum relative reduction of the pooled residual sum of squares for the correction term
    /// to be kept.
    pub min_correction_gain: f64,
    /// Pre-whitening of the residual, modelled as postural drift: first-order low-pass noise
    /// with this corner, Hz. Every signal `q` of the regression is replaced by
    /// `2π f_c · q + q̇` before the sums are taken; `Some(0.0)` is a random-walk drift (pure
    /// differencing), `None` no whitening.
    pub drift_corner_hz: Option<f64>,
    pub bootstrap_replicates: usize,
    /// Seed of the bootstrap (results are deterministic).
    pub bootstrap_seed: u64,
    /// `reliable` needs at least this pooled VAF, percent.
    pub min_vaf: f64,
    /// `reliable` needs the Jacobi-scaled normal matrix's condition number at most this.
    pub max_condition: f64,
}

impl Default for PooledConfig {
    fn default() -> Self {
        Self {
            window_ms: 800,
            delay_min_ms: 100,
            delay_max_ms: 400,
            delay_step_ms: 10,
            delay_refine_step_ms: 1,
            per_window_intercept: true,
            per_window_trend: false,
            delayed_correction: true,
            min_correction_gain: 0.25,
            drift_corner_hz: Some(0.0),
            bootstrap_replicates: 1000,
            bootstrap_seed: 0x7a4d_0001,
            min_vaf: 90.0,
            max_condition: 1e7,
        }
    }
}

/// The pooled fit's details; `result` is what the CLI reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PooledEstimate {
    pub result: AxisIdentification,
    /// The selected correction delay and stiffness (`None` when the correction term was dropped).
    pub correction_delay_s: Option<f64>,
    pub correction_stiffness_n_m: Option<f64>,
    /// Relative reduction of the pooled residual sum of squares by the best correction term
    /// (whether or not it was kept); 0 when the correction is not modelled.
    pub correction_rss_gain: f64,
    /// Condition number of the Jacobi-scaled normal matrix of the selected model.
    pub condition: f64,
}

const BASE: usize = 20; // A00 A01 A02 A11 A12 A22 | b0 b1 b2 | zz | sx0 sx1 sx2 | sz | n | tx0 tx1 tx2 | tz | tt
const PER_DELAY: usize = 7; // A03 A13 A23 A33 | b3 | sx3 | tx3

/// A pooled model's solution and fit statistics.
#[derive(Debug, Clone, Copy)]
struct Solved {
    theta: Vector4<f64>,
    rss: f64,
    vaf: f64,
    /// The normal matrix (zero-padded to 4×4 for the 3-regressor model) and its dimension.
    normal: Matrix4<f64>,
    dim: usize,
}

/// Solve the pooled model from summed statistics `s` (a row of length BASE + PER_DELAY·n_delay)
/// for delay index `d` (`None`: the 3-regressor model).
fn solve(s: &[f64], d: Option<usize>) -> Option<Solved> {
    let a3 = Matrix3::new(s[0], s[1], s[2], s[1], s[3], s[4], s[2], s[4], s[5]);
    let b3 = Vector3::new(s[6], s[7], s[8]);
    let (zz, sz, n) = (s[9], s[13], s[14]);
    let sx3 = Vector3::new(s[10], s[11], s[12]);
    let (theta, a, b, sx) = match d {
        None => {
            let t = solve_scaled3(&a3, &b3)?;
            let mut a = Matrix4::zeros();
            a.fixed_view_mut::<3, 3>(0, 0).copy_from(&a3);
            (
                Vector4::new(t[0], t[1], t[2], 0.0),
                a,
                Vector4::new(b3[0], b3[1], b3[2], 0.0),
                Vector4::new(sx3[0], sx3[1], sx3[2], 0.0),
            )
        }
        Some(d) => {
            let e = &s[BASE + PER_DELAY * d..BASE + PER_DELAY * (d + 1)];
            let mut a = Matrix4::zeros();
            a.fixed_view_mut::<3, 3>(0, 0).copy_from(&a3);
            for i in 0..3 {
                a[(i, 3)] = e[i];
                a[(3, i)] = e[i];
            }
            a[(3, 3)] = e[3];
            let b = Vector4::new(b3[0], b3[1], b3[2], e[4]);
            let sx = Vector4::new(sx3[0], sx3[1], sx3[2], e[5]);
            (solve_scaled4(&a, &b)?, a, b, sx)
        }
    };
    let rss = (zz - 2.0 * theta.dot(&b) + theta.dot(&(a * theta))).max(0.0);
    let sum_r = -sz + theta.dot(&sx);
    let var_r = (rss / n - (sum_r / n).powi(2)).max(0.0);
    let var_f = zz / n - (sz / n).powi(2);
    Some(Solved {
        theta,
        rss,
        vaf: 100.0 * (1.0 - var_r / var_f),
        normal: a,
        dim: if d.is_some() { 4 } else { 3 },
    })
}

fn solve_scaled4(a: &Matrix4<f64>, b: &Vector4<f64>) -> Option<Vector4<f64>> {
    let d = Vector4::new(a[(0, 0)], a[(1, 1)], a[(2, 2)], a[(3, 3)]);
    if d.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
        return None;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = Matrix4::from_fn(|i, j| a[(i, j)] * s[i] * s[j]);
    let y = scaled.cholesky()?.solve(&b.component_mul(&s));
    let theta = y.component_mul(&s);
    theta.iter().all(|v| v.is_finite()).then_some(theta)
}

/// Condition number of the leading `dim`×`dim` block after Jacobi scaling.
fn scaled_condition(a: &Matrix4<f64>, dim: usize) -> f64 {
    let block = DMatrix::from_fn(dim, dim, |i, j| a[(i, j)] / (a[(i, i)] * a[(j, j)]).sqrt());
    let eig = SymmetricEigen::new(block).eigenvalues;
    let max = eig.iter().cloned().fold(f64::MIN, f64::max);
    let min = eig.iter().cloned().fold(f64::MAX, f64::min);
    if min > 0.0 { max / min } else { f64::INFINITY }
}

/// The delay index whose 4-regressor model has the least residual sum of squares, from one
/// factorisation of the shared 3×3 block: adding the regressor `x₄` lowers the RSS of the
/// 3-regressor model by `(b₄ − a₄ᵀθ₃)² / (a₄₄ − a₄ᵀ A₃⁻¹ a₄)` (a Schur complement), so each
/// candidate costs two 3-vector triangular solves instead of a 4×4 factorisation.
fn best_delay(s: &[f64], n_delay: usize, theta3: &Vector3<f64>) -> Option<usize> {
    let a3 = Matrix3::new(s[0], s[1], s[2], s[1], s[3], s[4], s[2], s[4], s[5]);
    let diag = Vector3::new(a3[(0, 0)], a3[(1, 1)], a3[(2, 2)]);
    if diag.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
        return None;
    }
    let sc = diag.map(|v| 1.0 / v.sqrt());
    let chol = Matrix3::from_fn(|i, j| a3[(i, j)] * sc[i] * sc[j]).cholesky()?;
    // a₄ᵀ A₃⁻¹ a₄ = ‖L⁻¹ S a₄‖² for the scaled factor S A₃ S = L Lᵀ: one forward substitution
    // per candidate, written out for the 3×3 factor (this runs for every delay of every
    // bootstrap replicate).
    let l = chol.l();
    let inv = [1.0 / l[(0, 0)], 1.0 / l[(1, 1)], 1.0 / l[(2, 2)]];
    let (l10, l20, l21) = (l[(1, 0)], l[(2, 0)], l[(2, 1)]);
    (0..n_delay)
        .filter_map(|d| {
            let e = &s[BASE + PER_DELAY * d..BASE + PER_DELAY * (d + 1)];
            let a4 = Vector3::new(e[0], e[1], e[2]);
            let w0 = e[0] * sc[0] * inv[0];
            let w1 = (e[1] * sc[1] - l10 * w0) * inv[1];
            let w2 = (e[2] * sc[2] - l20 * w0 - l21 * w1) * inv[2];
            let schur = e[3] - (w0 * w0 + w1 * w1 + w2 * w2);
            // A candidate (numerically) collinear with the passive regressors explains nothing.
            if schur.is_nan() || schur <= 1e-10 * e[3] {
                return None;
            }
            let r = e[4] - a4.dot(theta3);
            Some((d, r * r / schur))
        })
        .max_by(|x, y| x.1.total_cmp(&y.1))
        .map(|(d, _)| d)
}

/// The best model for summed statistics `s`: `(delay index or None, solution, RSS gain of the
/// best correction)`.
fn best_model(
    s: &[f64],
    n_delay: usize,
    cfg: &PooledConfig,
) -> Option<(Option<usize>, Solved, f64)> {
    let base = solve(s, None)?;
    if !cfg.delayed_correction {
        return Some((None, base, 0.0));
    }
    let theta3 = Vector3::new(base.theta[0], base.theta[1], base.theta[2]);
    let best = best_delay(s, n_delay, &theta3).and_then(|d| solve(s, Some(d)).map(|sol| (d, sol)));
    match best {
        Some((d, sol)) => {
            let gain = if base.rss > 0.0 {
                1.0 - sol.rss / base.rss
            } else {
                0.0
            };
            if sol.theta[3] > 0.0 && gain >= cfg.min_correction_gain {
                Some((Some(d), sol, gain))
            } else {
                Some((None, base, gain))
            }
        }
        None => Some((None, base, 0.0)),
    }
}

/// Replace one window's raw sums by the sums of its mean-removed rows (a per-window intercept):
/// `XᵀX − Σx Σxᵀ/n`, `Xᵀz − Σx Σz/n`, `zᵀz − (Σz)²/n`, and `Σx = Σz = 0`.
fn center(row: &mut [f64], n_delay: usize) {
    let n = row[14];
    let (sx, sz) = ([row[10], row[11], row[12]], row[13]);
    let mut k = 0;
    for i in 0..3 {
        for j in i..3 {
            row[k] -= sx[i] * sx[j] / n;
            k += 1;
        }
    }
    for i in 0..3 {
        row[6 + i] -= sx[i] * sz / n;
    }
    row[9] -= sz * sz / n;
    for d in 0..n_delay {
        let e = &mut row[BASE + PER_DELAY * d..BASE + PER_DELAY * (d + 1)];
        let s4 = e[5];
        for i in 0..3 {
            e[i] -= sx[i] * s4 / n;
        }
        e[3] -= s4 * s4 / n;
        e[4] -= s4 * sz / n;
        e[5] = 0.0;
    }
    row[10..14].iter_mut().for_each(|v| *v = 0.0);
}

/// Also project out each window's linear trend (after [`center`]; the trend regressor is
/// orthogonal to the intercept because time is centred on the window).
fn detrend(row: &mut [f64], n_delay: usize) {
    let tt = row[19];
    if tt <= 0.0 {
        return;
    }
    let (tx, tz) = ([row[15], row[16], row[17]], row[18]);
    let mut k = 0;
    for i in 0..3 {
        for j in i..3 {
            row[k] -= tx[i] * tx[j] / tt;
            k += 1;
        }
    }
    for i in 0..3 {
        row[6 + i] -= tx[i] * tz / tt;
    }
    row[9] -= tz * tz / tt;
    for d in 0..n_delay {
        let e = &mut row[BASE + PER_DELAY * d..BASE + PER_DELAY * (d + 1)];
        let t4 = e[6];
        for i in 0..3 {
            e[i] -= tx[i] * t4 / tt;
        }
        e[3] -= t4 * t4 / tt;
        e[4] -= t4 * tz / tt;
        e[6] = 0.0;
    }
    row[15..20].iter_mut().for_each(|v| *v = 0.0);
}

/// Per-window sums for every window of `T` samples after an onset, one row per usable onset.
/// The signals the pooled regression is built from (acceleration, velocity, position, force),
/// after any pre-whitening: a view of the prepared data that computes them only over the
/// samples a window needs, so the whole record is never copied.
struct Series<'a> {
    kin: &'a Kinematics,
    /// `2π f_c` of the whitening, `None`: the signals as they are.
    w0: Option<f64>,
    inv_dt: f64,
    inv_2dt: f64,
}

#[derive(Debug, Clone, Copy)]
enum Signal {
    A,
    V,
    P,
    F,
}

impl<'a> Series<'a> {
    fn new(kin: &'a Kinematics, corner_hz: Option<f64>) -> Self {
        let dt_s = 1.0 / kin.sample_rate_hz;
        Self {
            kin,
            w0: corner_hz.map(|fc| std::f64::consts::TAU * fc),
            inv_dt: 1.0 / dt_s,
            inv_2dt: 0.5 / dt_s,
        }
    }

    fn len(&self) -> usize {
        self.kin.len()
    }

    /// `numpy.gradient(x)[i]` (as [`crate::signal::gradient`]), for `x.len() >= 2`.
    fn gradient_at(&self, x: &[f64], i: usize) -> f64 {
        let n = x.len();
        if i == 0 {
            (x[1] - x[0]) * self.inv_dt
        } else if i == n - 1 {
            (x[n - 1] - x[n - 2]) * self.inv_dt
        } else {
            (x[i + 1] - x[i - 1]) * self.inv_2dt
        }
    }

    /// `signal` over `range` into `out` (cleared first): `w0 · q + q̇` when whitened, where q̇ of
    /// the position and velocity are the prepared velocity and acceleration.
    fn fill(&self, signal: Signal, range: std::ops::Range<usize>, out: &mut Vec<f64>) {
        let k = self.kin;
        let raw = match signal {
            Signal::A => &k.a_m_s2,
            Signal::V => &k.v_m_s,
            Signal::P => &k.p_m,
            Signal::F => &k.f_n,
        };
        out.clear();
        let Some(w0) = self.w0 else {
            out.extend_from_slice(&raw[range]);
            return;
        };
        match signal {
            Signal::A | Signal::F => {
                out.extend(range.map(|i| w0 * raw[i] + self.gradient_at(raw, i)));
            }
            Signal::V => out.extend(range.map(|i| w0 * raw[i] + k.a_m_s2[i])),
            Signal::P => out.extend(range.map(|i| w0 * raw[i] + k.v_m_s[i])),
        }
    }
}

/// `Σ aᵢ bᵢ` with four independent accumulators (vectorised and pipelined; a single serial sum
/// can be neither).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

fn sum(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let c = a.chunks_exact(4);
    let tail: f64 = c.remainder().iter().sum();
    for x in c {
        for k in 0..4 {
            acc[k] += x[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// One window's sums (the layout of [`BASE`] and [`PER_DELAY`]): the window's changes from its
/// onset sample as contiguous vectors, then one dot product per pair, so every sum is a
/// vectorised pass over `len` samples.
fn window_row(
    kin: &Series<'_>,
    i0: usize,
    len: usize,
    delays: &[usize],
    intercept: bool,
    trend: bool,
) -> Vec<f64> {
    let mut row = vec![0.0; BASE + PER_DELAY * delays.len()];
    let change = |signal: Signal, sign: f64| -> Vec<f64> {
        let mut q = Vec::with_capacity(len);
        kin.fill(signal, i0..i0 + len, &mut q);
        let q0 = q[0];
        q.iter_mut().for_each(|v| *v = sign * (*v - q0));
        q
    };
    let (xa, xv, xp, z) = (
        change(Signal::A, 1.0),
        change(Signal::V, 1.0),
        change(Signal::P, 1.0),
        change(Signal::F, -1.0),
    );
    let centre = 0.5 * (len as f64 - 1.0);
    let tc: Vec<f64> = (0..len).map(|k| k as f64 - centre).collect();
    let x = [&xa, &xv, &xp];
    row[0] = dot(&xa, &xa);
    row[1] = dot(&xa, &xv);
    row[2] = dot(&xa, &xp);
    row[3] = dot(&xv, &xv);
    row[4] = dot(&xv, &xp);
    row[5] = dot(&xp, &xp);
    for i in 0..3 {
        row[6 + i] = dot(x[i], &z);
        row[10 + i] = sum(x[i]);
        row[15 + i] = dot(x[i], &tc);
    }
    row[9] = dot(&z, &z);
    row[13] = sum(&z);
    row[14] = len as f64;
    row[18] = dot(&z, &tc);
    row[19] = dot(&tc, &tc);
    // The (whitened) position from the longest delay before the window to its end: `p[j]` is
    // `pw[j - lo]`.
    let lo = i0.saturating_sub(delays.iter().copied().max().unwrap_or(0));
    let mut pw = Vec::with_capacity(i0 + len - lo);
    kin.fill(Signal::P, lo..i0 + len, &mut pw);
    let mut x4 = vec![0.0; len];
    for (k, &d) in delays.iter().enumerate() {
        // Before the record starts the position is taken as its first sample.
        let c = pw[i0.saturating_sub(d) - lo];
        // x4 = the delayed position minus c: a slice of `pw` (less c, in the sums) once the
        // delay lies inside the record, else built here.
        let (x4_source, x4_offset) = if i0 >= d {
            let from = i0 - d - lo;
            (&pw[from..from + len], c)
        } else {
            for (j, out) in x4.iter_mut().enumerate() {
                *out = pw[(i0 + j).saturating_sub(d) - lo] - c;
            }
            (&x4[..], 0.0)
        };
        let e = &mut row[BASE + PER_DELAY * k..BASE + PER_DELAY * (k + 1)];
        e.copy_from_slice(&sums::delay_sums(
            [&xa, &xv, &xp, &z, &tc],
            x4_source,
            x4_offset,
        ));
    }
    if intercept {
        center(&mut row, delays.len());
        if trend {
            detrend(&mut row, delays.len());
        }
    }
    row
}

/// Per-window sums for every window of `len` samples after a usable onset, one row per window
/// (the windows in parallel; each row is summed in the same order whatever the thread count).
fn window_stats(
    kin: &Series<'_>,
    onsets: &[usize],
    len: usize,
    delays: &[usize],
    intercept: bool,
    trend: bool,
) -> (Vec<usize>, Vec<Vec<f64>>) {
    let usable: Vec<usize> = onsets
        .iter()
        .copied()
        .filter(|&i0| i0 + len <= kin.len())
        .collect();
    let rows = usable
        .par_iter()
        .map(|&i0| window_row(kin, i0, len, delays, intercept, trend))
        .collect();
    (usable, rows)
}

/// The column sums of `rows`.
fn total(rows: &[Vec<f64>]) -> Vec<f64> {
    let mut out = vec![0.0; rows.first().map_or(0, Vec::len)];
    for r in rows {
        for (o, v) in out.iter_mut().zip(r) {
            *o += v;
        }
    }
    out
}

/// The pooled estimator on prepared data (see the module docs).
///
/// `reliable` is true only when all of these hold: at least [`MIN_RELIABLE_PERTURBATIONS`]
/// windows pooled; M, B, K all positive; pooled VAF ≥ `min_vaf`; the Jacobi-scaled normal
/// matrix's condition number ≤ `max_condition`; every CI's relative half-width ≤
/// [`super::MAX_RELATIVE_HALF_WIDTH`]. Errors (`Infeasible`, naming `axis`) when fewer than two
/// windows fit in the data or the pooled problem is singular.
pub fn pooled_estimate(
    axis: &str,
    kin: &Kinematics,
    onsets: &[usize],
    cfg: &PooledConfig,
) -> Result<PooledEstimate> {
    positive("pooled.window_ms", f64::from(cfg.window_ms))?;
    let fs = kin.sample_rate_hz;
    let len = WindowGrid::samples(cfg.window_ms, fs);
    let max_delay_ms = cfg.delay_max_ms.min(cfg.window_ms.saturating_sub(1));
    let mut delays_ms: Vec<u32> = if cfg.delayed_correction {
        (cfg.delay_min_ms..=max_delay_ms)
            .step_by(cfg.delay_step_ms.max(1) as usize)
            .collect()
    } else {
        Vec::new()
    };
    let to_samples = |ms: &[u32]| -> Vec<usize> {
        ms.iter()
            .map(|&d| WindowGrid::samples(d, fs).max(1))
            .collect()
    };
    let series = Series::new(kin, cfg.drift_corner_hz);
    let stats_for = |ms: &[u32]| {
        window_stats(
            &series,
            onsets,
            len,
            &to_samples(ms),
            cfg.per_window_intercept,
            cfg.per_window_trend,
        )
    };
    let (usable, mut stats) = stats_for(&delays_ms);
    let n_w = usable.len();
    if n_w < 2 {
        return Err(LarError::infeasible(
            axis,
            format!(
                "fewer than two perturbations with a full {} ms window (found {n_w})",
                cfg.window_ms
            ),
        ));
    }
    // Refine the delay around the coarse grid's best (the fit is sensitive to τ: a 10 ms error
    // moves M by several percent). The refined delays join the candidate set, so the bootstrap
    // re-selects among coarse and fine delays alike.
    let refine = cfg.delay_refine_step_ms;
    if cfg.delayed_correction && refine > 0 && refine < cfg.delay_step_ms {
        let total = total(&stats);
        let coarse_best = solve(&total, None)
            .and_then(|base| {
                let theta3 = Vector3::new(base.theta[0], base.theta[1], base.theta[2]);
                best_delay(&total, delays_ms.len(), &theta3)
            })
            .map(|d| delays_ms[d]);
        if let Some(centre) = coarse_best {
            let lo = centre
                .saturating_sub(cfg.delay_step_ms)
                .max(cfg.delay_min_ms);
            let hi = (centre + cfg.delay_step_ms).min(max_delay_ms);
            let fine: Vec<u32> = (lo..=hi)
                .step_by(refine as usize)
                .filter(|d| !delays_ms.contains(d))
                .collect();
            if !fine.is_empty() {
                let (_, extra) = stats_for(&fine);
                for (row, more) in stats.iter_mut().zip(extra) {
                    row.extend_from_slice(&more[BASE..]);
                }
                delays_ms.extend(fine);
            }
        }
    }
    let delays = to_samples(&delays_ms);
    let total = total(&stats);
    let Some((delay, sol, gain)) = best_model(&total, delays.len(), cfg) else {
        return Err(LarError::infeasible(
            axis,
            "the pooled normal matrix is singular (no excitation)",
        ));
    };

    // Cluster bootstrap: replicate weights (multiplicities) times per-window sums.
    let reps = cfg.bootstrap_replicates;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.bootstrap_seed);
    // The replicates in parallel, each its own weighted sum of the window rows and its own
    // model selection (deterministic: no replicate depends on another or on the thread count).
    // A replicate sums only the columns the model selection reads ([`solve`], [`best_delay`]:
    // not the trend sums) and that are not zero in every window (the per-window intercept zeroes
    // the plain sums): about 30 % fewer. The others stay 0, so the row is the same as summing
    // every column.
    let cols = total.len();
    let live: Vec<usize> = (0..cols)
        .filter(|&j| {
            let read = if j < BASE {
                j < 15
            } else {
                (j - BASE) % PER_DELAY < 6
            };
            read && stats.iter().any(|row| row[j] != 0.0)
        })
        .collect();
    // Each replicate's drawn windows and multiplicities, in window order (the zero weights
    // skipped without a branch per window in the sums), all replicates in one flat list of
    // 8-byte pairs: replicate r is `drawn[starts[r]..starts[r + 1]]` (a 10-minute session's
    // 1000 replicates of ~250 windows would take 2 MB as dense weights).
    let mut counts = vec![0u32; n_w];
    let mut drawn: Vec<(u32, u32)> = Vec::with_capacity(reps * n_w * 2 / 3);
    let mut starts = Vec::with_capacity(reps + 1);
    starts.push(0);
    for _ in 0..reps {
        counts.fill(0);
        for _ in 0..n_w {
            counts[rng.random_range(0..n_w)] += 1;
        }
        drawn.extend(
            (0u32..)
                .zip(&counts)
                .filter(|&(_, &t)| t != 0)
                .map(|(i, &t)| (i, t)),
        );
        starts.push(drawn.len());
    }
    let rows: Vec<f64> = stats
        .iter()
        .flat_map(|row| live.iter().map(|&j| row[j]))
        .collect();
    let replicates: Vec<Option<Vector4<f64>>> = (0..reps)
        .into_par_iter()
        .map_init(
            || (vec![0.0; live.len()], vec![0.0; cols]),
            |(sums, row), r| {
                sums::weighted_rows(&rows, live.len(), &drawn[starts[r]..starts[r + 1]], sums);
                for (&j, &v) in live.iter().zip(sums.iter()) {
                    row[j] = v;
                }
                best_model(row, delays.len(), cfg).map(|(_, s, _)| s.theta)
            },
        )
        .collect();
    let mut draws: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for theta in replicates.into_iter().flatten() {
        for (k, d) in draws.iter_mut().enumerate() {
            d.push(theta[k]);
        }
    }
    // With n clusters the bootstrap spread underestimates the sampling spread by √((n−1)/n)
    // and the normal quantile understates the t quantile; widen the percentile interval about
    // the estimate by both factors (the usual small-sample correction; it matters at the 15–25
    // perturbations of a session).
    let widen = (n_w as f64 / (n_w as f64 - 1.0)).sqrt() * t_975(n_w - 1) / 1.959_964;
    let ci = |d: &mut Vec<f64>, est: f64| -> [f64; 2] {
        if d.len() < reps / 2 || d.is_empty() {
            return [f64::NEG_INFINITY, f64::INFINITY];
        }
        d.sort_by(f64::total_cmp);
        let (lo, hi) = (quantile_sorted(d, 0.025), quantile_sorted(d, 0.975));
        [
            est - widen * (est - lo).max(0.0),
            est + widen * (hi - est).max(0.0),
        ]
    };
    let [dm, db, dk] = &mut draws;
    let ci95 = Ci95 {
        m: ci(dm, sol.theta[0]),
        b: ci(db, sol.theta[1]),
        k: ci(dk, sol.theta[2]),
    };
    let (m, b, k) = (sol.theta[0], sol.theta[1], sol.theta[2]);
    let condition = scaled_condition(&sol.normal, sol.dim);
    let reliable = n_w >= MIN_RELIABLE_PERTURBATIONS
        && m > 0.0
        && b > 0.0
        && k > 0.0
        && sol.vaf >= cfg.min_vaf
        && condition <= cfg.max_condition
        && ci_narrow(&ci95, m, b, k);
    Ok(PooledEstimate {
        result: AxisIdentification {
            m,
            b,
            k,
            window_ms: cfg.window_ms,
            n_positive: n_w,
            n_total: onsets.len(),
            vaf: sol.vaf,
            onsets_s: super::onsets_s(onsets, fs),
            ci95,
            reliable,
        },
        correction_delay_s: delay.map(|d| f64::from(delays_ms[d]) / 1000.0),
        correction_stiffness_n_m: delay.map(|_| sol.theta[3]),
        correction_rss_gain: gain,
        condition,
    })
}
