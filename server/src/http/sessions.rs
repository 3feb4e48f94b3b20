//! Therapy sessions: TIL (therapist in the loop: master and home agent) and TOOL (therapist
//! out of the loop: the home agent replays the approved prescription). State machine
//! scheduled → running → completed | aborted; anything else is 409, and so is a second
//! running TIL of the same therapist.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::patients::own_patient;
use super::{parse_rfc3339, rfc3339, text_field};
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::{self, Outcome, Session, SessionKind, SessionState};
use crate::db;

/// Longest schedulable session.
pub const MAX_SESSION_MS: i64 = 12 * 3600 * 1000;

#[derive(Debug, Deserialize, ToSchema)]
pub struct NewSession {
    pub patient_id: i64,
    /// Task code: "screwdriving" or "peg_in_hole".
    pub task: String,
    pub kind: SessionKind,
    /// RFC 3339.
    pub scheduled_start: String,
    /// RFC 3339, after the start and at most 12 h later.
    pub scheduled_end: String,
    /// The patient's home agent.
    pub home_agent_id: Option<i64>,
    /// The caller's master agent (TIL only).
    pub master_agent_id: Option<i64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct SessionOut {
    pub id: i64,
    pub therapist_id: i64,
    pub patient_id: i64,
    pub task: String,
    pub kind: SessionKind,
    pub state: SessionState,
    pub scheduled_start: String,
    pub scheduled_end: String,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
    pub prescription_id: Option<i64>,
    pub started_at: Option<String>,
    pub ended_at: Option<String>,
    pub abort_reason: Option<String>,
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct StopRequest {
    pub outcome: Outcome,
    /// Required when aborting, absent otherwise.
    pub reason: Option<String>,
}

async fn session_out(state: &AppState, s: Session) -> Result<SessionOut, ApiError> {
    let task = db::tasks::by_id(&state.db, s.task_id)
        .await?
        .map(|t| t.code)
        .unwrap_or_default();
    Ok(SessionOut {
        id: s.id,
        therapist_id: s.therapist_id,
        patient_id: s.patient_id,
        task,
        kind: s.kind,
        state: s.state,
        scheduled_start: rfc3339(s.scheduled_start_ms),
        scheduled_end: rfc3339(s.scheduled_end_ms),
        home_agent_id: s.home_agent_id,
        master_agent_id: s.master_agent_id,
        prescription_id: s.prescription_id,
        started_at: s.started_ms.map(rfc3339),
        ended_at: s.ended_ms.map(rfc3339),
        abort_reason: s.abort_reason,
    })
}

/// The caller's session `id` (audited as access to its patient's data; a denial — unknown or
/// another therapist's session — is audited too, with the session's patient when it exists).
pub(crate) async fn own_session(
    state: &AppState,
    caller: Caller,
    id: i64,
    action: &str,
    route: &str,
) -> Result<Session, ApiError> {
    match clinic::sessions::get(&state.db, id).await? {
        Some(s) if s.therapist_id == caller.therapist_id => {
            own_patient(state, caller, s.patient_id, action, route).await?;
            Ok(s)
        }
        other => {
            Err(denied_session(state, caller, other.map(|s| s.patient_id), action, route).await)
        }
    }
}

/// Audit a refused access to a session (unknown, or another therapist's: `patient_id` of the
/// session when it exists) and return the 404 to answer.
pub(crate) async fn denied_session(
    state: &AppState,
    caller: Caller,
    patient_id: Option<i64>,
    action: &str,
    route: &str,
) -> ApiError {
    let written = db::audit::record(
        &state.db,
        caller.therapist_id,
        patient_id,
        action,
        db::audit::Outcome::Denied,
        route,
        db::now_ms(),
    )
    .await;
    match written {
        Ok(()) => ApiError::NotFound("session"),
        Err(e) => e.into(),
    }
}

/// The caller's sessions.
#[utoipa::path(get, path = "/sessions", tag = "sessions",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<SessionOut>), (status = 401, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<Vec<SessionOut>>, ApiError> {
    let sessions = clinic::sessions::list_for_therapist(&state.db, caller.therapist_id).await?;
    db::audit::record(
        &state.db,
        caller.therapist_id,
        None,
        "session.list",
        db::audit::Outcome::Granted,
        "GET /api/v1/sessions",
        db::now_ms(),
    )
    .await?;
    let mut out = Vec::with_capacity(sessions.len());
    for s in sessions {
        out.push(session_out(&state, s).await?);
    }
    Ok(Json(out))
}

/// Schedule a session for one of the caller's patients.
#[utoipa::path(post, path = "/sessions", tag = "sessions", request_body = NewSession,
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody, description = "Patient not the caller's"),
        (status = 422, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<NewSession>,
) -> Result<(StatusCode, Json<SessionOut>), ApiError> {
    let start_ms = parse_rfc3339("scheduled_start", &req.scheduled_start)?;
    let end_ms = parse_rfc3339("scheduled_end", &req.scheduled_end)?;
    if end_ms <= start_ms {
        return Err(ApiError::invalid(
            "scheduled_end",
            "must be after scheduled_start",
        ));
    }
    if end_ms - start_ms > MAX_SESSION_MS {
        return Err(ApiError::invalid(
            "scheduled_end",
            "a session lasts at most 12 h",
        ));
    }
    let Some(task) = db::tasks::by_code(&state.db, req.task.trim()).await? else {
        return Err(ApiError::invalid(
            "task",
            "unknown task; see GET /api/v1/tasks",
        ));
    };
    let patient = own_patient(
        &state,
        caller,
        req.patient_id,
        "session.create",
        "POST /api/v1/sessions",
    )
    .await?;
    if let Some(id) = req.home_agent_id {
        let ok = db::agents::get(&state.db, id).await?.is_some_and(|a| {
            a.therapist_id == caller.therapist_id
                && a.role == "home"
                && a.patient_id == Some(patient.id)
        });
        if !ok {
            return Err(ApiError::invalid(
                "home_agent_id",
                "not a home agent of this patient",
            ));
        }
    }
    if let Some(id) = req.master_agent_id {
        if req.kind != SessionKind::Til {
            return Err(ApiError::invalid(
                "master_agent_id",
                "only TIL sessions use a master agent",
            ));
        }
        let ok = db::agents::get(&state.db, id)
            .await?
            .is_some_and(|a| a.therapist_id == caller.therapist_id && a.role == "master");
        if !ok {
            return Err(ApiError::invalid(
                "master_agent_id",
                "not one of your master agents",
            ));
        }
    }
    let new = db::sessions::NewSession {
        therapist_id: caller.therapist_id,
        patient_id: patient.id,
        task_id: task.id,
        kind: req.kind.as_str(),
        scheduled_start_ms: start_ms,
        scheduled_end_ms: end_ms,
        home_agent_id: req.home_agent_id,
        master_agent_id: req.master_agent_id,
    };
    let id = db::sessions::create(&state.db, &new, db::now_ms()).await?;
    let Some(session) = clinic::sessions::get(&state.db, id).await? else {
        return Err(ApiError::Internal(anyhow::anyhow!(
            "session {id} vanished after insert"
        )));
    };
    Ok((
        StatusCode::CREATED,
        Json(session_out(&state, session).await?),
    ))
}

