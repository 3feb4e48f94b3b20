//! Agent link and live view, end to end: the real server (`server::run` on 127.0.0.1, its own
//! tokio runtime on its own thread so a test can kill it and start another on the same
//! database and port) and the real `agent::server_link` client, over loopback.

use std::sync::Arc;
use std::time::Duration;

use agent::rt::buffers::{TelemetryTx, telemetry};
use agent::server_link::spool::Spool;
use agent::server_link::{
    BatchConfig, Batcher, Control, LinkHandle, TelemetrySample, spawn_batcher,
};
use futures_util::{SinkExt, StreamExt};
use lar_core::protocol::link::{
    AgentMessage, LINK_VERSION, SampleType, ServerMessage, SessionMode, TelemetryFrame, TilRole,
};
use lar_core::safety::TripReason;
use reqwest::{Method, StatusCode};
use serde_json::json;
use server::live::LiveSettings;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

mod common;
use common::*;

async fn next_control(h: &mut LinkHandle) -> Control {
    tokio::time::timeout(WAIT, h.control.recv())
        .await
        .expect("control message in time")
        .expect("link alive")
}

/// The next control message that is not a resynchronisation replay of session `sid` (a
/// `session_assigned` + `start` the server may repeat when its hello-time resync races a start;
/// docs/protocol.md: agents ignore a start for the session already running).
async fn next_control_after_resync(h: &mut LinkHandle, sid: i64) -> Control {
    loop {
        match next_control(h).await {
            Control::SessionAssigned { session_id, .. } | Control::Start { session_id }
                if session_id == sid => {}
            other => return other,
        }
    }
}

async fn until<F: std::future::Future<Output = bool>>(mut f: impl FnMut() -> F) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !f().await {
        assert!(
            tokio::time::Instant::now() < deadline,
            "condition not reached in time"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test]
async fn bad_or_missing_tokens_are_refused_and_a_good_one_is_welcomed() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    for header in [
        None,
        Some("Bearer tdm_agt_not-a-registered-token"),
        Some("Bearer tdm_pat_x"),
    ] {
        let mut req = s.ws_url().into_client_request().expect("request");
        if let Some(h) = header {
            req.headers_mut()
                .insert("authorization", h.parse().expect("header"));
        }
        match tokio_tungstenite::connect_async(req).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => {
                assert_eq!(resp.status().as_u16(), 401, "{header:?}");
            }
            other => panic!("{header:?} was not refused: {:?}", other.map(|_| ())),
        }
    }
    let mut h = control_link(&c, &s, &t.home_token, "home");
    assert_eq!(connected(&mut h).await, t.home_id);
    let (pool, home_id) = (&c.pool, t.home_id);
    until(|| async move {
        let a = server::db::agents::get(pool, home_id).await.expect("db");
        a.is_some_and(|a| a.last_seen_ms.is_some())
    })
    .await;
    h.shutdown().await;
}

#[tokio::test]
async fn til_start_assigns_both_agents_with_one_key_then_stop_reaches_them() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let mut home = control_link(&c, &s, &t.home_token, "home");
    let mut master = control_link(&c, &s, &master_token, "master");
    connected(&mut home).await;
    connected(&mut master).await;
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;
    let mut keys = Vec::new();
    for (h, role, peer) in [
        (&mut home, TilRole::Home, master_id),
        (&mut master, TilRole::Master, t.home_id),
    ] {
        match next_control(h).await {
            Control::SessionAssigned {
                session_id,
                mode,
                task,
                dof,
                til: Some(til),
                ..
            } => {
                assert_eq!(
                    (session_id, mode, task.as_str(), dof),
                    (sid, SessionMode::Til, "screwdriving", 1)
                );
                assert_eq!((til.role, til.peer_agent_id), (role, peer));
                assert_eq!(til.session_key_hex.len(), 64);
                keys.push(til.session_key_hex);
            }
            other => panic!("expected a TIL assignment, got {other:?}"),
        }
        assert_eq!(next_control(h).await, Control::Start { session_id: sid });
    }
    assert_eq!(keys[0], keys[1], "both ends get the same session key");
    stop_session(&t.client, &s, sid).await;
    for h in [&mut home, &mut master] {
        assert_eq!(
            next_control_after_resync(h, sid).await,
            Control::Stop {
                session_id: sid,
                outcome: "completed".into()
            }
        );
    }
}

/// The agents' validations of prescription `id`, once the first is stored.
async fn validations(pool: &server::db::Db, id: i64) -> Vec<server::db::link::ValidationRow> {
    until(|| async move {
        !server::db::link::validations_of(pool, id)
            .await
            .expect("db")
            .is_empty()
    })
    .await;
    server::db::link::validations_of(pool, id)
        .await
        .expect("db")
}

