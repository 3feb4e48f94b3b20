//! Safety events for the therapist: the list (`GET /safety-events`, newest first, only events
//! of the caller's own patients — see [`crate::db::safety`] for how an event's patient and
//! therapist are found) and the acknowledgement (`POST /safety-events/{id}/ack`, once per
//! event, append-only). Reads and acknowledgements are audited like other patient data.
//!
//! Owns: these two routes and the event's JSON shape (also used by the live view's snapshot).
//! Must not touch: how events arrive (`crate::agents`), SQL (`crate::db::safety`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::HeaderMap;
use axum::http::header::CONTENT_TYPE;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery, parse_json};
use super::patients::own_patient;
use super::sessions::own_session;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::safety::SafetyEvent as SafetyEventOut;
use crate::db;
use crate::db::audit::Outcome;
use crate::live::LiveEvent;

/// Events listed when `limit` is absent.
pub const DEFAULT_LIMIT: i64 = 100;
/// Largest `limit`.
pub const MAX_LIMIT: i64 = 1000;
/// Longest acknowledgement note, characters.
pub const MAX_NOTE_CHARS: usize = 1000;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only events of this session (one of the caller's; 404 otherwise).
    pub session_id: Option<i64>,
    /// Only events of this patient (one of the caller's; 404 otherwise).
    pub patient_id: Option<i64>,
    /// `true`: only events not acknowledged yet.
    #[serde(default)]
    pub unacknowledged: bool,
    /// At most this many events, 1 … 1000 (default 100).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<i64>,
}

/// The caller's safety events, newest first.
#[utoipa::path(get, path = "/safety-events", tag = "safety", params(ListQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<SafetyEventOut>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "session_id or patient_id not the caller's"),
        (status = 422, body = ErrorBody, description = "limit out of range")))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> Result<Json<Vec<SafetyEventOut>>, ApiError> {
    let limit = q.limit.unwrap_or(DEFAULT_LIMIT);
    if !(1..=MAX_LIMIT).contains(&limit) {
        return Err(ApiError::invalid(
            "limit",
            format!("must be in [1, {MAX_LIMIT}], got {limit}"),
        ));
    }
    const ACTION: &str = "safety_event.list";
    const ROUTE: &str = "GET /api/v1/safety-events";
    let mut audited = false;
    if let Some(sid) = q.session_id {
        own_session(&state, caller, sid, ACTION, ROUTE).await?;
        audited = true;
    }
    if let Some(pid) = q.patient_id {
        own_patient(&state, caller, pid, ACTION, ROUTE).await?;
        audited = true;
    }
    let events = db::safety::list(
        &state.db,
        caller.therapist_id,
        db::safety::Filter {
            session_id: q.session_id,
            patient_id: q.patient_id,
            unacknowledged_only: q.unacknowledged,
            limit,
        },
    )
    .await?;
    if !audited {
        db::audit::record(
            &state.db,
            caller.therapist_id,
            None,
            ACTION,
            Outcome::Granted,
            ROUTE,
            db::now_ms(),
        )
        .await?;
    }
    Ok(Json(events.into_iter().map(SafetyEventOut::from).collect()))
}

#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AckRequest {
    /// Optional, at most 1000 characters (trimmed; empty means none).
    pub note: Option<String>,
}

/// Acknowledge one of the caller's safety events (once). The body may be empty.
#[utoipa::path(post, path = "/safety-events/{id}/ack", tag = "safety",
    params(("id" = i64, Path, description = "Safety event id")),
    request_body(content = AckRequest, description = "Optional; an empty body means no note"),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = SafetyEventOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "Unknown or another therapist's event"),
        (status = 409, body = ErrorBody, description = "already_acknowledged"),
        (status = 415, body = ErrorBody), (status = 422, body = ErrorBody, description = "note too long")))]
pub async fn ack(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<SafetyEventOut>, ApiError> {
    let req: AckRequest = if body.iter().all(u8::is_ascii_whitespace) {
        AckRequest::default()
    } else {
        let is_json = headers
            .get(CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"));
        if !is_json {
            return Err(ApiError::UnsupportedMediaType);
        }
        parse_json(&body)?
    };
    let note = match req.note.as_deref().map(str::trim) {
        None | Some("") => None,
        Some(n) if n.chars().count() > MAX_NOTE_CHARS => {
            return Err(ApiError::invalid(
                "note",
                format!("must be at most {MAX_NOTE_CHARS} characters"),
            ));
        }
        Some(n) => Some(n.to_owned()),
    };
    const ACTION: &str = "safety_event.ack";
    const ROUTE: &str = "POST /api/v1/safety-events/{id}/ack";
    let now = db::now_ms();
    let event = db::safety::get(&state.db, id).await?;
    let Some(event) = event.filter(|e| e.therapist_id == caller.therapist_id) else {
        db::audit::record(
            &state.db,
            caller.therapist_id,
            None,
            ACTION,
            Outcome::Denied,
            ROUTE,
            now,
        )
        .await?;
        return Err(ApiError::NotFound("safety event"));
    };
    db::audit::record(
        &state.db,
        caller.therapist_id,
        event.patient_id,
        ACTION,
        Outcome::Granted,
        ROUTE,
        now,
    )
    .await?;
    match db::safety::acknowledge(&state.db, id, caller.therapist_id, note.as_deref(), now).await? {
        db::safety::AckOutcome::Acknowledged => {}
        db::safety::AckOutcome::AlreadyAcknowledged => {
            return Err(ApiError::ConflictCode(
                "already_acknowledged",
                format!("safety event {id} is already acknowledged"),
            ));
        }
    }
    let Some(event) = db::safety::get(&state.db, id).await? else {
        return Err(ApiError::Internal(anyhow::anyhow!(
            "safety event {id} vanished after its acknowledgement"
        )));
    };
    let out = SafetyEventOut::from(event);
    if let Some(a) = &out.acknowledged {
        state.live.publish(
            caller.therapist_id,
            &LiveEvent::SafetyEventAck {
                id,
                therapist_id: a.therapist_id,
                acknowledged_ms: a.acknowledged_ms,
                note: a.note.as_deref(),
            },
        );
    }
    Ok(Json(out))
}
