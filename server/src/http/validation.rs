//! `GET /sessions/{id}/validation?max_points=2000`: the TOOL validation series of Figs. 3.8 and
//! 4.12 — the slave's measured position next to the position the prescription's target
//! impedance model `M_d ÿ + B_d ẏ + K_d y = f_p` predicts from the measured force.
//!
//! The model is the agent's own ([`lar_core::control::TargetModel`], one 1-axis model per axis: the
//! prescriptions are diagonal, so the 2-DOF model (4.42) decouples into per-axis models in
//! task-relative coordinates), driven like the agent drives it: the force low-passed by the TDE
//! controller's filter (Butterworth, order and cutoff of `TdeConfig::THESIS`, at the
//! recording's rate), the model starting at rest at the task zero when the loop starts, RK4
//! over one sample period. It runs over the stored recording at full rate; a gap in the sample
//! indices (an agent restart) starts a new loop and so a fresh model. The error figures
//! (`rms`, `max` of `actual − model`, full rate) leave out the first [`HANDOVER_S`] of each
//! loop, the handover ramp the agent's own `tracking_error_mm` leaves out too. The series are
//! decimated in one pass to at most `max_points` (every `stride`-th sample, `stride` a power of
//! two), so a long session is never held in memory.
//!
//! Owns: this route and its computation. Must not touch: how recordings are stored.

use crate::clinic::prescriptions::AxisImpedance;
use axum::Json;
use axum::extract::State;
use lar_core::cases::channels;
use lar_core::control::{Impedance, TargetModel, TdeConfig};
use lar_core::signal::{Butterworth, ButterworthState};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::sessions::own_session;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::SessionKind;
use crate::db;
use crate::recording::Block;

/// The agent's handover ramp at a loop start, s (core's, which the agent uses).
pub use lar_core::control::HANDOVER_S;
/// Default and bounds of `max_points`.
pub const DEFAULT_MAX_POINTS: usize = 2000;
pub const MIN_MAX_POINTS: usize = 2;
pub const MAX_MAX_POINTS: usize = 100_000;
/// Blocks per database page.
const PAGE: i64 = 32;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ValidationQuery {
    /// Most points per series, 2 … 100000 (default 2000).
    #[param(minimum = 2, maximum = 100000)]
    pub max_points: Option<usize>,
}

/// Error of the measured position against the model, full rate, m.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
pub struct ErrorStats {
    pub rms: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct AxisSeries {
    pub axis: String,
    /// Measured slave position relative to the task zero, m (decimated).
    pub actual_m: Vec<f64>,
    /// Target-model position, m (decimated).
    pub model_m: Vec<f64>,
    pub error_m: ErrorStats,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ValidationOut {
    pub session_id: i64,
    pub dof: i64,
    pub prescription_id: i64,
    pub impedance: Vec<AxisImpedance>,
    /// Sample index / sample rate, s (decimated; same length as every series).
    pub t_s: Vec<f64>,
    pub axes: Vec<AxisSeries>,
}

/// The validation series of one of the caller's TOOL sessions.
#[utoipa::path(get, path = "/sessions/{id}/validation", tag = "sessions",
    params(("id" = i64, Path, description = "Session id"), ValidationQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = ValidationOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not a TOOL session, never run, or no recording with the task's channels"),
        (status = 422, body = ErrorBody, description = "max_points out of range")))]
