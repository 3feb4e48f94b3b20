//! Two replicas of one clinic: two real `server serve` processes on one PostgreSQL database
//! and one nats-server (`server::cluster`), a real `agent` process on a simulated robot.
//!
//! Needs `TANDEM_TEST_POSTGRES_URL` and `TANDEM_TEST_NATS_URL`, which `scripts/test.sh` sets
//! for its PostgreSQL pass (`scripts/with-postgres.sh scripts/with-nats.sh …`); elsewhere the
//! tests say so and pass, unless `TANDEM_TEST_REQUIRE_REPLICAS=1` (set by that pass) makes a
//! missing service a failure.

use std::time::Duration;

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

mod common;
use common::procs::*;
use common::*;

/// The thesis's 1-DOF desired impedance (M_d, B_d, K_d), section 3.4.
const THESIS_ZD: [f64; 3] = [3.89, 160.14, 3467.36];

/// One at a time: each runs a 1 kHz agent in real time beside two servers.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The NATS URL, or `None` (with a note) when this run has no replicas' services.
fn services() -> Option<String> {
    let pg = std::env::var("TANDEM_TEST_POSTGRES_URL").unwrap_or_default();
    let nats = std::env::var("TANDEM_TEST_NATS_URL").unwrap_or_default();
    if !pg.is_empty() && !nats.is_empty() {
        return Some(nats);
    }
    assert!(
        std::env::var("TANDEM_TEST_REQUIRE_REPLICAS").as_deref() != Ok("1"),
        "TANDEM_TEST_REQUIRE_REPLICAS=1 but TANDEM_TEST_POSTGRES_URL or TANDEM_TEST_NATS_URL is not set"
    );
    eprintln!(
        "skipped: needs PostgreSQL and NATS (scripts/with-postgres.sh scripts/with-nats.sh cargo test -p server --test replicas)"
    );
    None
}

/// Replica `name` of the clinic on `db_url`, on a free port.
async fn replica(c: &Clinic, nats: &str, name: &str) -> ServerProc {
    // The replica's log: beside the test's spools, or in TANDEM_TEST_LOG_DIR to keep it.
    let dir = std::env::var_os("TANDEM_TEST_LOG_DIR").map_or_else(
        || {
            c.spool_dir
                .parent()
                .expect("the clinic's directory")
                .to_owned()
        },
        std::path::PathBuf::from,
    );
    let log = dir.join(format!("server-{name}.log"));
    ServerProc::start_with(
        &c.db_url,
        free_tcp(),
        &log,
        &["--nats-url", nats, "--replica-id", name],
    )
    .await
}

/// The next live frame of `kind` about session `sid` (other frames skipped).
async fn next_about(ws: &mut Ws, kind: &str, sid: i64) -> Value {
    loop {
        let v = next_of(ws, kind).await;
        if v["session_id"] == sid {
            return v;
        }
    }
}

