//! The frequency-magnitude fit of Chapter 4: (4.58)–(4.59).
//!
//! `Cost(m, b, k) = √( Σᵢ (|Z_ds(jωᵢ)| − |m·jωᵢ + b + k/(jωᵢ)|)² )` over a grid
//! `ωᵢ = 2π·(f_start + i·f_step)`, `i = 0..=n`, minimised over a box with
//! `ζ = b/(2√(k·m)) ≥ ζ_min`. The thesis states the grid in Hz (0.005–20 Hz, step 0.005 Hz,
//! 4.5.1.4); NOTES.md confirms ω = 2πf.
//!
//! Solved with COBYLA (derivative-free, handles the non-smooth ζ constraint) in variables scaled
//! to the unit box, from a deterministic 3×3×3 grid of starts, then polished from the best; the
//! returned point is projected onto the feasible set so that ζ ≥ ζ_min holds exactly.
//! Unlike (3.29), this cost has no normalisation ambiguity.

use super::{Desired, MsdBounds};
use crate::dynamics::LinearImpedance;
use crate::error::{finite, non_negative, positive};
use crate::poly::Rational;
use crate::{LarError, Result};
use cobyla::{Func, RhoBeg, StopTols};
use nalgebra::Matrix2;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The most grid points a fit accepts (a guard against a mistyped step).
const MAX_GRID_POINTS: usize = 1_000_000;

/// A uniform frequency grid in Hz: `f_start, f_start + f_step, …, ≤ f_stop` (both ends included
/// when `(f_stop − f_start)/f_step` is an integer, as in 4.5.1.4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrequencyGrid {
    pub f_start_hz: f64,
    pub f_stop_hz: f64,
    pub f_step_hz: f64,
}

impl FrequencyGrid {
    /// 0.005 Hz to 20 Hz in steps of 0.005 Hz (4.5.1.4): 4000 points.
    pub fn thesis_4_5_1_4() -> Self {
        Self {
            f_start_hz: 0.005,
            f_stop_hz: 20.0,
            f_step_hz: 0.005,
        }
    }

    /// The grid frequencies in Hz. `f_start > 0` (Z has a pole at 0), `f_stop ≥ f_start`,
    /// `f_step > 0`, at most 10⁶ points.
    pub fn freqs_hz(&self) -> Result<Vec<f64>> {
        positive("grid.f_start_hz", self.f_start_hz)?;
        positive("grid.f_step_hz", self.f_step_hz)?;
        finite("grid.f_stop_hz", self.f_stop_hz)?;
        if self.f_stop_hz < self.f_start_hz {
            return Err(LarError::invalid(
                "grid.f_stop_hz",
                format!("must be >= f_start_hz = {}", self.f_start_hz),
            ));
        }
        let steps = ((self.f_stop_hz - self.f_start_hz) / self.f_step_hz + 1e-9).floor();
        if steps.is_nan() || steps >= MAX_GRID_POINTS as f64 {
            return Err(LarError::invalid(
                "grid.f_step_hz",
                format!("gives more than {MAX_GRID_POINTS} points"),
            ));
        }
        let n = steps as usize;
        Ok((0..=n)
            .map(|i| self.f_start_hz + self.f_step_hz * i as f64)
            .collect())
    }

    /// The grid as angular frequencies `ω = 2πf` (rad/s).
    pub fn omegas_rad_s(&self) -> Result<Vec<f64>> {
        Ok(self.freqs_hz()?.into_iter().map(|f| 2.0 * PI * f).collect())
    }
}

/// Bounds, damping floor and grid of the magnitude fit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MagnitudeFitOptions {
    pub bounds: MsdBounds,
    /// ζ_min: the fit keeps ζ = b/(2√(k·m)) ≥ ζ_min (4.59 uses 0.6).
    pub zeta_min: f64,
    pub grid: FrequencyGrid,
}

impl MagnitudeFitOptions {
    /// (4.59) with the grid of 4.5.1.4: m ∈ [0, 50], b ∈ [0, 1000], k ∈ [0, 10000], ζ ≥ 0.6,
    /// 0.005–20 Hz step 0.005 Hz.
    pub fn thesis_4_59() -> Self {
        Self {
            bounds: MsdBounds::thesis_4_59(),
            zeta_min: 0.6,
            grid: FrequencyGrid::thesis_4_5_1_4(),
        }
    }
}

/// The reduced diagonal of a 2-DOF Z_d: `Z_dxx ≈ m_xx s + b_xx + k_xx/s`, same for yy
/// (off-diagonal terms are dropped, 4.4.2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiagonalFit {
    pub xx: Desired,
    pub yy: Desired,
}

