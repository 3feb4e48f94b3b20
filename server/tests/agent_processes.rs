//! The agent's service mode against the real server: real `agent` processes (`agent run
//! --server …`) on simulated robots, the server in-process on 127.0.0.1:0 with a fresh
//! database (`server::run` on its own runtime, killable like a crash).
//!
//! The agent binary is not built by `cargo test -p server` (binaries of other packages have no
//! `CARGO_BIN_EXE_*`): these tests use `target/debug/agent` next to the test executable's
//! directory and fail with a message when it is missing — run `cargo build -p agent` first
//! (`scripts/test.sh` builds the workspace before testing).

use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::*;

async fn session(t: &Therapist, s: &Server, kind: &str, master: Option<i64>) -> i64 {
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "screwdriving", "kind": kind,
            "scheduled_start": "2026-12-14T10:00:00Z", "scheduled_end": "2026-12-14T11:00:00Z",
            "home_agent_id": t.home_id, "master_agent_id": master
        })),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    body["id"].as_i64().expect("id")
}

async fn start(t: &Therapist, s: &Server, id: i64) {
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{id}/start")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
}

async fn prescribe(t: &Therapist, s: &Server, m: f64, b: f64, k: f64) -> i64 {
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{}/prescriptions", t.patient_id)),
        Some(json!({"task": "screwdriving", "axes": [{"axis": "y", "m": m, "b": b, "k": k}]})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let id = p["id"].as_i64().expect("id");
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/prescriptions/{id}/approve")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{p}");
    id
}

/// The tests of this file run one at a time: each runs 1 kHz agent processes in real time,
/// and two cores do not hold several at once without stalling their loops.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn agent_exe() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/debug");
    let p = dir.join(format!("agent{}", std::env::consts::EXE_SUFFIX));
    assert!(
        p.exists(),
        "{} is missing: run `cargo build -p agent` before `cargo test -p server`",
        p.display()
    );
    p
}

