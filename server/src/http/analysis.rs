//! The analysis routes: `POST /analysis/identify` (the `lar identify` session CSV),
//! `POST /analysis/desired-impedance` and `POST /analysis/stability` (the JSON cases of the
//! `lar` CLI), answering the CLI's JSON — all three parse and evaluate through
//! `lar_core::cases`, on the blocking pool. Plus the identification of a session:
//! `POST /sessions/{id}/identify` (start the job) and `GET /sessions/{id}/identification`
//! (its status, per-axis results, the derivation and the proposed prescription).
//!
//! Errors: text that is not CSV/JSON → 400 `malformed`; a missing, mistyped, out-of-range or
//! infeasible value → 422 `invalid` naming the field (`row 12, column fy`, `therapist.m`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use lar_core::cases::desired_impedance::DesiredImpedance;
use lar_core::cases::identify::IdentifyReport;
use lar_core::cases::stability::StabilityReport;
use lar_core::cases::{self, CaseError};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::rfc3339;
use super::sessions::own_session;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::{SessionKind, SessionState};
use crate::db;

/// Body limit of the analysis routes: a 60 s 2-DOF session at 1 kHz is about 3 MB of CSV.
pub const ANALYSIS_BODY_LIMIT_BYTES: usize = 16 * 1024 * 1024;

fn case_error(e: CaseError) -> ApiError {
    match e {
        CaseError::Malformed {
            format,
            message,
            field,
        } => ApiError::Malformed {
            message: format!("{format}: {message}"),
            field,
        },
        CaseError::Lar(lar) => match (lar.field(), &lar) {
            (Some(field), _) => ApiError::invalid(field, lar.to_string()),
            // The case is the client's: a fit that finds no solution is about its numbers
            // (e.g. a therapist mass of 9.2e18 kg), not a server fault.
            (None, lar_core::LarError::Solver(why)) => ApiError::invalid(
                "reduction",
                format!("no solution for this case's numbers (check their magnitudes): {why}"),
            ),
            (None, _) => ApiError::Internal(anyhow::Error::new(lar)),
        },
    }
}

/// Run a case evaluation on the blocking pool.
async fn blocking<T, F>(f: F) -> Result<T, ApiError>
where
    T: Send + 'static,
    F: FnOnce() -> Result<T, CaseError> + Send + 'static,
{
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("analysis task: {e}")))?
        .map_err(case_error)
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct IdentifyQuery {
    /// "pooled" (default) or "thesis".
    pub method: Option<String>,
}

/// Identify the arm impedance per axis from a session CSV (`t,y,fy` or `t,x,y,fx,fy`, SI
/// units; the force applied by the therapist on the handle), as `lar identify`.
#[utoipa::path(post, path = "/analysis/identify", tag = "analysis",
    params(IdentifyQuery),
    request_body(content = String, content_type = "text/csv"),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, description = "`{axes: {name: {m,b,k,window_ms,n_positive,n_total,vaf,onsets_s,ci95,reliable}}, method, elapsed_s}`", body = Object),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn identify(
    _caller: Caller,
    ApiQuery(q): ApiQuery<IdentifyQuery>,
    body: Bytes,
) -> Result<Json<IdentifyReport>, ApiError> {
    let method = cases::identify::parse_method("method", q.method.as_deref().unwrap_or("pooled"))
        .map_err(case_error)?;
    let text = String::from_utf8(body.to_vec()).map_err(|_| ApiError::Malformed {
        message: "CSV: body is not UTF-8 text".to_owned(),
        field: None,
    })?;
    let report = blocking(move || cases::identify::identify_report(&text, method)).await?;
    Ok(Json(report))
}

