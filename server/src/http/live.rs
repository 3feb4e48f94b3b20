//! `GET /api/v1/live/ws` and `GET /api/v1/live/foxglove`: the HTTP side of the live view and
//! of its Foxglove WebSocket form — the caller is authenticated like any REST request, then the
//! connection is the live view's ([`crate::live::serve_client`],
//! [`crate::live::foxglove::serve_client`]).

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

/// `GET /api/v1/live/foxglove`: the caller's live view in the Foxglove WebSocket protocol. The
/// client must offer `foxglove.websocket.v1` or `foxglove.sdk.v1` (echoed); otherwise 400.
pub async fn foxglove_ws(
    State(state): State<AppState>,
    caller: Caller,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let ws = ws.protocols(crate::live::foxglove::SUBPROTOCOLS);
    if ws.selected_protocol().is_none() {
        return Err(ApiError::Malformed {
            message: format!(
                "offer a Foxglove WebSocket subprotocol ({})",
                crate::live::foxglove::SUBPROTOCOLS.join(" or ")
            ),
            field: Some("Sec-WebSocket-Protocol".to_owned()),
        });
    }
    let cx = state.live_context();
    Ok(ws.max_message_size(64 << 10).on_upgrade(move |socket| {
        crate::live::foxglove::serve_client(cx, caller.therapist_id, socket)
    }))
}
