//! `GET /api/v1/live/ws`: the HTTP side of the live view — the caller is authenticated like
//! any REST request, then the connection is the live view's ([`crate::live::serve_client`]).

use axum::extract::State;
use axum::extract::ws::WebSocketUpgrade;
use axum::response::Response;

use super::error::ApiError;
use crate::AppState;
use crate::auth::Caller;

/// `GET /api/v1/live/ws`: the caller's live view.
pub async fn live_ws(
    State(state): State<AppState>,
    caller: Caller,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let cx = state.live_context();
    Ok(ws
        .max_message_size(64 << 10)
        .on_upgrade(move |socket| crate::live::serve_client(cx, caller.therapist_id, socket)))
}
