//! `POST /prescriptions/{id}/preview`: the counterfactual preview of a prescription before
//! approval — core's [`lar_core::sim::replay`] (the home agent's own TOOL law and safety
//! supervisor, with the home robot's limits, on the simulated home robot) driven by the
//! patient's recorded hand force, from the TIL session the prescription was learned from
//! (`slave_f<a>_n`, the patient side of a master's TIL upload) or from the patient's last TOOL
//! session (`f<a>_n` of the home upload). Optionally a second prescription of the same patient
//! and task on the same recording, side by side.
//!
//! The approval (`POST /prescriptions/{id}/approve`) runs the same preview on the default
//! source ([`approval_preview`]): deterministic, so what the therapist saw is what is checked.
//!
//! Owns: choosing and reading the recording, running the replay off the async runtime,
//! the response. Must not touch: the replay itself (core), how recordings are stored.

use std::time::Instant;

use axum::Json;
use axum::extract::State;
use lar_core::cases::channels;
use lar_core::control::Prescription;
use lar_core::sim::replay::{self, RecordedForce, ReplayConfig, ReplayReport};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJsonOrEmpty, ApiPath};
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::prescriptions::{AxisImpedance, rest_field};
use crate::db;
use crate::recording::Block;

/// Blocks per database page.
const PAGE: i64 = 32;

/// Where the recorded hand force comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// The TIL session the prescription was derived from (`source_session_id`): the patient
    /// side's force `slave_f<a>_n` of the master's upload.
    Til,
    /// The patient's last TOOL session of the task with a recording: `f<a>_n` of the home
    /// upload.
    LastTool,
}

impl SourceKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Til => "til",
            Self::LastTool => "last_tool",
        }
    }
}

#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PreviewRequest {
    /// `til` or `last_tool`; default: the TIL session the prescription was derived from if
    /// its recording has the patient's force, else the last TOOL session with a recording.
    pub source: Option<SourceKind>,
    /// A second prescription of the same patient and task, replayed on the same recording.
    pub compare_with: Option<i64>,
    /// Most points per trace, 2 … 100000 (default 2000).
    pub max_points: Option<usize>,
}

/// The recording the preview replays.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PreviewSource {
    pub kind: SourceKind,
    pub session_id: i64,
    /// The force channels read, one per task axis.
    pub channels: Vec<String>,
    pub sample_rate_hz: f64,
    pub samples: usize,
    pub duration_s: f64,
}

/// One prescription and its replay.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PreviewCandidate {
    pub prescription_id: i64,
    pub version: i64,
    pub status: String,
    pub axes: Vec<AxisImpedance>,
    pub zeta_min: f64,
    /// `lar_core::sim::replay::ReplayReport`: `n_dof`, `duration_s`, `cycles`, `truncated`,
    /// `trace` {`stride`, `t_s`, `axes`: [{`axis`, `position_m`, `reference_m`, `force_n`}]},
    /// `peaks` {`displacement_m`, `velocity_rad_s`, `accel_rad_s2`, `hand_force_n`: {`value`,
    /// `limit`, `share`, `index`, `time_s`}}, `tracking_error_m` {`rms`, `max`},
    /// `shaping_share`, `trip` (null or {`reason`, `time_s`, `index`, `value`, `limit`,
    /// `detail`}).
    #[schema(value_type = Object)]
    pub report: ReplayReport,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PreviewOut {
    pub prescription_id: i64,
    pub source: PreviewSource,
    /// The prescription first, then `compare_with` if asked for.
    pub candidates: Vec<PreviewCandidate>,
    /// The prescription's replay trips (its approval then needs `override_reason`).
    pub trips: bool,
    /// Server time spent replaying, ms.
    pub compute_ms: f64,
}

/// A recording read for the preview.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub source: PreviewSource,
    pub record: RecordedForce,
}

fn no_recording(message: impl Into<String>) -> ApiError {
    ApiError::ConflictField {
        code: "no_recording",
        field: "source".to_owned(),
        message: message.into(),
    }
}

fn unusable(message: impl Into<String>) -> ApiError {
    ApiError::ConflictField {
        code: "unusable_recording",
        field: "source".to_owned(),
        message: message.into(),
    }
}

fn axes_of(p: &db::prescriptions::Prescription) -> Result<Vec<AxisImpedance>, ApiError> {
    AxisImpedance::parse_stored(&p.impedance).map_err(|e| {
        ApiError::Internal(anyhow::anyhow!(
            "stored impedance of prescription {}: {e}",
            p.id
        ))
    })
}

/// The force channel names of `kind` for `axes`, and their columns in `names` (or `None`).
fn force_columns(
    kind: SourceKind,
    axes: &[String],
    names: &[String],
) -> (Vec<String>, Option<Vec<usize>>) {
    let wanted: Vec<String> = axes
        .iter()
        .map(|a| match kind {
            SourceKind::Til => channels::slave_force(a),
            SourceKind::LastTool => channels::force(a),
        })
        .collect();
    let cols = wanted
        .iter()
        .map(|w| names.iter().position(|n| n == w))
        .collect();
    (wanted, cols)
}

