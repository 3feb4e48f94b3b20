//! The session lifecycle (issue 13, items 2 and 5) against the real server and the real agent
//! link client: an automatic TOOL session is started by the scheduler at its time (its home
//! agent gets the assignment and the start), completed at its end, and its timeline names who
//! did each step; one whose home agent stays offline is marked missed with that reason; a
//! scheduled session is rescheduled and cancelled through REST, and every later change is 409;
//! manual sessions are never touched by the scheduler.

use std::time::{Duration, Instant};

use agent::server_link::Control;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

mod common;

use common::*;

const THESIS_ZD: [f64; 3] = [3.89, 160.14, 3467.36];

fn at(ms: i64) -> String {
    server::http::rfc3339(ms)
}

async fn get_session(t: &Therapist, s: &Server, sid: i64) -> Value {
    let (st, body) = call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    body
}

async fn wait_state(t: &Therapist, s: &Server, sid: i64, state: &str) -> Value {
    let end = Instant::now() + WAIT;
    loop {
        let body = get_session(t, s, sid).await;
        if body["state"] == state {
            return body;
        }
        assert!(
            Instant::now() < end,
            "session {sid} never became {state}: {body}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn events(t: &Therapist, s: &Server, sid: i64) -> Vec<Value> {
    let (st, body) = call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/events")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    body.as_array().expect("array").clone()
}

fn steps(ev: &[Value]) -> Vec<(String, String)> {
    ev.iter()
        .map(|e| {
            (
                e["event"].as_str().unwrap_or("").to_owned(),
                e["actor"].as_str().unwrap_or("").to_owned(),
            )
        })
        .collect()
}

async fn auto_session(t: &Therapist, s: &Server, start_ms: i64, end_ms: i64) -> i64 {
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "screwdriving", "kind": "TOOL",
            "scheduled_start": at(start_ms), "scheduled_end": at(end_ms),
            "home_agent_id": t.home_id, "auto_start": true
        })),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    assert_eq!(body["auto_start"], true, "{body}");
    body["id"].as_i64().expect("id")
}

#[tokio::test]
async fn the_scheduler_starts_an_automatic_session_at_its_time_and_completes_it_at_its_end() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "auto@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    let now = server::db::now_ms();
    let sid = auto_session(&t, &s, now + 700, now + 2_500).await;
    assert_eq!(get_session(&t, &s, sid).await["state"], "scheduled");
    // The home agent hears the scheduler's start, then its stop at the end.
    let mut started = false;
    let stop = loop {
        let c = tokio::time::timeout(WAIT, h.control.recv())
            .await
            .expect("a control message in time")
            .expect("link alive");
        match c {
            Control::Start { session_id } if session_id == sid => {
                started = true;
                // Not before its time.
                assert!(server::db::now_ms() >= now + 700);
            }
            Control::Stop {
                session_id,
                outcome,
            } if session_id == sid => break outcome,
            _ => {}
        }
    };
    assert!(started, "the agent was told to start");
    assert_eq!(stop, "completed");
    let body = wait_state(&t, &s, sid, "completed").await;
    assert!(body["prescription_id"].is_i64(), "{body}");
    let ev = events(&t, &s, sid).await;
    assert_eq!(
        steps(&ev),
        [
            ("created".to_owned(), "therapist".to_owned()),
            ("started".to_owned(), "scheduler".to_owned()),
            ("completed".to_owned(), "scheduler".to_owned())
        ],
        "{ev:?}"
    );
    let audited: Vec<String> = server::on_pool!(c.pool.read(), |db| sqlx::query_scalar(
        "SELECT action FROM audit_log WHERE action LIKE 'session.auto_%' ORDER BY id",
    )
    .fetch_all(db)
    .await)
    .expect("audit");
    assert_eq!(audited, ["session.auto_start", "session.auto_stop"]);
    h.shutdown().await;
}