/// Z_d and its reduced passive MSD from a `lar desired-impedance` case.
#[utoipa::path(post, path = "/analysis/desired-impedance", tag = "analysis",
    request_body(content = lar_core::cases::desired_impedance::DesiredImpedanceCase,
        description = "The `lar desired-impedance` case (dof 1 or 2; `examples/desired_impedance_*.json`)"),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Object), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn desired_impedance(
    _caller: Caller,
    ApiJson(case): ApiJson<Value>,
) -> Result<Json<DesiredImpedance>, ApiError> {
    let text = case.to_string();
    Ok(Json(
        blocking(move || cases::desired_impedance::evaluate(&text)).await?,
    ))
}

/// Absolute stability (thesis chapter 5) from a `lar stability` case.
#[utoipa::path(post, path = "/analysis/stability", tag = "analysis",
    request_body(content = lar_core::cases::stability_schema::StabilityCaseBody,
        description = "The `lar stability` case (`examples/stability/*.json`)"),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Object), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn stability(
    _caller: Caller,
    ApiJson(case): ApiJson<Value>,
) -> Result<Json<StabilityReport>, ApiError> {
    let text = case.to_string();
    Ok(Json(
        blocking(move || cases::stability::evaluate(&text)).await?,
    ))
}

/// A confidence interval at `ci_level`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// Identified arm impedance of one axis (thesis 3.3): M ẍ + B ẋ + K x = F.
#[derive(Debug, Serialize, ToSchema)]
pub struct AxisIdentification {
    pub axis: String,
    /// "pooled" (the prescription's source) or "thesis".
    pub method: String,
    /// kg.
    pub m: f64,
    /// N·s/m.
    pub b: f64,
    /// N/m.
    pub k: f64,
    pub m_ci: Option<Interval>,
    pub b_ci: Option<Interval>,
    pub k_ci: Option<Interval>,
    pub ci_level: Option<f64>,
    /// Span of the perturbations used, within the recording, s.
    pub window_start_s: f64,
    pub window_end_s: f64,
    /// Variance accounted for, %.
    pub vaf_percent: f64,
    /// Enough perturbations and narrow CIs (`lar_core::identify`).
    pub reliable: Option<bool>,
    /// `window_ms`, `n_positive`, `n_total`, `onsets_s`; for "thesis" also `sweep` (the
    /// Fig. 3.6 table: `window_ms, n_fitted, n_positive, mean_vaf, mean_m, mean_b, mean_k`).
    #[schema(value_type = Option<Object>)]
    pub details: Option<Value>,
    pub created_at: String,
}

/// A failed job's stable error.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobErrorOut {
    /// no_recording, recording_layout, recording_gap, identification_failed,
    /// derivation_failed, prescription_rejected, internal.
    pub code: String,
    pub message: String,
    pub field: Option<String>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct IdentificationOut {
    pub session_id: i64,
    /// "pending", "done" or "failed" ("done" also for results filed without a job).
    pub status: String,
    pub error: Option<JobErrorOut>,
    pub axes: Vec<AxisIdentification>,
    /// The proposed prescription the job filed.
    pub prescription_id: Option<i64>,
    /// `{z_d: <desired-impedance result>, stability: <verdict>}`.
    #[schema(value_type = Option<Object>)]
    pub derivation: Option<Value>,
}

fn interval(lo: Option<f64>, hi: Option<f64>) -> Option<Interval> {
    Some(Interval { lo: lo?, hi: hi? })
}