pub async fn series(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ValidationQuery>,
) -> Result<Json<ValidationOut>, ApiError> {
    let max_points = q.max_points.unwrap_or(DEFAULT_MAX_POINTS);
    if !(MIN_MAX_POINTS..=MAX_MAX_POINTS).contains(&max_points) {
        return Err(ApiError::invalid(
            "max_points",
            format!("must be in [{MIN_MAX_POINTS}, {MAX_MAX_POINTS}], got {max_points}"),
        ));
    }
    let s = own_session(
        &state,
        caller,
        id,
        "session.validation",
        "GET /api/v1/sessions/{id}/validation",
    )
    .await?;
    if s.kind != SessionKind::Tool {
        return Err(ApiError::Conflict(format!(
            "session {id} is {}; validation series exist for TOOL sessions",
            s.kind
        )));
    }
    let (Some(prescription_id), Some(_)) = (s.prescription_id, s.started_ms) else {
        return Err(ApiError::Conflict(format!(
            "session {id} has never run (state {})",
            s.state
        )));
    };
    let Some(layout) = db::recording_export::layout(&state.db, id).await? else {
        return Err(ApiError::Conflict(format!(
            "session {id} has no recording yet"
        )));
    };
    let Some(p) = db::prescriptions::get(&state.db, prescription_id).await? else {
        return Err(ApiError::Internal(anyhow::anyhow!(
            "prescription {prescription_id} of session {id} missing"
        )));
    };
    let impedance = AxisImpedance::parse_stored(&p.impedance)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("prescription {prescription_id}: {e}")))?;
    let task = db::tasks::by_id(&state.db, s.task_id)
        .await?
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("task of session {id} missing")))?;
    let names: Vec<String> = serde_json::from_str(&layout.channels)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("recording {id}: channel list: {e}")))?;
    let mut axes = Vec::new();
    for a in task.axis_names() {
        let Some(z) = impedance.iter().find(|z| z.axis == a) else {
            return Err(ApiError::Internal(anyhow::anyhow!(
                "prescription {prescription_id} has no axis {a}"
            )));
        };
        axes.push((a, z.clone()));
    }
    let refs: Vec<&str> = axes.iter().map(|(a, _)| a.as_str()).collect();
    let columns = channels::axis_columns(&names, &refs).map_err(|missing| {
        ApiError::Conflict(format!("the recording has no channel `{missing}`"))
    })?;
    let (order, cutoff_hz) = if task.dof == 1 {
        (
            TdeConfig::<1>::THESIS.force_filter_order,
            TdeConfig::<1>::THESIS.force_cutoff_hz,
        )
    } else {
        (
            TdeConfig::<2>::THESIS.force_filter_order,
            TdeConfig::<2>::THESIS.force_cutoff_hz,
        )
    };
    let filter = Butterworth::lowpass(order, cutoff_hz, layout.sample_rate_hz)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("force filter: {e}")))?;
    let plan = Plan {
        rate_hz: layout.sample_rate_hz,
        n_channels: names.len(),
        axes: axes
            .iter()
            .zip(&columns)
            .map(|((_, z), &(pos, force))| AxisPlan {
                impedance: Impedance::diagonal([z.msd()]),
                position_col: pos,
                force_col: force,
            })
            .collect(),
        filter,
        max_points,
    };
    let db = state.db.clone();
    let handle = tokio::runtime::Handle::current();
    let computed = tokio::task::spawn_blocking(move || {
        let mut v = Validation::new(&plan)?;
        let mut after = -1;
        loop {
            let page = handle.block_on(db::recording_export::blocks_after(&db, id, after, PAGE))?;
            let Some(last) = page.last() else {
                break;
            };
            after = last.seq;
            for row in &page {
                let block = Block::decode(&row.data)
                    .map_err(|e| anyhow::anyhow!("block {} of session {id}: {e}", row.seq))?;
                v.push_block(&block)?;
            }
        }
        anyhow::Ok(v.finish())
    })
    .await
    .map_err(|e| ApiError::Internal(anyhow::anyhow!("validation task: {e}")))??;
    Ok(Json(ValidationOut {
        session_id: id,
        dof: task.dof,
        prescription_id,
        t_s: computed.t_s,
        axes: axes
            .iter()
            .zip(computed.axes)
            .map(|((name, _), a)| AxisSeries {
                axis: name.clone(),
                actual_m: a.actual_m,
                model_m: a.model_m,
                error_m: a.error_m,
            })
            .collect(),
        impedance: axes.into_iter().map(|(_, z)| z).collect(),
    }))
}

/// What to compute.
#[derive(Debug, Clone)]
pub struct Plan {
    pub rate_hz: f64,
    pub n_channels: usize,
    pub axes: Vec<AxisPlan>,
    /// The TDE force filter, designed for `rate_hz`.
    pub filter: Butterworth,
    pub max_points: usize,
}

#[derive(Debug, Clone, Copy)]
pub struct AxisPlan {
    /// This axis's diagonal entry (the prescriptions are diagonal).
    pub impedance: Impedance<1>,
    pub position_col: usize,
    pub force_col: usize,
}

