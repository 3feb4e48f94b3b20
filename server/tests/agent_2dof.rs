//! 2-DOF service mode end to end: a real `agent run --server … --dof 2` process (home, sim
//! driver: the (4.65) slave with stiction and the simulated peg-in-hole patient) against the
//! real server in-process, an approved 2-DOF peg-in-hole prescription, a TOOL session with
//! telemetry on both axes, and the recording exported as CSV with both axes.
//!
//! Like `agent_processes.rs`, this needs `target/debug/agent` (`cargo build -p agent` first).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::*;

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

/// A running 2-DOF home agent in service mode and its stdout event lines.
struct HomeAgent {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl HomeAgent {
    fn spawn(url: &str, token: &str, spool: &std::path::Path) -> Self {
        let mut child = Command::new(agent_exe())
            .args(["run", "--server", url, "--token", token, "--spool-dir"])
            .arg(spool)
            .args([
                "--driver", "sim", "--role", "home", "--dof", "2", "--seed", "3",
            ])
            .args(["--clock", "real", "--no-realtime"])
            // This test is about the 2-DOF data path, not timing: on the shared 2-core VM (load
            // 10+ while others build) a debug loop misses most periods, so the deadline
            // watchdog only catches a loop that stopped (1 s) here. The plant follows the real
            // clock whatever the loop does.
            .args([
                "--max-consecutive-misses",
                "1000",
                "--max-misses-per-s",
                "100000",
            ])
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

    fn command(&mut self, line: &str) {
        let stdin = self.child.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{line}").expect("command sent");
        stdin.flush().expect("flush");
    }
}

impl Drop for HomeAgent {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Samples in the batches the server refused after the stop (`spool/rejected/`).
fn rejected_samples(dir: &std::path::Path) -> u64 {
    let Ok(d) = std::fs::read_dir(dir.join("rejected")) else {
        return 0;
    };
    d.flatten()
        .map(|e| {
            let bytes = std::fs::read(e.path()).expect("rejected batch");
            let f = lar_core::protocol::link::TelemetryFrame::decode(&bytes).expect("a frame");
            u64::try_from(f.n_samples()).expect("fits")
        })
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_dof_peg_in_hole_tool_session_uploads_and_exports_both_axes() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "peg@clinic.test").await;
    // The NOTES.md 2-DOF reduction (`lar desired-impedance` on examples/desired_impedance_2dof.json).
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{}/prescriptions", t.patient_id)),
        Some(json!({"task": "peg_in_hole", "axes": [
            {"axis": "x", "m": 10.349, "b": 225.8, "k": 3419.48},
            {"axis": "y", "m": 2.9836, "b": 49.054, "k": 386.09}
        ]})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let pid = p["id"].as_i64().expect("id");
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/prescriptions/{pid}/approve")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{p}");

    let spool = c.spool_dir.join("home2");
    let mut home = HomeAgent::spawn(&s.ws_url(), &t.home_token, &spool);
    let ready = home.wait("ready", WAIT, |v| v["event"] == "ready");
    assert_eq!(ready["dof"], 2, "{ready}");
    let channels: Vec<&str> = ready["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for ch in ["target_x_m", "target_y_m"] {
        assert!(channels.contains(&ch), "{ch} in {channels:?}");
    }
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });

    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "peg_in_hole", "kind": "TOOL",
            "scheduled_start": "2026-12-14T10:00:00Z", "scheduled_end": "2026-12-14T11:00:00Z",
            "home_agent_id": t.home_id, "master_agent_id": null
        })),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let sid = body["id"].as_i64().expect("id");
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let started = home.wait("session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
    assert_eq!(started["mode"], "tool", "{started}");
    // Y wiggles from ~2 s, the X insertion push by ~5 s (PushSchedule::peg_in_hole).
    tokio::time::sleep(Duration::from_secs(8)).await;
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let end = home.wait("session_end", WAIT, |v| v["event"] == "session_end");
    println!("2-DOF TOOL session end: {end}");
    let cycles = end["cycles"].as_u64().expect("cycles");
    assert!(cycles > 1000, "{end}");
    if end["tripped"] == false {
        let rms = end["tracking_error_mm"]["rms"].as_f64().expect("rms");
        let max = end["tracking_error_mm"]["max"].as_f64().expect("max");
        assert!(rms < 0.2, "rms {rms} mm: {end}");
        if end["loop"]["period_error_us"]["max_us"].as_f64() < Some(10_000.0) {
            assert!(max < 0.5, "max {max} mm: {end}");
        }
    } else {
        // Only a loop stall (this VM preempts for tens of ms) may explain a trip.
        let reason = end["trip"]["reason"].as_str().expect("reason");
        assert!(
            end["loop"]["skipped"].as_u64() > Some(0)
                && [
                    "accel_limit",
                    "velocity_limit",
                    "deadline_missed",
                    "deadline_miss_rate"
                ]
                .contains(&reason),
            "{end}"
        );
    }
    home.command("stop");
    let summary = home.wait("summary", WAIT, |v| v["event"] == "summary");
    assert_eq!(summary["spooled_batches"], 0, "{summary}");

    // The recording: both axes, every sample of the session.
    let resp = t
        .client
        .get(s.url(&format!("/api/v1/sessions/{sid}/recording?format=csv")))
        .send()
        .await
        .expect("export");
    assert_eq!(resp.status(), StatusCode::OK);
    let text = resp.text().await.expect("csv");
    assert!(
        text.starts_with("t,x,y,fx,fy\n"),
        "{}",
        &text[..text.len().min(80)]
    );
    let rec = lar_core::cases::identify::parse_session_csv(&text).expect("parses");
    let names: Vec<&str> = rec.axes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["x", "y"]);
    // Every sample of the session is stored, or was in a batch that reached the server after
    // the stop and was refused (kept in `spool/rejected/`).
    let n = rec.axes[0].position_m.len();
    assert_eq!(n as u64 + rejected_samples(&spool), cycles, "{n} samples");
    let peak = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let mut moved = 0;
    for a in &rec.axes {
        let (p, f) = (peak(&a.position_m), peak(&a.force_n));
        println!(
            "axis {}: {n} samples, |p| ≤ {:.3} mm, |f| ≤ {f:.2} N",
            a.name,
            p * 1e3
        );
        // Pushed on both axes (Y wiggles 1.5–4 N, X push 3–10 N) and, while driving, yielding
        // by millimetres (a tripped robot is braked: it holds against the push).
        assert!(f > 1.0, "axis {} force {f} N", a.name);
        if p > 1e-3 {
            moved += 1;
        }
    }
    // A trip (explained above by a loop stall) brakes the robot, possibly before the pushes.
    assert!(
        moved == 2 || end["tripped"] == true,
        "{moved} axes moved by > 1 mm: {end}"
    );
}