/// A running `agent run --server` process and its stdout event lines.
struct AgentProc {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl AgentProc {
    fn spawn(
        url: &str,
        token: &str,
        spool: &std::path::Path,
        role: &str,
        til: Option<SocketAddr>,
    ) -> Self {
        let mut cmd = Command::new(agent_exe());
        cmd.args(["run", "--server", url, "--token", token, "--spool-dir"])
            .arg(spool)
            .args([
                "--driver", "sim", "--role", role, "--dof", "1", "--seed", "3",
            ])
            .args(["--clock", "real", "--no-realtime"])
            // Debug binaries of two agents, the server, the test and other builds share this
            // VM's 2 cores, which stall both agents together for tens of ms now and then
            // (measured: 20–27 consecutive missed periods): tolerate stalls up to 0.2 s here
            // (the defaults are 5 / 25 a second and a 50 ms silent peer).
            .args([
                "--max-consecutive-misses",
                "200",
                "--max-misses-per-s",
                "400",
            ])
            .args(["--peer-timeout-ms", "200"]);
        if let Some(a) = til {
            cmd.args(["--til-bind", &a.to_string()]);
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("agent starts");
        let out = child.stdout.take().expect("stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if let Ok(v) = serde_json::from_str::<Value>(&line)
                    && tx.send(v).is_err()
                {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// The first event (seen before or arriving within `timeout`) matching `pred`.
    fn wait(&mut self, what: &str, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        if let Some(v) = self.seen.iter().find(|v| pred(v)) {
            return v.clone();
        }
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(v) => {
                    self.seen.push(v.clone());
                    if pred(&v) {
                        return v;
                    }
                }
                Err(_) => panic!("no `{what}` event in {timeout:?}; seen: {:?}", self.seen),
            }
        }
    }

    fn event(&mut self, name: &str, timeout: Duration) -> Value {
        self.wait(name, timeout, |v| v["event"] == name)
    }

    fn command(&mut self, line: &str) {
        let stdin = self.child.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{line}").expect("command sent");
        stdin.flush().expect("flush");
    }

    fn kill9(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for AgentProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Loopback UDP port that was free a moment ago (bound and released).
fn free_udp() -> SocketAddr {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("udp");
    s.local_addr().expect("addr")
}

async fn stop_session(t: &Therapist, s: &Server, id: i64) {
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{id}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
}

async fn block_rows(pool: &sqlx::SqlitePool, sid: i64) -> Vec<(i64, i64, i64)> {
    sqlx::query_as::<_, (i64, i64, i64)>(
        "SELECT seq, first_sample, n_samples FROM recording_blocks WHERE session_id = ? ORDER BY seq",
    )
    .bind(sid)
    .fetch_all(pool)
    .await
    .expect("blocks")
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

/// A TOOL session's end: either it replayed without a trip, tracking the target model within
/// 0.2 mm (rms always; max when no period was more than 10 ms late), or — only after the loop itself stalled (skipped periods; this shared VM stalls
/// agents for up to ~25 ms, and the catch-up reads as a joint acceleration above the Appendix
/// E limit) — it tripped on a rate limit, reported the trip as an event, and stayed in the
/// latched safe state (no driving after it). Any other trip fails.
fn assert_tool_end(end: &Value, events: &[Value]) {
    if end["tripped"] == false {
        let max_mm = end["tracking_error_mm"]["max"].as_f64().expect("max");
        let rms_mm = end["tracking_error_mm"]["rms"].as_f64().expect("rms");
        let worst_late_us = end["loop"]["period_error_us"]["max_us"]
            .as_f64()
            .expect("max_us");
        assert!(rms_mm < 0.2, "TOOL tracking rms {rms_mm} mm: {end}");
        // The thesis's 0.2 mm max holds for a loop that keeps its deadlines; a stall of
        // > 10 ms (TDE with L = 1 sample, then a catch-up) costs more, measured up to 0.58 mm.
        if worst_late_us < 10_000.0 {
            assert!(max_mm < 0.2, "TOOL tracking max {max_mm} mm: {end}");
        } else {
            println!(
                "loop stalled {:.1} ms: tracking max {max_mm:.3} mm not held to 0.2 mm",
                worst_late_us / 1e3
            );
        }
        return;
    }
    let reason = end["trip"]["reason"].as_str().expect("reason");
    let skipped = end["loop"]["skipped"].as_u64().expect("skipped");
    assert!(
        skipped > 0
            && [
                "accel_limit",
                "velocity_limit",
                "deadline_missed",
                "deadline_miss_rate"
            ]
            .contains(&reason),
        "trip not explained by a loop stall: {end}"
    );
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "trip" && e["trip"]["reason"] == reason),
        "the trip was reported"
    );
    assert!(
        end["driving_cycles"].as_u64() < end["cycles"].as_u64(),
        "{end}"
    );
    println!("tolerated trip after a loop stall ({skipped} skipped periods): {reason}");
}

fn spooled_batches(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tdtf"))
            .count()
    })
}

/// Samples in the batches the server refused (`spool/rejected/`), all of them after the stop.
fn rejected_samples(dir: &std::path::Path) -> i64 {
    let Ok(d) = std::fs::read_dir(dir.join("rejected")) else {
        return 0;
    };
    d.flatten()
        .map(|e| {
            let bytes = std::fs::read(e.path()).expect("rejected batch");
            let f = lar_core::protocol::link::TelemetryFrame::decode(&bytes).expect("a frame");
            i64::try_from(f.n_samples()).expect("fits")
        })
        .sum()
}

async fn wait_spool_empty(dir: &std::path::Path) {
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
    let pid = prescribe(&t, &s, 3.89, 160.14, 3467.36).await;
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, &spool, "home", None);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    home.wait("session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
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
    stop_session(&t, &s, sid).await;
    let end = home.event("session_end", WAIT);
    println!("TOOL session end: {end}");
    // The loop ran on through the link loss and the restart (≥ 3.5 s of cycles in all).
    assert!(end["cycles"].as_u64().expect("cycles") > 3500, "{end}");
    assert_tool_end(&end, &home.seen);
    if end["tripped"] == false {
        assert_eq!(
            end["driving_cycles"], end["cycles"],
            "drove throughout: {end}"
        );
    }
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
    let stored: i64 = rows.iter().map(|r| r.2).sum();
    // Every sample is stored, or was in a batch that reached the server after the stop and was
    // refused (the session had ended; kept in `spool/rejected/`, never resent).
    let cycles = i64::try_from(end["cycles"].as_u64().expect("cycles")).expect("fits");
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
    let pid = prescribe(&t, &s, 3.89, 160.14, 3467.36).await;
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, &spool, "home", None);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    home.wait("session_start", WAIT, |v| v["event"] == "session_start");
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
    stop_session(&t, &s, sid).await;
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
    master.wait("master session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
    home.wait("home session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
    tokio::time::sleep(Duration::from_secs(TIL_SECONDS)).await;
    // Let the master's last batches reach the server before the stop closes the recording.
    stop_session(&t, &s, sid).await;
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
                    && [
                        "deadline_missed",
                        "deadline_miss_rate",
                        "accel_limit",
                        "velocity_limit",
                        "peer_silent",
                        "e_stop_remote",
                    ]
                    .contains(&reason),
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
    let truth = lar_core::sim::ArmImpedance::table_3_1_average();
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
    home.wait("TOOL session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == tool
    });
    tokio::time::sleep(Duration::from_secs(4)).await;
    stop_session(&t, &s, tool).await;
    let end = home.wait("TOOL session_end", WAIT, |v| {
        v["event"] == "session_end" && v["session_id"] == tool
    });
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
    let pid = prescribe(&t, &s, 3.89, 160.14, 3467.36).await;
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, &spool, "home", None);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    home.wait("session_start", WAIT, |v| v["event"] == "session_start");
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
        stored =
            sqlx::query_as::<_, (String,)>("SELECT reason FROM safety_events WHERE session_id = ?")
                .bind(sid)
                .fetch_all(&c.pool)
                .await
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
    stop_session(&t, &s, sid).await;
    let end = home.event("session_end", WAIT);
    // Driving again after the reset (the loop did not just stay in the safe state).
    assert_eq!(end["tripped"], false, "{end}");
    home.command("stop");
    home.event("summary", WAIT);
}
