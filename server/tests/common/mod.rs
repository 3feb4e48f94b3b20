//! The harness shared by the server's end-to-end tests of the agent link: the real server on
//! 127.0.0.1 (`server::run` on its own tokio runtime and thread, so a test can kill it and start
//! another on the same database and port), a signed-in therapist with a patient and a
//! registered home agent, and a JSON request helper.
#![allow(dead_code)] // each test crate uses a different subset

use std::net::SocketAddr;
use std::time::Duration;

use reqwest::{Client, Method, StatusCode};
use serde_json::{Value, json};
use server::agents::LinkSettings;
use server::auth::password::HashParams;
use server::live::LiveSettings;
use server::{AppState, Settings};

pub const PASSWORD: &str = "correct horse battery";
pub const WAIT: Duration = Duration::from_secs(20);

pub fn settings() -> Settings {
    Settings {
        password_hashing: HashParams::insecure_fast_for_tests(),
        cookie_secure: false,
        ..Settings::production()
    }
}

pub fn link_settings() -> LinkSettings {
    LinkSettings {
        heartbeat_interval: Duration::from_millis(200),
        missed_heartbeats: 3,
        ..LinkSettings::default()
    }
}

/// A server on its own runtime; [`Server::kill`] drops that runtime (every task, connection
/// and uncommitted transaction with it), as a crash would.
pub struct Server {
    pub addr: SocketAddr,
    pub kill: Option<std::sync::mpsc::Sender<()>>,
    pub thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    pub fn start(db_url: &str, addr: Option<SocketAddr>, live: LiveSettings) -> Self {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (kill_tx, kill_rx) = std::sync::mpsc::channel::<()>();
        let url = db_url.to_owned();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .expect("server runtime");
            rt.block_on(async {
                let pool = server::db::connect(&url).await.expect("database opens");
                let bind = addr.unwrap_or_else(|| "127.0.0.1:0".parse().expect("addr"));
                let mut listener = None;
                for _ in 0..100 {
                    match tokio::net::TcpListener::bind(bind).await {
                        Ok(l) => {
                            listener = Some(l);
                            break;
                        }
                        Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
                    }
                }
                let listener = listener.expect("bind");
                ready_tx
                    .send(listener.local_addr().expect("addr"))
                    .expect("ready");
                let state = AppState::with_link(pool, settings(), link_settings(), live);
                tokio::spawn(async move {
                    let _ = server::run(listener, state, std::future::pending()).await;
                });
            });
            let _ = kill_rx.recv();
            rt.shutdown_background();
        });
        let addr = ready_rx.recv().expect("server started");
        Self {
            addr,
            kill: Some(kill_tx),
            thread: Some(thread),
        }
    }

    pub fn kill(mut self) {
        self.stop();
    }

    pub fn stop(&mut self) {
        if let Some(k) = self.kill.take() {
            let _ = k.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    pub fn ws_url(&self) -> String {
        format!("ws://{}/api/v1/agents/ws", self.addr)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

pub struct Clinic {
    pub _dir: tempfile::TempDir,
    pub db_url: String,
    /// The test's own pool on the same file (for assertions).
    pub pool: sqlx::SqlitePool,
    pub spool_dir: std::path::PathBuf,
}

pub async fn clinic() -> Clinic {
    let dir = tempfile::tempdir().expect("temp dir");
    let db_url = format!("sqlite://{}/data/tandem.db", dir.path().display());
    let pool = server::db::connect(&db_url).await.expect("db");
    let spool_dir = dir.path().join("spool");
    Clinic {
        _dir: dir,
        db_url,
        pool,
        spool_dir,
    }
}

pub async fn call(
    client: &Client,
    method: Method,
    url: &str,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let mut req = client.request(method, url);
    if let Some(b) = body {
        req = req.json(&b);
    }
    let resp = req.send().await.expect("request");
    let status = resp.status();
    let text = resp.text().await.expect("body");
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// A signed-in therapist with one patient and its home agent.
pub struct Therapist {
    pub client: Client,
    pub cookie: String,
    pub patient_id: i64,
    pub home_id: i64,
    pub home_token: String,
}

pub async fn therapist(c: &Clinic, s: &Server, email: &str) -> Therapist {
    server::auth::create_therapist(
        &c.pool,
        email,
        "T",
        PASSWORD.to_owned(),
        HashParams::insecure_fast_for_tests(),
    )
    .await
    .expect("therapist");
    let client = Client::builder()
        .cookie_store(true)
        .build()
        .expect("client");
    let resp = client
        .post(s.url("/api/v1/auth/login"))
        .json(&json!({"email": email, "password": PASSWORD}))
        .send()
        .await
        .expect("login");
    assert_eq!(resp.status(), StatusCode::OK);
    let cookie = resp
        .headers()
        .get("set-cookie")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .expect("cookie")
        .to_owned();
    let (st, p) = call(
        &client,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name":"P","date_of_birth":"1950-01-01","notes":""})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let patient_id = p["id"].as_i64().expect("id");
    let (home_id, home_token) = register(&client, s, "home", Some(patient_id)).await;
    Therapist {
        client,
        cookie,
        patient_id,
        home_id,
        home_token,
    }
}

pub async fn register(
    client: &Client,
    s: &Server,
    role: &str,
    patient: Option<i64>,
) -> (i64, String) {
    let (st, a) = call(
        client,
        Method::POST,
        &s.url("/api/v1/agents"),
        Some(json!({"name": role, "role": role, "patient_id": patient})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{a}");
    (
        a["agent"]["id"].as_i64().expect("id"),
        a["token"].as_str().expect("token").to_owned(),
    )
}

impl Server {
    /// A handle on a server this harness did not start in-process (a `server serve` child, see
    /// [`procs::ServerProc`]): its URLs only; dropping it stops nothing.
    pub fn at(addr: SocketAddr) -> Self {
        Self {
            addr,
            kill: None,
            thread: None,
        }
    }
}

/// Real processes: `server serve` children (killable with SIGKILL, restartable on the same
/// database and port) and `agent run --server …` children with their stdout event lines, plus
/// the REST and database helpers the process-level fault tests share.
pub mod procs {
    use std::collections::BTreeSet;
    use std::io::{BufRead, BufReader, Write};
    use std::net::SocketAddr;
    use std::path::{Path, PathBuf};
    use std::process::{Child, Command, Stdio};
    use std::sync::mpsc;
    use std::time::{Duration, Instant};

    use reqwest::{Method, StatusCode};
    use serde_json::{Value, json};

    use super::{Server, call};

    /// The workspace's `agent` binary next to the test executable's directory
    /// (`target/debug/agent`): `cargo test -p server` does not build other packages' binaries.
    pub fn agent_exe() -> PathBuf {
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

    /// A loopback TCP port that was free a moment ago (bound and released).
    pub fn free_tcp() -> SocketAddr {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("tcp");
        l.local_addr().expect("addr")
    }

    /// A loopback UDP port that was free a moment ago (bound and released).
    pub fn free_udp() -> SocketAddr {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("udp");
        s.local_addr().expect("addr")
    }

    /// A `server serve` child process on a fixed address, its log (stderr) in a file.
    pub struct ServerProc {
        pub child: Child,
        pub addr: SocketAddr,
        pub log: PathBuf,
    }

    impl ServerProc {
        /// Start `server serve` on `addr` and `db_url` and wait until `/healthz` answers. A
        /// start that fails (the port not yet released by a killed predecessor) is retried.
        pub async fn start(db_url: &str, addr: SocketAddr, log: &Path) -> Self {
            let client = reqwest::Client::new();
            let end = Instant::now() + Duration::from_secs(60);
            loop {
                let file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(log)
                    .expect("server log");
                let mut child = Command::new(env!("CARGO_BIN_EXE_server"))
                    .args(["serve", "--bind", &addr.to_string(), "--database", db_url])
                    .args(["--cookie-secure", "false", "--no-web"])
                    .env("RUST_LOG", "info")
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .stderr(file)
                    .spawn()
                    .expect("server starts");
                loop {
                    if let Ok(Some(status)) = child.try_wait() {
                        assert!(
                            Instant::now() < end,
                            "server exited ({status}) and kept failing; log {}",
                            log.display()
                        );
                        tokio::time::sleep(Duration::from_millis(200)).await;
                        break; // retry the spawn
                    }
                    let up = client
                        .get(format!("http://{addr}/healthz"))
                        .timeout(Duration::from_secs(2))
                        .send()
                        .await
                        .is_ok_and(|r| r.status() == StatusCode::OK);
                    if up {
                        return Self {
                            child,
                            addr,
                            log: log.to_owned(),
                        };
                    }
                    assert!(
                        Instant::now() < end,
                        "server not answering /healthz; log {}",
                        log.display()
                    );
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }

        /// URLs of this server in the shape the in-process helpers take.
        pub fn handle(&self) -> Server {
            Server::at(self.addr)
        }

        /// `kill -9` (`Child::kill` is SIGKILL on unix) and reap.
        pub fn kill9(mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    impl Drop for ServerProc {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// A running `agent run --server` process and its stdout event lines.
    pub struct AgentProc {
        pub child: Child,
        lines: mpsc::Receiver<Value>,
        pub seen: Vec<Value>,
    }

    impl AgentProc {
        /// `agent run --server URL` on the simulated 1-DOF robot in real time, tolerating the
        /// loop stalls of a loaded 2-core VM (stalls up to 0.2 s; the defaults are 5 / 25 a
        /// second and a 50 ms silent peer), `--til-bind til` when given.
        pub fn spawn(
            url: &str,
            token: &str,
            spool: &Path,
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

        /// Take the event lines printed so far into [`Self::seen`].
        pub fn drain(&mut self) {
            while let Ok(v) = self.lines.try_recv() {
                self.seen.push(v);
            }
        }

        /// The first event (seen before or arriving within `timeout`) matching `pred`.
        pub fn wait(
            &mut self,
            what: &str,
            timeout: Duration,
            pred: impl Fn(&Value) -> bool,
        ) -> Value {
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

        pub fn event(&mut self, name: &str, timeout: Duration) -> Value {
            self.wait(name, timeout, |v| v["event"] == name)
        }

        pub fn command(&mut self, line: &str) {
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

    /// File and approve a 1-DOF screwdriving prescription for `patient_id`.
    pub async fn prescribe(
        client: &reqwest::Client,
        s: &Server,
        patient_id: i64,
        [m, b, k]: [f64; 3],
    ) -> i64 {
        let (st, p) = call(
            client,
            Method::POST,
            &s.url(&format!("/api/v1/patients/{patient_id}/prescriptions")),
            Some(json!({"task": "screwdriving", "axes": [{"axis": "y", "m": m, "b": b, "k": k}]})),
        )
        .await;
        assert_eq!(st, StatusCode::CREATED, "{p}");
        let id = p["id"].as_i64().expect("id");
        let (st, p) = call(
            client,
            Method::POST,
            &s.url(&format!("/api/v1/prescriptions/{id}/approve")),
            None,
        )
        .await;
        assert_eq!(st, StatusCode::OK, "{p}");
        id
    }

    /// `POST /sessions` for a screwdriving session, 10:00–11:00 on 2026-12-14; the raw answer.
    pub async fn create_session(
        client: &reqwest::Client,
        s: &Server,
        patient_id: i64,
        kind: &str,
        home: i64,
        master: Option<i64>,
    ) -> (StatusCode, Value) {
        call(
            client,
            Method::POST,
            &s.url("/api/v1/sessions"),
            Some(json!({
                "patient_id": patient_id, "task": "screwdriving", "kind": kind,
                "scheduled_start": "2026-12-14T10:00:00Z",
                "scheduled_end": "2026-12-14T11:00:00Z",
                "home_agent_id": home, "master_agent_id": master
            })),
        )
        .await
    }

    /// `POST /sessions/{id}/start`; the raw answer.
    pub async fn start_session(
        client: &reqwest::Client,
        s: &Server,
        id: i64,
    ) -> (StatusCode, Value) {
        call(
            client,
            Method::POST,
            &s.url(&format!("/api/v1/sessions/{id}/start")),
            None,
        )
        .await
    }

    /// `POST /sessions/{id}/stop` with outcome `completed`, expecting 200.
    pub async fn stop_session(client: &reqwest::Client, s: &Server, id: i64) {
        let (st, body) = call(
            client,
            Method::POST,
            &s.url(&format!("/api/v1/sessions/{id}/stop")),
            Some(json!({"outcome": "completed"})),
        )
        .await;
        assert_eq!(st, StatusCode::OK, "{body}");
    }

    /// `(seq, first_sample, n_samples)` of a session's stored blocks, in seq order.
    pub async fn block_rows(pool: &sqlx::SqlitePool, sid: i64) -> Vec<(i64, i64, i64)> {
        sqlx::query_as::<_, (i64, i64, i64)>(
            "SELECT seq, first_sample, n_samples FROM recording_blocks WHERE session_id = ? ORDER BY seq",
        )
        .bind(sid)
        .fetch_all(pool)
        .await
        .expect("blocks")
    }

    /// Poll until the session has at least `n` stored blocks; returns them.
    pub async fn wait_blocks(
        pool: &sqlx::SqlitePool,
        sid: i64,
        n: usize,
        timeout: Duration,
    ) -> Vec<(i64, i64, i64)> {
        let end = Instant::now() + timeout;
        loop {
            let rows = block_rows(pool, sid).await;
            if rows.len() >= n {
                return rows;
            }
            assert!(
                Instant::now() < end,
                "session {sid}: {} of {n} blocks stored after {timeout:?}",
                rows.len()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// A session's recording decoded from the database: its channel names and, per sample in
    /// block order, `(sample index, values)`.
    pub async fn stored_samples(
        pool: &sqlx::SqlitePool,
        sid: i64,
    ) -> (Vec<String>, Vec<(u64, Vec<f64>)>) {
        let (channels,) =
            sqlx::query_as::<_, (String,)>("SELECT channels FROM recordings WHERE session_id = ?")
                .bind(sid)
                .fetch_one(pool)
                .await
                .expect("recording");
        let channels: Vec<String> = serde_json::from_str(&channels).expect("channel list");
        let rows = sqlx::query_as::<_, (Vec<u8>,)>(
            "SELECT data FROM recording_blocks WHERE session_id = ? ORDER BY seq",
        )
        .bind(sid)
        .fetch_all(pool)
        .await
        .expect("blocks");
        let mut out = Vec::new();
        for (data,) in rows {
            let b = server::recording::Block::decode(&data).expect("a stored block decodes");
            assert_eq!(b.columns.len(), channels.len(), "block width");
            for i in 0..b.n_samples() {
                out.push((
                    b.first_sample + i as u64,
                    b.columns.iter().map(|c| c[i]).collect(),
                ));
            }
        }
        (channels, out)
    }

    /// The batch sequence numbers of `session_id` an agent's spool still holds (unacked) and
    /// has refused for good (`rejected/`), and its next sequence number (`s….next`), read
    /// first: every batch below it was written before, so one in neither set was acked.
    pub fn spool_state(spool: &Path, session_id: i64) -> (u64, BTreeSet<u64>, BTreeSet<u64>) {
        let next = std::fs::read_to_string(spool.join(format!("s{session_id:020}.next")))
            .ok()
            .and_then(|t| t.trim().parse::<u64>().ok())
            .unwrap_or(0);
        let list = |dir: &Path| -> BTreeSet<u64> {
            let prefix = format!("s{session_id:020}-q");
            std::fs::read_dir(dir)
                .map(|d| {
                    d.flatten()
                        .filter_map(|e| {
                            let name = e.file_name().to_string_lossy().into_owned();
                            name.strip_prefix(&prefix)?
                                .strip_suffix(".tdtf")?
                                .parse()
                                .ok()
                        })
                        .collect()
                })
                .unwrap_or_default()
        };
        (next, list(spool), list(&spool.join("rejected")))
    }

    /// Samples in the batches the server refused for good (`spool/rejected/`).
    pub fn rejected_samples(spool: &Path) -> u64 {
        let Ok(d) = std::fs::read_dir(spool.join("rejected")) else {
            return 0;
        };
        d.flatten()
            .map(|e| {
                let bytes = std::fs::read(e.path()).expect("rejected batch");
                let f = lar_core::protocol::link::TelemetryFrame::decode(&bytes).expect("a frame");
                f.n_samples() as u64
            })
            .sum()
    }

    /// A TOOL session's end (`session_end`): either it replayed without a trip, tracking the
    /// target model within 0.2 mm rms (and 0.2 mm max when no period was more than 10 ms
    /// late: a stall's catch-up costs more, measured up to 0.58 mm), or — only after the loop
    /// itself stalled (skipped periods) — it tripped on a rate or deadline limit, reported the
    /// trip as an event and stopped driving (the latched safe state). Any other trip fails.
    /// Returns whether it tripped.
    pub fn assert_tool_end(end: &Value, events: &[Value]) -> bool {
        if end["tripped"] == false {
            let max_mm = end["tracking_error_mm"]["max"].as_f64().expect("max");
            let rms_mm = end["tracking_error_mm"]["rms"].as_f64().expect("rms");
            let worst_late_us = end["loop"]["period_error_us"]["max_us"]
                .as_f64()
                .expect("max_us");
            assert!(rms_mm < 0.2, "TOOL tracking rms {rms_mm} mm: {end}");
            if worst_late_us < 10_000.0 {
                assert!(max_mm < 0.2, "TOOL tracking max {max_mm} mm: {end}");
            }
            assert_eq!(
                end["driving_cycles"], end["cycles"],
                "drove throughout: {end}"
            );
            return false;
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
        true
    }
}
