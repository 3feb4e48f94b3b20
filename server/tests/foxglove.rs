//! The Foxglove WebSocket endpoint (`GET /api/v1/live/foxglove`) against the real server, with
//! the real agent link client streaming a TOOL session: the subprotocol handshake (echoed;
//! refused without one, 401 without credentials), `serverInfo`, `advertise` of a session that
//! starts (three channels with JSON Schemas), `subscribe`, binary `MessageData` frames (opcode,
//! subscription id, receive time, JSON payload that fits the schema), and `unadvertise` when
//! the session ends. A frame with a wrong opcode is refused by the test's decoder.

use std::time::Instant;

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

mod common;
use common::*;

/// `(subscription id, receive time ns, payload)` of a `MessageData` frame.
fn decode(frame: &[u8]) -> Result<(u32, u64, Value), String> {
    if frame.len() < 13 {
        return Err(format!(
            "{} bytes: shorter than a MessageData header",
            frame.len()
        ));
    }
    if frame[0] != 0x01 {
        return Err(format!(
            "opcode {:#04x}, expected 0x01 (MessageData)",
            frame[0]
        ));
    }
    let sub = u32::from_le_bytes(frame[1..5].try_into().map_err(|_| "sub")?);
    let t = u64::from_le_bytes(frame[5..13].try_into().map_err(|_| "time")?);
    let payload = serde_json::from_slice(&frame[13..]).map_err(|e| format!("payload: {e}"))?;
    Ok((sub, t, payload))
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(
    s: &Server,
    cookie: Option<&str>,
    protocol: Option<&str>,
) -> Result<(Ws, Option<String>), String> {
    let mut req = format!("ws://{}/api/v1/live/foxglove", s.addr)
        .into_client_request()
        .map_err(|e| e.to_string())?;
    if let Some(c) = cookie {
        req.headers_mut()
            .insert("cookie", c.parse().expect("cookie"));
    }
    if let Some(p) = protocol {
        req.headers_mut()
            .insert("sec-websocket-protocol", p.parse().expect("protocol"));
    }
    let (ws, resp) = tokio_tungstenite::connect_async(req)
        .await
        .map_err(|e| e.to_string())?;
    let echoed = resp
        .headers()
        .get("sec-websocket-protocol")
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    Ok((ws, echoed))
}

async fn next_text(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("a message in time")
            .expect("open")
            .expect("frame");
        if let Message::Text(t) = m {
            return serde_json::from_str(&t).expect("json");
        }
    }
}

#[tokio::test]
async fn foxglove_clients_get_the_handshake_the_channels_and_message_data() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "fox@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    // Refusals: no credentials (401), no Foxglove subprotocol (400).
    let e = connect(&s, None, Some("foxglove.websocket.v1"))
        .await
        .expect_err("401");
    assert!(e.contains("401"), "{e}");
    let e = connect(&s, Some(&t.cookie), None).await.expect_err("400");
    assert!(e.contains("400"), "{e}");
    let e = connect(&s, Some(&t.cookie), Some("mqtt"))
        .await
        .expect_err("400");
    assert!(e.contains("400"), "{e}");
    for p in ["foxglove.sdk.v1", "foxglove.websocket.v1"] {
        let (_, echoed) = connect(&s, Some(&t.cookie), Some(p))
            .await
            .expect("connects");
        assert_eq!(
            echoed.as_deref(),
            Some(p),
            "the offered subprotocol is echoed"
        );
    }
    let (mut ws, _) = connect(&s, Some(&t.cookie), Some("foxglove.websocket.v1"))
        .await
        .expect("connects");
    let info = next_text(&mut ws).await;
    assert_eq!(info["op"], "serverInfo", "{info}");
    assert_eq!(info["supportedEncodings"], json!(["json"]));
    // A session starts: its channels are advertised.
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    let adv = next_text(&mut ws).await;
    assert_eq!(adv["op"], "advertise", "{adv}");
    let chans = adv["channels"].as_array().expect("channels").clone();
    let topics: Vec<&str> = chans.iter().filter_map(|c| c["topic"].as_str()).collect();
    assert_eq!(
        topics,
        [
            format!("/session/{sid}/telemetry"),
            format!("/session/{sid}/state"),
            format!("/session/{sid}/safety")
        ]
    );
    for ch in &chans {
        assert_eq!(ch["encoding"], "json");
        assert_eq!(ch["schemaEncoding"], "jsonschema");
        let schema: Value =
            serde_json::from_str(ch["schema"].as_str().expect("schema")).expect("json");
        assert_eq!(schema["type"], "object", "{schema}");
    }
    let subs: Vec<Value> = chans
        .iter()
        .enumerate()
        .map(|(i, ch)| json!({"id": 100 + i, "channelId": ch["id"]}))
        .collect();
    ws.send(Message::Text(
        json!({"op": "subscribe", "subscriptions": subs})
            .to_string()
            .into(),
    ))
    .await
    .expect("subscribe");
    // An unknown operation is answered with a status, and the connection stays.
    ws.send(Message::Text(r#"{"op":"publish"}"#.into()))
        .await
        .expect("send");
    let st = next_text(&mut ws).await;
    assert_eq!(st["op"], "status", "{st}");
    // The home agent streams; the client gets MessageData on its telemetry subscription.
    let home = home_uploader(&c, &s, &t.home_token);
    for i in 0..1000u64 {
        assert!(home.tx.push(agent::server_link::TelemetrySample {
            session_id: sid,
            index: i,
            values: [i as f64 * 1e-3, 0.001, 2.0, 0.001, 0.0],
        }));
    }
    let before = u64::try_from(server::db::now_ms()).expect("time") * 1_000_000;
    let end = Instant::now() + WAIT;
    let mut samples = 0;
    while samples < 5 {
        assert!(Instant::now() < end, "telemetry MessageData in time");
        let m = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("in time")
            .expect("open")
            .expect("frame");
        if let Message::Binary(b) = m {
            let (sub, time_ns, payload) = decode(&b).expect("MessageData");
            assert_eq!(sub, 100, "on the telemetry subscription");
            assert!(
                time_ns + 60_000_000_000 > before,
                "receive time in ns since the epoch"
            );
            assert!(
                payload["sample"].is_u64() && payload["t_s"].is_f64(),
                "{payload}"
            );
            assert_eq!(payload["y_m"], 0.001, "{payload}");
            samples += 1;
        }
    }
    // The session ends: its final state, then unadvertise.
    stop_session(&t.client, &s, sid).await;
    let mut state_seen = false;
    let end = Instant::now() + WAIT;
    loop {
        assert!(Instant::now() < end, "unadvertise in time");
        let m = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("in time")
            .expect("open")
            .expect("frame");
        match m {
            Message::Binary(b) => {
                let (sub, _, payload) = decode(&b).expect("MessageData");
                if sub == 101 {
                    assert_eq!(payload["state"], "completed", "{payload}");
                    state_seen = true;
                }
            }
            Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).expect("json");
                if v["op"] == "unadvertise" {
                    assert_eq!(v["channelIds"].as_array().map(Vec::len), Some(3), "{v}");
                    break;
                }
            }
            _ => {}
        }
    }
    assert!(state_seen, "the final state came before unadvertise");
    // The decoder refuses a frame with a wrong opcode.
    let mut bad = vec![0x02];
    bad.extend_from_slice(&[0; 12]);
    bad.extend_from_slice(b"{}");
    assert!(decode(&bad).expect_err("opcode").contains("opcode 0x02"));
    home.shutdown().await;
}