/// The result of [`Validation::finish`], per axis in plan order.
#[derive(Debug, Clone)]
pub struct Computed {
    pub t_s: Vec<f64>,
    pub axes: Vec<ComputedAxis>,
    /// Samples processed (full rate).
    pub n_samples: u64,
}

#[derive(Debug, Clone)]
pub struct ComputedAxis {
    pub actual_m: Vec<f64>,
    pub model_m: Vec<f64>,
    pub error_m: ErrorStats,
}

#[derive(Debug)]
struct AxisState {
    plan: AxisPlan,
    filter: ButterworthState,
    model: TargetModel<1>,
    actual: Vec<f64>,
    model_kept: Vec<f64>,
    sum_sq: f64,
    max_abs: f64,
}

/// One-pass computation over the recording's blocks (in sequence order).
#[derive(Debug)]
pub struct Validation {
    rate_hz: f64,
    n_channels: usize,
    max_points: usize,
    handover_samples: u64,
    axes: Vec<AxisState>,
    /// Next expected sample index; `None` before the first block.
    next_index: Option<u64>,
    /// First sample index of the current loop (segment).
    segment_start: u64,
    stride: u64,
    t_s: Vec<f64>,
    n_errors: u64,
    n_samples: u64,
}

impl Validation {
    pub fn new(plan: &Plan) -> anyhow::Result<Self> {
        let axes = plan
            .axes
            .iter()
            .map(|a| {
                Ok(AxisState {
                    plan: *a,
                    filter: plan.filter.state(),
                    model: TargetModel::new(a.impedance, [0.0])?,
                    actual: Vec::new(),
                    model_kept: Vec::new(),
                    sum_sq: 0.0,
                    max_abs: 0.0,
                })
            })
            .collect::<Result<Vec<_>, lar_core::LarError>>()?;
        Ok(Self {
            rate_hz: plan.rate_hz,
            n_channels: plan.n_channels,
            max_points: plan.max_points,
            handover_samples: (HANDOVER_S * plan.rate_hz).round() as u64,
            axes,
            next_index: None,
            segment_start: 0,
            stride: 1,
            t_s: Vec::new(),
            n_errors: 0,
            n_samples: 0,
        })
    }

    /// Feed one stored block.
    pub fn push_block(&mut self, block: &Block) -> anyhow::Result<()> {
        if block.columns.len() != self.n_channels {
            anyhow::bail!(
                "block at sample {} has {} channels, the recording {}",
                block.first_sample,
                block.columns.len(),
                self.n_channels
            );
        }
        if self.next_index != Some(block.first_sample) {
            // The first block, or a gap: the agent's loop (re)started with a fresh model.
            self.segment_start = block.first_sample;
            for a in &mut self.axes {
                a.filter.reset();
                a.model.reset([0.0], [0.0]);
            }
        }
        let dt = 1.0 / self.rate_hz;
        for i in 0..block.n_samples() {
            let index = block.first_sample + i as u64;
            let counted = index - self.segment_start >= self.handover_samples;
            let keep = index.is_multiple_of(self.stride);
            for a in &mut self.axes {
                let f = a.filter.step(block.columns[a.plan.force_col][i]);
                let model = a.model.step(dt, [f])[0];
                let actual = block.columns[a.plan.position_col][i];
                if counted {
                    let e = actual - model;
                    a.sum_sq += e * e;
                    a.max_abs = a.max_abs.max(e.abs());
                }
                if keep {
                    a.actual.push(actual);
                    a.model_kept.push(model);
                }
            }
            if counted {
                self.n_errors += 1;
            }
            if keep {
                self.t_s.push(index as f64 / self.rate_hz);
                if self.t_s.len() > self.max_points {
                    self.coarsen();
                }
            }
        }
        self.n_samples += block.n_samples() as u64;
        self.next_index = Some(block.first_sample + block.n_samples() as u64);
        Ok(())
    }

    /// Double the stride: keep the points whose index is divisible by the new stride.
    fn coarsen(&mut self) {
        self.stride *= 2;
        let stride = self.stride;
        let rate = self.rate_hz;
        let keep: Vec<bool> = self
            .t_s
            .iter()
            .map(|t| ((t * rate).round() as u64).is_multiple_of(stride))
            .collect();
        let retain = |v: &mut Vec<f64>| {
            let mut k = keep.iter();
            v.retain(|_| k.next().copied().unwrap_or(false));
        };
        retain(&mut self.t_s);
        for a in &mut self.axes {
            retain(&mut a.actual);
            retain(&mut a.model_kept);
        }
    }