#[tokio::test]
async fn prescriptions_are_dispatched_and_the_agents_validation_is_stored() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;

    // The thesis' reduced impedance (3.29): accepted and handed to the agent.
    let good = prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    match next_control(&mut h).await {
        Control::Prescription(p) => {
            assert_eq!((p.dispatch.prescription_id, p.dispatch.version), (good, 1));
        }
        other => panic!("expected the prescription, got {other:?}"),
    }
    let pool = &c.pool;
    let v = validations(pool, good).await;
    assert_eq!(
        (v[0].agent_id, v[0].accepted, v[0].version),
        (t.home_id, 1, 1)
    );
    let p = server::db::prescriptions::get(&c.pool, good)
        .await
        .expect("db")
        .expect("row");
    assert_eq!(p.dispatched_to, Some(t.home_id));

    // Stiffness above the (4.59) box: one rule set, so the server refuses it as the agent
    // would (before, the server filed and approved it and the agent refused it on dispatch).
    let (st, err) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{}/prescriptions", t.patient_id)),
        Some(json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 4.0, "b": 400.0, "k": 20_000.0}]})),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
    assert_eq!(err["error"]["field"], "axes[0].k");
    let stiff = good;

    // ζ < 0.6 filed behind the API's back (e.g. by an older server): delivered when the
    // agent next connects, and refused naming the damping.
    h.shutdown().await;
    let now = server::db::now_ms();
    server::on_pool!(c.pool.write_pool(), |db| sqlx::query(
        "UPDATE prescriptions SET status = 'superseded', superseded_by = $1 WHERE id = $1"
    )
    .bind(stiff)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("supersede");
    let therapist_id: i64 = server::on_pool!(c.pool.read(), |db| sqlx::query_scalar(
        "SELECT therapist_id FROM patients WHERE id = $1"
    )
    .bind(t.patient_id)
    .fetch_one(db)
    .await)
    .expect("patient");
    let low = server::on_pool!(c.pool.write_pool(), |db| sqlx::query_scalar::<_, i64>(
        "INSERT INTO prescriptions (patient_id, task_id, version, status, impedance, passive, zeta_min, created_by, created_ms, approved_by, approved_ms) \
         VALUES ($1, 1, 3, 'approved', '[{\"axis\":\"y\",\"m\":4.0,\"b\":10.0,\"k\":3000.0}]', 1, 0.046, $2, $3, $4, $5) RETURNING id",
    )
    .bind(t.patient_id)
    .bind(therapist_id)
    .bind(now)
    .bind(therapist_id)
    .bind(now)
    .fetch_one(db)
    .await)
    .expect("insert");
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    let v = validations(pool, low).await;
    assert_eq!(v[0].accepted, 0);
    assert_eq!(v[0].field.as_deref(), Some("impedance.damping_n_s_m"));
    assert!(
        v[0].reason.as_deref().is_some_and(|r| r.contains("ζ")),
        "{:?}",
        v[0].reason
    );
}

/// Issue 12, finding 4: a TOOL session whose agent refused its prescription showed as
/// `running`. Now the refusal aborts it (state, reason, the agent told to stop) and a new
/// TOOL session on that prescription is refused with the agent's reason.
#[tokio::test]
async fn a_prescription_the_home_agent_refuses_aborts_its_running_tool_session() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    // Approved with ζ ≈ 0.05, behind the API's back (an older server's row).
    let therapist_id: i64 = server::on_pool!(c.pool.read(), |db| sqlx::query_scalar(
        "SELECT therapist_id FROM patients WHERE id = $1"
    )
    .bind(t.patient_id)
    .fetch_one(db)
    .await)
    .expect("patient");
    let now = server::db::now_ms();
    let low = server::on_pool!(c.pool.write_pool(), |db| sqlx::query_scalar::<_, i64>(
        "INSERT INTO prescriptions (patient_id, task_id, version, status, impedance, passive, zeta_min, created_by, created_ms, approved_by, approved_ms) \
         VALUES ($1, 1, 1, 'approved', '[{\"axis\":\"y\",\"m\":4.0,\"b\":10.0,\"k\":3000.0}]', 1, 0.046, $2, $3, $4, $5) RETURNING id",
    )
    .bind(t.patient_id)
    .bind(therapist_id)
    .bind(now)
    .bind(therapist_id)
    .bind(now)
    .fetch_one(db)
    .await)
    .expect("insert");
    // Started while the home agent is offline: nothing has refused it yet.
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    let (mut live, _) = live_view(&s, &t.cookie).await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    let stopped = loop {
        match next_control(&mut h).await {
            Control::Stop {
                session_id,
                outcome,
            } if session_id == sid => break outcome,
            _ => {}
        }
    };
    assert_eq!(stopped, "aborted");
    let (st, body) = call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["state"], "aborted", "{body}");
    let reason = body["abort_reason"].as_str().expect("abort_reason");
    assert!(
        reason.contains(&format!("refused prescription {low}"))
            && reason.contains("impedance.damping_n_s_m"),
        "{reason}"
    );
    // The board hears it as a session state.
    loop {
        let v = next_json(&mut live).await;
        if v["type"] == "session_state" && v["session_id"] == json!(sid) {
            assert_eq!(v["state"], "aborted", "{v}");
            break;
        }
    }
    // Another TOOL session on the refused prescription does not start.
    let again = session(&t, &s, "TOOL", None).await;
    let (st, err) = start_session(&t.client, &s, again).await;
    assert_eq!(st, StatusCode::CONFLICT, "{err}");
    assert!(
        err["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("refused prescription")),
        "{err}"
    );
    h.shutdown().await;
}

