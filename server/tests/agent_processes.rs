//! The agent's service mode against the real server: real `agent` processes (`agent run
//! --server …`) on simulated robots, the server in-process on 127.0.0.1:0 with a fresh
//! database (`server::run` on its own runtime, killable like a crash).
//!
//! The agent binary is not built by `cargo test -p server` (binaries of other packages have no
//! `CARGO_BIN_EXE_*`): these tests use `target/debug/agent` next to the test executable's
//! directory and fail with a message when it is missing — run `cargo build -p agent` first
//! (`scripts/test.sh` builds the workspace before testing).

use std::path::Path;
use std::time::Duration;

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::procs::*;
use common::*;

/// The thesis's 1-DOF desired impedance (M_d, B_d, K_d), section 3.4.
const THESIS_ZD: [f64; 3] = [3.89, 160.14, 3467.36];

/// The tests of this file run one at a time: each runs 1 kHz agent processes in real time,
/// and two cores do not hold several at once without stalling their loops.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The thesis's prescription filed, approved and validated by a home agent on `spool`, and a
/// TOOL session with it started and begun on the agent: (agent, prescription id, session id).
async fn tool_replay(s: &Server, t: &Therapist, spool: &Path) -> (AgentProc, i64, i64) {
    let pid = prescribe(&t.client, s, t.patient_id, THESIS_ZD).await;
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, spool, "home", None);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let sid = session(t, s, "TOOL", None).await;
    start(t, s, sid).await;
    home.session_event("session_start", sid, WAIT);
    (home, pid, sid)
}

/// Each block starts where the previous ended, or later (an agent restart leaves a gap of the
/// time it was down); `seq` is 0, 1, 2, … — no duplicate, no overlap.
fn assert_no_overlap(rows: &[(i64, i64, i64)]) -> i64 {
    let mut next = 0;
    let mut gaps = 0;
    for (i, (seq, first, n)) in rows.iter().enumerate() {
        assert_eq!(*seq, i64::try_from(i).expect("fits"), "seq continues");
        assert!(
            *first >= next,
            "block {seq} overlaps: first {first} < {next}"
        );
        if *first > next {
            gaps += 1;
        }
        next = first + n;
    }
    gaps
}

fn spooled_batches(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tdtf"))
            .count()
    })
}

async fn wait_spool_empty(dir: &Path) {
    for _ in 0..200 {
        if spooled_batches(dir) == 0 {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!(
        "spool {} not drained: {} batches",
        dir.display(),
        spooled_batches(dir)
    );
}

/// TOOL replay driven by the server (prescription dispatched, validated, session started),
/// then the server vanishes: the agent reports the lost link and keeps replaying the last
/// validated prescription under its supervisor (documented policy) without a trip; the
/// server restarts on the same database and the recording continues without a gap.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tool_replay_survives_the_server_vanishing_and_restarting() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "tool@clinic.test").await;
    let spool = c.spool_dir.join("home");
    let (mut home, _, sid) = tool_replay(&s, &t, &spool).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let stored_before = block_rows(&c.pool, sid).await;
    assert!(!stored_before.is_empty(), "telemetry reached the server");
    let s_addr = s.addr;
    s.kill();
    let lost = home.wait("server_link lost", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == false
    });
    assert_eq!(lost["session_id"], sid);
    assert_eq!(
        lost["policy"], "tool_continues_on_last_validated_prescription",
        "{lost}"
    );
    tokio::time::sleep(Duration::from_secs(1)).await;
    // The server comes back on the same database and port (a crash: its runtime was dropped
    // with every connection and open transaction): the agent reconnects, the server
    // resynchronises the running session (the agent keeps its loop), the spool is resent and
    // the recording continues without a gap.
    let s = Server::start(&c.db_url, Some(s_addr), LiveSettings::default());
    home.wait("server_link back", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true && v["session_id"] == sid
    });
    tokio::time::sleep(Duration::from_secs(1)).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.event("session_end", WAIT);
    println!("TOOL session end: {end}");
    // The loop ran on through the link loss and the restart (≥ 3.5 s of cycles in all).
    assert!(end["cycles"].as_u64().expect("cycles") > 3500, "{end}");
    // Untripped, it drove throughout (`assert_tool_end` checks `driving_cycles == cycles`).
    assert_tool_end(&end, &home.seen);
    // End the process: the batcher flushes its partial batch and the link drains the spool.
    home.command("stop");
    let summary = home.event("summary", WAIT);
    assert_eq!(summary["spooled_batches"], 0, "{summary}");
    let rows = block_rows(&c.pool, sid).await;
    assert_eq!(
        assert_no_overlap(&rows),
        0,
        "no gap across the server restart: {rows:?}"
    );
    assert_eq!(&rows[..stored_before.len()], &stored_before[..]);
    let stored: u64 = rows.iter().map(|r| r.2.unsigned_abs()).sum();
    // Every sample is stored, or was in a batch that reached the server after the stop and was
    // refused (the session had ended; kept in `spool/rejected/`, never resent).
    let cycles = end["cycles"].as_u64().expect("cycles");
    let after_stop = rejected_samples(&spool);
    println!(
        "server restart: {} blocks, {stored} of {cycles} samples stored, {after_stop} refused after the stop",
        rows.len()
    );
    assert_eq!(stored + after_stop, cycles);
}

