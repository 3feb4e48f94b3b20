//! `GET /sessions/{id}/validation` on a TOOL recording made by the real agent path: an approved
//! prescription dispatched to a real `agent run --server` home process (simulated robot), a
//! TOOL session started and stopped through the REST API, the telemetry uploaded over the
//! agent link. The server's target-model series must track the slave within the agent's own
//! 0.2 mm, reproduce the agent's own target channel, and have consistent lengths.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;
use server::recording::Block;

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

struct AgentProc {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl AgentProc {
    fn spawn_home(url: &str, token: &str, spool: &std::path::Path) -> Self {
        let mut child = Command::new(agent_exe())
            .args(["run", "--server", url, "--token", token, "--spool-dir"])
            .arg(spool)
            .args([
                "--driver", "sim", "--role", "home", "--dof", "1", "--seed", "3",
            ])
            .args(["--clock", "real", "--no-realtime"])
            // Shared 2-core VM: tolerate loop stalls (as in agent_processes.rs).
            .args([
                "--max-consecutive-misses",
                "200",
                "--max-misses-per-s",
                "400",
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

impl Drop for AgentProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn session(t: &Therapist, s: &Server, kind: &str) -> i64 {
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "screwdriving", "kind": kind,
            "scheduled_start": "2026-12-14T10:00:00Z", "scheduled_end": "2026-12-14T11:00:00Z",
            "home_agent_id": t.home_id
        })),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    body["id"].as_i64().expect("id")
}

async fn post(t: &Therapist, s: &Server, path: &str, body: Option<Value>) -> Value {
    let (st, v) = call(&t.client, Method::POST, &s.url(path), body).await;
    assert_eq!(st, StatusCode::OK, "{path}: {v}");
    v
}

async fn validation(t: &Therapist, s: &Server, sid: i64, query: &str) -> (StatusCode, Value) {
    call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/validation{query}")),
        None,
    )
    .await
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// The stored channel `name` at full rate, by sample index.
async fn stored_channel(
    pool: &sqlx::SqlitePool,
    sid: i64,
    name: &str,
) -> std::collections::BTreeMap<u64, f64> {
    let channels: String =
        sqlx::query_scalar("SELECT channels FROM recordings WHERE session_id = ?")
            .bind(sid)
            .fetch_one(pool)
            .await
            .expect("recording");
    let channels: Vec<String> = serde_json::from_str(&channels).expect("json");
    let k = channels.iter().position(|c| c == name).expect(name);
    let rows: Vec<Vec<u8>> =
        sqlx::query_scalar("SELECT data FROM recording_blocks WHERE session_id = ? ORDER BY seq")
            .bind(sid)
            .fetch_all(pool)
            .await
            .expect("blocks");
    let mut out = std::collections::BTreeMap::new();
    for data in rows {
        let b = Block::decode(&data).expect("block");
        for (i, x) in b.columns[k].iter().enumerate() {
            out.insert(b.first_sample + i as u64, *x);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tool_validation_series_tracks_the_target_model_like_the_agent() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "validation@clinic.test").await;

    // Not a TOOL session, or never run: 409.
    let til = session(&t, &s, "TIL").await;
    let (st, v) = validation(&t, &s, til, "").await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");

    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{}/prescriptions", t.patient_id)),
        Some(json!({"task": "screwdriving",
            "axes": [{"axis": "y", "m": 3.89, "b": 160.14, "k": 3467.36}]})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let pid = p["id"].as_i64().expect("id");
    post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{pid}/approve"),
        None,
    )
    .await;
    let sid = session(&t, &s, "TOOL").await;
    let (st, v) = validation(&t, &s, sid, "").await;
    assert_eq!(st, StatusCode::CONFLICT, "never run: {v}");
    for bad in ["?max_points=1", "?max_points=100001"] {
        let (st, v) = validation(&t, &s, sid, bad).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {v}");
        assert_eq!(v["error"]["field"], "max_points");
    }

    let mut home = AgentProc::spawn_home(&s.ws_url(), &t.home_token, &c.spool_dir.join("home"));
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    post(&t, &s, &format!("/api/v1/sessions/{sid}/start"), None).await;
    home.wait("session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
    tokio::time::sleep(Duration::from_secs(4)).await;
    post(
        &t,
        &s,
        &format!("/api/v1/sessions/{sid}/stop"),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    let end = home.wait("session_end", WAIT, |v| v["event"] == "session_end");
    println!("TOOL session end: {end}");
    home.command("stop");
    let summary = home.wait("summary", WAIT, |v| v["event"] == "summary");
    assert_eq!(summary["spooled_batches"], 0, "{summary}");
    // After a trip the agent holds the robot and its model pauses (the loop may go on until
    // its watchdog ends it, after a VM stall): compare only the samples it drove, from cycle 0
    // (TOOL drives at once) to the first trip. This shared VM stalls now and then.
    let cutoff_index = if end["tripped"] == true {
        end["driving_cycles"].as_u64().expect("driving cycles")
    } else {
        u64::MAX
    };
    let max_points = 500;
    let (st, v) = validation(&t, &s, sid, &format!("?max_points={max_points}")).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["session_id"], json!(sid));
    assert_eq!(v["dof"], 1);
    assert_eq!(v["prescription_id"], json!(pid));
    assert_eq!(
        v["impedance"],
        json!([{"axis": "y", "m": 3.89, "b": 160.14, "k": 3467.36}])
    );
    let t_s = f64s(&v["t_s"]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 1);
    let y = &axes[0];
    assert_eq!(y["axis"], "y");
    let actual = f64s(&y["actual_m"]);
    let model = f64s(&y["model_m"]);
    assert_eq!(actual.len(), t_s.len());
    assert_eq!(model.len(), t_s.len());
    assert!(
        t_s.len() <= max_points && t_s.len() > max_points / 2,
        "{} points",
        t_s.len()
    );
    let target = stored_channel(&c.pool, sid, "target_y_m").await;
    let position = stored_channel(&c.pool, sid, "y_m").await;
    let n_stored = target.len();
    assert!(n_stored > 1000, "{n_stored} samples stored");
    // The decimated series are the stored samples at their indices.
    let stride = ((t_s[1] - t_s[0]) * 1000.0).round();
    assert!(
        (t_s.len() as f64 - n_stored as f64 / stride).abs() <= 1.0,
        "{} points, stride {stride}, {n_stored} samples",
        t_s.len()
    );
    let mut worst_model_vs_agent = 0.0_f64;
    let mut worst_driven_error_m = 0.0_f64;
    for (k, t) in t_s.iter().enumerate() {
        let index = (t * 1000.0).round() as u64;
        let stored = position[&index];
        assert!(
            (actual[k] - stored).abs() <= 1e-12 * stored.abs().max(1e-3),
            "actual at {index}: {} vs stored {stored}",
            actual[k]
        );
        if index + 1 < cutoff_index {
            worst_model_vs_agent = worst_model_vs_agent.max((model[k] - target[&index]).abs());
            if index >= 500 {
                // After the handover ramp, as the agent's own figure.
                worst_driven_error_m = worst_driven_error_m.max((actual[k] - model[k]).abs());
            }
        }
    }
    let rms_mm = y["error_m"]["rms"].as_f64().expect("rms") * 1e3;
    let max_mm = y["error_m"]["max"].as_f64().expect("max") * 1e3;
    let agent_max_mm = end["tracking_error_mm"]["max"].as_f64().expect("agent max");
    let agent_rms_mm = end["tracking_error_mm"]["rms"].as_f64().expect("agent rms");
    println!(
        "validation: {} points of {n_stored} samples; error rms {rms_mm:.4} mm, max {max_mm:.4} \
         mm (agent: rms {agent_rms_mm:.4}, max {agent_max_mm:.4}); |model − agent target| ≤ \
         {:.3e} m; driven part: |actual − model| ≤ {:.4} mm",
        t_s.len(),
        worst_model_vs_agent,
        worst_driven_error_m * 1e3
    );
    // The server's model is the agent's: same filter, same model, same samples.
    assert!(
        worst_model_vs_agent < 1e-9,
        "server model differs from the agent's target by {worst_model_vs_agent} m"
    );
    assert!(
        worst_driven_error_m * 1e3 <= 0.2,
        "while driven: |actual − model| up to {} mm",
        worst_driven_error_m * 1e3
    );
    if cutoff_index == u64::MAX {
        assert!(rms_mm <= 0.2, "rms {rms_mm} mm");
        assert!(max_mm <= 0.2, "max {max_mm} mm");
        // The server sees the stored samples (a batch reaching it after the stop is refused),
        // a subset of what the agent's figure covers.
        assert!(
            max_mm <= agent_max_mm + 0.005,
            "server max {max_mm} mm vs agent {agent_max_mm} mm"
        );
    } else {
        println!(
            "tripped after {cutoff_index} driven cycles (VM stall): the full-recording figures \
             include the held robot and are not compared"
        );
    }
}
