//! The Foxglove WebSocket protocol (`foxglove.websocket.v1`, also offered as
//! `foxglove.sdk.v1`; https://github.com/foxglove/ws-protocol) on the live view's data, so
//! Foxglove or Lichtblick connects to `GET /api/v1/live/foxglove` (authenticated like the live
//! view) and plots the caller's running sessions.
//!
//! - On connect: `serverInfo`, then `advertise` with three channels per running session of the
//!   caller — `/session/<id>/telemetry` (one message per decimated sample:
//!   `{"sample", "t_s", <channel>: value…}`), `/session/<id>/state` (`{"session_id", "state",
//!   "detail"}`) and `/session/<id>/safety` (each safety event) — `encoding: "json"`,
//!   `schemaEncoding: "jsonschema"` with a JSON Schema of `"type": "object"`.
//! - A session that starts is advertised, one that ends is `unadvertise`d (after its final
//!   state message).
//! - `subscribe` / `unsubscribe` by the client; data goes out as binary `MessageData` frames:
//!   opcode `0x01`, u32 subscription id, u64 receive time (ns since the epoch), little-endian,
//!   then the JSON payload.
//! - Slow clients: the live hub's bounded queue (stale telemetry dropped oldest first, state
//!   and safety never; a queue full of those closes the connection), as for the live view.
//!
//! Owns: the protocol's framing and channel bookkeeping. Must not touch: how frames are made
//! (the hub), HTTP.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::Ordering;

use axum::extract::ws::{Message, WebSocket};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};

use super::LiveContext;
use crate::db;

/// The subprotocols spoken, in order of preference.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.websocket.v1", "foxglove.sdk.v1"];

/// Binary opcode of a `MessageData` frame.
pub const OP_MESSAGE_DATA: u8 = 0x01;

const TELEMETRY_SCHEMA: &str = r#"{"type":"object","title":"Tandem telemetry sample","description":"One decimated sample of a session's recording: its index, time on the uploading agent's loop clock, and every recorded channel (<signal>_<unit>).","properties":{"sample":{"type":"integer","minimum":0},"t_s":{"type":"number"}},"required":["sample","t_s"],"additionalProperties":{"type":["number","null"]}}"#;
const STATE_SCHEMA: &str = r#"{"type":"object","title":"Tandem session state","properties":{"session_id":{"type":"integer"},"state":{"type":"string","enum":["scheduled","running","completed","aborted","missed","cancelled"]},"detail":{"type":["string","null"]}},"required":["session_id","state"]}"#;
const SAFETY_SCHEMA: &str = r#"{"type":"object","title":"Tandem safety event","properties":{"id":{"type":"integer"},"agent_id":{"type":"integer"},"session_id":{"type":["integer","null"]},"reason":{"type":"string"},"t_s":{"type":"number"},"detail":{"type":"string"},"received_ms":{"type":"integer"}},"required":["id","agent_id","reason","t_s","detail","received_ms"]}"#;

/// The three kinds of channel per session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    Telemetry,
    State,
    Safety,
}

impl Kind {
    const ALL: [Self; 3] = [Self::Telemetry, Self::State, Self::Safety];
    fn name(self) -> &'static str {
        match self {
            Self::Telemetry => "telemetry",
            Self::State => "state",
            Self::Safety => "safety",
        }
    }
    fn schema(self) -> (&'static str, &'static str) {
        match self {
            Self::Telemetry => ("tandem.TelemetrySample", TELEMETRY_SCHEMA),
            Self::State => ("tandem.SessionState", STATE_SCHEMA),
            Self::Safety => ("tandem.SafetyEvent", SAFETY_SCHEMA),
        }
    }
}

