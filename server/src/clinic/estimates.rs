//! The live identification's running estimate of a TIL session: what the dashboard plots while
//! the therapist is still on the master (M, B, K per axis with 95 % intervals, the usable
//! perturbations so far) and the "enough data" rule. `crate::jobs::live_identification`
//! computes it; the live view (through [`EstimateSink`]) and `GET
//! /sessions/{id}/identification/live` show it.
//!
//! Owns: the estimate's shape and the rule. Must not touch: the estimator (`lar_core::identify`),
//! storage, the live fan-out.

use lar_core::identify::AxisIdentification;
use serde::Serialize;
use utoipa::ToSchema;

/// Default of [`EstimateSettings::half_width`]: ±10 % on each of M, B, K.
pub const DEFAULT_HALF_WIDTH: f64 = 0.10;
/// How many of the latest perturbation onsets an estimate carries ([`AxisEstimate::recent_onsets_s`]):
/// enough for the live view's plotted window, few enough that a long session's kept history
/// (`crate::jobs::live_identification`) stays small.
pub const RECENT_ONSETS: usize = 16;
/// Fewest perturbation windows behind an estimate that may say "enough data".
pub const MIN_ENOUGH_PERTURBATIONS: usize = 8;
/// Shortest time between two estimates of a session (at most 2 Hz).
pub const MIN_INTERVAL_MS: u64 = 500;

/// How the live identification runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateSettings {
    /// Time between estimates, ms (≥ [`MIN_INTERVAL_MS`]; lengthened to 4× the last
    /// estimate's computing time when that is longer, so a long session's re-estimation never
    /// takes more than a quarter of a core).
    pub interval_ms: u64,
    /// "Enough data" when every axis's intervals are within ± this share of its estimates.
    pub half_width: f64,
}

impl Default for EstimateSettings {
    fn default() -> Self {
        Self {
            interval_ms: MIN_INTERVAL_MS,
            half_width: DEFAULT_HALF_WIDTH,
        }
    }
}

/// `[low, high]` per parameter (null where not yet bounded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct Intervals {
    pub m: [Option<f64>; 2],
    pub b: [Option<f64>; 2],
    pub k: [Option<f64>; 2],
}

/// The relative half-width of each interval, `(high − low) / 2 / |estimate|` (null where
/// unbounded).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct HalfWidths {
    pub m: Option<f64>,
    pub b: Option<f64>,
    pub k: Option<f64>,
}

/// One axis of a running estimate: the pooled estimator's M, B, K so far, or why there is none
/// yet (`waiting`, e.g. fewer than two perturbations).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct AxisEstimate {
    /// `x` or `y`.
    pub axis: String,
    pub m: Option<f64>,
    pub b: Option<f64>,
    pub k: Option<f64>,
    pub ci95: Option<Intervals>,
    pub relative_half_width: Option<HalfWidths>,
    /// Perturbation windows the estimate pools.
    pub usable_perturbations: usize,
    /// Perturbation onsets detected so far.
    pub onsets: usize,
    /// The latest (at most [`RECENT_ONSETS`]) of those onsets, oldest first, in seconds of
    /// data (sample index / the recording's rate): the live view marks them on its plots.
    pub recent_onsets_s: Vec<f64>,
    /// The estimator's own reliability verdict (`AxisIdentification::reliable`).
    pub reliable: bool,
    pub waiting: Option<String>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn half(ci: [f64; 2], value: f64) -> Option<f64> {
    finite(0.5 * (ci[1] - ci[0]) / value.abs())
}

impl AxisEstimate {
    pub fn identified(axis: &str, id: &AxisIdentification) -> Self {
        let pair = |c: [f64; 2]| [finite(c[0]), finite(c[1])];
        Self {
            axis: axis.to_owned(),
            m: Some(id.m),
            b: Some(id.b),
            k: Some(id.k),
            ci95: Some(Intervals {
                m: pair(id.ci95.m),
                b: pair(id.ci95.b),
                k: pair(id.ci95.k),
            }),
            relative_half_width: Some(HalfWidths {
                m: half(id.ci95.m, id.m),
                b: half(id.ci95.b, id.b),
                k: half(id.ci95.k, id.k),
            }),
            usable_perturbations: id.n_positive,
            onsets: id.n_total,
            recent_onsets_s: id.onsets_s[id.onsets_s.len().saturating_sub(RECENT_ONSETS)..]
                .to_vec(),
            reliable: id.reliable,
            waiting: None,
        }
    }

    pub fn waiting(axis: &str, why: String) -> Self {
        Self {
            axis: axis.to_owned(),
            m: None,
            b: None,
            k: None,
            ci95: None,
            relative_half_width: None,
            usable_perturbations: 0,
            onsets: 0,
            recent_onsets_s: Vec::new(),
            reliable: false,
            waiting: Some(why),
        }
    }