async fn identification_out(
    state: &AppState,
    id: i64,
) -> Result<Option<IdentificationOut>, ApiError> {
    let job = db::identification_jobs::get(&state.db, id).await?;
    let rows = db::identifications::for_session(&state.db, id).await?;
    if job.is_none() && rows.is_empty() {
        return Ok(None);
    }
    let details = db::identification_jobs::details_for_session(&state.db, id).await?;
    let axes = rows
        .into_iter()
        .map(|r| {
            let d = details.iter().find(|d| d.id == r.id);
            AxisIdentification {
                m_ci: interval(r.m_ci_lo, r.m_ci_hi),
                b_ci: interval(r.b_ci_lo, r.b_ci_hi),
                k_ci: interval(r.k_ci_lo, r.k_ci_hi),
                axis: r.axis,
                method: r.method,
                m: r.m,
                b: r.b,
                k: r.k,
                ci_level: r.ci_level,
                window_start_s: r.window_start_s,
                window_end_s: r.window_end_s,
                vaf_percent: r.vaf_percent,
                reliable: d.and_then(|d| d.reliable).map(|v| v != 0),
                details: d
                    .and_then(|d| d.details.as_deref())
                    .and_then(|t| serde_json::from_str(t).ok()),
                created_at: rfc3339(r.created_ms),
            }
        })
        .collect();
    let (status, error, prescription_id, derivation) = match job {
        None => ("done".to_owned(), None, None, None),
        Some(j) => (
            j.status,
            j.error_code.map(|code| JobErrorOut {
                code,
                message: j.error_message.unwrap_or_default(),
                field: j.error_field,
            }),
            j.prescription_id,
            j.derivation
                .as_deref()
                .and_then(|t| serde_json::from_str(t).ok()),
        ),
    };
    Ok(Some(IdentificationOut {
        session_id: id,
        status,
        error,
        axes,
        prescription_id,
        derivation,
    }))
}

/// The therapist impedance identified from the session's recording, the job's status and the
/// prescription it proposed (404 until a job was requested or results were filed).
#[utoipa::path(get, path = "/sessions/{id}/identification", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = IdentificationOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn identification(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<IdentificationOut>, ApiError> {
    own_session(
        &state,
        caller,
        id,
        "identification.read",
        "GET /api/v1/sessions/{id}/identification",
    )
    .await?;
    identification_out(&state, id)
        .await?
        .map(Json)
        .ok_or(ApiError::NotFound("identification"))
}

/// Start the identification job of a completed TIL session (also started automatically when
/// it stops completed). Idempotent: while pending or done nothing new is started; a failed
/// job runs again.
#[utoipa::path(post, path = "/sessions/{id}/identify", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 202, body = IdentificationOut, description = "Job pending, done or restarted"),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody, description = "Not a completed TIL session")))]
pub async fn identify_session(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<(StatusCode, Json<IdentificationOut>), ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "identification.request",
        "POST /api/v1/sessions/{id}/identify",
    )
    .await?;
    if s.kind != SessionKind::Til || s.state != SessionState::Completed {
        return Err(ApiError::Conflict(format!(
            "only a completed TIL session is identified (this one is a {} session, {})",
            s.kind, s.state
        )));
    }
    crate::jobs::identification::request(&state.db, id).await?;
    let out = identification_out(&state, id)
        .await?
        .ok_or(ApiError::NotFound("identification"))?;
    Ok((StatusCode::ACCEPTED, Json(out)))
}

/// A TIL session's live identification so far: the running estimates, oldest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct LiveIdentificationOut {
    pub session_id: i64,
    /// The "enough data" rule: every 95 % interval within ± this share of its estimate.
    pub half_width: f64,
    /// Shortest time between two estimates, ms.
    pub interval_ms: u64,
    /// Oldest first; the last has `final: true` once the session stopped and the whole
    /// recording was identified. Empty for a TOOL session, a session not yet started, or one
    /// that ended before the server last started (a TIL session still running at a restart is
    /// estimated again from its stored recording).
    pub estimates: Vec<crate::clinic::estimates::LiveEstimate>,
}

/// The live identification of a TIL session (the estimates the live view streamed as
/// `identification` frames, for a dashboard that opens mid-session).
#[utoipa::path(get, path = "/sessions/{id}/identification/live", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = LiveIdentificationOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn live_identification(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<LiveIdentificationOut>, ApiError> {
    own_session(
        &state,
        caller,
        id,
        "identification.live.read",
        "GET /api/v1/sessions/{id}/identification/live",
    )
    .await?;
    let settings = state.estimates.settings();
    Ok(Json(LiveIdentificationOut {
        session_id: id,
        half_width: settings.half_width,
        interval_ms: settings.interval_ms,
        estimates: state.estimates.history(id),
    }))
}
