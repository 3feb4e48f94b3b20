//! A running TIL session streams its forces to the live view: real `agent run --server`
//! processes (master and home, simulated robots, direct UDP link) against the real server; a
//! dashboard connected to `/api/v1/live/ws` receives decimated telemetry frames (≤ 100 Hz) of
//! that session with the hand forces and positions of both sides, and a dashboard that
//! connects while the session runs gets it in its initial snapshot.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace).

use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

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

/// A running `agent run --server` process and its stdout event lines.
struct AgentProc {
    child: Child,
    lines: mpsc::Receiver<Value>,
    seen: Vec<Value>,
}

impl AgentProc {
    fn spawn(url: &str, token: &str, spool: &std::path::Path, role: &str, til: SocketAddr) -> Self {
        let mut child = Command::new(agent_exe())
            .args(["run", "--server", url, "--token", token, "--spool-dir"])
            .arg(spool)
            .args([
                "--driver", "sim", "--role", role, "--dof", "1", "--seed", "5",
            ])
            .args(["--clock", "real", "--no-realtime"])
            // Shared 2-core VM: tolerate loop stalls (as in agent_processes.rs).
            .args([
                "--max-consecutive-misses",
                "200",
                "--max-misses-per-s",
                "400",
                "--peer-timeout-ms",
                "200",
            ])
            .args(["--til-bind", &til.to_string()])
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

    fn stop(&mut self) {
        if let Some(stdin) = self.child.stdin.as_mut() {
            let _ = writeln!(stdin, "stop");
            let _ = stdin.flush();
        }
    }
}

impl Drop for AgentProc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_udp() -> SocketAddr {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("udp");
    s.local_addr().expect("addr")
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn live(s: &Server, cookie: &str) -> Ws {
    let mut req = format!("ws://{}/api/v1/live/ws", s.addr)
        .into_client_request()
        .expect("request");
    req.headers_mut()
        .insert("cookie", cookie.parse().expect("cookie"));
    let (ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("live connects");
    ws
}

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let msg = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("live message in time")
            .expect("open")
            .expect("ok");
        if let Message::Text(t) = msg {
            return serde_json::from_str(&t).expect("json");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_til_session_streams_both_sides_forces_to_the_live_view() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "til-live@clinic.test").await;
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let mut board = live(&s, &t.cookie).await;
    assert_eq!(next_json(&mut board).await["type"], "hello");
    let snap = next_json(&mut board).await;
    assert_eq!(snap["type"], "snapshot");
    assert_eq!(snap["sessions"], json!([]));

    let mut home = AgentProc::spawn(
        &s.ws_url(),
        &t.home_token,
        &c.spool_dir.join("home"),
        "home",
        free_udp(),
    );
    let mut master = AgentProc::spawn(
        &s.ws_url(),
        &master_token,
        &c.spool_dir.join("master"),
        "master",
        free_udp(),
    );
    home.wait("home link", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    master.wait("master link", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": t.patient_id, "task": "screwdriving", "kind": "TIL",
            "scheduled_start": "2026-12-14T10:00:00Z", "scheduled_end": "2026-12-14T11:00:00Z",
            "home_agent_id": t.home_id, "master_agent_id": master_id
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
    master.wait("master session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });
    home.wait("home session_start", WAIT, |v| {
        v["event"] == "session_start" && v["session_id"] == sid
    });

    // Telemetry frames of the session: ≤ 100 Hz, the force and position channels of both
    // sides, consecutive decimated sample indices.
    let mut samples = 0usize;
    let mut frames = 0usize;
    let mut channels = Vec::new();
    let mut next_first: Option<u64> = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while samples < 300 {
        assert!(
            Instant::now() < deadline,
            "only {samples} live samples of TIL session {sid} in 30 s"
        );
        let v = next_json(&mut board).await;
        if v["type"] != "telemetry" {
            continue;
        }
        assert_eq!(v["session_id"], json!(sid), "{v}");
        let rate = v["rate_hz"].as_f64().expect("rate");
        assert!(rate <= 100.0, "{rate} Hz");
        let decimation = v["decimation"].as_u64().expect("decimation");
        assert_eq!(decimation, 10, "1 kHz → 100 Hz");
        let first = v["first_sample"].as_u64().expect("first");
        assert_eq!(first % decimation, 0);
        channels = v["channels"]
            .as_array()
            .expect("channels")
            .iter()
            .map(|c| c.as_str().expect("name").to_owned())
            .collect();
        let columns = v["columns"].as_array().expect("columns");
        assert_eq!(columns.len(), channels.len());
        let n = columns[0].as_array().expect("column").len();
        assert!(
            columns
                .iter()
                .all(|c| c.as_array().map(Vec::len) == Some(n))
        );
        if let Some(expected) = next_first {
            // Frames follow each other (batches of 100 samples → 10 decimated samples).
            assert!(first >= expected, "{first} after {expected}");
        }
        next_first = Some(first + decimation * n as u64);
        // Forces are finite numbers (the therapist's hand and the patient's).
        for name in ["fy_n", "slave_fy_n"] {
            let k = channels.iter().position(|c| c == name).expect(name);
            assert!(
                columns[k]
                    .as_array()
                    .expect("col")
                    .iter()
                    .all(|x| x.as_f64().is_some_and(f64::is_finite)),
                "{name}: {v}"
            );
        }
        samples += n;
        frames += 1;
    }
    println!("live TIL: {frames} frames, {samples} samples, channels {channels:?}");
    for name in ["t_s", "y_m", "fy_n", "slave_y_m", "slave_fy_n"] {
        assert!(channels.iter().any(|c| c == name), "{name} in {channels:?}");
    }

    // A dashboard opened now sees the running session, both agents online, in its snapshot.
    let mut late = live(&s, &t.cookie).await;
    assert_eq!(next_json(&mut late).await["type"], "hello");
    let snap = next_json(&mut late).await;
    assert_eq!(snap["type"], "snapshot", "{snap}");
    let sessions = snap["sessions"].as_array().expect("sessions");
    assert_eq!(sessions.len(), 1, "{snap}");
    assert_eq!(sessions[0]["session_id"], json!(sid));
    assert_eq!(sessions[0]["state"], "running");
    assert_eq!(sessions[0]["kind"], "TIL");
    let agents = snap["agents"].as_array().expect("agents");
    for id in [t.home_id, master_id] {
        let a = agents
            .iter()
            .find(|a| a["agent_id"] == json!(id))
            .unwrap_or_else(|| panic!("agent {id} in {snap}"));
        assert_eq!(a["online"], true, "{a}");
        assert_eq!(a["state"], "running", "{a}");
        assert_eq!(a["state_session_id"], json!(sid), "{a}");
    }

    let (st, body) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
    master.wait("master session_end", WAIT, |v| v["event"] == "session_end");
    home.wait("home session_end", WAIT, |v| v["event"] == "session_end");
    master.stop();
    home.stop();
    master.wait("master summary", WAIT, |v| v["event"] == "summary");
    home.wait("home summary", WAIT, |v| v["event"] == "summary");
}