#[tokio::test]
async fn estop_is_relayed_and_the_safety_event_is_stored_and_seen_live() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let unauth = tokio_tungstenite::connect_async(format!("ws://{}/api/v1/live/ws", s.addr)).await;
    assert!(
        matches!(unauth, Err(tokio_tungstenite::tungstenite::Error::Http(r)) if r.status().as_u16() == 401)
    );
    let (mut live, _) = live_view(&s, &t.cookie).await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    let presence = next_json(&mut live).await;
    assert_eq!(
        (presence["type"].as_str(), presence["online"].as_bool()),
        (Some("agent_presence"), Some(true))
    );
    // The master stays offline: the e-stop reaches the home agent and names the master offline.
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;
    let _assigned = next_control(&mut h).await;
    let _start = next_control(&mut h).await;
    let state = next_json(&mut live).await;
    assert_eq!(
        (state["type"].as_str(), state["state"].as_str()),
        (Some("session_state"), Some("running"))
    );

    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/estop")),
        Some(json!({"reason": "patient distressed"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["delivered_to"], json!([t.home_id]));
    assert_eq!(
        next_control_after_resync(&mut h, sid).await,
        Control::EStop {
            session_id: Some(sid),
            reason: "patient distressed".into()
        }
    );
    assert!(h.estop.borrow().latched);
    // The consumer (the agent's loop) trips and reports it.
    h.report(AgentMessage::SafetyEvent {
        session_id: Some(sid),
        reason: TripReason::EStopRemote,
        t_s: 12.5,
        detail: "remote e-stop: patient distressed".into(),
    })
    .expect("queued");
    let ev = next_json(&mut live).await;
    assert_eq!(ev["type"], "safety_event");
    assert_eq!(ev["reason"], "e_stop_remote");
    assert_eq!(ev["session_id"], json!(sid));
    let rows = server::db::link::safety_events_of_agent(&c.pool, t.home_id)
        .await
        .expect("db");
    assert_eq!(rows.len(), 1);
    assert_eq!(
        (rows[0].session_id, rows[0].reason.as_str(), rows[0].t_s),
        (Some(sid), "e_stop_remote", 12.5)
    );

    let (st, _) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/reset-estop")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(
        next_control(&mut h).await,
        Control::ResetEStop {
            session_id: Some(sid)
        }
    );
    assert!(!h.estop.borrow().latched);
    h.shutdown().await;
    let gone = next_json(&mut live).await;
    assert_eq!(
        (gone["type"].as_str(), gone["online"].as_bool()),
        (Some("agent_presence"), Some(false))
    );
}

/// A master's TIL upload of screwdriving (`lar_core::cases::channels::master_upload(["y"])`,
/// the layout the server fixes for such a session).
const CHANNELS: [&str; 5] = ["t_s", "y_m", "fy_n", "slave_y_m", "slave_fy_n"];

fn sample(session_id: i64, index: u64) -> TelemetrySample<5> {
    let y = (index as f64 * 0.01).sin() * 0.02;
    TelemetrySample {
        session_id,
        index,
        values: [
            index as f64 * 1e-3,
            y,
            index as f64,
            0.9 * y,
            -(index as f64),
        ],
    }
}

/// A started screwdriving TIL session of `t`'s patient with a new master agent; the master's
/// token, which owns the session's telemetry (docs/protocol.md, "Telemetry rules").
async fn til_recording(t: &Therapist, s: &Server) -> (i64, i64, String) {
    let (master_id, master_token) = register(&t.client, s, "master", None).await;
    let sid = session(t, s, "TIL", Some(master_id)).await;
    start(t, s, sid).await;
    (sid, master_id, master_token)
}

