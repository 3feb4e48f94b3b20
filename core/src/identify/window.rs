//! The per-perturbation least squares of (3.8) on changes from the onset, the VAF of (3.10),
//! and the window sweep and selection of Fig. 3.5, computed from incremental sums over nested
//! windows: for each onset the 3×3 normal matrix `XᵀX`, `Xᵀz`, `zᵀz`, `Σx`, `Σz` grow by one
//! sample at a time as the window grows, and every candidate window costs one 3×3 solve.

use super::preprocess::Kinematics;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Running least-squares sums of `z ≈ X θ` with rows `x = [Δÿ, Δẏ, Δy]`, `z = −Δf` (3.8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalSums {
    pub xtx: Matrix3<f64>,
    pub xtz: Vector3<f64>,
    pub ztz: f64,
    pub sum_x: Vector3<f64>,
    pub sum_z: f64,
    pub n: usize,
}

impl Default for NormalSums {
    fn default() -> Self {
        Self {
            xtx: Matrix3::zeros(),
            xtz: Vector3::zeros(),
            ztz: 0.0,
            sum_x: Vector3::zeros(),
            sum_z: 0.0,
            n: 0,
        }
    }
}

/// One window's fit: `θ = [M, B, K]` and the VAF (3.10) in percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowFit {
    pub m: f64,
    pub b: f64,
    pub k: f64,
    pub vaf: f64,
}

impl WindowFit {
    pub fn all_positive(&self) -> bool {
        self.m > 0.0 && self.b > 0.0 && self.k > 0.0
    }
}

/// Solve the symmetric positive (semi)definite 3×3 system `A θ = b` after Jacobi scaling (the
/// columns Δÿ, Δẏ, Δy differ by orders of magnitude). `None` when singular.
pub(crate) fn solve_scaled3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    let d = Vector3::new(a[(0, 0)], a[(1, 1)], a[(2, 2)]);
    if d.iter().any(|&v| !(v > 0.0 && v.is_finite())) {
        return None;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = Matrix3::from_fn(|i, j| a[(i, j)] * s[i] * s[j]);
    let chol = scaled.cholesky()?;
    let y = chol.solve(&b.component_mul(&s));
    let theta = y.component_mul(&s);
    theta.iter().all(|v| v.is_finite()).then_some(theta)
}

impl NormalSums {
    /// Add one sample: regressor row `x` and target `z`.
    #[inline]
    pub fn push(&mut self, x: Vector3<f64>, z: f64) {
        // Only the upper triangle is accumulated; mirrored when solving.
        for i in 0..3 {
            for j in i..3 {
                self.xtx[(i, j)] += x[i] * x[j];
            }
        }
        self.xtz += x * z;
        self.ztz += z * z;
        self.sum_x += x;
        self.sum_z += z;
        self.n += 1;
    }

    fn symmetric(&self) -> Matrix3<f64> {
        let mut a = self.xtx;
        for i in 0..3 {
            for j in 0..i {
                a[(i, j)] = a[(j, i)];
            }
        }
        a
    }

    /// The least-squares fit and its VAF, computed exactly as the peer does:
    /// `F = Δf`, prediction `F̂ = −Xθ`, `VAF = 100 (1 − var(F − F̂) / var(F))` with population
    /// variances over the window; `None` when singular or `var(F) = 0`.
    pub fn fit(&self) -> Option<WindowFit> {
        let a = self.symmetric();
        let theta = solve_scaled3(&a, &self.xtz)?;
        let n = self.n as f64;
        // Residual r = F − F̂ = −z + Xθ; at the LS solution Σr² = zᵀz − θᵀXᵀz.
        let sum_r2 = (self.ztz - theta.dot(&self.xtz)).max(0.0);
        let sum_r = -self.sum_z + theta.dot(&self.sum_x);
        let var_r = (sum_r2 / n - (sum_r / n).powi(2)).max(0.0);
        let var_f = self.ztz / n - (self.sum_z / n).powi(2);
        if var_f.is_nan() || var_f <= 0.0 {
            return None;
        }
        Some(WindowFit {
            m: theta[0],
            b: theta[1],
            k: theta[2],
            vaf: 100.0 * (1.0 - var_r / var_f),
        })
    }
}

/// The regressor row and target at sample `j` relative to the onset `i0` (3.8).
#[inline]
pub(crate) fn row(kin: &Kinematics, i0: usize, j: usize) -> (Vector3<f64>, f64) {
    (
        Vector3::new(
            kin.a_m_s2[j] - kin.a_m_s2[i0],
            kin.v_m_s[j] - kin.v_m_s[i0],
            kin.p_m[j] - kin.p_m[i0],
        ),
        -(kin.f_n[j] - kin.f_n[i0]),
    )
}