async fn has_blocks(state: &AppState, session_id: i64) -> Result<bool, ApiError> {
    Ok(db::recordings::last_seq(&state.db, session_id)
        .await?
        .is_some())
}

/// The recording of `session_id` if it has blocks and the force channels of `kind`: its
/// layout, channel names and columns.
async fn usable(
    state: &AppState,
    session_id: i64,
    kind: SourceKind,
    axes: &[String],
) -> Result<Option<(db::recording_export::Layout, Vec<String>, Vec<usize>)>, ApiError> {
    let Some(layout) = db::recording_export::layout(&state.db, session_id).await? else {
        return Ok(None);
    };
    let names: Vec<String> = serde_json::from_str(&layout.channels).map_err(|e| {
        ApiError::Internal(anyhow::anyhow!("recording {session_id}: channel list: {e}"))
    })?;
    let (wanted, cols) = force_columns(kind, axes, &names);
    let Some(cols) = cols else {
        return Ok(None);
    };
    if !has_blocks(state, session_id).await? {
        return Ok(None);
    }
    Ok(Some((layout, wanted, cols)))
}

/// The patient's TOOL sessions of the task with a recording, newest first.
async fn tool_sessions(
    state: &AppState,
    patient_id: i64,
    task_id: i64,
) -> Result<Vec<i64>, ApiError> {
    Ok(db::recordings::recorded_tool_sessions(&state.db, patient_id, task_id, 50).await?)
}

/// Find the recording for `p` from `kind` (or the default order) and read its force
/// channels. `Ok(None)`: none usable (the caller decides whether that is an error); the
/// message says what was looked for.
pub async fn find_recording(
    state: &AppState,
    p: &db::prescriptions::Prescription,
    kind: Option<SourceKind>,
) -> Result<Result<Loaded, String>, ApiError> {
    let axes: Vec<String> = axes_of(p)?.into_iter().map(|a| a.axis).collect();
    let mut looked = Vec::new();
    if kind.is_none_or(|k| k == SourceKind::Til) {
        match p.source_session_id {
            Some(sid) => {
                if let Some(found) = usable(state, sid, SourceKind::Til, &axes).await? {
                    return Ok(Ok(read(state, SourceKind::Til, sid, found).await?));
                }
                looked.push(format!(
                    "TIL session {sid} has no recording with {}",
                    force_columns(SourceKind::Til, &axes, &[]).0.join(", ")
                ));
            }
            None => looked.push("the prescription names no TIL source session".to_owned()),
        }
    }
    if kind.is_none_or(|k| k == SourceKind::LastTool) {
        for sid in tool_sessions(state, p.patient_id, p.task_id).await? {
            if let Some(found) = usable(state, sid, SourceKind::LastTool, &axes).await? {
                return Ok(Ok(read(state, SourceKind::LastTool, sid, found).await?));
            }
        }
        looked.push(format!(
            "the patient has no TOOL session of this task recorded with {}",
            force_columns(SourceKind::LastTool, &axes, &[]).0.join(", ")
        ));
    }
    Ok(Err(looked.join("; ")))
}

/// Read the force columns of a recording, in block order, up to the replay's longest.
async fn read(
    state: &AppState,
    kind: SourceKind,
    session_id: i64,
    (layout, wanted, cols): (db::recording_export::Layout, Vec<String>, Vec<usize>),
) -> Result<Loaded, ApiError> {
    let rate = layout.sample_rate_hz;
    let most = (replay::MAX_DURATION_S * rate).ceil() as usize + 1;
    let mut force: Vec<Vec<f64>> = vec![Vec::new(); cols.len()];
    let mut after = -1;
    'pages: loop {
        let page = db::recording_export::blocks_after(&state.db, session_id, after, PAGE).await?;
        let Some(last) = page.last() else { break };
        after = last.seq;
        for row in &page {
            let block = Block::decode(&row.data).map_err(|e| {
                ApiError::Internal(anyhow::anyhow!(
                    "block {} of session {session_id}: {e}",
                    row.seq
                ))
            })?;
            for (axis, &c) in cols.iter().enumerate() {
                let Some(col) = block.columns.get(c) else {
                    return Err(ApiError::Internal(anyhow::anyhow!(
                        "block {} of session {session_id} has no column {c}",
                        row.seq
                    )));
                };
                force[axis].extend_from_slice(col);
            }
            if force[0].len() >= most {
                break 'pages;
            }
        }
    }
    let samples = force[0].len();
    let record = RecordedForce::new(rate, force).map_err(|e| {
        unusable(format!(
            "the recording of session {session_id} cannot be replayed: {e}"
        ))
    })?;
    Ok(Loaded {
        source: PreviewSource {
            kind,
            session_id,
            channels: wanted,
            sample_rate_hz: rate,
            samples,
            duration_s: record.duration_s(),
        },
        record,
    })
}