fn uploader(
    c: &Clinic,
    ws_url: &str,
    token: &str,
) -> (
    TelemetryTx<TelemetrySample<5>>,
    Batcher,
    LinkHandle,
    Arc<Spool>,
) {
    let (tx, rx) = telemetry::<TelemetrySample<5>>(1 << 16);
    let spool = Arc::new(Spool::open(&c.spool_dir, 1 << 30).expect("spool"));
    let mut cfg = BatchConfig::new(CHANNELS.iter().map(|s| (*s).to_owned()).collect(), 1000.0);
    cfg.max_batch_age = Duration::from_millis(50);
    let batcher = spawn_batcher(rx, cfg, spool.clone()).expect("batcher");
    let h = link(ws_url, token, spool.clone(), batcher.notify.clone());
    (tx, batcher, h, spool)
}

/// Every stored sample of the session: exactly indices 0..n, once, with the pushed values.
async fn assert_recording_exact(pool: &server::db::Db, session_id: i64, n: u64) {
    let blocks = server::db::recordings::blocks(pool, session_id)
        .await
        .expect("db");
    let mut next = 0u64;
    for (i, b) in blocks.iter().enumerate() {
        assert_eq!(b.seq, i as i64, "sequence numbers continue without gaps");
        let block = server::recording::Block::decode(&b.data).expect("block decodes");
        assert_eq!(
            block.first_sample, next,
            "block {i} starts where the previous ended"
        );
        for j in 0..block.n_samples() {
            let want = sample(session_id, next + j as u64).values;
            for c in 0..3 {
                assert_eq!(block.columns[c][j], want[c]);
            }
        }
        next += block.n_samples() as u64;
    }
    assert_eq!(next, n, "every sample exactly once");
}

#[tokio::test]
async fn upload_is_lossless_across_a_server_restart() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let addr = s.addr;
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (sid, _, master_token) = til_recording(&t, &s).await;
    let (tx, batcher, mut h, spool) = uploader(&c, &s.ws_url(), &master_token);
    connected(&mut h).await;
    let total = 6000u64;
    let mut s = Some(s);
    for i in 0..total {
        assert!(tx.push(sample(sid, i)), "ring never overflows in this test");
        if i % 100 == 99 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        if i == 500 {
            let pool = &c.pool;
            until(|| async move { stored_sample_count(pool, sid).await > 0 }).await;
        }
        if i == 2500 {
            // Crash mid-stream while batches are unacknowledged (unsent, in flight, or
            // committed with the ack not yet received), keep producing while it is down,
            // then restart on the same database and port.
            let deadline = tokio::time::Instant::now() + WAIT;
            while spool.is_empty() {
                assert!(
                    tokio::time::Instant::now() < deadline,
                    "batches are spooled until acked"
                );
                // A batch is in the spool only from its cut to its ack, a few ms on an idle
                // server: poll without sleeping so the window is not missed.
                tokio::task::yield_now().await;
            }
            if let Some(s) = s.take() {
                s.kill();
            }
            // Whatever was committed by the kill (possibly everything pushed so far: the
            // server keeps up), the 3500 samples produced from here on need the restart.
            assert!(stored_sample_count(&c.pool, sid).await <= 2501);
        }
        if i == 4000 {
            let st = &h.status;
            until(|| async move { !st.borrow().connected }).await;
            assert!(
                !spool.is_empty(),
                "batches wait in the spool while the server is down"
            );
            s = Some(Server::start(
                &c.db_url,
                Some(addr),
                LiveSettings::default(),
            ));
        }
    }
    batcher.finish().await;
    let (st, dir) = (&h.status, &c.spool_dir);
    until(|| async move {
        st.borrow().connections >= 2
            && std::fs::read_dir(dir)
                .expect("dir")
                .filter_map(Result::ok)
                .all(|e| !e.file_name().to_string_lossy().ends_with(".tdtf"))
    })
    .await;
    assert_recording_exact(&c.pool, sid, total).await;
    assert_eq!(h.status.borrow().rejected, 0);
    h.shutdown().await;
}

#[tokio::test]
async fn a_restarted_agent_resends_its_spool() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let addr = s.addr;
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (sid, _, master_token) = til_recording(&t, &s).await;
    s.kill();
    // The agent records while the server is unreachable, then dies.
    let ws_url = format!("ws://{addr}/api/v1/agents/ws");
    let (tx, batcher, h, _) = uploader(&c, &ws_url, &master_token);
    for i in 0..1500 {
        assert!(tx.push(sample(sid, i)));
    }
    batcher.finish().await;
    h.abort();
    let spool = Spool::open(&c.spool_dir, 1 << 30).expect("spool");
    assert_eq!(spool.len(), 15, "100-sample batches spooled on disk");
    assert_eq!(spool.next_seq(sid), 15);
    drop(spool);
    // Server back; a new agent process (new spool handle on the same directory) uploads.
    let s = Server::start(&c.db_url, Some(addr), LiveSettings::default());
    let (tx, batcher, mut h, _) = uploader(&c, &s.ws_url(), &master_token);
    connected(&mut h).await;
    for i in 1500..2000 {
        assert!(tx.push(sample(sid, i)));
    }
    batcher.finish().await;
    let (pool, st) = (&c.pool, &h.status);
    until(|| async move { stored_sample_count(pool, sid).await == 2000 }).await;
    until(|| async move { st.borrow().acked == 20 }).await;
    assert_recording_exact(&c.pool, sid, 2000).await;
    h.shutdown().await;
}