/// `kill -9` of the agent mid-upload and a restart on the same spool: the server resumes the
/// session on the new connection, the agent resends its spool and continues the sample index
/// past its high-water mark: seq 0, 1, 2, … with no overlap (one gap: the time it was down).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_agent_restarted_on_its_spool_loses_and_duplicates_nothing() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "kill@clinic.test").await;
    let spool = c.spool_dir.join("home");
    let (home, pid, sid) = tool_replay(&s, &t, &spool).await;
    tokio::time::sleep(Duration::from_millis(2500)).await;
    home.kill9();
    let before = block_rows(&c.pool, sid).await;
    assert!(!before.is_empty());
    // Restarted: the prescription comes from its own store (already answered), the session
    // from the server's resynchronisation.
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, &spool, "home", None);
    let ready = home.event("ready", WAIT);
    assert_eq!(ready["prescriptions"], json!([pid]), "{ready}");
    let restarted = home.wait("session_start", WAIT, |v| v["event"] == "session_start");
    assert!(restarted["sample_offset"].as_u64().expect("offset") > 0);
    tokio::time::sleep(Duration::from_millis(2000)).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.event("session_end", WAIT);
    assert_tool_end(&end, &home.seen);
    wait_spool_empty(&spool).await;
    let rows = block_rows(&c.pool, sid).await;
    let gaps = assert_no_overlap(&rows);
    assert_eq!(gaps, 1, "one gap (the agent's downtime): {rows:?}");
    // Everything stored before the kill is still there, unchanged.
    assert_eq!(&rows[..before.len()], &before[..]);
    let total: i64 = rows.iter().map(|r| r.2).sum();
    println!(
        "agent restart: {} blocks, {total} samples, offset {}",
        rows.len(),
        restarted["sample_offset"]
    );
    home.command("stop");
    home.event("summary", WAIT);
}

/// Seconds of real-clock TIL: a thesis-length session (about 60 s, 20–26 patient pushes a minute
/// after a 2 s lead-in) for the identification. 30 s gave M within 4.8–8.8 % alone and 13 % under
/// load; 40 s once missed 10 % on M on this shared VM, whose loop stalls perturb the recording.
const TIL_SECONDS: u64 = 60;