/// One of the caller's sessions.
#[utoipa::path(get, path = "/sessions/{id}", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<SessionOut>, ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "session.read",
        "GET /api/v1/sessions/{id}",
    )
    .await?;
    Ok(Json(session_out(&state, s).await?))
}

/// scheduled → running. A TOOL session fixes the patient's approved prescription for its task
/// (409 if there is none); a TIL session is refused (409) while the caller runs another.
#[utoipa::path(post, path = "/sessions/{id}/start", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not scheduled, a TIL already running, one of its agents in another running session, or no approved prescription")))]
pub async fn start(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<SessionOut>, ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "session.start",
        "POST /api/v1/sessions/{id}/start",
    )
    .await?;
    let s = clinic::sessions::start(&state.db, &state.events, &s).await?;
    Ok(Json(session_out(&state, s).await?))
}

/// running → completed, or running → aborted with a reason.
#[utoipa::path(post, path = "/sessions/{id}/stop", tag = "sessions", request_body = StopRequest,
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not running"), (status = 422, body = ErrorBody)))]
pub async fn stop(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<StopRequest>,
) -> Result<Json<SessionOut>, ApiError> {
    clinic::sessions::check_stop_reason(req.outcome, req.reason.as_deref())?;
    let reason = match req.reason.as_deref() {
        Some(r) => Some(text_field("reason", r, 2000)?),
        None => None,
    };
    let s = own_session(
        &state,
        caller,
        id,
        "session.stop",
        "POST /api/v1/sessions/{id}/stop",
    )
    .await?;
    let s = clinic::sessions::stop(&state.db, &state.events, &s, req.outcome, reason.as_deref())
        .await?;
    Ok(Json(session_out(&state, s).await?))
}