/// A raw TIL frame of screwdriving in the master's layout: `n` samples from `first`.
fn til_frame(session_id: i64, seq: u64, first: u64, n: u64) -> TelemetryFrame {
    let idx: Vec<f64> = (first..first + n).map(|i| i as f64).collect();
    TelemetryFrame {
        session_id,
        seq,
        first_sample: first,
        sample_rate_hz: 1000.0,
        sample_type: SampleType::F32,
        channels: CHANNELS.iter().map(|c| (*c).to_owned()).collect(),
        columns: vec![idx.clone(), idx.clone(), idx.clone(), idx.clone(), idx],
    }
}

/// Send `frame` and return the server's answer to it (ack or reject).
async fn answer(ws: &mut Client2, frame: &TelemetryFrame) -> ServerMessage {
    ws.send(Message::binary(frame.encode().expect("encodes")))
        .await
        .expect("send");
    loop {
        match next_server(ws).await {
            ServerMessage::Stop { .. } => {}
            m => return m,
        }
    }
}

/// The field a reject names, or a panic naming what came instead.
fn rejected_field(m: ServerMessage) -> String {
    match m {
        ServerMessage::TelemetryReject { error, .. } => error.field,
        m => panic!("expected a reject, got {m:?}"),
    }
}

#[tokio::test]
async fn duplicate_batches_are_acked_again_but_stored_once_and_bad_ones_are_rejected() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (sid, master_id, master_token) = til_recording(&t, &s).await;
    let other = session(&t, &s, "TIL", Some(master_id)).await; // never started
    let mut ws = raw_agent(&s, &master_token).await;
    let frame = |session_id: i64, seq: u64| til_frame(session_id, seq, seq * 10, 10);
    let bytes = frame(sid, 0).encode().expect("encodes");
    for _ in 0..2 {
        ws.send(Message::binary(bytes.clone())).await.expect("send");
        assert_eq!(
            next_server(&mut ws).await,
            ServerMessage::TelemetryAck {
                session_id: sid,
                seq: 0
            }
        );
    }
    assert_eq!(
        server::db::recordings::blocks(&c.pool, sid)
            .await
            .expect("db")
            .len(),
        1
    );
    // Not a started session of this agent: refused for good, naming the field.
    ws.send(Message::binary(frame(other, 0).encode().expect("e")))
        .await
        .expect("send");
    match next_server(&mut ws).await {
        ServerMessage::TelemetryReject {
            session_id, error, ..
        } => {
            assert_eq!((session_id, error.field.as_str()), (other, "session_id"));
        }
        m => panic!("expected a reject, got {m:?}"),
    }
    // A corrupted frame: refused naming the CRC.
    let mut bad = frame(sid, 1).encode().expect("e");
    bad[50] ^= 1;
    ws.send(Message::binary(bad)).await.expect("send");
    match next_server(&mut ws).await {
        ServerMessage::TelemetryReject { seq, error, .. } => {
            assert_eq!((seq, error.field.as_str()), (1, "crc32"))
        }
        m => panic!("expected a reject, got {m:?}"),
    }
    let metrics = reqwest::get(s.url("/metrics"))
        .await
        .expect("metrics")
        .text()
        .await
        .expect("text");
    assert!(
        metrics.contains("tandem_agent_batches_total{outcome=\"duplicate\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("tandem_agent_batches_total{outcome=\"stored\"} 1"),
        "{metrics}"
    );
}

