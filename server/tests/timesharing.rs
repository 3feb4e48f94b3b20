//! Time-sharing one therapist with real agent processes (a master and two home agents, `agent
//! run --server …` on simulated robots) against the real `server serve` process: patient A
//! replays a prescription (TOOL) while the therapist runs a TIL session with patient B; a
//! second TIL for the same therapist is refused with 409 and the stable error body, before
//! anything reaches an agent — A's replay runs on and its recording keeps growing — and the
//! schedule shows who is where.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace
//! first).

use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

mod common;
use common::procs::*;
use common::*;

/// The thesis's 1-DOF desired impedance (M_d, B_d, K_d), section 3.4.
const THESIS_ZD: [f64; 3] = [3.89, 160.14, 3467.36];
/// Generous bound for anything a loaded 2-core VM does (process start, connect, dispatch).
const SLOW: Duration = Duration::from_secs(60);

/// Poll until `sid` has stored more than `than` samples; returns the count.
async fn wait_growth(pool: &server::db::Db, sid: i64, than: i64) -> i64 {
    let end = Instant::now() + SLOW;
    loop {
        let n = stored_sample_count(pool, sid).await;
        if n > than {
            return n;
        }
        assert!(
            Instant::now() < end,
            "session {sid}'s recording stopped growing at {n} samples"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn get(client: &reqwest::Client, url: &str) -> Value {
    let (st, body) = call(client, Method::GET, url, None).await;
    assert_eq!(st, StatusCode::OK, "{url}: {body}");
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_til_is_refused_while_the_tool_replay_runs_on() {
    let c = clinic().await;
    let srv = ServerProc::start(&c.db_url, free_tcp(), &c._dir.path().join("server.log")).await;
    let s = srv.handle();
    // Patient A (the therapist() helper's patient and home agent) replays; patient B gets TIL.
    let t = therapist(&c, &s, "share@clinic.test").await;
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name":"B","date_of_birth":"1948-05-05","notes":""})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let patient_b = p["id"].as_i64().expect("id");
    let (home_b, home_b_token) = register(&t.client, &s, "home", Some(patient_b)).await;
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let rx = prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;

    let mut agent_a = AgentProc::spawn(
        &s.ws_url(),
        &t.home_token,
        &c.spool_dir.join("a"),
        "home",
        None,
    );
    let mut agent_b = AgentProc::spawn(
        &s.ws_url(),
        &home_b_token,
        &c.spool_dir.join("b"),
        "home",
        Some(free_udp()),
    );
    let mut master = AgentProc::spawn(
        &s.ws_url(),
        &master_token,
        &c.spool_dir.join("master"),
        "master",
        Some(free_udp()),
    );
    agent_a.wait("prescription", SLOW, |v| {
        v["event"] == "prescription" && v["prescription_id"] == rx
    });
    for a in [&mut agent_b, &mut master] {
        a.wait("server_link", SLOW, |v| {
            v["event"] == "server_link" && v["connected"] == true
        });
    }

    // A: TOOL replay.
    let (st, body) = create_session(&t.client, &s, t.patient_id, "TOOL", t.home_id, None).await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let tool = body["id"].as_i64().expect("id");
    let (st, body) = start_session(&t.client, &s, tool).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    agent_a.session_event("session_start", tool, SLOW);
    wait_blocks(&c.pool, tool, 10, SLOW).await;

    // B: TIL with the therapist on the master.
    let (st, body) = create_session(&t.client, &s, patient_b, "TIL", home_b, Some(master_id)).await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let til = body["id"].as_i64().expect("id");
    let (st, body) = start_session(&t.client, &s, til).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    for a in [&mut master, &mut agent_b] {
        a.session_event("session_start", til, SLOW);
    }

    // A second TIL of the same therapist — with patient A, whose home agent is replaying, and
    // again with patient B — can be scheduled but not started: 409, the stable error body.
    let before = stored_sample_count(&c.pool, tool).await;
    let mut refused = Vec::new();
    for (patient, home) in [(t.patient_id, t.home_id), (patient_b, home_b)] {
        let (st, body) = create_session(&t.client, &s, patient, "TIL", home, Some(master_id)).await;
        assert_eq!(st, StatusCode::CREATED, "scheduling is allowed: {body}");
        let id = body["id"].as_i64().expect("id");
        let (st, body) = start_session(&t.client, &s, id).await;
        assert_eq!(st, StatusCode::CONFLICT, "{body}");
        assert_eq!(
            body,
            json!({"error": {"code": "conflict",
                "message": "you already have a running TIL session", "field": null}})
        );
        let again = get(&t.client, &s.url(&format!("/api/v1/sessions/{id}"))).await;
        assert_eq!(again["state"], "scheduled", "{again}");
        refused.push(id);
    }
    // A's replay runs on: its recording keeps growing across the refused attempts, and the
    // agent was told nothing (no new session, the replay not superseded).
    let after = wait_growth(&c.pool, tool, before).await;
    let later = wait_growth(&c.pool, tool, after + 1000).await;
    println!(
        "TOOL recording: {before} samples before the refused starts, {after} and {later} after"
    );
    agent_a.drain();
    assert!(
        agent_a.seen.iter().all(|v| {
            !(v["event"] == "session_end"
                || v["event"] == "refused"
                || (v["event"] == "session_start" && v["session_id"] != tool))
        }),
        "agent A's session changed: {:?}",
        agent_a.seen
    );
    for (id, want) in [(tool, "running"), (til, "running")] {
        let v = get(&t.client, &s.url(&format!("/api/v1/sessions/{id}"))).await;
        assert_eq!(v["state"], want, "{v}");
    }

    // The schedule: who is where.
    let sched = get(
        &t.client,
        &s.url("/api/v1/schedule?from=2026-12-14T00:00:00Z&to=2026-12-15T00:00:00Z"),
    )
    .await;
    let entry = |id: i64| -> Value {
        sched
            .as_array()
            .expect("array")
            .iter()
            .find(|e| e["session_id"] == id)
            .unwrap_or_else(|| panic!("session {id} not in the schedule: {sched}"))
            .clone()
    };
    let e = entry(tool);
    assert_eq!(
        [
            &e["kind"],
            &e["state"],
            &e["patient_id"],
            &e["home_agent_id"],
            &e["master_agent_id"]
        ],
        [
            &json!("TOOL"),
            &json!("running"),
            &json!(t.patient_id),
            &json!(t.home_id),
            &Value::Null
        ],
        "{e}"
    );
    let e = entry(til);
    assert_eq!(
        [
            &e["kind"],
            &e["state"],
            &e["patient_id"],
            &e["home_agent_id"],
            &e["master_agent_id"]
        ],
        [
            &json!("TIL"),
            &json!("running"),
            &json!(patient_b),
            &json!(home_b),
            &json!(master_id)
        ],
        "{e}"
    );
    assert_eq!(e["patient_name"], "B");
    for id in &refused {
        let e = entry(*id);
        assert_eq!(
            (&e["kind"], &e["state"]),
            (&json!("TIL"), &json!("scheduled")),
            "{e}"
        );
    }
    assert_eq!(sched.as_array().map(Vec::len), Some(4), "{sched}");

    // End the TIL, then the replay; the replay's recording is one continuous run.
    stop_session(&t.client, &s, til).await;
    for a in [&mut master, &mut agent_b] {
        a.session_event("session_end", til, SLOW);
    }
    let til_samples = stored_sample_count(&c.pool, til).await;
    assert!(til_samples > 0, "the master uploaded the TIL recording");
    // No TIL runs now, but patient A's home agent is still replaying: the TIL scheduled with
    // it cannot start either (one session per agent at a time), and the replay is untouched.
    let before = stored_sample_count(&c.pool, tool).await;
    let (st, body) = start_session(&t.client, &s, refused[0]).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["error"]["code"], "conflict", "{body}");
    assert_eq!(body["error"]["field"], serde_json::Value::Null, "{body}");
    let msg = body["error"]["message"].as_str().expect("message");
    assert!(
        msg.contains(&format!("agent {} ", t.home_id)) && msg.contains(&format!("session {tool};")),
        "names the busy agent and its session: {msg}"
    );
    wait_growth(&c.pool, tool, before + 500).await;
    agent_a.drain();
    assert!(
        agent_a.seen.iter().all(|v| v["event"] != "session_end"),
        "the replay was not superseded: {:?}",
        agent_a.seen
    );
    stop_session(&t.client, &s, tool).await;
    let end = agent_a.session_event("session_end", tool, SLOW);
    println!("TOOL session end: {end}\nTIL: {til_samples} samples stored");
    assert_tool_end(&end, &agent_a.seen);
    for a in [&mut agent_a, &mut agent_b, &mut master] {
        a.command("stop");
        a.event("summary", SLOW);
    }
    let rows = block_rows(&c.pool, tool).await;
    let mut next = 0;
    for (i, &(seq, first, n)) in rows.iter().enumerate() {
        assert_eq!(seq, i64::try_from(i).expect("fits"), "seq continues");
        assert_eq!(first, next, "TOOL block {seq}: gap or overlap: {rows:?}");
        next = first + n;
    }
}

/// The guard on its own (no agent processes, the server in-process): an agent runs one session
/// at a time — a second session on a busy agent is refused with 409 naming the agent and the
/// session that holds it, and starts once that one has stopped; a session without its robots
/// does not start; a second TIL is refused for the TIL rule first.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_runs_one_session_at_a_time() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, server::live::LiveSettings::default());
    let t = therapist(&c, &s, "busy@clinic.test").await;
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    let new = |kind: &'static str, home: Option<i64>, master: Option<i64>| {
        let (client, url, patient) = (t.client.clone(), s.url("/api/v1/sessions"), t.patient_id);
        async move {
            let (st, body) = call(
                &client,
                Method::POST,
                &url,
                Some(json!({
                    "patient_id": patient, "task": "screwdriving", "kind": kind,
                    "scheduled_start": "2026-12-14T10:00:00Z",
                    "scheduled_end": "2026-12-14T11:00:00Z",
                    "home_agent_id": home, "master_agent_id": master
                })),
            )
            .await;
            assert_eq!(st, StatusCode::CREATED, "{body}");
            body["id"].as_i64().expect("id")
        }
    };
    let first = new("TOOL", Some(t.home_id), None).await;
    let second = new("TOOL", Some(t.home_id), None).await;
    assert_eq!(start_session(&t.client, &s, first).await.0, StatusCode::OK);
    let (st, body) = start_session(&t.client, &s, second).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert_eq!(
        body,
        json!({"error": {"code": "conflict", "field": null, "message": format!(
            "agent {} is in running session {first}; stop that session first", t.home_id)}})
    );
    // A session without its robots does not start (issue 12: it used to run with none).
    let free = new("TOOL", None, None).await;
    let (st, body) = start_session(&t.client, &s, free).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("no home agent")),
        "{body}"
    );
    let (other_home, _) = register(&t.client, &s, "home", Some(t.patient_id)).await;
    let no_master = new("TIL", Some(other_home), None).await;
    let (st, body) = start_session(&t.client, &s, no_master).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("master agent")),
        "{body}"
    );
    // A TIL whose agents are busy too is refused for the TIL rule first.
    let til = new("TIL", Some(other_home), Some(master_id)).await;
    assert_eq!(start_session(&t.client, &s, til).await.0, StatusCode::OK);
    let til2 = new("TIL", Some(t.home_id), Some(master_id)).await;
    let (st, body) = start_session(&t.client, &s, til2).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert_eq!(
        body["error"]["message"], "you already have a running TIL session",
        "{body}"
    );
    // Once the holder stops, the refused session starts.
    stop_session(&t.client, &s, first).await;
    assert_eq!(start_session(&t.client, &s, second).await.0, StatusCode::OK);
    let (st, body) = start_session(&t.client, &s, second).await;
    assert_eq!(st, StatusCode::CONFLICT, "{body}");
    assert_eq!(
        body["error"]["message"],
        "session is running, not scheduled"
    );
}
