//! `GET /api/v1/agents/ws`: the HTTP side of the agent link — the agent's token is checked
//! before the upgrade (401 otherwise), then the connection is the link's
//! ([`crate::agents::conn::serve`]).

use axum::extract::State;
use axum::extract::ws::WebSocketUpgrade;
use axum::http::HeaderMap;
use axum::http::header::AUTHORIZATION;
use axum::response::Response;

use super::error::ApiError;
use crate::AppState;
use crate::auth::{AGENT_TOKEN_PREFIX, secret};
use crate::db;

/// `GET /api/v1/agents/ws` with `Authorization: Bearer tdm_agt_…`: 401 before any upgrade
/// unless the token is a registered agent's.
pub async fn agents_ws(
    State(state): State<AppState>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let token = headers
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .filter(|t| t.starts_with(AGENT_TOKEN_PREFIX))
        .ok_or(ApiError::Unauthenticated)?;
    let agent = db::agents::by_token_hash(&state.db, &secret::hash(token))
        .await?
        .ok_or(ApiError::Unauthenticated)?;
    let limit = state.agents.settings().max_message_bytes;
    let link = state.link_context();
    Ok(ws
        .max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| crate::agents::conn::serve(link, agent, socket)))
}