/// Agent on replica A; the therapist's browser, the session's start and the e-stop on
/// replica B: B's live view shows the telemetry A stores and the agent's state, the start
/// reaches the agent through A, the e-stop pressed on B reaches the agent on A (it latches
/// its safe state), and the agent's `e_stop_remote` safety event, stored by A, is seen live
/// on B.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_view_and_the_e_stop_work_across_replicas() {
    let Some(nats) = services() else { return };
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let a = replica(&c, &nats, "a").await;
    let b = replica(&c, &nats, "b").await;
    let (sa, sb) = (a.handle(), b.handle());
    // Everything of the therapist through B except the agent's link.
    let t = therapist(&c, &sb, "replicas@clinic.test").await;
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&sa.ws_url(), &t.home_token, &spool, "home", None);
    home.wait("server_link connected", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    // Approved on B after the agent connected to A: the dispatch reaches it over NATS.
    let pid = prescribe(&t.client, &sb, t.patient_id, THESIS_ZD).await;
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let (mut live, _) = live_view(&sb, &t.cookie).await;
    let sid = session(&t, &sb, "TOOL", None).await;
    // B counts the agent on A as online (presence over NATS), so the start is accepted.
    start(&t, &sb, sid).await;
    home.session_event("session_start", sid, WAIT);
    let state = next_about(&mut live, "session_state", sid).await;
    assert_eq!(state["state"], "running", "{state}");
    let telemetry = next_about(&mut live, "telemetry", sid).await;
    assert!(
        telemetry["columns"][0]
            .as_array()
            .is_some_and(|c| !c.is_empty()),
        "{telemetry}"
    );

    let (st, body) = call(
        &t.client,
        Method::POST,
        &sb.url(&format!("/api/v1/sessions/{sid}/estop")),
        Some(json!({"reason": "pressed on replica b"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    assert_eq!(body["delivered_to"], json!([t.home_id]), "{body}");
    let e = home.wait("e_stop", WAIT, |v| {
        v["event"] == "e_stop" && v["session_id"] == sid
    });
    assert_eq!(e["reason"], "pressed on replica b", "{e}");
    let safety = next_about(&mut live, "safety_event", sid).await;
    assert_eq!(safety["reason"], "e_stop_remote", "{safety}");
    assert_eq!(safety["agent_id"], t.home_id, "{safety}");
    // Stored once, by A, and listed by B.
    let (st, list) = call(
        &t.client,
        Method::GET,
        &sb.url("/api/v1/safety-events"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{list}");
    let remote: Vec<&Value> = list
        .as_array()
        .or_else(|| list["items"].as_array())
        .expect("a list")
        .iter()
        .filter(|e| e["session_id"] == sid && e["reason"] == "e_stop_remote")
        .collect();
    assert_eq!(remote.len(), 1, "{list}");
    drop(sa);
    home.command("stop");
}

/// A replica killed with SIGKILL mid-stream: the agent (given both replicas' URLs) reconnects
/// to the other and carries on from its spool; every sample the agent recorded is stored
/// exactly once (no duplicate, no overlap), or was refused after the stop and kept in the
/// agent's `rejected/` spool.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_mid_stream_loses_and_duplicates_nothing() {
    let Some(nats) = services() else { return };
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let a = replica(&c, &nats, "a").await;
    let b = replica(&c, &nats, "b").await;
    let (sa, sb) = (a.handle(), b.handle());
    let t = therapist(&c, &sb, "failover@clinic.test").await;
    let pid = prescribe(&t.client, &sb, t.patient_id, THESIS_ZD).await;
    let spool = c.spool_dir.join("home");
    let urls = format!("{},{}", sa.ws_url(), sb.ws_url());
    let mut home = AgentProc::spawn(&urls, &t.home_token, &spool, "home", None);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let sid = session(&t, &sb, "TOOL", None).await;
    start(&t, &sb, sid).await;
    home.session_event("session_start", sid, WAIT);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let before = block_rows(&c.pool, sid).await;
    assert!(!before.is_empty(), "telemetry reached replica a");
    a.kill9();
    home.wait("server_link lost", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == false
    });
    home.wait("server_link back (on b)", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true && v["session_id"] == sid
    });
    tokio::time::sleep(Duration::from_secs(2)).await;
    stop_session(&t.client, &sb, sid).await;
    let end = home.event("session_end", WAIT);
    home.command("stop");
    let summary = home.event("summary", WAIT);
    assert_eq!(summary["spooled_batches"], 0, "{summary}");
    let rows = block_rows(&c.pool, sid).await;
    // seq 0, 1, 2, … each once, each block after the previous: nothing twice.
    let mut next = 0;
    for (i, (seq, first, n)) in rows.iter().enumerate() {
        assert_eq!(
            *seq,
            i64::try_from(i).expect("fits"),
            "seq continues: {rows:?}"
        );
        // The agent's loop ran on through the failover: no overlap, and no gap either.
        assert_eq!(
            *first, next,
            "block {seq} starts where the previous ended: {rows:?}"
        );
        next = first + n;
    }
    assert_eq!(&rows[..before.len()], &before[..], "what a stored is kept");
    let stored: u64 = rows.iter().map(|r| r.2.unsigned_abs()).sum();
    let cycles = end["cycles"].as_u64().expect("cycles");
    let refused = rejected_samples(&spool);
    println!(
        "replica killed: {} blocks, {stored} of {cycles} samples stored, {refused} refused after the stop",
        rows.len()
    );
    assert_eq!(
        stored + refused,
        cycles,
        "every recorded sample accounted for"
    );
    drop(b);
}