/// Issue 12, finding 2: the patient-side agent uploaded forged forces into a TIL session and
/// the master's real batch was then refused. Now the session's stream is the master's, with the
/// layout the session fixes.
#[tokio::test]
async fn a_til_session_takes_telemetry_from_its_master_only_in_its_own_layout() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (sid, _, master_token) = til_recording(&t, &s).await;
    let mut home = raw_agent(&s, &t.home_token).await;
    for seq in 0..3 {
        let field = rejected_field(answer(&mut home, &til_frame(sid, seq, seq * 100, 100)).await);
        assert_eq!(field, "session_id", "the home agent's forged batch {seq}");
    }
    assert!(
        server::db::recordings::blocks(&c.pool, sid)
            .await
            .expect("db")
            .is_empty(),
        "nothing of the forged upload is stored"
    );
    let mut master = raw_agent(&s, &master_token).await;
    // Another layout, even the master's own, is refused: the session fixes it.
    let mut wrong = til_frame(sid, 0, 0, 100);
    wrong.channels = vec![
        "t_s".into(),
        "y_m".into(),
        "fy_n".into(),
        "x".into(),
        "z".into(),
    ];
    assert_eq!(
        rejected_field(answer(&mut master, &wrong).await),
        "channel_layout"
    );
    assert_eq!(
        answer(&mut master, &til_frame(sid, 0, 0, 100)).await,
        ServerMessage::TelemetryAck {
            session_id: sid,
            seq: 0
        }
    );
    assert_eq!(stored_sample_count(&c.pool, sid).await, 100);
}

/// Issue 12, finding 3: seq 1, 5, 3, overlapping samples, a jump of `first_sample` to 10⁶, a
/// sample rate of 1e-300 and batches after the stop were all accepted.
#[tokio::test]
async fn telemetry_that_breaks_the_continuity_rules_is_refused_naming_the_field() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (sid, _, master_token) = til_recording(&t, &s).await;
    let mut ws = raw_agent(&s, &master_token).await;
    let ack = |seq| ServerMessage::TelemetryAck {
        session_id: sid,
        seq,
    };
    assert_eq!(answer(&mut ws, &til_frame(sid, 1, 0, 100)).await, ack(1));
    // A gap in seq (a refused batch leaves one) and in the samples is allowed.
    assert_eq!(answer(&mut ws, &til_frame(sid, 5, 200, 100)).await, ack(5));
    let refusals = [
        ("seq going back", til_frame(sid, 3, 300, 100), "seq"),
        (
            "overlapping samples",
            til_frame(sid, 6, 250, 100),
            "first_sample",
        ),
        (
            "first_sample jump",
            til_frame(sid, 7, 1_000_000, 100),
            "first_sample",
        ),
        (
            "rate 1e-300",
            TelemetryFrame {
                sample_rate_hz: 1e-300,
                ..til_frame(sid, 8, 300, 100)
            },
            "sample_rate_hz",
        ),
        (
            "rate 2 kHz",
            TelemetryFrame {
                sample_rate_hz: 2000.0,
                ..til_frame(sid, 9, 300, 100)
            },
            "sample_rate_hz",
        ),
        (
            "seq 5 again with other samples",
            til_frame(sid, 5, 300, 100),
            "seq",
        ),
    ];
    for (what, frame, field) in refusals {
        assert_eq!(
            rejected_field(answer(&mut ws, &frame).await),
            field,
            "{what}"
        );
    }
    // The same batch again is a resend: acked, stored once.
    assert_eq!(answer(&mut ws, &til_frame(sid, 5, 200, 100)).await, ack(5));
    stop_session(&t.client, &s, sid).await;
    // The agent's last batch, recorded before the stop reached it, is still taken …
    assert_eq!(
        answer(&mut ws, &til_frame(sid, 10, 300, 100)).await,
        ack(10)
    );
    // … samples from well after the stop are not.
    assert_eq!(
        rejected_field(answer(&mut ws, &til_frame(sid, 11, 30_000, 100)).await),
        "first_sample"
    );
    let rows = block_rows(&c.pool, sid).await;
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![1, 5, 10],
        "stored seqs: {rows:?}"
    );
    assert_eq!(stored_sample_count(&c.pool, sid).await, 300);
}

type Client2 =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The next server message that is not a heartbeat or resynchronisation.
async fn next_server(ws: &mut Client2) -> ServerMessage {
    loop {
        let v = next_json(ws).await;
        match serde_json::from_value(v).expect("server message") {
            ServerMessage::Heartbeat { .. }
            | ServerMessage::SessionAssigned { .. }
            | ServerMessage::Start { .. } => {}
            m => return m,
        }
    }
}