impl DiagonalFit {
    /// `M_d, B_d, K_d` as diagonal matrices (4.67)–(4.69).
    pub fn to_impedance(&self) -> LinearImpedance {
        LinearImpedance::diagonal(
            [self.xx.m, self.xx.b, self.xx.k],
            [self.yy.m, self.yy.b, self.yy.k],
        )
    }
}

/// `|m·jω + b + k/(jω)| = √(b² + (m·ω − k/ω)²)`.
fn msd_magnitude(p: [f64; 3], omega: f64) -> f64 {
    p[1].hypot(p[0] * omega - p[2] / omega)
}

/// The cost (4.58).
fn cost_4_58(p: [f64; 3], omegas: &[f64], magnitude: &[f64]) -> f64 {
    omegas
        .iter()
        .zip(magnitude)
        .map(|(&w, &z)| {
            let e = z - msd_magnitude(p, w);
            e * e
        })
        .sum::<f64>()
        .sqrt()
}

fn check_zeta(bounds: &MsdBounds, zeta_min: f64) -> Result<()> {
    non_negative("zeta_min", zeta_min)?;
    let need = 2.0 * zeta_min * (bounds.m_min * bounds.k_min).sqrt();
    if bounds.b_max < need {
        return Err(LarError::infeasible(
            "zeta_min",
            format!(
                "ζ ≥ {zeta_min} needs b ≥ {need} at m_min, k_min, but b_max = {}",
                bounds.b_max
            ),
        ));
    }
    Ok(())
}

/// Move `p` (already in the box) onto `b ≥ 2ζ_min√(k·m)`, lowering k then m if b_max binds.
/// Only corrects the small violations COBYLA leaves; feasibility is guaranteed by `check_zeta`.
fn project_feasible(p: [f64; 3], bounds: &MsdBounds, zeta_min: f64) -> [f64; 3] {
    let [mut m, mut b, mut k] = p;
    let need = |m: f64, k: f64| 2.0 * zeta_min * (k * m).sqrt() * (1.0 + 1e-12);
    if b < need(m, k) {
        b = need(m, k).min(bounds.b_max);
    }
    if b < need(m, k) {
        let km_max = (b / (2.0 * zeta_min * (1.0 + 1e-12))).powi(2);
        k = (km_max / m).max(bounds.k_min);
        if k * m > km_max {
            m = (km_max / k).max(bounds.m_min);
        }
    }
    [m, b, k]
}

/// The magnitude fit (4.58)–(4.59) on given samples `|Z_ds(jωᵢ)|`.
///
/// `omegas_rad_s` finite and > 0, `magnitude` finite and ≥ 0, same non-zero length.
/// Errors: `infeasible` naming the bound when the box is empty or excludes every passive value,
/// or `zeta_min` when no point of the box reaches ζ_min.
pub fn magnitude_fit_samples(
    omegas_rad_s: &[f64],
    magnitude: &[f64],
    bounds: &MsdBounds,
    zeta_min: f64,
) -> Result<Desired> {
    bounds.validate()?;
    check_zeta(bounds, zeta_min)?;
    if omegas_rad_s.is_empty() {
        return Err(LarError::invalid(
            "omega_rad_s",
            "needs at least one frequency",
        ));
    }
    if magnitude.len() != omegas_rad_s.len() {
        return Err(LarError::invalid(
            "zd",
            format!(
                "has {} samples for {} frequencies",
                magnitude.len(),
                omegas_rad_s.len()
            ),
        ));
    }
    for (&w, &z) in omegas_rad_s.iter().zip(magnitude) {
        positive("omega_rad_s", w)?;
        if !(z.is_finite() && z >= 0.0) {
            return Err(LarError::invalid(
                "zd",
                format!("|Z_d| must be finite and >= 0, got {z} at ω = {w} rad/s"),
            ));
        }
    }

    let ranges = bounds.ranges();
    let to_p = |u: &[f64]| -> [f64; 3] {
        std::array::from_fn(|j| {
            let (lo, hi) = ranges[j];
            (lo + (hi - lo) * u[j]).clamp(lo, hi)
        })
    };
    let b_scale = bounds.b_max.max(f64::MIN_POSITIVE);
    let objective = |u: &[f64], _: &mut ()| cost_4_58(to_p(u), omegas_rad_s, magnitude);
    let zeta_constraint = |u: &[f64], _: &mut ()| {
        let p = to_p(u);
        (p[1] - 2.0 * zeta_min * (p[0] * p[2]).sqrt()) / b_scale
    };
    let cons: [&dyn Func<()>; 1] = [&zeta_constraint];
    let unit = [(0.0, 1.0); 3];
    // Starts stop at a coarse tolerance (they only need to find the right basin); the polish
    // from the best one converges tightly.
    let run = |start: [f64; 3], rho: f64, xtol: f64, maxeval: usize| -> Option<[f64; 3]> {
        let tols = StopTols {
            ftol_rel: 1e-3 * xtol,
            xtol_abs: vec![xtol; 3],
            ..StopTols::default()
        };
        let x = match cobyla::minimize(
            objective,
            &start,
            &unit,
            &cons,
            (),
            maxeval,
            RhoBeg::All(rho),
            Some(tols),
        ) {
            Ok((_, x, _)) => x,
            // A start that stalls (round-off) still yields a usable point; others are skipped.
            Err((cobyla::FailStatus::RoundoffLimited, x, _)) => x,
            Err(_) => return None,
        };
        Some(project_feasible(to_p(&x), bounds, zeta_min))
    };

    let levels = [0.15, 0.5, 0.85];
    let mut best: Option<([f64; 3], f64)> = None;
    let consider = |p: [f64; 3], best: &mut Option<([f64; 3], f64)>| {
        let c = cost_4_58(p, omegas_rad_s, magnitude);
        if c.is_finite() && best.is_none_or(|(_, bc)| c < bc) {
            *best = Some((p, c));
        }
    };
    for &um in &levels {
        for &ub in &levels {
            for &uk in &levels {
                if let Some(p) = run([um, ub, uk], 0.1, 1e-6, 1000) {
                    consider(p, &mut best);
                }
            }
        }
    }
    let Some((p0, _)) = best else {
        return Err(LarError::Solver(
            "magnitude fit (4.58): COBYLA failed from every start".into(),
        ));
    };
    let u0: [f64; 3] = std::array::from_fn(|j| {
        let (lo, hi) = ranges[j];
        if hi > lo {
            (p0[j] - lo) / (hi - lo)
        } else {
            0.0
        }
    });
    if let Some(p) = run(u0, 0.01, 1e-11, 5000) {
        consider(p, &mut best);
    }
    let Some((p, c)) = best else {
        return Err(LarError::Solver(
            "magnitude fit (4.58): no feasible point".into(),
        ));
    };
    Ok(Desired::new(p[0], p[1], p[2], c))
}

