//! Safety events for the therapist, end to end: events reported by real `agent::server_link`
//! clients reach the live view with their id and patient, are listed (newest first, filtered,
//! only the caller's patients'), acknowledged once (404 for others' or unknown events, 409
//! `already_acknowledged`, 422 for a too-long note), the acknowledgement is append-only and
//! audited, and a dashboard that connects later finds the unacknowledged ones in its snapshot.

use std::time::Duration;

use lar_core::protocol::link::AgentMessage;
use lar_core::safety::TripReason;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::*;

async fn running_session(t: &Therapist, s: &Server) -> i64 {
    let (master_id, _) = register(&t.client, s, "master", None).await;
    let sid = session(t, s, "TIL", Some(master_id)).await;
    start(t, s, sid).await;
    sid
}

fn trip(session_id: Option<i64>, reason: TripReason, t_s: f64) -> AgentMessage {
    AgentMessage::SafetyEvent {
        session_id,
        reason,
        t_s,
        detail: format!("value 41 limit 40 at {t_s}"),
    }
}

async fn list(t: &Therapist, s: &Server, query: &str) -> (StatusCode, Value) {
    call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/safety-events{query}")),
        None,
    )
    .await
}

async fn ack(t: &Therapist, s: &Server, id: i64, body: Option<Value>) -> (StatusCode, Value) {
    call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/safety-events/{id}/ack")),
        body,
    )
    .await
}

fn ids(list: &Value) -> Vec<i64> {
    list.as_array()
        .expect("array")
        .iter()
        .map(|e| e["id"].as_i64().expect("id"))
        .collect()
}