#[tokio::test]
async fn live_view_shows_only_own_sessions_decimated() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let a = therapist(&c, &s, "a@clinic.example").await;
    let b = therapist(&c, &s, "b@clinic.example").await;
    let (mut live_a, _) = live_view(&s, &a.cookie).await;
    let (mut live_b, _) = live_view(&s, &b.cookie).await;
    let (sid, _, master_token) = til_recording(&a, &s).await;
    let (tx, batcher, mut h, _) = uploader(&c, &s.ws_url(), &master_token);
    connected(&mut h).await;
    for i in 0..1000 {
        assert!(tx.push(sample(sid, i)));
    }
    batcher.finish().await;
    let mut got = 0usize;
    while got < 100 {
        let v = next_json(&mut live_a).await;
        if v["type"] == "telemetry" {
            assert_eq!(v["session_id"], json!(sid));
            assert_eq!(v["decimation"], json!(10));
            assert!(v["rate_hz"].as_f64().expect("rate") <= 100.0);
            let first = v["first_sample"].as_u64().expect("first");
            assert_eq!(first % 10, 0);
            let col = v["columns"][2].as_array().expect("fy_n");
            for (k, x) in col.iter().enumerate() {
                assert_eq!(x.as_f64(), Some((first + 10 * k as u64) as f64));
            }
            got += col.len();
        }
    }
    assert_eq!(got, 100, "1000 samples at 1 kHz -> 100 at 100 Hz");
    // B's first event is its own agent coming online, not anything of A's.
    let mut hb = control_link(&c, &s, &b.home_token, "b");
    connected(&mut hb).await;
    let v = next_json(&mut live_b).await;
    assert_eq!(
        (v["type"].as_str(), v["agent_id"].as_i64()),
        (Some("agent_presence"), Some(b.home_id))
    );
    h.shutdown().await;
    hb.shutdown().await;
}

#[tokio::test]
async fn a_slow_live_client_gets_drops_not_growth() {
    let c = clinic().await;
    let capacity = 8;
    let s = Server::start(
        &c.db_url,
        None,
        LiveSettings {
            queue_capacity: capacity,
            max_rate_hz: 1000.0,
        },
    );
    let t = therapist(&c, &s, "a@clinic.example").await;
    // 2-DOF: the widest layout a session has (9 channels of the master's upload).
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let (st, body) = create_task_session(
        &t.client,
        &s,
        t.patient_id,
        "peg_in_hole",
        "TIL",
        t.home_id,
        Some(master_id),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let sid = body["id"].as_i64().expect("id");
    start(&t, &s, sid).await;
    // A dashboard that connects and then never reads, through a tiny receive buffer.
    let sock = tokio::net::TcpSocket::new_v4().expect("socket");
    sock.set_recv_buffer_size(4096).expect("rcvbuf");
    let stream = sock.connect(s.addr).await.expect("connect");
    let mut req = format!("ws://{}/api/v1/live/ws", s.addr)
        .into_client_request()
        .expect("req");
    req.headers_mut()
        .insert("cookie", t.cookie.parse().expect("cookie"));
    let (_stalled, _) = tokio_tungstenite::client_async(req, stream)
        .await
        .expect("live connects");
    // Wide 1 s batches, undecimated: each live frame is over a hundred kB of JSON.
    let (tx, rx) = telemetry::<TelemetrySample<9>>(1 << 16);
    let spool = Arc::new(Spool::open(&c.spool_dir, 1 << 30).expect("spool"));
    let names = lar_core::cases::channels::master_upload(&["x", "y"]);
    let mut cfg = BatchConfig::new(names, 1000.0);
    cfg.batch_samples = 1000;
    cfg.sample_type = SampleType::F32;
    let batcher = spawn_batcher(rx, cfg, spool.clone()).expect("batcher");
    let mut h = link(&s.ws_url(), &master_token, spool, batcher.notify.clone());
    connected(&mut h).await;
    let seconds = 60u64;
    for i in 0..seconds * 1000 {
        let v = i as f64 + 0.123_456_789;
        while !tx.push(TelemetrySample {
            session_id: sid,
            index: i,
            values: [v; 9],
        }) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    batcher.finish().await;
    let pool = &c.pool;
    until(|| async move { stored_sample_count(pool, sid).await == (seconds * 1000) as i64 }).await;
    let metrics = reqwest::get(s.url("/metrics"))
        .await
        .expect("metrics")
        .text()
        .await
        .expect("text");
    let value = |name: &str| -> f64 {
        metrics
            .lines()
            .find(|l| l.starts_with(name) && !l.starts_with('#'))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} missing in {metrics}"))
    };
    assert!(value("tandem_live_dropped_frames_total") > 0.0, "{metrics}");
    assert!(
        value("tandem_live_queued_frames") <= capacity as f64,
        "{metrics}"
    );
    assert_eq!(
        value("tandem_live_clients"),
        1.0,
        "stale telemetry is dropped; the client stays"
    );
    h.shutdown().await;
}

/// Issue 12, finding 7: a trip reason the server does not know closed the link and the
/// safety event was lost. Now it is stored as `unknown` with the agent's reason, and the link
/// stays up.
#[tokio::test]
async fn a_safety_event_with_an_unknown_reason_is_kept_and_the_link_stays_up() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (mut live, _) = live_view(&s, &t.cookie).await;
    let mut ws = raw_agent(&s, &t.home_token).await;
    let event = json!({"type": "safety_event", "session_id": null, "reason": "laser_curtain",
        "t_s": 3.25, "detail": "beam 2 broken"});
    ws.send(Message::text(event.to_string()))
        .await
        .expect("send");
    let v = loop {
        let v = next_json(&mut live).await;
        if v["type"] == "safety_event" {
            break v;
        }
    };
    assert_eq!(v["reason"], "unknown", "{v}");
    let detail = v["detail"].as_str().expect("detail");
    assert!(
        detail.contains("laser_curtain") && detail.contains("beam 2 broken"),
        "{detail}"
    );
    let rows = server::db::link::safety_events_of_agent(&c.pool, t.home_id)
        .await
        .expect("db");
    assert_eq!((rows.len(), rows[0].t_s), (1, 3.25));
    // Still connected: a heartbeat is answered by the server's own heartbeats, no error.
    ws.send(Message::text(
        json!({"type": "heartbeat", "t_ms": 1}).to_string(),
    ))
    .await
    .expect("send");
    let answer = tokio::time::timeout(Duration::from_millis(300), next_server(&mut ws)).await;
    assert!(
        !matches!(answer, Ok(ServerMessage::Error { .. })),
        "the link was not closed: {answer:?}"
    );
}