/// A binary `MessageData` frame.
pub fn message_data(subscription_id: u32, receive_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(13 + payload.len());
    out.push(OP_MESSAGE_DATA);
    out.extend_from_slice(&subscription_id.to_le_bytes());
    out.extend_from_slice(&receive_time_ns.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// The connection's channels and subscriptions.
#[derive(Debug, Default)]
struct Channels {
    next_id: u32,
    /// (session, kind) → channel id.
    by_key: BTreeMap<(i64, Kind), u32>,
    /// channel id → subscription ids.
    subs: HashMap<u32, Vec<u32>>,
    /// subscription id → channel id.
    sub_channel: HashMap<u32, u32>,
}

impl Channels {
    /// Advertise the channels of `session_id` (none if already advertised).
    fn advertise(&mut self, session_id: i64) -> Option<Value> {
        if self.by_key.contains_key(&(session_id, Kind::Telemetry)) {
            return None;
        }
        let mut list = Vec::new();
        for kind in Kind::ALL {
            self.next_id += 1;
            let id = self.next_id;
            self.by_key.insert((session_id, kind), id);
            let (schema_name, schema) = kind.schema();
            list.push(json!({
                "id": id,
                "topic": format!("/session/{session_id}/{}", kind.name()),
                "encoding": "json",
                "schemaName": schema_name,
                "schema": schema,
                "schemaEncoding": "jsonschema",
            }));
        }
        Some(json!({"op": "advertise", "channels": list}))
    }

    fn unadvertise(&mut self, session_id: i64) -> Option<Value> {
        let mut ids = Vec::new();
        for kind in Kind::ALL {
            if let Some(id) = self.by_key.remove(&(session_id, kind)) {
                for s in self.subs.remove(&id).unwrap_or_default() {
                    self.sub_channel.remove(&s);
                }
                ids.push(id);
            }
        }
        (!ids.is_empty()).then(|| json!({"op": "unadvertise", "channelIds": ids}))
    }

    /// The subscriptions of (session, kind).
    fn subscribers(&self, session_id: i64, kind: Kind) -> &[u32] {
        self.by_key
            .get(&(session_id, kind))
            .and_then(|c| self.subs.get(c))
            .map_or(&[], Vec::as_slice)
    }

    /// A client operation; returns a `status` message for the client when it was refused.
    fn on_client(&mut self, text: &str) -> Option<Value> {
        let warn = |m: String| Some(json!({"op": "status", "level": 1, "message": m}));
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            return warn("not JSON".to_owned());
        };
        match v["op"].as_str() {
            Some("subscribe") => {
                for s in v["subscriptions"].as_array().into_iter().flatten() {
                    let (Some(sid), Some(cid)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                        return warn("subscribe: each subscription needs id and channelId".into());
                    };
                    let (Ok(sid), Ok(cid)) = (u32::try_from(sid), u32::try_from(cid)) else {
                        return warn("subscribe: ids are u32".into());
                    };
                    if !self.by_key.values().any(|c| *c == cid) {
                        return warn(format!("subscribe: no channel {cid}"));
                    }
                    if self.sub_channel.insert(sid, cid).is_some() {
                        return warn(format!("subscribe: subscription {sid} exists"));
                    }
                    self.subs.entry(cid).or_default().push(sid);
                }
                None
            }
            Some("unsubscribe") => {
                for s in v["subscriptionIds"].as_array().into_iter().flatten() {
                    if let Some(sid) = s.as_u64().and_then(|s| u32::try_from(s).ok())
                        && let Some(cid) = self.sub_channel.remove(&sid)
                        && let Some(list) = self.subs.get_mut(&cid)
                    {
                        list.retain(|x| *x != sid);
                    }
                }
                None
            }
            Some(other) => warn(format!("operation {other:?} is not supported")),
            None => warn("no op".to_owned()),
        }
    }
}

fn now_ns() -> u64 {
    u64::try_from(db::now_ms())
        .unwrap_or(0)
        .saturating_mul(1_000_000)
}

/// One message for a channel: `(session, kind, payload)`.
type Outgoing = (i64, Kind, Value);

/// The messages a live frame becomes, and whether a session started (`(id, true)`) or ended.
fn translate(frame: &Value) -> (Vec<Outgoing>, Option<(i64, bool)>) {
    let mut out = Vec::new();
    let mut change = None;
    match frame["type"].as_str() {
        Some("telemetry") => {
            let (Some(sid), Some(first), Some(dec), Some(rate)) = (
                frame["session_id"].as_i64(),
                frame["first_sample"].as_u64(),
                frame["decimation"].as_u64(),
                frame["rate_hz"].as_f64(),
            ) else {
                return (out, None);
            };
            let names: Vec<&str> = frame["channels"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_str)
                .collect();
            let cols: Vec<&Vec<Value>> = frame["columns"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(Value::as_array)
                .collect();
            let n = cols.first().map_or(0, |c| c.len());
            for i in 0..n {
                let sample = first + i as u64 * dec;
                let mut m = serde_json::Map::new();
                m.insert("sample".into(), json!(sample));
                m.insert("t_s".into(), json!(sample as f64 / (rate * dec as f64)));
                for (name, col) in names.iter().zip(&cols) {
                    m.insert(
                        (*name).to_owned(),
                        col.get(i).cloned().unwrap_or(Value::Null),
                    );
                }
                out.push((sid, Kind::Telemetry, Value::Object(m)));
            }
        }
        Some("session_state") => {
            if let Some(sid) = frame["session_id"].as_i64() {
                let running = frame["state"] == "running";
                change = Some((sid, running));
                out.push((
                    sid,
                    Kind::State,
                    json!({"session_id": sid, "state": frame["state"], "detail": frame["detail"]}),
                ));
            }
        }
        Some("safety_event") => {
            if let Some(sid) = frame["session_id"].as_i64() {
                let mut e = frame.clone();
                if let Some(o) = e.as_object_mut() {
                    o.remove("type");
                    o.remove("patient_id");
                }
                out.push((sid, Kind::Safety, e));
            }
        }
        _ => {}
    }
    (out, change)
}

/// Serve one Foxglove client (authenticated by `crate::http::live`) until it closes, it is too
/// slow, or the server shuts down.
pub async fn serve_client(state: LiveContext, therapist_id: i64, socket: WebSocket) {
    let hub = state.live.clone();
    let (client_id, q) = hub.register(therapist_id);
    let (mut sink, mut stream) = socket.split();
    let mut ch = Channels::default();
    let info = json!({
        "op": "serverInfo",
        "name": "Tandem hospital server",
        "capabilities": [],
        "supportedEncodings": ["json"],
        "metadata": {"version": env!("CARGO_PKG_VERSION"), "therapist_id": therapist_id.to_string()},
        "sessionId": format!("tandem-{}", db::now_ms()),
    });
    let send_json = |v: &Value| Message::Text(v.to_string().into());
    let mut ok = sink.send(send_json(&info)).await.is_ok();
    if ok {
        match db::link::running_sessions_of_therapist(&state.db, therapist_id).await {
            Ok(ids) => {
                for sid in ids {
                    if let Some(adv) = ch.advertise(sid) {
                        ok = ok && sink.send(send_json(&adv)).await.is_ok();
                    }
                }
            }
            Err(e) => {
                tracing::error!(therapist_id, error = %e, "foxglove: running sessions");
                ok = false;
            }
        }
    }
    let mut shutdown = state.shutdown.clone();
    while ok {
        if q.closed.load(Ordering::Relaxed) {
            let _ = sink
                .send(Message::Close(Some(axum::extract::ws::CloseFrame {
                    code: 1013,
                    reason: "too slow: event queue full".into(),
                })))
                .await;
            break;
        }
        let next = q.frames.lock().ok().and_then(|mut f| f.pop_front());
        if let Some(frame) = next {
            hub.metrics.link.live_queued.dec();
            let Ok(v) = serde_json::from_str::<Value>(&frame.text) else {
                continue;
            };
            let (messages, change) = translate(&v);
            if let Some((sid, true)) = change
                && let Some(adv) = ch.advertise(sid)
            {
                ok = sink.send(send_json(&adv)).await.is_ok();
            }
            let t = now_ns();
            for (sid, kind, payload) in messages {
                let body = payload.to_string();
                for &sub in ch.subscribers(sid, kind) {
                    ok = ok
                        && sink
                            .send(Message::Binary(
                                message_data(sub, t, body.as_bytes()).into(),
                            ))
                            .await
                            .is_ok();
                }
            }
            if let Some((sid, false)) = change
                && let Some(un) = ch.unadvertise(sid)
            {
                ok = ok && sink.send(send_json(&un)).await.is_ok();
            }
            continue;
        }
        tokio::select! {
            () = q.notify.notified() => {}
            incoming = stream.next() => match incoming {
                Some(Ok(Message::Text(text))) => {
                    if let Some(status) = ch.on_client(&text) {
                        ok = sink.send(send_json(&status)).await.is_ok();
                    }
                }
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
            _ = shutdown.changed() => break,
        }
    }
    hub.unregister(client_id);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_data_is_opcode_subscription_time_payload_little_endian() {
        let f = message_data(0x0102_0304, 0x1122_3344_5566_7788, b"{}");
        assert_eq!(f[0], 0x01);
        assert_eq!(&f[1..5], &[0x04, 0x03, 0x02, 0x01]);
        assert_eq!(&f[5..13], &[0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11]);
        assert_eq!(&f[13..], b"{}");
    }

    #[test]
    fn channels_are_advertised_once_subscribed_and_unadvertised_with_their_subscriptions() {
        let mut ch = Channels::default();
        let adv = ch.advertise(7).expect("new");
        let list = adv["channels"].as_array().expect("channels");
        assert_eq!(list.len(), 3);
        assert_eq!(list[0]["topic"], "/session/7/telemetry");
        for c in list {
            let schema: Value =
                serde_json::from_str(c["schema"].as_str().expect("schema")).expect("json");
            assert_eq!(schema["type"], "object");
            assert_eq!(c["schemaEncoding"], "jsonschema");
        }
        assert!(ch.advertise(7).is_none(), "once");
        let tel = list[0]["id"].as_u64().expect("id");
        assert!(
            ch.on_client(&format!(
                r#"{{"op":"subscribe","subscriptions":[{{"id":5,"channelId":{tel}}}]}}"#
            ))
            .is_none()
        );
        assert_eq!(ch.subscribers(7, Kind::Telemetry), &[5]);
        assert!(
            ch.on_client(r#"{"op":"subscribe","subscriptions":[{"id":6,"channelId":999}]}"#)
                .is_some()
        );
        assert!(
            ch.on_client(r#"{"op":"advertise"}"#).is_some(),
            "client publishing is not offered"
        );
        assert!(
            ch.on_client(r#"{"op":"unsubscribe","subscriptionIds":[5]}"#)
                .is_none()
        );
        assert!(ch.subscribers(7, Kind::Telemetry).is_empty());
        let un = ch.unadvertise(7).expect("advertised");
        assert_eq!(un["channelIds"].as_array().map(Vec::len), Some(3));
        assert!(ch.unadvertise(7).is_none());
    }

    #[test]
    fn a_telemetry_frame_becomes_one_message_per_sample() {
        let frame = json!({"type": "telemetry", "session_id": 3, "first_sample": 100, "decimation": 10,
            "rate_hz": 100.0, "channels": ["t_s", "y_m"], "columns": [[0.1, 0.11], [0.001, 0.002]]});
        let (m, change) = translate(&frame);
        assert!(change.is_none());
        assert_eq!(m.len(), 2);
        assert_eq!(m[1].2["sample"], 110);
        assert_eq!(m[1].2["y_m"], 0.002);
        assert!((m[1].2["t_s"].as_f64().expect("t") - 0.11).abs() < 1e-12);
        let (m, change) = translate(
            &json!({"type": "session_state", "session_id": 3, "state": "completed", "detail": null}),
        );
        assert_eq!(change, Some((3, false)));
        assert_eq!(m[0].1, Kind::State);
    }
}