/// The magnitude fit (4.58)–(4.59) of a 1-DOF `Z_d(jω)` given as a closure of ω (rad/s),
/// sampled on `opts.grid`.
pub fn magnitude_fit(zd: impl Fn(f64) -> Complex64, opts: &MagnitudeFitOptions) -> Result<Desired> {
    let omegas = opts.grid.omegas_rad_s()?;
    let magnitude: Vec<f64> = omegas.iter().map(|&w| zd(w).norm()).collect();
    magnitude_fit_samples(&omegas, &magnitude, &opts.bounds, opts.zeta_min)
}

/// The magnitude fit of a rational `Z_d(s)` (e.g. from [`crate::teleop::desired_impedance_1dof`]).
pub fn magnitude_fit_rational(zd: &Rational, opts: &MagnitudeFitOptions) -> Result<Desired> {
    if !zd.is_finite() {
        return Err(LarError::invalid("zd", "coefficients must be finite"));
    }
    magnitude_fit(|w| zd.eval_jw(w), opts)
}

/// Fit the diagonal entries Z_dxx, Z_dyy of a 2-DOF Z_d sampled at `omegas_rad_s` (e.g. from
/// [`crate::teleop::TwoDofTeleoperator::desired_impedance_on`]), one (4.58)–(4.59) problem each.
pub fn magnitude_fit_diagonal(
    omegas_rad_s: &[f64],
    zd: &[Matrix2<Complex64>],
    bounds: &MsdBounds,
    zeta_min: f64,
) -> Result<DiagonalFit> {
    let entry = |d: usize| -> Vec<f64> { zd.iter().map(|z| z[(d, d)].norm()).collect() };
    Ok(DiagonalFit {
        xx: magnitude_fit_samples(omegas_rad_s, &entry(0), bounds, zeta_min)?,
        yy: magnitude_fit_samples(omegas_rad_s, &entry(1), bounds, zeta_min)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coarse_grid() -> FrequencyGrid {
        FrequencyGrid {
            f_start_hz: 0.05,
            f_stop_hz: 20.0,
            f_step_hz: 0.05,
        }
    }

    fn opts(zeta_min: f64) -> MagnitudeFitOptions {
        MagnitudeFitOptions {
            zeta_min,
            grid: coarse_grid(),
            ..MagnitudeFitOptions::thesis_4_59()
        }
    }

    #[test]
    fn thesis_grid_has_4000_points_in_rad_s() {
        let g = FrequencyGrid::thesis_4_5_1_4();
        let f = g.freqs_hz().expect("valid");
        assert_eq!(f.len(), 4000);
        assert!((f[3999] - 20.0).abs() < 1e-9);
        let w = g.omegas_rad_s().expect("valid");
        assert!((w[0] - 2.0 * PI * 0.005).abs() < 1e-15);
        let bad = FrequencyGrid {
            f_start_hz: 0.0,
            ..g
        };
        assert_eq!(
            bad.freqs_hz().expect_err("0 Hz").field(),
            Some("grid.f_start_hz")
        );
    }

    #[test]
    fn recovers_an_exact_msd() {
        // A well-damped MSD (ζ ≈ 1.1 ≥ 0.6): the fit must return it with ~zero cost.
        let truth = [4.2, 310.0, 5200.0];
        let zd = Rational::msd_impedance(truth[0], truth[1], truth[2]);
        let d = magnitude_fit_rational(&zd, &opts(0.6)).expect("feasible");
        for (got, want) in [d.m, d.b, d.k].iter().zip(truth) {
            assert!((got - want).abs() < 1e-3 * want, "{d:?}");
        }
        assert!(d.cost < 1e-3, "{d:?}");
    }

    #[test]
    fn recovers_an_msd_given_as_a_closure_near_the_box_edge() {
        let truth = [45.0, 900.0, 800.0];
        let d = magnitude_fit(
            |w| Complex64::new(truth[1], truth[0] * w - truth[2] / w),
            &opts(0.0),
        )
        .expect("feasible");
        for (got, want) in [d.m, d.b, d.k].iter().zip(truth) {
            assert!((got - want).abs() < 1e-3 * want, "{d:?}");
        }
    }

    #[test]
    fn damping_floor_is_active_for_an_underdamped_target() {
        // ζ = 20/(2√(2·800)) = 0.25 < 0.6: the constrained optimum sits on ζ = 0.6.
        let zd = Rational::msd_impedance(2.0, 20.0, 800.0);
        let free = magnitude_fit_rational(&zd, &opts(0.0)).expect("feasible");
        assert!((free.b - 20.0).abs() < 0.1 && free.cost < 1e-2, "{free:?}");
        let d = magnitude_fit_rational(&zd, &opts(0.6)).expect("feasible");
        let zeta = d.zeta.expect("k·m > 0");
        assert!((0.6..0.6 + 1e-6).contains(&zeta), "{d:?}");
        assert!(d.cost > free.cost);
        // No feasible point on a dense scan of the constraint surface and around it does better.
        let g = coarse_grid().omegas_rad_s().expect("valid");
        let mag: Vec<f64> = g.iter().map(|&w| zd.eval_jw(w).norm()).collect();
        for i in 0..=60 {
            for j in 0..=60 {
                let m = 0.5 + 0.05 * i as f64;
                let k = 400.0 + 20.0 * j as f64;
                let b = 1.2 * (k * m).sqrt();
                for bb in [b, b * 1.05, b * 1.3] {
                    assert!(cost_4_58([m, bb, k], &g, &mag) >= d.cost * (1.0 - 1e-6));
                }
            }
        }
    }

    #[test]
    fn infeasible_bounds_are_named() {
        let zd = Rational::msd_impedance(2.0, 20.0, 800.0);
        let mut o = opts(0.6);
        o.bounds.k_max = -1.0;
        let e = magnitude_fit_rational(&zd, &o).expect_err("k_max < 0");
        assert!(matches!(e, LarError::Infeasible { .. }));
        assert_eq!(e.field(), Some("bounds.k_max"));
        let mut o = opts(0.6);
        o.bounds.m_min = 1.0;
        o.bounds.k_min = 100.0;
        o.bounds.b_max = 10.0; // needs b ≥ 2·0.6·√100 = 12
        let e = magnitude_fit_rational(&zd, &o).expect_err("ζ unreachable");
        assert!(matches!(e, LarError::Infeasible { .. }));
        assert_eq!(e.field(), Some("zeta_min"));
        let e = magnitude_fit_samples(&[1.0], &[f64::NAN], &o.bounds, 0.0).expect_err("NaN");
        assert_eq!(e.field(), Some("zd"));
    }

    #[test]
    fn bounded_fit_respects_lower_bounds() {
        let zd = Rational::msd_impedance(2.0, 60.0, 800.0);
        let mut o = opts(0.6);
        o.bounds.m_min = 3.0;
        let d = magnitude_fit_rational(&zd, &o).expect("feasible");
        assert!(d.m >= 3.0 && d.m <= 3.0 + 1e-3, "{d:?}");
    }
}
