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
use crate::db;

/// Longest schedulable session.
pub const MAX_SESSION_MS: i64 = 12 * 3600 * 1000;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
pub enum SessionKind {
    /// Therapist in the loop.
    #[serde(rename = "TIL")]
    Til,
    /// Therapist out of the loop (replay).
    #[serde(rename = "TOOL")]
    Tool,
}

impl SessionKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Til => "TIL",
            Self::Tool => "TOOL",
        }
    }
}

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
    /// "TIL" or "TOOL".
    pub kind: String,
    /// "scheduled", "running", "completed" or "aborted".
    pub state: String,
    pub scheduled_start: String,
    pub scheduled_end: String,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
    pub prescription_id: Option<i64>,
    pub started_at: Option<String>,
    pub ended_at: Option<String>,
    pub abort_reason: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Completed,
    Aborted,
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct StopRequest {
    pub outcome: Outcome,
    /// Required when aborting, absent otherwise.
    pub reason: Option<String>,
}

async fn session_out(state: &AppState, s: db::sessions::Session) -> Result<SessionOut, ApiError> {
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

/// The caller's session `id` (audited as access to its patient's data).
pub(crate) async fn own_session(
    state: &AppState,
    caller: Caller,
    id: i64,
    action: &str,
    route: &str,
) -> Result<db::sessions::Session, ApiError> {
    match db::sessions::get(&state.db, id).await? {
        Some(s) if s.therapist_id == caller.therapist_id => {
            own_patient(state, caller, s.patient_id, action, route).await?;
            Ok(s)
        }
        _ => Err(ApiError::NotFound("session")),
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
    let sessions = db::sessions::list_for_therapist(&state.db, caller.therapist_id).await?;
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
    let Some(session) = db::sessions::get(&state.db, id).await? else {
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
    if s.state != "scheduled" {
        return Err(ApiError::Conflict(format!(
            "session is {}, not scheduled",
            s.state
        )));
    }
    let prescription_id = if s.kind == SessionKind::Tool.as_str() {
        let Some(p) = db::prescriptions::approved_for(&state.db, s.patient_id, s.task_id).await?
        else {
            return Err(ApiError::Conflict(
                "no approved prescription for this patient and task".to_owned(),
            ));
        };
        Some(p)
    } else {
        None
    };
    match db::sessions::start(&state.db, id, prescription_id, db::now_ms()).await {
        Ok(db::sessions::Started::Started) => {}
        Ok(db::sessions::Started::NotScheduled) => {
            return Err(ApiError::Conflict(
                "session is no longer scheduled".to_owned(),
            ));
        }
        Ok(db::sessions::Started::AgentBusy {
            agent_id,
            session_id,
        }) => {
            return Err(ApiError::Conflict(format!(
                "agent {agent_id} is in running session {session_id}; stop that session first"
            )));
        }
        Ok(db::sessions::Started::TilRunning) => {
            return Err(ApiError::Conflict(
                "you already have a running TIL session".to_owned(),
            ));
        }
        Err(e) if db::is_unique_violation(&e) => {
            return Err(ApiError::Conflict(
                "you already have a running TIL session".to_owned(),
            ));
        }
        Err(e) if db::is_trigger_abort(&e, "illegal session state transition") => {
            return Err(ApiError::Conflict(
                "illegal session state transition".to_owned(),
            ));
        }
        Err(e) => return Err(e.into()),
    }
    let s = db::sessions::get(&state.db, id)
        .await?
        .ok_or(ApiError::NotFound("session"))?;
    crate::agents::on_session_started(&state, id).await;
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
    let reason = match (req.outcome, req.reason.as_deref()) {
        (Outcome::Completed, None) => None,
        (Outcome::Completed, Some(_)) => {
            return Err(ApiError::invalid(
                "reason",
                "only an aborted session has a reason",
            ));
        }
        (Outcome::Aborted, Some(r)) => Some(text_field("reason", r, 2000)?),
        (Outcome::Aborted, None) => {
            return Err(ApiError::invalid("reason", "required when aborting"));
        }
    };
    let s = own_session(
        &state,
        caller,
        id,
        "session.stop",
        "POST /api/v1/sessions/{id}/stop",
    )
    .await?;
    if s.state != "running" {
        return Err(ApiError::Conflict(format!(
            "session is {}, not running",
            s.state
        )));
    }
    match db::sessions::stop(&state.db, id, reason.as_deref(), db::now_ms()).await {
        Ok(true) => {}
        Ok(false) => {
            return Err(ApiError::Conflict(
                "session is no longer running".to_owned(),
            ));
        }
        Err(e) if db::is_trigger_abort(&e, "illegal session state transition") => {
            return Err(ApiError::Conflict(
                "illegal session state transition".to_owned(),
            ));
        }
        Err(e) => return Err(e.into()),
    }
    // The learn step: a completed TIL session is identified in the background.
    if s.kind == SessionKind::Til.as_str() && req.outcome == Outcome::Completed {
        // The stop itself has happened; a job that cannot be queued now can be requested
        // again with POST /sessions/{id}/identify.
        if let Err(e) = crate::jobs::identification::request(&state, id).await {
            tracing::error!(session_id = id, error = %e, "cannot queue the identification job");
        }
    }
    let s = db::sessions::get(&state.db, id)
        .await?
        .ok_or(ApiError::NotFound("session"))?;
    crate::agents::on_session_stopped(&state, id).await;
    Ok(Json(session_out(&state, s).await?))
}
