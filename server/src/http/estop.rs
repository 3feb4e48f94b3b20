//! REST relays onto the agent link: `POST /sessions/{id}/estop` and
//! `POST /sessions/{id}/reset-estop` send `e_stop` / `reset_e_stop` to the session's agents
//! that are online now. An e-stop is also the agent's own business (local button, watchdog);
//! this is the therapist's remote one.

use axum::Json;
use axum::extract::State;
use lar_core::protocol::link::ServerMessage;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::text_field;
use crate::AppState;
use crate::auth::Caller;
use crate::db;

#[derive(Debug, Deserialize, ToSchema)]
pub struct EStopRequest {
    /// Why (shown to the agent's log and stored with its safety event).
    pub reason: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Relayed {
    pub session_id: i64,
    /// Agents the message was queued for (online now).
    pub delivered_to: Vec<i64>,
    /// Agents of the session that are offline (they are in their own safe state when the
    /// link is lost; see docs/protocol.md).
    pub offline: Vec<i64>,
}

/// The caller's session for a safety action: a denial is audited before the 404; a granted
/// action is audited by [`audited`] *after* the relay (the robots first).
async fn own_session(
    state: &AppState,
    caller: Caller,
    id: i64,
    action: &str,
    route: &str,
) -> Result<db::sessions::Session, ApiError> {
    match db::sessions::get(&state.db, id).await? {
        Some(s) if s.therapist_id == caller.therapist_id => Ok(s),
        other => Err(super::sessions::denied_session(
            state,
            caller,
            other.map(|s| s.patient_id),
            action,
            route,
        )
        .await),
    }
}

/// Audit a relayed safety action. The relay has happened: a failed audit write is logged, not
/// answered as a failure of the e-stop.
async fn audited(
    state: &AppState,
    caller: Caller,
    s: &db::sessions::Session,
    action: &str,
    route: &str,
    relayed: Relayed,
) -> Json<Relayed> {
    let written = db::audit::record(
        &state.db,
        caller.therapist_id,
        Some(s.patient_id),
        action,
        db::audit::Outcome::Granted,
        route,
        db::now_ms(),
    )
    .await;
    if let Err(e) = written {
        tracing::error!(session_id = s.id, action, error = %e, "safety action relayed but not audited");
    }
    Json(relayed)
}

async fn relay(state: &AppState, s: &db::sessions::Session, msg: &ServerMessage) -> Relayed {
    let mut out = Relayed {
        session_id: s.id,
        delivered_to: Vec::new(),
        offline: Vec::new(),
    };
    for agent_id in s.home_agent_id.into_iter().chain(s.master_agent_id) {
        // Confirmed by the replica holding the agent when it is not connected here.
        if state.agents.send_confirmed(agent_id, msg.clone()).await {
            out.delivered_to.push(agent_id);
        } else {
            out.offline.push(agent_id);
        }
    }
    out
}

/// Emergency stop of a session's robots (relayed to its online agents).
#[utoipa::path(post, path = "/sessions/{id}/estop", tag = "sessions", request_body = EStopRequest,
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Relayed), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn estop(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<EStopRequest>,
) -> Result<Json<Relayed>, ApiError> {
    const ACTION: &str = "session.estop";
    const ROUTE: &str = "POST /api/v1/sessions/{id}/estop";
    let reason = text_field("reason", &req.reason, 500)?;
    let s = own_session(&state, caller, id, ACTION, ROUTE).await?;
    let msg = ServerMessage::EStop {
        session_id: Some(s.id),
        reason,
    };
    let relayed = relay(&state, &s, &msg).await;
    Ok(audited(&state, caller, &s, ACTION, ROUTE, relayed).await)
}

/// Release a latched e-stop on a session's robots.
#[utoipa::path(post, path = "/sessions/{id}/reset-estop", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Relayed), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn reset_estop(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Relayed>, ApiError> {
    const ACTION: &str = "session.reset_estop";
    const ROUTE: &str = "POST /api/v1/sessions/{id}/reset-estop";
    let s = own_session(&state, caller, id, ACTION, ROUTE).await?;
    let msg = ServerMessage::ResetEStop {
        session_id: Some(s.id),
    };
    let relayed = relay(&state, &s, &msg).await;
    Ok(audited(&state, caller, &s, ACTION, ROUTE, relayed).await)
}