async fn finished_identification(t: &Therapist, s: &Server, sid: i64) -> Value {
    let url = s.url(&format!("/api/v1/sessions/{sid}/identification"));
    for _ in 0..600 {
        let (status, body) = call(&t.client, Method::GET, &url, None).await;
        if status == StatusCode::OK && body["status"] != "pending" {
            return body;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    panic!("identification still pending");
}

/// The whole learn-and-replay cycle with real agent processes on simulated robots: TIL
/// between a master and a home agent over loopback UDP with the server-issued key → stop →
/// the server identifies the simulated therapist (Table 3.1 average arm) from the master's
/// upload → the therapist approves the proposed prescription → it is dispatched to and
/// validated by the home agent → a TOOL session replays it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_lar_cycle_with_real_agents() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "lar@clinic.test").await;
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let home_spool = c.spool_dir.join("home");
    let master_spool = c.spool_dir.join("master");
    let mut home = AgentProc::spawn(
        &s.ws_url(),
        &t.home_token,
        &home_spool,
        "home",
        Some(free_udp()),
    );
    let mut master = AgentProc::spawn(
        &s.ws_url(),
        &master_token,
        &master_spool,
        "master",
        Some(free_udp()),
    );
    home.event("server_link", WAIT);
    master.event("server_link", WAIT);
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;
    master.session_event("session_start", sid, WAIT);
    home.session_event("session_start", sid, WAIT);
    tokio::time::sleep(Duration::from_secs(TIL_SECONDS)).await;
    // Let the master's last batches reach the server before the stop closes the recording.
    stop_session(&t.client, &s, sid).await;
    let m_end = master.event("session_end", WAIT);
    let h_end = home.event("session_end", WAIT);
    println!("TIL master: {m_end}\nTIL home: {h_end}");
    // The only trips tolerated follow a loop stall (this shared VM stalls both processes for
    // tens of ms now and then): the deadline watchdog, a rate limit tripped by the catch-up,
    // and the peer's reaction to either (silent peer, its SAFE_STATE flag); a force or
    // workspace trip, or any trip without skipped periods, fails the test.
    for end in [&m_end, &h_end] {
        if end["tripped"] == true {
            let reason = end["trip"]["reason"].as_str().expect("reason");
            let skipped = end["loop"]["skipped"].as_u64().expect("skipped");
            assert!(
                skipped > 0
                    && (STALL_TRIPS.contains(&reason)
                        || ["peer_silent", "e_stop_remote"].contains(&reason)),
                "{end}"
            );
            println!(
                "tolerated VM-stall trip: {reason} at {} s",
                end["trip"]["time_s"]
            );
        }
    }
    assert!(
        m_end["peer_packets"].as_u64().expect("packets") > 5000,
        "{m_end}"
    );
    let rows = block_rows(&c.pool, sid).await;
    assert_eq!(assert_no_overlap(&rows), 0, "no gap");
    let stored: i64 = rows.iter().map(|r| r.2).sum();
    println!("TIL recording: {} blocks, {stored} samples", rows.len());

    let ident = finished_identification(&t, &s, sid).await;
    assert_eq!(ident["status"], "done", "{ident}");
    let pooled = ident["axes"]
        .as_array()
        .expect("axes")
        .iter()
        .find(|a| a["method"] == "pooled" && a["axis"] == "y")
        .expect("pooled")
        .clone();
    let truth = lar_core::sim::Msd::table_3_1_average();
    for (key, want) in [("m", truth.m_kg), ("b", truth.b_n_s_m), ("k", truth.k_n_m)] {
        let got = pooled[key].as_f64().expect("number");
        let rel = (got / want - 1.0).abs();
        println!(
            "identified {key} = {got:.3} (simulated {want}), error {:.1} %",
            rel * 100.0
        );
        assert!(rel < 0.10, "{key}: {got} vs {want}: {pooled}");
    }
    let pid = ident["prescription_id"]
        .as_i64()
        .expect("prescription filed");
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/prescriptions/{pid}/approve")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let rx = home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    println!("dispatched: {rx}");

    let tool = session(&t, &s, "TOOL", None).await;
    start(&t, &s, tool).await;
    home.session_event("session_start", tool, WAIT);
    tokio::time::sleep(Duration::from_secs(4)).await;
    stop_session(&t.client, &s, tool).await;
    let end = home.session_event("session_end", tool, WAIT);
    println!("TOOL: {end}");
    assert_tool_end(&end, &home.seen);
    wait_spool_empty(&home_spool).await;
    assert_eq!(assert_no_overlap(&block_rows(&c.pool, tool).await), 0);
    master.command("stop");
    home.command("stop");
    master.event("summary", WAIT);
    home.event("summary", WAIT);
}

/// A server e-stop during a TOOL replay: the agent's loop enters the safe state in the next
/// cycle, the trip reaches the server as `safety_event{e_stop_remote}`, a reset lets the
/// replay drive again (with the handover ramp).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_estop_latches_the_replay_and_a_reset_releases_it() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "estop@clinic.test").await;
    let spool = c.spool_dir.join("home");
    let (mut home, _, sid) = tool_replay(&s, &t, &spool).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/estop")),
        Some(json!({"reason": "therapist pressed stop"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let trip = home.wait("trip", WAIT, |v| v["event"] == "trip");
    assert_eq!(trip["trip"]["reason"], "e_stop_local", "{trip}");
    let mut stored = Vec::new();
    for _ in 0..100 {
        stored = server::on_pool!(c.pool.read(), |db| sqlx::query_as::<_, (String,)>(
            "SELECT reason FROM safety_events WHERE session_id = $1"
        )
        .bind(sid)
        .fetch_all(db)
        .await)
        .expect("safety events");
        if !stored.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(stored, vec![("e_stop_remote".to_owned(),)]);
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/reset-estop")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    home.wait("reset", WAIT, |v| v["event"] == "reset");
    tokio::time::sleep(Duration::from_millis(700)).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.event("session_end", WAIT);
    // Driving again after the reset (the loop did not just stay in the safe state).
    assert_eq!(end["tripped"], false, "{end}");
    home.command("stop");
    home.event("summary", WAIT);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_patients_estop_is_not_cleared_by_the_servers_reset_nor_by_a_new_session() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "local-estop@clinic.test").await;
    let spool = c.spool_dir.join("home");
    let (mut home, _, sid) = tool_replay(&s, &t, &spool).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The patient presses the e-stop at the robot.
    home.command("estop");
    let trip = home.wait("trip", WAIT, |v| v["event"] == "trip");
    assert_eq!(trip["trip"]["reason"], "e_stop_local", "{trip}");
    // The therapist's reset does not release the patient's button.
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/reset-estop")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let refused = home.wait("reset_refused", WAIT, |v| v["event"] == "reset_refused");
    assert!(
        refused["reason"]
            .as_str()
            .is_some_and(|r| r.contains("patient's e-stop")),
        "{refused}"
    );
    stop_session(&t.client, &s, sid).await;
    let end = home.event("session_end", WAIT);
    assert_eq!(end["tripped"], true, "still held at the end: {end}");
    // Nor does a new session start while it is pressed.
    let sid2 = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid2).await;
    let no = home.session_event("refused", sid2, WAIT);
    assert!(
        no["reason"]
            .as_str()
            .is_some_and(|r| r.contains("patient's e-stop")),
        "{no}"
    );
    home.command("stop");
    home.event("summary", WAIT);
}

/// CPU time the process has run, from `/proc/PID/schedstat` (ns on a CPU, all threads).
fn cpu_time(pid: u32) -> Duration {
    let text = std::fs::read_to_string(format!("/proc/{pid}/schedstat")).expect("schedstat");
    let ns: u64 = text
        .split_whitespace()
        .next()
        .and_then(|f| f.parse().ok())
        .expect("schedstat's first field");
    Duration::from_nanos(ns)
}

/// An agent service whose stdin is closed (a service manager's `/dev/null`, the demo) idles
/// on its link without spinning: its event loop once re-armed a closed channel, always ready,
/// and burnt a whole core per agent (four debug agents starved the demo's browser).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_agent_with_stdin_closed_does_not_spin() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "idle@clinic.test").await;
    let mut home = AgentProc::spawn(
        &s.ws_url(),
        &t.home_token,
        &c.spool_dir.join("idle"),
        "home",
        None,
    );
    drop(home.child.stdin.take());
    home.wait("server_link up", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    let pid = home.child.id();
    let (cpu0, t0) = (cpu_time(pid), std::time::Instant::now());
    tokio::time::sleep(Duration::from_secs(3)).await;
    let cores = (cpu_time(pid) - cpu0).as_secs_f64() / t0.elapsed().as_secs_f64();
    println!("idle agent with stdin closed: {cores:.3} cores");
    // A busy loop takes a core (or its share of one under load); an idle service a few %.
    assert!(cores < 0.25, "idle agent used {cores:.3} cores");
    home.kill9();
}

/// An agent given a dead server first and a live one second (`--server DEAD,LIVE`, the URL
/// list of a clinic's replicas) moves on from the dead one at once and is welcomed by the
/// live one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_moves_on_from_an_unreachable_server_to_the_next_url() {
    let _serial = SERIAL.lock().await;
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "failover-url@clinic.test").await;
    let dead = format!("ws://{}/api/v1/agents/ws", free_tcp());
    let urls = format!("{dead},{}", s.ws_url());
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&urls, &t.home_token, &spool, "home", None);
    let up = home.wait("server_link connected", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    assert_eq!(up["agent_id"], t.home_id, "{up}");
    home.command("stop");
    home.event("summary", WAIT);
}