    /// Every interval bounded and within ±`half_width` of positive estimates, from at least
    /// [`MIN_ENOUGH_PERTURBATIONS`] windows, and the estimator's own verdict `reliable` (a
    /// cluster bootstrap over two or three windows can come out narrow by accident).
    pub fn narrow_enough(&self, half_width: f64) -> bool {
        if !self.reliable || self.usable_perturbations < MIN_ENOUGH_PERTURBATIONS {
            return false;
        }
        let positive = [self.m, self.b, self.k]
            .iter()
            .all(|v| v.is_some_and(|v| v > 0.0));
        let narrow = self.relative_half_width.is_some_and(|h| {
            [h.m, h.b, h.k]
                .iter()
                .all(|w| w.is_some_and(|w| w <= half_width))
        });
        positive && narrow
    }
}

/// One running estimate of a TIL session (also the `identification` frame of the live view,
/// with `"type": "identification"`).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct LiveEstimate {
    pub session_id: i64,
    /// Recorded samples the estimate is computed from, and their duration, s.
    pub samples: u64,
    pub data_s: f64,
    /// The last estimate, on the whole recording after the session stopped: the offline
    /// identification of that recording (pooled estimator, default settings).
    #[serde(rename = "final")]
    pub is_final: bool,
    /// Every axis [`AxisEstimate::narrow_enough`]: the session has enough data.
    pub enough: bool,
    /// The rule's ± share.
    pub half_width: f64,
    pub axes: Vec<AxisEstimate>,
    /// Time the estimate took, ms.
    pub compute_ms: f64,
}

impl LiveEstimate {
    pub fn new(
        session_id: i64,
        samples: u64,
        rate_hz: f64,
        is_final: bool,
        half_width: f64,
        axes: Vec<AxisEstimate>,
        compute_ms: f64,
    ) -> Self {
        let enough = !axes.is_empty() && axes.iter().all(|a| a.narrow_enough(half_width));
        Self {
            session_id,
            samples,
            data_s: samples as f64 / rate_hz,
            is_final,
            enough,
            half_width,
            axes,
            compute_ms,
        }
    }
}

/// Where running estimates go (implemented by the live hub, `crate::live::LiveHub`): the learn
/// step does not import the live view.
pub trait EstimateSink: Send + Sync + std::fmt::Debug {
    fn publish_estimate(&self, therapist_id: i64, estimate: &LiveEstimate);
}

#[cfg(test)]
mod tests {
    use super::*;
    use lar_core::identify::Ci95;

    fn axis(ci_m: [f64; 2]) -> AxisEstimate {
        AxisEstimate::identified(
            "y",
            &AxisIdentification {
                m: 2.0,
                b: 50.0,
                k: 1500.0,
                window_ms: 800,
                n_positive: 12,
                n_total: 13,
                vaf: 97.0,
                onsets_s: Vec::new(),
                ci95: Ci95 {
                    m: ci_m,
                    b: [48.0, 52.0],
                    k: [1450.0, 1550.0],
                },
                reliable: true,
            },
        )
    }

    #[test]
    fn enough_needs_every_interval_within_the_half_width() {
        let narrow = axis([1.9, 2.1]);
        assert!(narrow.narrow_enough(0.10));
        assert!(!narrow.narrow_enough(0.04));
        let wide = axis([1.5, 2.5]);
        assert!(!wide.narrow_enough(0.10));
        let unbounded = axis([f64::NEG_INFINITY, f64::INFINITY]);
        assert_eq!(unbounded.ci95.map(|c| c.m), Some([None, None]));
        assert!(!unbounded.narrow_enough(10.0));
        let e = LiveEstimate::new(1, 30_000, 1000.0, false, 0.10, vec![narrow, wide], 1.0);
        assert!(!e.enough);
        assert!((e.data_s - 30.0).abs() < 1e-12);
        let mut few = axis([1.95, 2.05]);
        few.usable_perturbations = MIN_ENOUGH_PERTURBATIONS - 1;
        assert!(!few.narrow_enough(0.10));
        let mut unreliable = axis([1.95, 2.05]);
        unreliable.reliable = false;
        assert!(!unreliable.narrow_enough(0.10));
        let waiting = AxisEstimate::waiting("y", "fewer than two perturbations".into());
        assert!(!LiveEstimate::new(1, 10, 1000.0, false, 0.1, vec![waiting], 0.1).enough);
        assert!(!LiveEstimate::new(1, 10, 1000.0, false, 0.1, Vec::new(), 0.1).enough);
    }
}