#[tokio::test]
async fn an_automatic_session_whose_agent_stays_offline_is_missed_and_manual_ones_are_left_alone() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "missed@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    let now = server::db::now_ms();
    let sid = auto_session(&t, &s, now - 1_000, now + 800).await;
    // A manual session whose time passed long ago: the therapist's to start or cancel.
    let manual = session(&t, &s, "TOOL", None).await;
    let body = wait_state(&t, &s, sid, "missed").await;
    assert!(body["ended_at"].is_string(), "{body}");
    let ev = events(&t, &s, sid).await;
    let last = ev.last().expect("events");
    assert_eq!(last["event"], "missed");
    assert_eq!(last["actor"], "scheduler");
    assert_eq!(last["detail"], "the home agent was offline", "{ev:?}");
    assert_eq!(get_session(&t, &s, manual).await["state"], "scheduled");
    // A missed session cannot be started, cancelled or rescheduled.
    let (st, _) = start_session(&t.client, &s, sid).await;
    assert_eq!(st, StatusCode::CONFLICT);
    // TIL sessions need the therapist: never automatic.
    let (st, err) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "screwdriving", "kind": "TIL",
            "scheduled_start": at(now), "scheduled_end": at(now + 60_000),
            "home_agent_id": t.home_id, "auto_start": true
        })),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
    assert_eq!(err["error"]["field"], "auto_start", "{err}");
}