#[tokio::test]
async fn safety_events_are_listed_acknowledged_once_and_seen_live() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let a = therapist(&c, &s, "a@clinic.test").await;
    let b = therapist(&c, &s, "b@clinic.test").await;
    let (mut board, snap) = live_view(&s, &a.cookie).await;
    assert_eq!(snap["safety"], json!([]));
    let mut ha = control_link(&c, &s, &a.home_token, "a");
    let mut hb = control_link(&c, &s, &b.home_token, "b");
    connected(&mut ha).await;
    connected(&mut hb).await;
    let sid = running_session(&a, &s).await;
    let b_sid = running_session(&b, &s).await;

    // A's agent: one trip in the session, then one while idle (no session: the agent's
    // patient). B's agent: one of B's.
    ha.report(trip(Some(sid), TripReason::ForceLimit, 3.25))
        .expect("queued");
    let live1 = next_of(&mut board, "safety_event").await;
    ha.report(trip(None, TripReason::EStopLocal, 9.5))
        .expect("queued");
    let live2 = next_of(&mut board, "safety_event").await;
    hb.report(trip(Some(b_sid), TripReason::ForceLimit, 1.0))
        .expect("queued");
    for (v, session) in [(&live1, json!(sid)), (&live2, Value::Null)] {
        assert!(v["id"].as_i64().is_some(), "{v}");
        assert_eq!(v["patient_id"], json!(a.patient_id), "{v}");
        assert_eq!(v["agent_id"], json!(a.home_id), "{v}");
        assert_eq!(v["session_id"], session, "{v}");
        assert!(v["received_ms"].as_i64().is_some(), "{v}");
    }
    assert_eq!(live1["reason"], "force_limit");
    assert_eq!(live1["t_s"], 3.25);
    let (e1, e2) = (
        live1["id"].as_i64().expect("id"),
        live2["id"].as_i64().expect("id"),
    );
    // B's event is stored before B lists (the link reports asynchronously).
    let mut b_events = Value::Null;
    for _ in 0..200 {
        let (st, v) = list(&b, &s, "").await;
        assert_eq!(st, StatusCode::OK, "{v}");
        if !v.as_array().expect("array").is_empty() {
            b_events = v;
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let b_ids = ids(&b_events);
    assert_eq!(b_ids.len(), 1, "{b_events}");
    assert_eq!(b_events[0]["patient_id"], json!(b.patient_id));

    // A's list: newest first, only A's, in the documented shape.
    let (st, all) = list(&a, &s, "").await;
    assert_eq!(st, StatusCode::OK, "{all}");
    assert_eq!(ids(&all), vec![e2, e1], "{all}");
    let first = &all[1];
    for key in [
        "id",
        "agent_id",
        "session_id",
        "patient_id",
        "reason",
        "t_s",
        "detail",
        "received_ms",
        "acknowledged",
    ] {
        assert!(first.get(key).is_some(), "{key} in {first}");
    }
    assert_eq!(first["acknowledged"], Value::Null);
    assert_eq!(first["detail"], "value 41 limit 40 at 3.25");
    // Filters.
    let (_, v) = list(&a, &s, &format!("?session_id={sid}")).await;
    assert_eq!(ids(&v), vec![e1]);
    let (_, v) = list(&a, &s, &format!("?patient_id={}", a.patient_id)).await;
    assert_eq!(ids(&v), vec![e2, e1]);
    let (_, v) = list(&a, &s, "?limit=1").await;
    assert_eq!(ids(&v), vec![e2]);
    for bad in ["?limit=0", "?limit=1001"] {
        let (st, v) = list(&a, &s, bad).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {v}");
        assert_eq!(v["error"]["field"], "limit", "{v}");
    }
    let (st, _) = list(&a, &s, &format!("?session_id={b_sid}")).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "B's session is invisible to A");
    let (st, _) = list(&a, &s, &format!("?patient_id={}", b.patient_id)).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "B's patient is invisible to A");

    // Acknowledgement.
    let (st, v) = ack(&b, &s, e1, Some(json!({"note": "not mine"}))).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{v}");
    let (st, v) = ack(&a, &s, b_ids[0], None).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{v}");
    let (st, v) = ack(&a, &s, 999_999, None).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{v}");
    let (st, v) = ack(&a, &s, e1, Some(json!({"note": "x".repeat(1001)}))).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["error"]["field"], "note");
    let note = "é".repeat(1000); // 1000 characters, 2000 bytes: allowed
    let (st, v) = ack(&a, &s, e1, Some(json!({ "note": note }))).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["id"], json!(e1));
    assert_eq!(v["acknowledged"]["note"], json!(note));
    assert!(v["acknowledged"]["therapist_id"].as_i64().is_some());
    let acked_ms = v["acknowledged"]["acknowledged_ms"].as_i64().expect("ms");
    let frame = next_of(&mut board, "safety_event_ack").await;
    assert_eq!(frame["id"], json!(e1));
    assert_eq!(frame["acknowledged_ms"], json!(acked_ms));
    let (st, v) = ack(&a, &s, e1, Some(json!({"note": "again"}))).await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "already_acknowledged");
    let (_, v) = list(&a, &s, "?unacknowledged=true").await;
    assert_eq!(ids(&v), vec![e2]);
    let (_, v) = list(&a, &s, "").await;
    assert_eq!(v[1]["acknowledged"]["acknowledged_ms"], json!(acked_ms));
    let (_, v) = list(&b, &s, "?unacknowledged=true").await;
    assert_eq!(ids(&v), b_ids, "B's event is untouched");

    // A dashboard opened now: the unacknowledged event only, in the list's shape.
    let (_late, snap) = live_view(&s, &a.cookie).await;
    let pending = &snap["safety"];
    assert_eq!(ids(pending), vec![e2], "{snap}");
    assert_eq!(pending[0]["acknowledged"], Value::Null);
    assert_eq!(pending[0]["patient_id"], json!(a.patient_id));
    let agents = snap["agents"].as_array().expect("agents");
    // A's home agent (online) and the master of A's session (offline); nothing of B's.
    assert_eq!(agents.len(), 2, "only A's agents: {snap}");
    assert_eq!(agents[0]["agent_id"], json!(a.home_id));
    assert_eq!(agents[0]["online"], true);
    assert_eq!(agents[1]["role"], "master");
    assert_eq!(agents[1]["online"], false);
    assert_eq!(snap["sessions"][0]["session_id"], json!(sid));

    // An empty body acknowledges without a note.
    let (st, v) = ack(&a, &s, e2, None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["acknowledged"]["note"], Value::Null);

    // Append-only, audited.
    for sql in [
        "UPDATE safety_event_acks SET note = 'changed'",
        "DELETE FROM safety_event_acks",
    ] {
        let err = server::on_pool!(c.pool.write_pool(), |db| sqlx::query(sql)
            .execute(db)
            .await
            .map(|r| r.rows_affected()))
        .expect_err("append-only");
        assert!(err.to_string().contains("append-only"), "{err}");
    }
    let audit = server::db::audit::all(&c.pool).await.expect("audit");
    let count = |action: &str, outcome: &str| {
        audit
            .iter()
            .filter(|r| r.action == action && r.outcome == outcome)
            .count()
    };
    assert_eq!(count("safety_event.ack", "granted"), 3, "{audit:?}");
    assert_eq!(count("safety_event.ack", "denied"), 3, "{audit:?}");
    assert!(count("safety_event.list", "granted") >= 8, "{audit:?}");
    assert!(count("safety_event.list", "denied") >= 1, "{audit:?}");
    ha.shutdown().await;
    hb.shutdown().await;
}
