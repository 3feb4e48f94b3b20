//! The dashboard's side of the live view (`/api/v1/live/ws`) for the tests: connect with a
//! therapist's session cookie and read its JSON frames. Sends nothing after the handshake.
#![allow(dead_code)] // each test crate uses a different subset

use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use super::{Server, WAIT};

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A live-view connection signed in with `cookie`, past its `hello`: the socket and the
/// `snapshot` that follows.
pub async fn live_view(s: &Server, cookie: &str) -> (Ws, Value) {
    let mut req = format!("ws://{}/api/v1/live/ws", s.addr)
        .into_client_request()
        .expect("request");
    req.headers_mut()
        .insert("cookie", cookie.parse().expect("cookie"));
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("live connects");
    assert_eq!(next_json(&mut ws).await["type"], "hello");
    let snap = next_json(&mut ws).await;
    assert_eq!(snap["type"], "snapshot", "{snap}");
    (ws, snap)
}

/// The next text frame as JSON (within [`WAIT`]), skipping pings, other frames and the
/// periodic `agent_link` frames (once a second per connected agent; see [`next_of`]).
pub async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let v = next_any(ws).await;
        if v["type"] != "agent_link" {
            return v;
        }
    }
}

/// The next text frame as JSON (within [`WAIT`]), whatever its type.
pub async fn next_any(ws: &mut Ws) -> Value {
    loop {
        let msg = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("live message in time")
            .expect("open")
            .expect("ok");
        if let Message::Text(t) = msg {
            return serde_json::from_str(&t).expect("json");
        }
    }
}

/// The next frame of `kind`, skipping others (presence, state).
pub async fn next_of(ws: &mut Ws, kind: &str) -> Value {
    loop {
        let v = next_any(ws).await;
        if v["type"] == kind {
            return v;
        }
    }
}