/// The candidate windows of 3.3: `T_w` from `min_ms` to `max_ms` in steps of `step_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowGrid {
    pub min_ms: u32,
    pub max_ms: u32,
    pub step_ms: u32,
    /// Minimum mean VAF of the all-positive fits (Fig. 3.5: 95).
    pub vaf_min: f64,
}

impl Default for WindowGrid {
    fn default() -> Self {
        Self {
            min_ms: 100,
            max_ms: 1000,
            step_ms: 10,
            vaf_min: 95.0,
        }
    }
}

impl WindowGrid {
    pub fn windows_ms(&self) -> impl Iterator<Item = u32> + '_ {
        (self.min_ms..=self.max_ms).step_by(self.step_ms.max(1) as usize)
    }

    /// Samples in a window of `tw_ms` at `sample_rate_hz` (the peer's `tw_ms * fs // 1000`).
    pub fn samples(tw_ms: u32, sample_rate_hz: f64) -> usize {
        (f64::from(tw_ms) * sample_rate_hz / 1000.0 + 1e-9).floor() as usize
    }
}

/// One row of the sweep table (Fig. 3.6 a–e).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    pub window_ms: u32,
    /// Perturbations whose window fits in the data and gave a (non-singular) fit.
    pub n_fitted: usize,
    /// All-positive fits (Nb_pos).
    pub n_positive: usize,
    /// Mean VAF, M, B, K over the all-positive fits (`NaN` when there are none).
    pub mean_vaf: f64,
    pub mean_m: f64,
    pub mean_b: f64,
    pub mean_k: f64,
}

/// Every fit of the sweep: `fits[onset][window index]`, `None` if the window leaves the data or
/// is singular.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub windows_ms: Vec<u32>,
    pub fits: Vec<Vec<Option<WindowFit>>>,
    pub table: Vec<SweepRow>,
}

/// Fit (3.8) for every onset and every window of `grid`, with nested incremental sums.
pub fn sweep(kin: &Kinematics, onsets: &[usize], grid: &WindowGrid) -> Sweep {
    let windows_ms: Vec<u32> = grid.windows_ms().collect();
    let lens: Vec<usize> = windows_ms
        .iter()
        .map(|&w| WindowGrid::samples(w, kin.sample_rate_hz))
        .collect();
    let n = kin.len();
    // The onsets' fits are independent: in parallel on rayon's pool (each the same whatever the
    // thread count).
    let fits: Vec<Vec<Option<WindowFit>>> = onsets
        .par_iter()
        .map(|&i0| {
            let mut sums = NormalSums::default();
            let mut per_window = vec![None; lens.len()];
            let mut j = i0;
            for (slot, &len) in per_window.iter_mut().zip(&lens) {
                if i0 + len > n {
                    break;
                }
                while j < i0 + len {
                    let (x, z) = row(kin, i0, j);
                    sums.push(x, z);
                    j += 1;
                }
                *slot = sums.fit();
            }
            per_window
        })
        .collect();
    let table = windows_ms
        .iter()
        .enumerate()
        .map(|(w, &window_ms)| {
            let mut row = SweepRow {
                window_ms,
                n_fitted: 0,
                n_positive: 0,
                mean_vaf: 0.0,
                mean_m: 0.0,
                mean_b: 0.0,
                mean_k: 0.0,
            };
            for fit in fits.iter().filter_map(|f| f[w]) {
                row.n_fitted += 1;
                if fit.all_positive() {
                    row.n_positive += 1;
                    row.mean_vaf += fit.vaf;
                    row.mean_m += fit.m;
                    row.mean_b += fit.b;
                    row.mean_k += fit.k;
                }
            }
            let np = row.n_positive as f64;
            row.mean_vaf /= np;
            row.mean_m /= np;
            row.mean_b /= np;
            row.mean_k /= np;
            row
        })
        .collect();
    Sweep {
        windows_ms,
        fits,
        table,
    }
}