/// A bare agent's `hello` (no id, no TIL endpoint, no capabilities).
async fn send_hello(ws: &mut Client2) {
    let hello = AgentMessage::Hello {
        protocol_version: LINK_VERSION,
        agent_version: "test".into(),
        capabilities: vec![],
        agent_id: None,
        til_endpoint: None,
    };
    ws.send(Message::text(serde_json::to_string(&hello).expect("json")))
        .await
        .expect("send");
}

async fn raw_agent(s: &Server, token: &str) -> Client2 {
    let mut req = s.ws_url().into_client_request().expect("req");
    req.headers_mut().insert(
        "authorization",
        format!("Bearer {token}").parse().expect("h"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("connects");
    send_hello(&mut ws).await;
    assert!(matches!(
        next_server(&mut ws).await,
        ServerMessage::Welcome { .. }
    ));
    ws
}

/// Read until the server closes; returns the close code, if it sent one.
async fn closed_by_server(ws: &mut Client2) -> Option<u16> {
    loop {
        match tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("closed in time")
        {
            Some(Ok(Message::Close(frame))) => return frame.map(|f| u16::from(f.code)),
            Some(Ok(_)) => {}
            Some(Err(_)) | None => return None,
        }
    }
}

#[tokio::test]
async fn a_silent_agent_is_marked_offline_after_missed_heartbeats() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (mut live, _) = live_view(&s, &t.cookie).await;
    // Says hello, then never sends another message (but keeps the TCP connection open).
    let mut ws = raw_agent(&s, &t.home_token).await;
    let v = next_json(&mut live).await;
    assert_eq!(
        (v["type"].as_str(), v["online"].as_bool()),
        (Some("agent_presence"), Some(true))
    );
    assert_eq!(closed_by_server(&mut ws).await, Some(4001));
    let v = next_json(&mut live).await;
    assert_eq!(
        (v["type"].as_str(), v["online"].as_bool()),
        (Some("agent_presence"), Some(false))
    );
}

#[tokio::test]
async fn oversized_messages_and_protocol_errors_close_the_connection() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let mut ws = raw_agent(&s, &t.home_token).await;
    let big = vec![0u8; lar_core::protocol::link::MAX_MESSAGE_BYTES + 1];
    let _ = ws.send(Message::binary(big)).await;
    let _ = closed_by_server(&mut ws).await;
    // A second hello is a protocol error.
    let mut ws = raw_agent(&s, &t.home_token).await;
    send_hello(&mut ws).await;
    match next_server(&mut ws).await {
        ServerMessage::Error { code, .. } => assert_eq!(code, "unexpected_hello"),
        m => panic!("expected an error, got {m:?}"),
    }
    assert_eq!(closed_by_server(&mut ws).await, Some(1008));
    // A hello of another protocol version is refused.
    let mut req = s.ws_url().into_client_request().expect("req");
    req.headers_mut().insert(
        "authorization",
        format!("Bearer {}", t.home_token).parse().expect("h"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("connects");
    let hello = json!({"type": "hello", "protocol_version": 99, "agent_version": "x",
        "capabilities": [], "agent_id": null, "til_endpoint": null});
    ws.send(Message::text(hello.to_string()))
        .await
        .expect("send");
    match next_server(&mut ws).await {
        ServerMessage::Error { code, .. } => assert_eq!(code, "unsupported_version"),
        m => panic!("expected an error, got {m:?}"),
    }
}