/// Core's prescription of stored axes.
fn prescription_of(axes: &[AxisImpedance]) -> Result<Prescription, ApiError> {
    let msd: Vec<_> = axes.iter().map(AxisImpedance::msd).collect();
    Prescription::new(&msd).map_err(|e| ApiError::invalid("axes", e.to_string()))
}

/// Replay each of `prescriptions` on `record` off the async runtime; reports in order and the
/// time taken (ms).
pub async fn run_replays(
    prescriptions: Vec<Prescription>,
    record: RecordedForce,
    max_points: usize,
) -> Result<(Vec<ReplayReport>, f64), ApiError> {
    let cfg = ReplayConfig {
        max_points,
        ..ReplayConfig::default()
    };
    tokio::task::spawn_blocking(move || {
        let start = Instant::now();
        let mut out = Vec::with_capacity(prescriptions.len());
        for p in &prescriptions {
            out.push(replay::replay(p, &record, &cfg)?);
        }
        Ok::<_, lar_core::LarError>((out, start.elapsed().as_secs_f64() * 1e3))
    })
    .await
    .map_err(|e| ApiError::Internal(anyhow::anyhow!("preview task: {e}")))?
    .map_err(|e| match e.field() {
        Some(f) if f.starts_with("impedance") => ApiError::invalid(rest_field(f), e.to_string()),
        Some(f) if f.starts_with("record") => {
            unusable(format!("the recording cannot be replayed: {e}"))
        }
        _ => ApiError::from(e),
    })
}

/// The approval's preview: the default source, the agent's configuration. `None` when there
/// is no usable recording (the approval then proceeds as without a preview).
pub async fn approval_preview(
    state: &AppState,
    p: &db::prescriptions::Prescription,
) -> Result<Option<(PreviewSource, ReplayReport)>, ApiError> {
    let Ok(loaded) = find_recording(state, p, None).await? else {
        return Ok(None);
    };
    let rx = prescription_of(&axes_of(p)?)?;
    let (mut reports, _) = run_replays(vec![rx], loaded.record, replay::DEFAULT_MAX_POINTS).await?;
    Ok(reports.pop().map(|r| (loaded.source, r)))
}

/// Replay a prescription (and optionally a second one of the same patient and task) on the
/// patient's recorded hand force: predicted motion, peaks against the home robot's limits,
/// tracking error and the first trip.
#[utoipa::path(post, path = "/prescriptions/{id}/preview", tag = "prescriptions",
    request_body(content = PreviewRequest, description = "Optional; an empty body takes the defaults"),
    params(("id" = i64, Path, description = "Prescription id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = PreviewOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "No usable recording (code no_recording or unusable_recording, field source)"),
        (status = 422, body = ErrorBody, description = "Bad source, compare_with or max_points")))]
pub async fn preview(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJsonOrEmpty(req): ApiJsonOrEmpty<PreviewRequest>,
) -> Result<Json<PreviewOut>, ApiError> {
    let max_points = req.max_points.unwrap_or(replay::DEFAULT_MAX_POINTS);
    if !(replay::MIN_MAX_POINTS..=100_000).contains(&max_points) {
        return Err(ApiError::invalid(
            "max_points",
            format!("must be in [2, 100000], got {max_points}"),
        ));
    }
    let p = super::prescriptions::own_prescription(
        &state,
        caller,
        id,
        "prescription.preview",
        "POST /api/v1/prescriptions/{id}/preview",
    )
    .await?;
    let mut rows = vec![p.clone()];
    if let Some(other) = req.compare_with {
        let q = db::prescriptions::get(&state.db, other)
            .await?
            .filter(|q| q.patient_id == p.patient_id && q.task_id == p.task_id);
        let Some(q) = q else {
            return Err(ApiError::invalid(
                "compare_with",
                format!("{other} is not a prescription of this patient for the same task"),
            ));
        };
        rows.push(q);
    }
    let loaded = find_recording(&state, &p, req.source)
        .await?
        .map_err(|why| no_recording(format!("nothing to preview on: {why}")))?;
    let mut axes = Vec::new();
    let mut rxs = Vec::new();
    for r in &rows {
        let a = axes_of(r)?;
        rxs.push(prescription_of(&a)?);
        axes.push(a);
    }
    let (reports, compute_ms) = run_replays(rxs, loaded.record, max_points).await?;
    let candidates: Vec<PreviewCandidate> = rows
        .iter()
        .zip(axes)
        .zip(reports)
        .map(|((r, axes), report)| PreviewCandidate {
            prescription_id: r.id,
            version: r.version,
            status: r.status.clone(),
            axes,
            zeta_min: r.zeta_min,
            report,
        })
        .collect();
    Ok(Json(PreviewOut {
        prescription_id: id,
        source: loaded.source,
        trips: candidates[0].report.trip.is_some(),
        candidates,
        compute_ms,
    }))
}
