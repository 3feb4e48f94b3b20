//! Real processes for the process-level tests: `server serve` children (killable with SIGKILL,
//! restartable on the same database and port) and `agent run --server …` children with their
//! stdout event lines, plus what those tests read of an agent (its spool, its `session_end`).
//! REST calls live in `rest.rs`, database reads in `store.rs`; this module starts no server
//! in-process (that is `Server` in `mod.rs`).
#![allow(dead_code)] // each test crate uses a different subset

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::Value;

use super::Server;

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
        Self::start_with(db_url, addr, log, &[]).await
    }

    /// [`ServerProc::start`] with more `server serve` arguments (`--nats-url …`).
    pub async fn start_with(db_url: &str, addr: SocketAddr, log: &Path, extra: &[&str]) -> Self {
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
                .args(extra)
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

/// The options of an `agent run --server` child beyond its server, token and spool: the sim
/// driver in real time (`--clock real --no-realtime`) always; role, DOF, seed, the TIL bind
/// address and the watchdog limits as set here. `None` leaves the agent's own default.
#[derive(Clone, Debug)]
pub struct AgentArgs {
    pub role: &'static str,
    pub dof: u8,
    pub seed: u64,
    pub til_bind: Option<SocketAddr>,
    pub max_consecutive_misses: Option<u32>,
    pub max_misses_per_s: Option<u32>,
    pub peer_timeout_ms: Option<u32>,
}

impl AgentArgs {
    /// A 1-DOF agent of `role`, seed 3, tolerating the loop stalls of a loaded 2-core VM:
    /// debug binaries of two agents, the server, the test and other builds share its cores,
    /// which stall the agents together for tens of ms now and then (measured: 20–27
    /// consecutive missed periods), so stalls up to 0.2 s pass here (the agent's defaults are
    /// 5 consecutive / 25 a second and a 50 ms silent peer).
    pub fn new(role: &'static str) -> Self {
        Self {
            role,
            dof: 1,
            seed: 3,
            til_bind: None,
            max_consecutive_misses: Some(200),
            max_misses_per_s: Some(400),
            peer_timeout_ms: Some(200),
        }
    }

    pub fn dof(mut self, dof: u8) -> Self {
        self.dof = dof;
        self
    }

    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// `--til-bind addr` when given (the direct UDP link of a TIL session).
    pub fn til_bind(mut self, addr: Option<SocketAddr>) -> Self {
        self.til_bind = addr;
        self
    }

    /// The deadline watchdog's limits (`--max-consecutive-misses`, `--max-misses-per-s`).
    pub fn watchdog(mut self, consecutive: u32, per_s: u32) -> Self {
        self.max_consecutive_misses = Some(consecutive);
        self.max_misses_per_s = Some(per_s);
        self
    }

    /// `--peer-timeout-ms` (`None`: the agent's default).
    pub fn peer_timeout_ms(mut self, ms: Option<u32>) -> Self {
        self.peer_timeout_ms = ms;
        self
    }

    fn apply(&self, cmd: &mut Command) {
        let (dof, seed) = (self.dof.to_string(), self.seed.to_string());
        cmd.args(["--driver", "sim", "--role", self.role])
            .args(["--dof", &dof, "--seed", &seed])
            .args(["--clock", "real", "--no-realtime"]);
        let flags = [
            ("--max-consecutive-misses", self.max_consecutive_misses),
            ("--max-misses-per-s", self.max_misses_per_s),
            ("--peer-timeout-ms", self.peer_timeout_ms),
        ];
        for (flag, value) in flags {
            if let Some(v) = value {
                cmd.args([flag, &v.to_string()]);
            }
        }
        if let Some(a) = self.til_bind {
            cmd.args(["--til-bind", &a.to_string()]);
        }
    }
}

/// A running `agent run --server` process and its stdout event lines.
pub struct AgentProc {
    pub child: Child,
    lines: mpsc::Receiver<Value>,
    pub seen: Vec<Value>,
}

impl AgentProc {
    /// `agent run --server URL` with [`AgentArgs::new`]`(role)` and `--til-bind til` when given.
    pub fn spawn(
        url: &str,
        token: &str,
        spool: &Path,
        role: &'static str,
        til: Option<SocketAddr>,
    ) -> Self {
        Self::start(url, token, spool, &AgentArgs::new(role).til_bind(til))
    }

    /// `agent run --server URL --token TOKEN --spool-dir SPOOL` with `args`.
    pub fn start(url: &str, token: &str, spool: &Path, args: &AgentArgs) -> Self {
        let mut cmd = Command::new(agent_exe());
        cmd.args(["run", "--server", url, "--token", token, "--spool-dir"])
            .arg(spool);
        args.apply(&mut cmd);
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
    pub fn wait(&mut self, what: &str, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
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

    /// The first `event` line (`session_start`, `session_end`, …) of session `sid`.
    pub fn session_event(&mut self, event: &str, sid: i64, timeout: Duration) -> Value {
        let what = format!("{event} of session {sid}");
        self.wait(&what, timeout, |v| {
            v["event"] == event && v["session_id"] == sid
        })
    }

    pub fn event(&mut self, name: &str, timeout: Duration) -> Value {
        self.wait(name, timeout, |v| v["event"] == name)
    }

    pub fn command(&mut self, line: &str) {
        let stdin = self.child.stdin.as_mut().expect("stdin");
        writeln!(stdin, "{line}").expect("command sent");
        stdin.flush().expect("flush");
    }

    /// `kill -9` (`Child::kill` is SIGKILL on unix) and reap: a crash, the spool left as is.
    pub fn kill9(mut self) {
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

/// The trips a loop stall explains (with skipped periods): the deadline watchdog, and a rate
/// limit tripped by the catch-up of a plant that moved on in real time.
pub const STALL_TRIPS: [&str; 4] = [
    "accel_limit",
    "velocity_limit",
    "deadline_missed",
    "deadline_miss_rate",
];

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
        assert_eq!(
            end["driving_cycles"], end["cycles"],
            "drove throughout: {end}"
        );
        return false;
    }
    let reason = end["trip"]["reason"].as_str().expect("reason");
    let skipped = end["loop"]["skipped"].as_u64().expect("skipped");
    assert!(
        skipped > 0 && STALL_TRIPS.contains(&reason),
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