/// Fig. 3.5: the minimal `T_w` that maximises the all-positive count `Nb_pos` subject to the
/// mean VAF of the all-positive fits being at least `vaf_min`. Returns the index into the
/// sweep, or `None` when no window meets the constraint.
pub fn select_window(table: &[SweepRow], vaf_min: f64) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, row) in table.iter().enumerate() {
        if row.n_positive == 0 || row.mean_vaf.is_nan() || row.mean_vaf < vaf_min {
            continue;
        }
        if best.is_none_or(|b| row.n_positive > table[b].n_positive) {
            best = Some(i);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force LS of the same window, for comparison.
    fn direct(kin: &Kinematics, i0: usize, n: usize) -> WindowFit {
        let x = nalgebra::DMatrix::from_fn(n, 3, |r, c| row(kin, i0, i0 + r).0[c]);
        let z = nalgebra::DVector::from_fn(n, |r, _| row(kin, i0, i0 + r).1);
        let theta = x
            .clone()
            .svd(true, true)
            .solve(&z, 1e-14)
            .expect("svd solve");
        let f = -&z;
        let pred = -(&x * &theta);
        let r = &f - &pred;
        let var = |v: &nalgebra::DVector<f64>| {
            let m = v.mean();
            v.iter().map(|e| (e - m).powi(2)).sum::<f64>() / v.len() as f64
        };
        WindowFit {
            m: theta[0],
            b: theta[1],
            k: theta[2],
            vaf: 100.0 * (1.0 - var(&r) / var(&f)),
        }
    }

    fn synthetic(noise: f64) -> Kinematics {
        // A damped response with a force that obeys 2 ÿ + 50 ẏ + 1500 y = −f plus a wobble.
        let fs = 1000.0;
        let n = 3000;
        let (mut p, mut v, mut a, mut f) = (vec![], vec![], vec![], vec![]);
        for i in 0..n {
            let t = i as f64 / fs;
            let y = 0.004 * (1.0 - (-3.0 * t).exp() * (20.0 * t).cos()) + 1e-4 * (7.0 * t).sin();
            let yd = 0.004
                * (3.0 * (-3.0 * t).exp() * (20.0 * t).cos()
                    + 20.0 * (-3.0 * t).exp() * (20.0 * t).sin())
                + 7e-4 * (7.0 * t).cos();
            let ydd = 0.004
                * (-9.0 * (-3.0 * t).exp() * (20.0 * t).cos()
                    - 60.0 * (-3.0 * t).exp() * (20.0 * t).sin()
                    - 60.0 * (-3.0 * t).exp() * (20.0 * t).sin()
                    + 400.0 * (-3.0 * t).exp() * (20.0 * t).cos())
                - 4.9e-3 * (7.0 * t).sin();
            p.push(y);
            v.push(yd);
            a.push(ydd);
            f.push(-(2.0 * ydd + 50.0 * yd + 1500.0 * y) + noise * (113.0 * t).sin());
        }
        Kinematics {
            sample_rate_hz: fs,
            p_m: p,
            v_m_s: v,
            a_m_s2: a,
            f_n: f,
        }
    }

    #[test]
    fn incremental_fits_equal_direct_least_squares() {
        let kin = synthetic(0.3);
        let s = sweep(&kin, &[10, 700], &WindowGrid::default());
        for (o, &i0) in [10usize, 700].iter().enumerate() {
            for (w, &tw) in s.windows_ms.iter().enumerate().step_by(7) {
                let fit = s.fits[o][w].expect("fit");
                let d = direct(&kin, i0, WindowGrid::samples(tw, 1000.0));
                for (a, b) in [(fit.m, d.m), (fit.b, d.b), (fit.k, d.k)] {
                    assert!(
                        (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                        "{a} vs {b} at {tw} ms"
                    );
                }
                assert!(
                    (fit.vaf - d.vaf).abs() < 1e-6,
                    "vaf {} vs {}",
                    fit.vaf,
                    d.vaf
                );
            }
        }
    }

    #[test]
    fn exact_model_is_recovered_with_full_vaf() {
        let kin = synthetic(0.0);
        let s = sweep(&kin, &[0], &WindowGrid::default());
        let fit = s.fits[0][40].expect("fit");
        assert!((fit.m - 2.0).abs() < 1e-6 && (fit.b - 50.0).abs() < 1e-5);
        assert!((fit.k - 1500.0).abs() < 1e-4 && fit.vaf > 99.999_999);
        // Windows leaving the data are not fitted.
        let late = sweep(&kin, &[2500], &WindowGrid::default());
        assert!(late.fits[0].iter().skip(41).all(Option::is_none));
        assert_eq!(late.table[41].n_fitted, 0);
    }

    #[test]
    fn selection_is_the_minimal_window_of_the_maximal_count() {
        let mk = |w, n, vaf| SweepRow {
            window_ms: w,
            n_fitted: 5,
            n_positive: n,
            mean_vaf: vaf,
            mean_m: 1.0,
            mean_b: 1.0,
            mean_k: 1.0,
        };
        let table = [
            mk(100, 2, 99.0),
            mk(110, 4, 97.0),
            mk(120, 5, 94.0),
            mk(130, 4, 96.0),
            mk(140, 4, 99.0),
        ];
        assert_eq!(select_window(&table, 95.0), Some(1));
        assert_eq!(select_window(&table, 99.5), None);
        assert_eq!(select_window(&table, 90.0), Some(2));
    }
}