    pub fn finish(self) -> Computed {
        let n = self.n_errors;
        Computed {
            t_s: self.t_s,
            n_samples: self.n_samples,
            axes: self
                .axes
                .into_iter()
                .map(|a| ComputedAxis {
                    error_m: ErrorStats {
                        rms: if n > 0 {
                            (a.sum_sq / n as f64).sqrt()
                        } else {
                            0.0
                        },
                        max: a.max_abs,
                    },
                    actual_m: a.actual,
                    model_m: a.model_kept,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::SampleType;

    fn plan(max_points: usize) -> Plan {
        Plan {
            rate_hz: 1000.0,
            n_channels: 3,
            axes: vec![AxisPlan {
                impedance: Impedance::THESIS,
                position_col: 1,
                force_col: 2,
            }],
            filter: Butterworth::lowpass(2, 5.0, 1000.0).expect("filter"),
            max_points,
        }
    }

    /// Blocks of `t, y, f` where `y` is exactly what the model predicts from `f` (computed with
    /// an independent filter and model), so the error must vanish.
    fn ideal_blocks(n: usize, first: u64) -> Vec<Block> {
        let mut filter = Butterworth::lowpass(2, 5.0, 1000.0)
            .expect("filter")
            .state();
        let mut model = TargetModel::new(Impedance::THESIS, [0.0]).expect("model");
        let (mut t, mut y, mut f) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let force = 10.0 * (i as f64 * 1e-3 * 3.0).sin();
            t.push((first + i as u64) as f64 * 1e-3);
            y.push(model.step(1e-3, [filter.step(force)])[0]);
            f.push(force);
        }
        (0..n)
            .step_by(100)
            .map(|s| {
                let e = (s + 100).min(n);
                Block {
                    sample_type: SampleType::F64,
                    first_sample: first + s as u64,
                    columns: vec![t[s..e].to_vec(), y[s..e].to_vec(), f[s..e].to_vec()],
                }
            })
            .collect()
    }

    #[test]
    fn a_slave_that_follows_the_model_has_no_error_and_series_are_decimated() {
        let mut v = Validation::new(&plan(300)).expect("validation");
        for b in ideal_blocks(5000, 0) {
            v.push_block(&b).expect("block");
        }
        let c = v.finish();
        assert_eq!(c.n_samples, 5000);
        assert!(c.t_s.len() <= 300 && c.t_s.len() > 150, "{}", c.t_s.len());
        let a = &c.axes[0];
        assert_eq!(a.actual_m.len(), c.t_s.len());
        assert_eq!(a.model_m.len(), c.t_s.len());
        assert!(a.error_m.max < 1e-12, "{:?}", a.error_m);
        // Uniformly spaced after coarsening.
        let dt = c.t_s[1] - c.t_s[0];
        assert!(c.t_s.windows(2).all(|w| ((w[1] - w[0]) - dt).abs() < 1e-9));
    }

    #[test]
    fn a_gap_restarts_the_model_like_a_restarted_agent_loop() {
        let mut v = Validation::new(&plan(100_000)).expect("validation");
        for b in ideal_blocks(2000, 0)
            .into_iter()
            .chain(ideal_blocks(2000, 5000))
        {
            v.push_block(&b).expect("block");
        }
        let c = v.finish();
        assert_eq!(c.t_s.len(), 4000);
        assert!(c.axes[0].error_m.max < 1e-12, "{:?}", c.axes[0].error_m);
    }

    #[test]
    fn an_offset_slave_shows_its_offset_as_the_error() {
        let mut v = Validation::new(&plan(2000)).expect("validation");
        for mut b in ideal_blocks(3000, 0) {
            for y in &mut b.columns[1] {
                *y += 1e-3;
            }
            v.push_block(&b).expect("block");
        }
        let e = v.finish().axes[0].error_m;
        assert!(
            (e.rms - 1e-3).abs() < 1e-12 && (e.max - 1e-3).abs() < 1e-12,
            "{e:?}"
        );
    }
}