#[tokio::test]
async fn a_scheduled_session_is_rescheduled_and_cancelled_and_then_refuses_every_change() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "plan@clinic.test").await;
    let other = therapist(&c, &s, "other@clinic.test").await;
    let sid = session(&t, &s, "TOOL", None).await;
    let url = s.url(&format!("/api/v1/sessions/{sid}"));
    let new =
        json!({"scheduled_start": "2026-12-21T09:00:00Z", "scheduled_end": "2026-12-21T09:30:00Z"});
    let (st, body) = call(&t.client, Method::PATCH, &url, Some(new.clone())).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["scheduled_start"], "2026-12-21T09:00:00Z", "{body}");
    assert_eq!(body["scheduled_end"], "2026-12-21T09:30:00Z", "{body}");
    // Backwards or longer than 12 h: 422 naming the field.
    for (bad, field) in [
        (
            json!({"scheduled_start": "2026-12-21T10:00:00Z", "scheduled_end": "2026-12-21T09:00:00Z"}),
            "scheduled_end",
        ),
        (
            json!({"scheduled_start": "2026-12-21T10:00:00Z", "scheduled_end": "2026-12-22T10:00:00Z"}),
            "scheduled_end",
        ),
        (
            json!({"scheduled_start": "monday", "scheduled_end": "2026-12-22T10:00:00Z"}),
            "scheduled_start",
        ),
    ] {
        let (st, err) = call(&t.client, Method::PATCH, &url, Some(bad)).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
        assert_eq!(err["error"]["field"], field, "{err}");
    }
    // Another therapist's session does not exist for them.
    let (st, _) = call(&other.client, Method::PATCH, &url, Some(new.clone())).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let cancel = s.url(&format!("/api/v1/sessions/{sid}/cancel"));
    let (st, _) = call(
        &other.client,
        Method::POST,
        &cancel,
        Some(json!({"reason": "x"})),
    )
    .await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    let (st, err) = call(
        &t.client,
        Method::POST,
        &cancel,
        Some(json!({"reason": ""})),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
    assert_eq!(err["error"]["field"], "reason", "{err}");
    let (st, body) = call(
        &t.client,
        Method::POST,
        &cancel,
        Some(json!({"reason": "patient in hospital this week"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["state"], "cancelled");
    assert_eq!(body["cancel_reason"], "patient in hospital this week");
    // Nothing changes a cancelled session.
    let (st, _) = call(&t.client, Method::PATCH, &url, Some(new)).await;
    assert_eq!(st, StatusCode::CONFLICT);
    let (st, _) = call(
        &t.client,
        Method::POST,
        &cancel,
        Some(json!({"reason": "again"})),
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT);
    let (st, _) = start_session(&t.client, &s, sid).await;
    assert_eq!(st, StatusCode::CONFLICT);
    // The schema refuses an illegal transition even behind the API's back.
    let e = server::on_pool!(c.pool.write_pool(), |db| sqlx::query(
        "UPDATE sessions SET state = 'running' WHERE id = $1"
    )
    .bind(sid)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect_err("cancelled → running");
    assert!(
        e.to_string().contains("illegal session state transition"),
        "{e}"
    );
    let ev = events(&t, &s, sid).await;
    assert_eq!(
        steps(&ev),
        [
            ("created".to_owned(), "therapist".to_owned()),
            ("rescheduled".to_owned(), "therapist".to_owned()),
            ("cancelled".to_owned(), "therapist".to_owned())
        ],
        "{ev:?}"
    );
    assert_eq!(ev[2]["detail"], "patient in hospital this week");
    // The timeline is append-only.
    let e = server::on_pool!(c.pool.write_pool(), |db| sqlx::query(
        "DELETE FROM session_events WHERE session_id = $1"
    )
    .bind(sid)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect_err("append-only");
    assert!(e.to_string().contains("append-only"), "{e}");
}

#[tokio::test]
async fn a_plan_makes_the_weeks_automatic_sessions_and_a_new_plan_replaces_the_future_ones() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "dose@clinic.test").await;
    let url = s.url(&format!("/api/v1/patients/{}/plan", t.patient_id));
    let (st, _) = call(&t.client, Method::GET, &url, None).await;
    assert_eq!(st, StatusCode::NOT_FOUND, "no plan yet");
    // Mondays 09:00 and Thursdays 17:30, 20 minutes, over two weeks in the future.
    let plan = json!({
        "task": "screwdriving", "minutes_per_session": 20,
        "slots": [{"weekday": 1, "time": "09:00"}, {"weekday": 4, "time": "17:30"}],
        "valid_from": "2027-01-04", "valid_until": "2027-01-17"
    });
    let (st, body) = call(&t.client, Method::PUT, &url, Some(plan)).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["sessions_per_week"], 2);
    let created: Vec<i64> = body["created_sessions"]
        .as_array()
        .expect("created")
        .iter()
        .filter_map(Value::as_i64)
        .collect();
    assert_eq!(created.len(), 4, "{body}");
    let first = get_session(&t, &s, created[0]).await;
    assert_eq!(first["scheduled_start"], "2027-01-04T09:00:00Z", "{first}");
    assert_eq!(first["scheduled_end"], "2027-01-04T09:20:00Z", "{first}");
    assert_eq!(first["kind"], "TOOL");
    assert_eq!(first["auto_start"], true);
    assert_eq!(first["home_agent_id"], t.home_id);
    // A new plan: the old future sessions are cancelled, the new ones made.
    let plan2 = json!({
        "task": "screwdriving", "minutes_per_session": 30,
        "slots": [{"weekday": 3, "time": "10:00"}],
        "valid_from": "2027-01-04", "valid_until": "2027-01-17"
    });
    let (st, body) = call(&t.client, Method::PUT, &url, Some(plan2)).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let cancelled: Vec<i64> = body["cancelled_sessions"]
        .as_array()
        .expect("cancelled")
        .iter()
        .filter_map(Value::as_i64)
        .collect();
    assert_eq!(cancelled, created);
    assert_eq!(body["created_sessions"].as_array().map(Vec::len), Some(2));
    let old = get_session(&t, &s, created[0]).await;
    assert_eq!(old["state"], "cancelled");
    assert_eq!(old["cancel_reason"], "replaced by a new plan");
    let (st, body) = call(&t.client, Method::GET, &url, None).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["minutes_per_session"], 30);
    assert_eq!(body["slots"], json!([{"weekday": 3, "time": "10:00"}]));
    assert_eq!(body["this_week"]["done"], 0);
    // Outside the rules: 422 naming the field, and nothing changes.
    for (bad, field) in [
        (
            json!({"task": "screwdriving", "minutes_per_session": 2, "slots": [{"weekday": 1, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            "minutes_per_session",
        ),
        (
            json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [{"weekday": 9, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            "slots[0].weekday",
        ),
        (
            json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [{"weekday": 1, "time": "9h"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            "slots[0].time",
        ),
        (
            json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            "slots",
        ),
        (
            json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [{"weekday": 1, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-12-31"}),
            "valid_until",
        ),
        (
            json!({"task": "juggling", "minutes_per_session": 20, "slots": [{"weekday": 1, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            "task",
        ),
    ] {
        let (st, err) = call(&t.client, Method::PUT, &url, Some(bad)).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
        assert_eq!(err["error"]["field"], field, "{err}");
    }
    let (_, body) = call(&t.client, Method::GET, &url, None).await;
    assert_eq!(body["minutes_per_session"], 30, "unchanged: {body}");
    // A patient without a home agent cannot be planned for.
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name": "Q", "date_of_birth": "1950-01-01", "notes": ""})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let (st, err) = call(
        &t.client,
        Method::PUT,
        &s.url(&format!("/api/v1/patients/{}/plan", p["id"])),
        Some(json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [{"weekday": 1, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"})),
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT, "{err}");
}

/// The next practice answer on the link (other controls skipped).
async fn practice_answer(
    h: &mut agent::server_link::LinkHandle,
) -> (bool, Option<i64>, Option<String>) {
    loop {
        let c = tokio::time::timeout(WAIT, h.control.recv())
            .await
            .expect("an answer in time")
            .expect("link alive");
        if let Control::PracticeAnswer {
            accepted,
            session_id,
            reason,
            ..
        } = c
        {
            return (accepted, session_id, reason);
        }
    }
}

#[tokio::test]
async fn the_patient_starts_and_stops_practice_from_home_within_the_plans_dose() {
    use lar_core::protocol::link::{AgentMessage, PracticeAction};
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "home@clinic.test").await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    let ask = |h: &agent::server_link::LinkHandle, action| {
        h.report(AgentMessage::PracticeRequest { action })
            .expect("queued");
    };
    ask(&h, PracticeAction::Start);
    let (ok, _, why) = practice_answer(&mut h).await;
    assert!(!ok);
    assert!(
        why.as_deref().is_some_and(|w| w.contains("no plan")),
        "{why:?}"
    );
    // A plan in force today, one session a week; no prescription yet.
    let today = server::http::rfc3339(server::db::now_ms())[..10].to_owned();
    let (st, body) = call(
        &t.client,
        Method::PUT,
        &s.url(&format!("/api/v1/patients/{}/plan", t.patient_id)),
        Some(json!({"task": "screwdriving", "minutes_per_session": 10,
            "slots": [{"weekday": 7, "time": "23:30"}], "valid_from": today, "valid_until": today})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    ask(&h, PracticeAction::Start);
    let (ok, _, why) = practice_answer(&mut h).await;
    assert!(!ok);
    assert!(
        why.as_deref()
            .is_some_and(|w| w.contains("no approved prescription")),
        "{why:?}"
    );
    prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    ask(&h, PracticeAction::Start);
    let (ok, sid, why) = practice_answer(&mut h).await;
    assert!(ok, "{why:?}");
    let sid = sid.expect("session");
    let body = wait_state(&t, &s, sid, "running").await;
    assert_eq!(body["kind"], "TOOL");
    assert_eq!(
        body["auto_start"], true,
        "the scheduler ends it at the dose's length"
    );
    // The week's dose (one session) is taken by the running one.
    ask(&h, PracticeAction::Start);
    let (ok, _, why) = practice_answer(&mut h).await;
    assert!(!ok);
    assert!(
        why.as_deref()
            .is_some_and(|w| w.contains("dose is done (1 of 1")),
        "{why:?}"
    );
    ask(&h, PracticeAction::Stop);
    let (ok, stopped, why) = practice_answer(&mut h).await;
    assert!(ok, "{why:?}");
    assert_eq!(stopped, Some(sid));
    wait_state(&t, &s, sid, "completed").await;
    ask(&h, PracticeAction::Stop);
    let (ok, _, why) = practice_answer(&mut h).await;
    assert!(!ok);
    assert!(
        why.as_deref()
            .is_some_and(|w| w.contains("no practice session")),
        "{why:?}"
    );
    let ev = events(&t, &s, sid).await;
    assert_eq!(
        steps(&ev),
        [
            ("created".to_owned(), "agent".to_owned()),
            ("started".to_owned(), "agent".to_owned()),
            ("completed".to_owned(), "agent".to_owned())
        ],
        "{ev:?}"
    );
    assert_eq!(ev[0]["actor_id"], t.home_id);
    h.shutdown().await;
}

#[tokio::test]
async fn a_running_sessions_timeline_shows_its_agent_going_offline_and_back() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "presence@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    let sid = session(&t, &s, "TOOL", None).await;
    let mut h = control_link(&c, &s, &t.home_token, "home");
    connected(&mut h).await;
    start(&t, &s, sid).await;
    h.shutdown().await;
    let has = |ev: &[Value], what: &str| ev.iter().any(|e| e["event"] == what);
    let end = Instant::now() + WAIT;
    while !has(&events(&t, &s, sid).await, "agent_disconnected") {
        assert!(
            Instant::now() < end,
            "no agent_disconnected in the timeline"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut h = control_link(&c, &s, &t.home_token, "home2");
    connected(&mut h).await;
    let end = Instant::now() + WAIT;
    loop {
        let ev = events(&t, &s, sid).await;
        if has(&ev, "agent_connected") {
            let last = ev.last().expect("events");
            assert_eq!(last["actor"], "agent");
            assert_eq!(last["actor_id"], t.home_id);
            break;
        }
        assert!(
            Instant::now() < end,
            "no agent_connected in the timeline: {ev:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    h.shutdown().await;
}
