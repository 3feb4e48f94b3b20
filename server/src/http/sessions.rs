//! Therapy sessions: TIL (therapist in the loop: master and home agent) and TOOL (therapist
//! out of the loop: the home agent replays the approved prescription). State machine
//! scheduled → running → completed | aborted, scheduled → cancelled | missed; anything else is
//! 409, and so is a second running TIL of the same therapist. A scheduled session can be
//! rescheduled (`PATCH`) or cancelled with a reason; every step is in its timeline
//! (`GET /sessions/{id}/events`), with who made it (a therapist, the scheduler, an agent).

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
    /// TOOL only: the scheduler starts the session at its start (when the home agent is
    /// online and the prescription approved), completes it at its end, and marks it missed if
    /// it could not start in time. Default false: the therapist starts and stops it.
    #[serde(default)]
    pub auto_start: bool,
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
    /// Why a cancelled session was called off.
    pub cancel_reason: Option<String>,
    /// Started and completed by the scheduler.
    pub auto_start: bool,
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
    let cancel_reason = if s.state == SessionState::Cancelled {
        db::sessions::cancel_reason(&state.db, s.id).await?
    } else {
        None
    };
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
        cancel_reason,
        auto_start: db::sessions::auto_start(&state.db, s.id).await?,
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
    clinic::sessions::check_interval(start_ms, end_ms)?;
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
    if req.auto_start && req.kind != SessionKind::Tool {
        return Err(ApiError::invalid(
            "auto_start",
            "only TOOL sessions run without the therapist",
        ));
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
        auto_start: req.auto_start,
    };
    let id = db::sessions::create(&state.db, &new, db::now_ms()).await?;
    clinic::sessions::record(
        &state.db,
        id,
        "created",
        clinic::Actor::Therapist(caller.therapist_id),
        None,
    )
    .await?;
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
    let s = clinic::sessions::start(
        &state.db,
        &state.events,
        &s,
        clinic::Actor::Therapist(caller.therapist_id),
    )
    .await?;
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
    let s = clinic::sessions::stop(
        &state.db,
        &state.events,
        &s,
        req.outcome,
        reason.as_deref(),
        clinic::Actor::Therapist(caller.therapist_id),
    )
    .await?;
    Ok(Json(session_out(&state, s).await?))
}

/// A new interval for a scheduled session.
#[derive(Debug, Deserialize, ToSchema)]
pub struct Reschedule {
    /// RFC 3339.
    pub scheduled_start: String,
    /// RFC 3339, after the start and at most 12 h later.
    pub scheduled_end: String,
}

/// Reschedule a scheduled session (409 once it has started or ended).
#[utoipa::path(patch, path = "/sessions/{id}", tag = "sessions", request_body = Reschedule,
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not scheduled"), (status = 415, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn reschedule(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<Reschedule>,
) -> Result<Json<SessionOut>, ApiError> {
    let start_ms = parse_rfc3339("scheduled_start", &req.scheduled_start)?;
    let end_ms = parse_rfc3339("scheduled_end", &req.scheduled_end)?;
    let s = own_session(
        &state,
        caller,
        id,
        "session.reschedule",
        "PATCH /api/v1/sessions/{id}",
    )
    .await?;
    let s = clinic::sessions::reschedule(
        &state.db,
        &state.events,
        &s,
        start_ms,
        end_ms,
        clinic::Actor::Therapist(caller.therapist_id),
    )
    .await?;
    Ok(Json(session_out(&state, s).await?))
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct CancelRequest {
    /// Why (1–2000 characters).
    pub reason: String,
}

/// scheduled → cancelled, with a reason (409 once it has started or ended).
#[utoipa::path(post, path = "/sessions/{id}/cancel", tag = "sessions", request_body = CancelRequest,
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SessionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not scheduled"), (status = 415, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn cancel(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<CancelRequest>,
) -> Result<Json<SessionOut>, ApiError> {
    let reason = text_field("reason", &req.reason, 2000)?;
    let s = own_session(
        &state,
        caller,
        id,
        "session.cancel",
        "POST /api/v1/sessions/{id}/cancel",
    )
    .await?;
    let s = clinic::sessions::cancel(
        &state.db,
        &state.events,
        &s,
        &reason,
        clinic::Actor::Therapist(caller.therapist_id),
    )
    .await?;
    Ok(Json(session_out(&state, s).await?))
}

/// One step of a session's timeline.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionEventOut {
    /// RFC 3339.
    pub at: String,
    /// created, rescheduled, started, completed, aborted, cancelled, missed,
    /// agent_connected, agent_disconnected (while it runs); and from the safety log: trip,
    /// e_stop (`detail` names the reason).
    pub event: String,
    /// therapist, scheduler or agent.
    pub actor: String,
    /// The therapist's or agent's id (none for the scheduler).
    pub actor_id: Option<i64>,
    pub detail: Option<String>,
}

/// A session's timeline, oldest first: its lifecycle steps (who created, rescheduled, started,
/// stopped, cancelled it, or the scheduler's automatic start, stop and missed) merged with the
/// safety events its agents reported (trips and e-stops).
#[utoipa::path(get, path = "/sessions/{id}/events", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<SessionEventOut>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn events(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<SessionEventOut>>, ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "session.events",
        "GET /api/v1/sessions/{id}/events",
    )
    .await?;
    let mut out: Vec<(i64, SessionEventOut)> = db::sessions::events(&state.db, id)
        .await?
        .into_iter()
        .map(|e| {
            (
                e.at_ms,
                SessionEventOut {
                    at: rfc3339(e.at_ms),
                    event: e.event,
                    actor: e.actor,
                    actor_id: e.actor_id,
                    detail: e.detail,
                },
            )
        })
        .collect();
    let filter = db::safety::Filter {
        session_id: Some(id),
        limit: 10_000,
        ..Default::default()
    };
    for e in db::safety::list(&state.db, s.therapist_id, filter).await? {
        let event = if e.reason.starts_with("e_stop") {
            "e_stop"
        } else {
            "trip"
        };
        out.push((
            e.received_ms,
            SessionEventOut {
                at: rfc3339(e.received_ms),
                event: event.to_owned(),
                actor: "agent".to_owned(),
                actor_id: Some(e.agent_id),
                detail: Some(e.reason),
            },
        ));
    }
    out.sort_by_key(|(at, _)| *at);
    Ok(Json(out.into_iter().map(|(_, e)| e).collect()))
}
