//! `tandem bench-ingest`: sustained telemetry ingest of N home agents at 1 kHz, each the
//! agent's **own link client**.
//!
//! 1. A fresh database (the bench's own directory); one therapist created there (the admin
//!    path), then the real server started as a child: `<server> serve --bind 127.0.0.1:0
//!    --database … --no-web`. Its address is read from its `serving addr=…` log line.
//! 2. Through the REST API: per agent a patient, a home agent (token), an approved
//!    screwdriving prescription and a TOOL session.
//! 3. Per agent, in this process and on this runtime, what `agent run --server` runs
//!    (`agent::session::server_mode`): a [`Spool`] in a temporary directory of its own (under
//!    `--spool-dir`, by default in memory: `/dev/shm`), the batcher ([`spawn_batcher`], fed
//!    through the telemetry ring every 10 ms as the agent's service loop feeds it) and the
//!    link ([`spawn_link`]: hello with a home agent's capabilities, heartbeats, its own
//!    prescription validation, at most `max_in_flight` unacknowledged batches, spool deletion
//!    on ack, resend after a reconnect). The bench plays the rest of the agent: on
//!    `session_assigned` it reports `ready`, on `start` `running`, then stands in for the
//!    1 kHz loop with a signal generator (sample `i` due `i` ms after the start, in the
//!    channels of a 1-DOF TOOL home agent, [`channel_layout`]`(Home, 1)`, f64), so batches of
//!    `batch_ms` samples are cut, fsynced into the spool and uploaded exactly as by an agent.
//!    The client reports each batch's cut, sends and ack ([`BatchEvent`]): ack latency is
//!    measured from the (last) send, batch age from the cut (it adds the spool's fsync and
//!    any wait for the window).
//! 4. After the warm-up (excluded from every figure) the run is measured for `seconds`; then
//!    generation stops at the next whole batch and the spools are drained for up to
//!    `drain_s`; what is unacknowledged then is lost.
//! 5. The database is checked: per session, stored blocks = acknowledged batches, stored
//!    samples = acknowledged samples, no (session, seq) twice.
//!
//! Server CPU is `utime + stime` from `/proc/<pid>/stat` over the measured window, memory the
//! peak resident set (`VmHWM` of `/proc/<pid>/status`); the generator's CPU (this process:
//! the link clients, their spools' file I/O, the signal generation) likewise. Linux only.
//!
//! Owns the load generator and the report. Must not touch server internals: it talks to the
//! child over HTTP and websockets only, and reads the database only through `server::db`.
//! The link protocol is the agent's (`agent::server_link`), not reimplemented here.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use agent::rt::buffers::{TelemetryTx, telemetry};
use agent::server_link::spool::{DEFAULT_SPOOL_LIMIT_BYTES, Spool};
use agent::server_link::{
    BatchConfig, BatchEvent, Batcher, Control, LinkConfig, LinkHandle, TelemetrySample,
    spawn_batcher, spawn_link,
};
use agent::session::server_mode::channel_layout;
use anyhow::{Context, anyhow, bail};
use lar_core::protocol::link::{AgentMessage, AgentState};
use lar_core::protocol::til::Role;
use serde::Serialize;
use serde_json::{Value, json};
use server::auth::password::HashParams;
use server::db;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::sync::{mpsc, oneshot, watch};

use crate::cli::BenchIngestArgs;
use crate::workspace::{build_with_cargo, sibling_bin};

/// Sample rate of the simulated agents, Hz (the agent's loop rate).
pub const SAMPLE_RATE_HZ: f64 = 1000.0;
/// `/proc/<pid>/stat` times are in USER_HZ clock ticks, fixed at 100 per second by the Linux
/// ABI (independent of the kernel's CONFIG_HZ).
const USER_HZ: f64 = 100.0;
const EMAIL: &str = "bench@tandem.example";
const PASSWORD: &str = "bench-ingest password";
/// Channels of a 1-DOF TOOL home agent: `t_s, y_m, fy_n, target_y_m, shaping`
/// ([`channel_layout`]; `docs/protocol.md`, telemetry channels).
const N_CHANNELS: usize = 5;
/// How often the generator pushes the samples due into the telemetry ring (the agent's
/// service loop drains its 1 kHz loop's rings every 10 ms).
const GENERATOR_POLL: Duration = Duration::from_millis(10);

/// Latency percentiles, ms.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Latency {
    pub n: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let rank = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len());
            v[rank - 1]
        };
        Self {
            n: v.len(),
            p50_ms: q(0.50),
            p99_ms: q(0.99),
            p999_ms: q(0.999),
            max_ms: v[v.len() - 1],
        }
    }
}

/// The server child's resource use over the measured window.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ServerUsage {
    pub pid: u32,
    /// CPU time (user + system) during the measured window, s.
    pub cpu_s: f64,
    /// `cpu_s` / window, in percent of one core (200 % = both cores of a 2-core machine).
    pub cpu_percent: f64,
    /// Peak resident set over the whole run (`VmHWM`), MiB.
    pub rss_peak_mib: f64,
    /// Resident set at the end of the measurement (`VmRSS`), MiB.
    pub rss_end_mib: f64,
    /// `tandem_agent_batches_total` by outcome, read from the server's `/metrics` at the end.
    pub batches_by_outcome: HashMap<String, u64>,
    /// `tandem_agent_ingest_commits_total`: group-commit transactions.
    pub ingest_commits: u64,
    /// (stored + duplicate batches) / commits.
    pub batches_per_commit: f64,
    /// Extra `serve` arguments of this run (`--serve-arg`).
    pub serve_args: Vec<String>,
    /// Warnings and errors the server logged (the last few are in `log_tail`).
    pub warn_lines: usize,
    pub log_tail: Vec<String>,
}

/// The result of one run.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub agents: u32,
    /// Parent directory of the agents' spools (`--spool-dir`).
    pub spool_dir: String,
    pub seconds: u64,
    pub warmup_s: u64,
    pub batch_ms: u64,
    pub batch_samples: usize,
    pub max_in_flight: u64,
    /// What the agents generate together, samples/s (agents × 1 kHz).
    pub offered_samples_per_s: f64,
    /// Samples acknowledged during the measured window, per second.
    pub sustained_samples_per_s: f64,
    /// Send → ack of the batches sent during the measured window.
    pub ack_latency: Latency,
    /// Cut → ack (adds any wait for the in-flight window) of the same batches.
    pub batch_age_at_ack: Latency,
    /// The (first) server's use; every replica's is in `replicas`.
    pub server: ServerUsage,
    /// Each `server serve` replica's use (one entry without `--replicas`).
    pub replicas: Vec<ServerUsage>,
    /// `sqlite` or `postgres`.
    pub database: String,
    /// CPU of this load generator over the measured window, percent of one core.
    pub generator_cpu_percent: f64,
    /// `/proc/loadavg` (1, 5, 15 min) before set-up and after the measurement.
    pub loadavg_before: String,
    pub loadavg_after: String,
    /// Whole run (warm-up, measurement, drain).
    pub generated_samples: u64,
    pub acked_samples: u64,
    pub stored_samples: u64,
    /// Generated but not acknowledged by the end of the drain.
    pub lost_samples: u64,
    /// Blocks stored more than once for a (session, seq), found in the database.
    pub duplicate_blocks: u64,
    /// Acks received again for an already acknowledged batch (allowed by the protocol, but
    /// none are expected without reconnects).
    pub duplicate_acks: u64,
    /// Stored blocks the agents never saw acknowledged.
    pub stored_unacked_batches: u64,
    pub rejected_batches: u64,
    /// Agents whose connection failed or closed before the end.
    pub failed_agents: u32,
    pub problems: Vec<String>,
    /// Every acknowledged sample stored exactly once, nothing lost, no agent failed.
    pub verified: bool,
    /// The clinic's REST writes during the measured window (`--rest-sessions`).
    pub rest: RestUnderLoad,
    /// What the database holds of the telemetry: block bytes per sample stored, and what the
    /// same blocks take raw (`TDB1`: 24-byte header + 8 bytes per value).
    pub stored_bytes_per_sample: f64,
    pub raw_bytes_per_sample: f64,
    /// `verified` and ack p99 ≤ 50 ms, and with `--rest-sessions` every REST call 2xx with
    /// p99 ≤ 100 ms.
    pub target_met: bool,
}

/// `POST /sessions/{id}/start` and `/stop` calls made while the agents stream.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RestUnderLoad {
    pub sessions: u32,
    pub calls: usize,
    /// Calls answered with anything but 2xx, or not answered.
    pub failed: usize,
    /// `METHOD path: status` of the failed calls (at most 10).
    pub failures: Vec<String>,
    /// Request → complete response, every call.
    pub latency: Latency,
}

impl Report {
    /// A human-readable table.
    pub fn table(&self) -> String {
        let l = |name: &str, x: &Latency| {
            format!(
                "{name:<24} p50 {:>7.2} ms  p99 {:>7.2} ms  p99.9 {:>7.2} ms  max {:>7.2} ms  (n = {})\n",
                x.p50_ms, x.p99_ms, x.p999_ms, x.max_ms, x.n
            )
        };
        let mut out = String::new();
        out += &format!(
            "bench-ingest ({}, {} replica{}): {} agents × {} Hz, batches of {} samples every {} ms, window {}, {} s measured after {} s warm-up\n",
            self.database,
            self.replicas.len(),
            if self.replicas.len() == 1 { "" } else { "s" },
            self.agents,
            SAMPLE_RATE_HZ,
            self.batch_samples,
            self.batch_ms,
            self.max_in_flight,
            self.seconds,
            self.warmup_s
        );
        out += &format!("{:<24} {}\n", "agent spools in", self.spool_dir);
        out += &format!(
            "{:<24} {:.0} samples/s sustained (offered {:.0})\n",
            "throughput", self.sustained_samples_per_s, self.offered_samples_per_s
        );
        out += &l("ack latency (send→ack)", &self.ack_latency);
        out += &l("batch age at ack", &self.batch_age_at_ack);
        out += &format!(
            "{:<24} pid {}  cpu {:.1} s = {:.1} % of one core  rss peak {:.1} MiB  rss end {:.1} MiB\n",
            "server",
            self.server.pid,
            self.server.cpu_s,
            self.server.cpu_percent,
            self.server.rss_peak_mib,
            self.server.rss_end_mib
        );
        for (i, r) in self.replicas.iter().enumerate().skip(1) {
            out += &format!(
                "{:<24} pid {}  cpu {:.1} s = {:.1} % of one core  rss peak {:.1} MiB  rss end {:.1} MiB\n",
                format!("replica {i}"),
                r.pid,
                r.cpu_s,
                r.cpu_percent,
                r.rss_peak_mib,
                r.rss_end_mib
            );
        }
        for (i, r) in self.replicas.iter().enumerate() {
            let mut outcomes: Vec<_> = r.batches_by_outcome.iter().collect();
            outcomes.sort();
            out += &format!(
                "{:<24} {outcomes:?} in {} commits ({:.1} batches per commit) {:?}\n",
                if i == 0 {
                    "server batches".to_owned()
                } else {
                    format!("replica {i} batches")
                },
                r.ingest_commits,
                r.batches_per_commit,
                r.serve_args
            );
        }
        out += &format!(
            "{:<24} {:.1} % of one core\n",
            "generator cpu", self.generator_cpu_percent
        );
        out += &format!(
            "{:<24} before {}  after {}\n",
            "load average", self.loadavg_before, self.loadavg_after
        );
        out += &format!(
            "{:<24} generated {}  acked {}  stored {}  lost {}  duplicate blocks {}  duplicate acks {}  stored unacked {}  rejected {}  failed agents {}\n",
            "samples / batches",
            self.generated_samples,
            self.acked_samples,
            self.stored_samples,
            self.lost_samples,
            self.duplicate_blocks,
            self.duplicate_acks,
            self.stored_unacked_batches,
            self.rejected_batches,
            self.failed_agents
        );
        if self.rest.sessions > 0 {
            out += &l("REST start/stop", &self.rest.latency);
            out += &format!(
                "{:<24} {} sessions started and stopped, {} calls, {} not 2xx {:?}\n",
                "REST under load",
                self.rest.sessions,
                self.rest.calls,
                self.rest.failed,
                self.rest.failures
            );
        }
        out += &format!(
            "{:<24} {:.2} bytes/sample stored ({:.2} raw, {:.2}× smaller)\n",
            "storage",
            self.stored_bytes_per_sample,
            self.raw_bytes_per_sample,
            self.raw_bytes_per_sample / self.stored_bytes_per_sample.max(f64::MIN_POSITIVE)
        );
        for p in &self.problems {
            out += &format!("problem: {p}\n");
        }
        let rest_target = if self.rest.sessions > 0 {
            ", every REST call 2xx with p99 ≤ 100 ms"
        } else {
            ""
        };
        out += &format!(
            "verified (every acked sample stored exactly once, none lost): {}\ntarget (verified and ack p99 ≤ 50 ms{rest_target}): {}\n",
            self.verified, self.target_met
        );
        out
    }
}

/// Where a run's database is.
#[derive(Debug, Clone)]
pub enum Backend {
    /// A fresh SQLite file (in `--data-dir` or a temporary directory).
    Sqlite,
    /// A fresh database on the PostgreSQL server of this URL.
    Postgres(String),
}

/// Run the benchmark on a fresh SQLite database (one server).
pub async fn run(args: &BenchIngestArgs) -> anyhow::Result<Report> {
    run_on(args, &Backend::Sqlite).await
}

/// Both runs of `--database postgres://…`: the SQLite baseline (unless
/// `--no-sqlite-baseline`) and the PostgreSQL run with `--replicas`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub sqlite: Option<Report>,
    pub postgres: Report,
}

/// `--database postgres://…`: the same load on one SQLite server, then on `--replicas`
/// servers sharing a fresh PostgreSQL database.
pub async fn compare(args: &BenchIngestArgs, postgres: &str) -> anyhow::Result<Comparison> {
    let sqlite = if args.no_sqlite_baseline {
        None
    } else {
        let mut one = args.clone();
        one.replicas = 1;
        one.nats_url = None; // the baseline is one plain server, not a cluster member
        Some(run_on(&one, &Backend::Sqlite).await?)
    };
    let postgres = run_on(args, &Backend::Postgres(postgres.to_owned())).await?;
    Ok(Comparison { sqlite, postgres })
}

/// Run the benchmark on `backend`.
pub async fn run_on(args: &BenchIngestArgs, backend: &Backend) -> anyhow::Result<Report> {
    let loadavg_before = loadavg();
    if args.replicas > 1 && (matches!(backend, Backend::Sqlite) || args.nats_url.is_none()) {
        bail!(
            "--replicas {} needs --database postgres://… and --nats-url (replicas share one PostgreSQL database)",
            args.replicas
        );
    }
    let batch_samples = usize::try_from(args.batch_ms).context("batch_ms")?;
    if batch_samples > lar_core::protocol::link::MAX_SAMPLES {
        bail!(
            "--batch-ms {} exceeds the frame limit of {} samples",
            args.batch_ms,
            lar_core::protocol::link::MAX_SAMPLES
        );
    }
    let tmp;
    let dir: PathBuf = match &args.data_dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
            d.clone()
        }
        None => {
            tmp = tempfile::tempdir().context("cannot create a temporary directory")?;
            tmp.path().to_owned()
        }
    };
    let db_url = match backend {
        Backend::Sqlite => {
            let db_path = dir.join("bench.db");
            if db_path.exists() {
                bail!(
                    "{} exists; the bench needs a fresh database",
                    db_path.display()
                );
            }
            format!("sqlite://{}", db_path.display())
        }
        Backend::Postgres(base) => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis());
            let name = format!("tandem_bench_{}_{stamp}", std::process::id());
            db::create_postgres_database(base, &name)
                .await
                .context("--database")?
        }
    };
    {
        let pool = db::connect(&db_url).await?;
        server::auth::create_therapist(
            &pool,
            EMAIL,
            "Bench therapist",
            PASSWORD.to_owned(),
            HashParams::production(),
        )
        .await?;
        pool.close().await;
    }

    let bin = match &args.server_bin {
        Some(b) => b.clone(),
        None => {
            // `server` next to this `tandem` binary; under `cargo run`, built when missing.
            let b = sibling_bin("server")?;
            if !b.is_file() {
                build_with_cargo("bench-ingest", "server", &b).await;
            }
            b
        }
    };
    if !bin.is_file() {
        bail!(
            "no server binary at {} (build it: cargo build --release -p server, or pass --server-bin)",
            bin.display()
        );
    }
    let mut children = Vec::new();
    for i in 0..args.replicas {
        let mut extra = args.serve_arg.clone();
        if let Some(nats) = &args.nats_url {
            extra.extend([
                "--nats-url".to_owned(),
                nats.clone(),
                "--replica-id".to_owned(),
                format!("bench-{i}"),
            ]);
        }
        children.push(Child::start(&bin, &db_url, &extra).await?);
    }
    // The children are stopped inside, before the verification; on an early error they are
    // killed when dropped.
    let logs: Vec<_> = children.iter().map(|c| c.log.clone()).collect();
    let mut report = drive(args, batch_samples, children, &db_url)
        .await
        .map_err(|e| {
            // The servers' own account of a failure is in their logs: show their last warnings.
            let tail = logs
                .iter()
                .filter_map(|log| {
                    log.lock()
                        .map(|l| l.1.iter().cloned().collect::<Vec<_>>().join("\n"))
                        .ok()
                })
                .filter(|t| !t.is_empty())
                .collect::<Vec<_>>()
                .join("\n");
            if tail.is_empty() {
                e
            } else {
                e.context(format!("the server's last warnings:\n{tail}"))
            }
        })?;
    report.loadavg_before = loadavg_before;
    report.database = match backend {
        Backend::Sqlite => "sqlite".to_owned(),
        Backend::Postgres(_) => "postgres".to_owned(),
    };
    Ok(report)
}

/// The server child process and what its log told.
struct Child {
    proc: tokio::process::Child,
    pid: u32,
    addr: String,
    log: Arc<std::sync::Mutex<(usize, VecDeque<String>)>>,
    log_task: tokio::task::JoinHandle<()>,
}

impl Child {
    async fn start(bin: &Path, db_url: &str, extra: &[String]) -> anyhow::Result<Self> {
        let mut proc = tokio::process::Command::new(bin)
            .args([
                "serve",
                "--bind",
                "127.0.0.1:0",
                "--database",
                db_url,
                "--no-web",
                "--cookie-secure",
                "false",
            ])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("cannot start {}", bin.display()))?;
        let pid = proc.id().ok_or_else(|| anyhow!("server exited at once"))?;
        let stderr = proc
            .stderr
            .take()
            .ok_or_else(|| anyhow!("no stderr pipe"))?;
        let log = Arc::new(std::sync::Mutex::new((0usize, VecDeque::new())));
        let (addr_tx, addr_rx) = tokio::sync::oneshot::channel();
        let log_task = tokio::spawn(read_log(stderr, addr_tx, log.clone()));
        let addr = tokio::time::timeout(Duration::from_secs(30), addr_rx)
            .await
            .map_err(|_| anyhow!("the server did not report its address within 30 s"))?
            .map_err(|_| anyhow!("the server exited before serving"))?;
        Ok(Self {
            proc,
            pid,
            addr,
            log,
            log_task,
        })
    }

    /// SIGTERM (graceful shutdown), SIGKILL after 10 s. Returns the warning count and tail.
    async fn stop(mut self) -> (usize, Vec<String>) {
        // std has no SIGTERM; `kill` by pid is the portable way without unsafe code.
        let termed = tokio::process::Command::new("kill")
            .args(["-TERM", &self.pid.to_string()])
            .status()
            .await
            .is_ok_and(|s| s.success());
        let exited = termed
            && tokio::time::timeout(Duration::from_secs(10), self.proc.wait())
                .await
                .is_ok();
        if !exited {
            let _ = self.proc.kill().await;
        }
        let _ = tokio::time::timeout(Duration::from_secs(2), &mut self.log_task).await;
        let Ok(log) = self.log.lock() else {
            return (0, Vec::new());
        };
        (log.0, log.1.iter().cloned().collect())
    }
}

async fn read_log(
    stderr: tokio::process::ChildStderr,
    addr_tx: tokio::sync::oneshot::Sender<String>,
    log: Arc<std::sync::Mutex<(usize, VecDeque<String>)>>,
) {
    let mut addr_tx = Some(addr_tx);
    let mut lines = BufReader::new(stderr).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if addr_tx.is_some()
            && line.contains("serving")
            && let Some(rest) = line.split("addr=").nth(1)
            && let Some(addr) = rest.split_whitespace().next()
            && let Some(tx) = addr_tx.take()
        {
            let _ = tx.send(addr.to_owned());
        }
        if (line.contains("WARN") || line.contains("ERROR"))
            && let Ok(mut l) = log.lock()
        {
            l.0 += 1;
            l.1.push_back(line);
            if l.1.len() > 10 {
                l.1.pop_front();
            }
        }
    }
}

/// One simulated agent as set up through the API.
#[derive(Debug, Clone)]
struct AgentSetup {
    token: String,
    session_id: i64,
}

/// Phase boundaries, set once by the driver and read by the agents.
#[derive(Debug, Default)]
struct Phases {
    /// Stop generating at this instant.
    end: OnceLock<Instant>,
    /// Give up waiting for acks at this instant.
    give_up: OnceLock<Instant>,
}

/// One acknowledged batch.
#[derive(Debug, Clone, Copy)]
struct Acked {
    n: u64,
    cut: Instant,
    sent: Instant,
    acked: Instant,
}

#[derive(Debug, Default)]
struct AgentOutcome {
    /// Samples the generator pushed into the telemetry ring.
    generated_samples: u64,
    acked: Vec<Acked>,
    duplicate_acks: u64,
    rejected: u64,
    /// What went wrong, `; `-separated (a failed agent).
    error: Option<String>,
}

impl AgentOutcome {
    fn problem(&mut self, p: String) {
        match &mut self.error {
            Some(e) => {
                e.push_str("; ");
                e.push_str(&p);
            }
            None => self.error = Some(p),
        }
    }
}

/// The agents' tasks, aborted if the driver returns early (before their spools are removed).
struct Tasks(Vec<tokio::task::JoinHandle<AgentOutcome>>);

impl Drop for Tasks {
    fn drop(&mut self) {
        for t in &self.0 {
            t.abort();
        }
    }
}

async fn drive(
    args: &BenchIngestArgs,
    batch_samples: usize,
    children: Vec<Child>,
    db_url: &str,
) -> anyhow::Result<Report> {
    let Some(child) = children.first() else {
        bail!("no server to bench");
    };
    let spool_parent = match &args.spool_dir {
        Some(d) => d.clone(),
        None if Path::new("/dev/shm").is_dir() => PathBuf::from("/dev/shm"),
        None => std::env::temp_dir(),
    };
    std::fs::create_dir_all(&spool_parent)
        .with_context(|| format!("cannot create {}", spool_parent.display()))?;
    let base = format!("http://{}", child.addr);
    let ws_urls: Vec<String> = children
        .iter()
        .map(|c| format!("ws://{}/api/v1/agents/ws", c.addr))
        .collect();
    let api = Api::login(&base).await?;
    let mut setups = Vec::new();
    for i in 0..args.agents {
        setups.push(api.agent_with_session(i).await?);
    }
    let mut rest_sessions = Vec::new();
    for i in 0..args.rest_sessions {
        rest_sessions.push(api.agent_with_session(args.agents + i).await?.session_id);
    }

    // Start every agent's link client; each reports when welcomed, then waits for its
    // session's start. Each has a spool of its own, removed after the run.
    let phases = Arc::new(Phases::default());
    let mut welcomed = Vec::new();
    let mut started = Vec::new();
    let mut spools = Vec::new();
    let mut tasks = Tasks(Vec::new());
    for (i, s) in setups.iter().enumerate() {
        let (w_tx, w_rx) = oneshot::channel();
        let (s_tx, s_rx) = oneshot::channel();
        welcomed.push(w_rx);
        started.push(s_rx);
        let spool_dir = tempfile::Builder::new()
            .prefix("tandem-bench-spool-")
            .tempdir_in(&spool_parent)
            .with_context(|| {
                format!(
                    "cannot create a spool directory in {}",
                    spool_parent.display()
                )
            })?;
        let agent = LinkAgent {
            ws_url: ws_urls[i % ws_urls.len()].clone(),
            setup: s.clone(),
            batch_samples,
            batch_period: Duration::from_millis(args.batch_ms),
            max_in_flight: usize::try_from(args.max_in_flight).unwrap_or(usize::MAX),
            spool_dir: spool_dir.path().to_owned(),
            phases: phases.clone(),
        };
        spools.push(spool_dir);
        tasks.0.push(tokio::spawn(agent.run(w_tx, s_tx)));
    }
    for w in welcomed {
        tokio::time::timeout(Duration::from_secs(60), w)
            .await
            .map_err(|_| anyhow!("an agent was not welcomed within 60 s"))?
            .map_err(|_| anyhow!("an agent failed before its welcome"))?;
    }
    for s in &setups {
        api.start_session(s.session_id).await?;
    }
    for s in started {
        tokio::time::timeout(Duration::from_secs(60), s)
            .await
            .map_err(|_| anyhow!("an agent's session did not start within 60 s"))?
            .map_err(|_| anyhow!("an agent failed before its session started"))?;
    }

    let warmup_end = Instant::now() + Duration::from_secs(args.warmup_s);
    let end = warmup_end + Duration::from_secs(args.seconds);
    let _ = phases.end.set(end);
    let _ = phases.give_up.set(end + Duration::from_secs(args.drain_s));
    tokio::time::sleep_until(warmup_end.into()).await;
    let cpu0 = children
        .iter()
        .map(|c| proc_cpu_s(&c.pid.to_string()))
        .collect::<anyhow::Result<Vec<f64>>>()?;
    let gen0 = proc_cpu_s("self")?;
    let rest = tokio::spawn(rest_under_load(
        api.clone(),
        rest_sessions,
        Duration::from_secs(args.seconds),
    ));
    tokio::time::sleep_until(end.into()).await;
    let rest = rest
        .await
        .map_err(|e| anyhow!("the REST load task failed: {e}"))?;
    let cpu1 = children
        .iter()
        .map(|c| proc_cpu_s(&c.pid.to_string()))
        .collect::<anyhow::Result<Vec<f64>>>()?;
    let gen1 = proc_cpu_s("self")?;
    let window_s = end.duration_since(warmup_end).as_secs_f64();
    let rss = children
        .iter()
        .map(|c| proc_rss_mib(c.pid))
        .collect::<anyhow::Result<Vec<(f64, f64)>>>()?;

    let mut outcomes = Vec::new();
    for t in std::mem::take(&mut tasks.0) {
        outcomes.push(t.await.unwrap_or_else(|e| AgentOutcome {
            error: Some(format!("agent task failed: {e}")),
            ..AgentOutcome::default()
        }));
    }
    drop(spools);
    let mut replicas = Vec::new();
    for (i, c) in children.iter().enumerate() {
        let (batches_by_outcome, ingest_commits) = api
            .batch_outcomes(&format!("http://{}", c.addr))
            .await
            .unwrap_or_default();
        let committed_batches = batches_by_outcome.get("stored").copied().unwrap_or(0)
            + batches_by_outcome.get("duplicate").copied().unwrap_or(0);
        replicas.push(ServerUsage {
            pid: c.pid,
            cpu_s: cpu1[i] - cpu0[i],
            cpu_percent: (cpu1[i] - cpu0[i]) / window_s * 100.0,
            rss_peak_mib: rss[i].0,
            rss_end_mib: rss[i].1,
            batches_by_outcome,
            ingest_commits,
            batches_per_commit: committed_batches as f64 / ingest_commits.max(1) as f64,
            serve_args: args.serve_arg.clone(),
            warn_lines: 0,
            log_tail: Vec::new(),
        });
    }
    let loadavg_after = loadavg();
    // Verify on a quiescent database: the servers are stopped (graceful shutdown) first.
    for (c, usage) in children.into_iter().zip(replicas.iter_mut()) {
        let (warn_lines, log_tail) = c.stop().await;
        usage.warn_lines = warn_lines;
        usage.log_tail = log_tail;
    }

    // Figures of the measured window.
    let mut ack_ms = Vec::new();
    let mut age_ms = Vec::new();
    let mut window_samples = 0u64;
    for o in &outcomes {
        for a in &o.acked {
            if a.sent >= warmup_end && a.sent < end {
                ack_ms.push(a.acked.duration_since(a.sent).as_secs_f64() * 1e3);
                age_ms.push(a.acked.duration_since(a.cut).as_secs_f64() * 1e3);
            }
            if a.acked >= warmup_end && a.acked < end {
                window_samples += a.n;
            }
        }
    }

    // Verification in the database.
    let pool = db::connect(db_url).await?;
    let mut problems = Vec::new();
    let (mut generated, mut acked_samples, mut stored_samples) = (0u64, 0u64, 0u64);
    let (mut duplicate_blocks, mut duplicate_acks, mut stored_unacked, mut rejected) =
        (0u64, 0u64, 0u64, 0u64);
    let mut failed_agents = 0u32;
    for (s, o) in setups.iter().zip(&outcomes) {
        if let Some(e) = &o.error {
            failed_agents += 1;
            problems.push(format!("session {}: {e}", s.session_id));
        }
        generated += o.generated_samples;
        let acked_n: u64 = o.acked.iter().map(|a| a.n).sum();
        acked_samples += acked_n;
        duplicate_acks += o.duplicate_acks;
        rejected += o.rejected;
        let summary = db::recordings::block_summary(&pool, s.session_id).await?;
        let blocks = u64::try_from(summary.blocks).unwrap_or(0);
        let distinct = u64::try_from(summary.distinct_seqs).unwrap_or(0);
        let samples = u64::try_from(summary.samples).unwrap_or(0);
        stored_samples += samples;
        duplicate_blocks += blocks - distinct.min(blocks);
        let acked_batches = o.acked.len() as u64;
        stored_unacked += distinct.saturating_sub(acked_batches);
        if distinct < acked_batches || samples != acked_n {
            problems.push(format!(
                "session {}: {acked_batches} batches / {acked_n} samples acked, {distinct} / {samples} stored",
                s.session_id
            ));
        }
        if summary.blocks > 0
            && (summary.min_first_sample != 0 || summary.end_sample != summary.samples)
        {
            problems.push(format!(
                "session {}: stored samples are not the contiguous range 0..{} (first {}, end {})",
                s.session_id, summary.samples, summary.min_first_sample, summary.end_sample
            ));
        }
    }
    let (blocks, samples, bytes) = db::recordings::storage(&pool).await?;
    let per_sample = |b: f64| if samples > 0 { b / samples as f64 } else { 0.0 };
    let stored_bytes_per_sample = per_sample(bytes as f64);
    let raw_bytes_per_sample =
        per_sample((blocks * 24) as f64 + (samples as f64) * (8 * N_CHANNELS) as f64);
    pool.close().await;
    let lost = generated.saturating_sub(acked_samples);
    let verified = problems.is_empty() && lost == 0 && duplicate_blocks == 0;
    let ack_latency = Latency::of(ack_ms);
    Ok(Report {
        agents: args.agents,
        spool_dir: spool_parent.display().to_string(),
        seconds: args.seconds,
        warmup_s: args.warmup_s,
        batch_ms: args.batch_ms,
        batch_samples,
        max_in_flight: args.max_in_flight,
        offered_samples_per_s: f64::from(args.agents) * SAMPLE_RATE_HZ,
        sustained_samples_per_s: window_samples as f64 / window_s,
        target_met: verified
            && ack_latency.n > 0
            && ack_latency.p99_ms <= 50.0
            && (rest.sessions == 0 || (rest.failed == 0 && rest.latency.p99_ms <= 100.0)),
        rest,
        stored_bytes_per_sample,
        raw_bytes_per_sample,
        ack_latency,
        batch_age_at_ack: Latency::of(age_ms),
        server: replicas.first().cloned().unwrap_or_default(),
        replicas,
        database: String::new(),
        generator_cpu_percent: (gen1 - gen0) / window_s * 100.0,
        loadavg_before: String::new(),
        loadavg_after,
        generated_samples: generated,
        acked_samples,
        stored_samples,
        lost_samples: lost,
        duplicate_blocks,
        duplicate_acks,
        stored_unacked_batches: stored_unacked,
        rejected_batches: rejected,
        failed_agents,
        problems,
        verified,
    })
}

/// Start and stop each of `sessions` through the REST API, one session after another, the
/// starts spread evenly over `window` (a clinic's writes while the agents stream).
async fn rest_under_load(api: Api, sessions: Vec<i64>, window: Duration) -> RestUnderLoad {
    let mut out = RestUnderLoad {
        sessions: u32::try_from(sessions.len()).unwrap_or(u32::MAX),
        ..RestUnderLoad::default()
    };
    let mut latency_ms = Vec::new();
    let t0 = Instant::now();
    let n = sessions.len().max(1) as f64;
    for (k, id) in sessions.iter().enumerate() {
        tokio::time::sleep_until((t0 + window.mul_f64(k as f64 / n)).into()).await;
        let calls = [
            (format!("/api/v1/sessions/{id}/start"), None),
            (
                format!("/api/v1/sessions/{id}/stop"),
                Some(json!({"outcome": "completed"})),
            ),
        ];
        for (path, body) in calls {
            let sent = Instant::now();
            let result = api.call(reqwest::Method::POST, &path, body).await;
            latency_ms.push(sent.elapsed().as_secs_f64() * 1e3);
            out.calls += 1;
            if let Err(e) = result {
                out.failed += 1;
                if out.failures.len() < 10 {
                    out.failures.push(format!("{e:#}"));
                }
            }
        }
    }
    out.latency = Latency::of(latency_ms);
    out
}

/// The REST calls of the set-up, as the signed-in bench therapist.
#[derive(Clone)]
struct Api {
    client: reqwest::Client,
    base: String,
}

impl Api {
    async fn login(base: &str) -> anyhow::Result<Self> {
        let client = reqwest::Client::builder()
            .cookie_store(true)
            .build()
            .context("http client")?;
        let api = Self {
            client,
            base: base.to_owned(),
        };
        api.call(
            reqwest::Method::POST,
            "/api/v1/auth/login",
            Some(json!({"email": EMAIL, "password": PASSWORD})),
        )
        .await?;
        Ok(api)
    }

    async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> anyhow::Result<Value> {
        let mut req = self
            .client
            .request(method.clone(), format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp = req
            .send()
            .await
            .with_context(|| format!("{method} {path}"))?;
        let status = resp.status();
        let text = resp.text().await.unwrap_or_default();
        if !status.is_success() {
            bail!("{method} {path}: {status} {text}");
        }
        Ok(serde_json::from_str(&text).unwrap_or(Value::Null))
    }

    /// A patient, its home agent, an approved prescription and a scheduled TOOL session.
    async fn agent_with_session(&self, i: u32) -> anyhow::Result<AgentSetup> {
        use reqwest::Method;
        let id = |v: &Value, what: &str| v["id"].as_i64().ok_or_else(|| anyhow!("no {what} id"));
        let p = self
            .call(
                Method::POST,
                "/api/v1/patients",
                Some(json!({"name": format!("Bench patient {i}"), "date_of_birth": "1950-01-01", "notes": ""})),
            )
            .await?;
        let patient_id = id(&p, "patient")?;
        let a = self
            .call(
                Method::POST,
                "/api/v1/agents",
                Some(json!({"name": format!("bench-home-{i}"), "role": "home", "patient_id": patient_id})),
            )
            .await?;
        let agent_id = id(&a["agent"], "agent")?;
        let token = a["token"]
            .as_str()
            .ok_or_else(|| anyhow!("no agent token"))?
            .to_owned();
        // The thesis' reduced screwdriving impedance (3.29).
        let rx = self
            .call(
                Method::POST,
                &format!("/api/v1/patients/{patient_id}/prescriptions"),
                Some(json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 3.89, "b": 160.14, "k": 3467.36}]})),
            )
            .await?;
        let rx_id = id(&rx, "prescription")?;
        self.call(
            Method::POST,
            &format!("/api/v1/prescriptions/{rx_id}/approve"),
            None,
        )
        .await?;
        let s = self
            .call(
                Method::POST,
                "/api/v1/sessions",
                Some(json!({
                    "patient_id": patient_id, "task": "screwdriving", "kind": "TOOL",
                    "scheduled_start": "2026-12-14T10:00:00Z", "scheduled_end": "2026-12-14T11:00:00Z",
                    "home_agent_id": agent_id, "master_agent_id": null
                })),
            )
            .await?;
        Ok(AgentSetup {
            token,
            session_id: id(&s, "session")?,
        })
    }

    async fn start_session(&self, id: i64) -> anyhow::Result<()> {
        self.call(
            reqwest::Method::POST,
            &format!("/api/v1/sessions/{id}/start"),
            None,
        )
        .await
        .map(drop)
    }

    /// `tandem_agent_batches_total` by outcome, and `tandem_agent_ingest_commits_total`, of
    /// the server at `base`.
    async fn batch_outcomes(&self, base: &str) -> anyhow::Result<(HashMap<String, u64>, u64)> {
        let text = self
            .client
            .get(format!("{base}/metrics"))
            .send()
            .await?
            .text()
            .await?;
        let mut out = HashMap::new();
        let mut commits = 0;
        for line in text.lines() {
            if let Some(v) = line.strip_prefix("tandem_agent_ingest_commits_total ") {
                commits = v.trim().parse::<f64>()? as u64;
            }
            let Some(rest) = line.strip_prefix("tandem_agent_batches_total{") else {
                continue;
            };
            let Some((labels, value)) = rest.split_once("} ") else {
                continue;
            };
            let Some(outcome) = labels
                .split(',')
                .find_map(|l| l.strip_prefix("outcome=\""))
                .map(|o| o.trim_end_matches('"'))
            else {
                continue;
            };
            out.insert(outcome.to_owned(), value.trim().parse::<f64>()? as u64);
        }
        Ok((out, commits))
    }
}

/// One home agent: the agent's own link client, batcher and spool (`agent::server_link`), and
/// the part of `agent run --server` around them (`agent::session::server_mode`): state reports
/// on `session_assigned` and `start`, and the telemetry ring fed every 10 ms, here by a signal
/// generator in place of the robot's 1 kHz loop.
struct LinkAgent {
    ws_url: String,
    setup: AgentSetup,
    batch_samples: usize,
    batch_period: Duration,
    max_in_flight: usize,
    spool_dir: PathBuf,
    phases: Arc<Phases>,
}

/// What the client reported of one batch of the agent's session (by seq).
#[derive(Debug, Default)]
struct BatchTrace {
    samples: Option<u64>,
    cut: Option<Instant>,
    /// The last send before the ack (a reconnect resends).
    sent: Option<Instant>,
    sends: u32,
    acked: Option<Instant>,
}

/// The stand-in for the 1 kHz loop: sample `i` is due `i` ms after `start`.
#[derive(Debug)]
struct Generator {
    start: Instant,
    /// Index of the next sample to push.
    next: u64,
    /// Generation ends at this index: the first whole batch at or after the end of the
    /// measurement, so every batch is full.
    stop_at: Option<u64>,
}

impl Generator {
    /// Samples due by `now` (one per ms), capped at [`Generator::stop_at`], which is fixed at
    /// the first call at or after `end`.
    fn due(&mut self, now: Instant, end: Option<Instant>, batch: u64) -> u64 {
        let ms = |t: Instant| u64::try_from(t.saturating_duration_since(self.start).as_millis());
        let due = ms(now).unwrap_or(u64::MAX);
        if self.stop_at.is_none()
            && let Some(end) = end
            && now >= end
        {
            let at_end = ms(end).unwrap_or(u64::MAX);
            self.stop_at = Some(at_end.div_ceil(batch.max(1)) * batch.max(1));
        }
        self.stop_at.map_or(due, |s| due.min(s))
    }

    fn done(&self) -> bool {
        self.stop_at == Some(self.next)
    }
}

impl LinkAgent {
    async fn run(
        self,
        welcomed: oneshot::Sender<()>,
        started: oneshot::Sender<()>,
    ) -> AgentOutcome {
        let mut out = AgentOutcome::default();
        if let Err(e) = self.session(&mut out, welcomed, started).await {
            out.problem(format!("{e:#}"));
        }
        out
    }

    /// Set up spool, batcher and link as the agent's service does, run until the spool is
    /// drained after the measurement (or the drain time is over), then shut them down and
    /// collect what the client reported.
    async fn session(
        &self,
        out: &mut AgentOutcome,
        welcomed: oneshot::Sender<()>,
        started: oneshot::Sender<()>,
    ) -> anyhow::Result<()> {
        let spool = Arc::new(
            Spool::open(&self.spool_dir, DEFAULT_SPOOL_LIMIT_BYTES)
                .with_context(|| format!("cannot open the spool {}", self.spool_dir.display()))?,
        );
        let (events_tx, mut events) = mpsc::unbounded_channel();
        let (ring, ring_rx) = telemetry::<TelemetrySample<N_CHANNELS>>(1 << 16);
        let mut bc = BatchConfig::new(channel_layout(Role::Home, 1), SAMPLE_RATE_HZ);
        bc.batch_samples = self.batch_samples;
        // Full batches are cut when full; a partial one only after this age (a gap, the end).
        bc.max_batch_age = bc.max_batch_age.max(self.batch_period * 2);
        bc.batch_events = Some(events_tx.clone());
        let batcher = spawn_batcher(ring_rx, bc, spool.clone())?;
        let mut lc = LinkConfig::new(self.ws_url.clone(), self.setup.token.clone());
        lc.agent_version = format!("tandem bench-ingest {}", env!("CARGO_PKG_VERSION"));
        lc.capabilities
            .extend(["role:home", "dof:1", "til_v1", "tool_v1"].map(str::to_owned));
        lc.max_in_flight = self.max_in_flight;
        lc.batch_events = Some(events_tx);
        let mut link = spawn_link(lc, spool.clone(), batcher.notify.clone());
        let spool_full = batcher.spool_full_samples.clone();
        let mut batcher = Some(batcher);
        let mut traces: HashMap<u64, BatchTrace> = HashMap::new();

        let result = self
            .serve(
                out,
                &mut link,
                &spool,
                &mut batcher,
                &ring,
                &mut events,
                &mut traces,
                welcomed,
                started,
            )
            .await;

        // Flush and stop the batcher, close the link; then every event is in the channel.
        if let Some(b) = batcher.take() {
            b.finish().await;
        }
        let status = link.status.borrow().clone();
        link.shutdown().await;
        while let Some(e) = events.recv().await {
            self.on_event(e, &mut traces, out);
        }
        result?;

        if status.connections > 1 {
            out.problem(format!(
                "the link reconnected {} times (last error: {})",
                status.connections - 1,
                status.last_error.as_deref().unwrap_or("none")
            ));
        }
        let full = *spool_full.borrow();
        if full > 0 {
            out.problem(format!(
                "{full} samples not spooled (spool full or failing)"
            ));
        }
        let mut seqs: Vec<_> = traces.keys().copied().collect();
        seqs.sort_unstable();
        for seq in seqs {
            let t = &traces[&seq];
            let Some(acked) = t.acked else { continue };
            match (t.samples, t.cut, t.sent) {
                (Some(n), Some(cut), Some(sent)) => out.acked.push(Acked {
                    n,
                    cut,
                    sent,
                    acked,
                }),
                _ => out.problem(format!("batch {seq} acked without a reported cut and send")),
            }
        }
        Ok(())
    }

    /// The agent's service loop, reduced to what a TOOL home agent without a robot does.
    async fn serve(
        &self,
        out: &mut AgentOutcome,
        link: &mut LinkHandle,
        spool: &Spool,
        batcher: &mut Option<Batcher>,
        ring: &TelemetryTx<TelemetrySample<N_CHANNELS>>,
        events: &mut mpsc::UnboundedReceiver<BatchEvent>,
        traces: &mut HashMap<u64, BatchTrace>,
        welcomed: oneshot::Sender<()>,
        started: oneshot::Sender<()>,
    ) -> anyhow::Result<()> {
        let sid = self.setup.session_id;
        let batch = self.batch_samples as u64;
        let mut welcomed = Some(welcomed);
        let mut started = Some(started);
        let mut status: watch::Receiver<_> = link.status.clone();
        let mut generator: Option<Generator> = None;
        let mut poll = tokio::time::interval(GENERATOR_POLL);
        poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let report = |link: &LinkHandle, state: AgentState| {
            if link
                .report(AgentMessage::StateChange {
                    session_id: Some(sid),
                    state,
                    detail: None,
                })
                .is_err()
            {
                tracing::warn!(session_id = sid, "report queue full; state change dropped");
            }
        };
        loop {
            let give_up = self.phases.give_up.get().copied();
            let generating = generator.as_ref().is_some_and(|g| !g.done());
            tokio::select! {
                c = link.control.recv() => match c {
                    None => bail!("the link ended"),
                    Some(Control::SessionAssigned { session_id, .. }) if session_id == sid => {
                        report(link, AgentState::Ready);
                    }
                    Some(Control::Start { session_id }) if session_id == sid && started.is_some() => {
                        report(link, AgentState::Running);
                        generator = Some(Generator { start: Instant::now(), next: 0, stop_at: None });
                        if let Some(s) = started.take() {
                            let _ = s.send(());
                        }
                    }
                    Some(Control::Stop { session_id, outcome }) if session_id == sid => {
                        out.problem(format!("the server stopped the session ({outcome})"));
                        if let Some(g) = generator.as_mut() {
                            g.stop_at = Some(g.next);
                        }
                    }
                    Some(Control::EStop { reason, .. }) => {
                        out.problem(format!("e-stop from the server: {reason}"));
                    }
                    Some(_) => {}
                },
                Some(e) = events.recv() => self.on_event(e, traces, out),
                Ok(()) = status.changed() => {
                    if status.borrow_and_update().connected
                        && let Some(w) = welcomed.take()
                    {
                        let _ = w.send(());
                    }
                }
                _ = poll.tick(), if generating => {
                    if let Some(g) = generator.as_mut() {
                        let due = g.due(Instant::now(), self.phases.end.get().copied(), batch);
                        while g.next < due {
                            let index = g.next;
                            if !ring.push(TelemetrySample { session_id: sid, index, values: sample(index) }) {
                                out.problem(format!("telemetry ring full at sample {index}"));
                            }
                            out.generated_samples += 1;
                            g.next += 1;
                        }
                    }
                }
                () = async { tokio::time::sleep_until(give_up.expect("guarded").into()).await }, if give_up.is_some() => {
                    // Drain time is over: whatever is unacked now is lost.
                    return Ok(());
                }
            }
            if generator.as_ref().is_some_and(Generator::done) {
                // The batcher's flush of a partial batch (none expected) before the last check.
                if let Some(b) = batcher.take() {
                    b.finish().await;
                }
                if spool.is_empty() {
                    return Ok(());
                }
            }
        }
    }

    fn on_event(
        &self,
        e: BatchEvent,
        traces: &mut HashMap<u64, BatchTrace>,
        out: &mut AgentOutcome,
    ) {
        let sid = self.setup.session_id;
        match e {
            BatchEvent::Spooled {
                key, samples, at, ..
            } if key.0 == sid => {
                let t = traces.entry(key.1).or_default();
                t.samples = Some(samples);
                t.cut = Some(at);
            }
            BatchEvent::Sent { key, at } if key.0 == sid => {
                let t = traces.entry(key.1).or_default();
                t.sends += 1;
                if t.acked.is_none() {
                    t.sent = Some(at);
                }
            }
            BatchEvent::Acked { key, at, .. } if key.0 == sid => match traces.get_mut(&key.1) {
                Some(t) if t.acked.is_some() => out.duplicate_acks += 1,
                Some(t) if t.sends > 0 => t.acked = Some(at),
                _ => out.problem(format!("ack for batch {}, which was never sent", key.1)),
            },
            BatchEvent::Rejected { key, .. } => {
                out.rejected += 1;
                out.problem(format!(
                    "batch {:?} rejected by the server (reason in the log)",
                    key
                ));
            }
            other => out.problem(format!("event for another session: {other:?}")),
        }
    }
}

/// Encoder resolution of the simulated robot's joint, rad (`lar_core::sim::sensors`).
const ENCODER_RAD: f64 = std::f64::consts::TAU / 1_048_576.0;
/// Its link, m: the handle's y is `LINK_M · sin θ` of the quantised angle.
const LINK_M: f64 = 0.27;
/// Force sensor quantum, N (ATI Gamma-like, 1/40 N) and its noise, N rms.
const FORCE_QUANTUM_N: f64 = 1.0 / 40.0;
const FORCE_NOISE_N: f64 = 0.05;

/// Sample `index` of the simulated replay (`t_s, y_m, fy_n, target_y_m, shaping`): a 0.5 Hz,
/// 5 cm target motion tracked with a small lag, read like the sim driver's sensors (the
/// position through a quantised joint encoder, the force with noise and the sensor's
/// quantum), and the patient force the impedance would need (cheap closed forms, so
/// generation stays a small part of the generator's CPU). The stored bytes per sample depend
/// on these statistics, so they are a robot's, not a smooth function's.
fn sample(index: u64) -> [f64; N_CHANNELS] {
    let w = std::f64::consts::TAU * 0.5;
    let t_s = index as f64 / SAMPLE_RATE_HZ;
    let (s, c) = (w * t_s).sin_cos();
    let target_y_m = 0.05 * s;
    let y_true_m = target_y_m - 0.002 * c;
    let theta = ((y_true_m / LINK_M).asin() / ENCODER_RAD).round() * ENCODER_RAD;
    let y_m = LINK_M * theta.sin();
    // m·ÿ + b·ẏ + k·y with the thesis' (3.29) impedance.
    let fy_n = -3.89 * w * w * target_y_m + 160.14 * 0.05 * w * c + 3467.36 * y_true_m;
    // Deterministic noise: a splitmix64 hash of the index, uniform with the sensor's rms.
    let mut h = index.wrapping_add(0x9e37_79b9_7f4a_7c15);
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^= h >> 31;
    let uniform = (h >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
    let noisy_n = fy_n + uniform * FORCE_NOISE_N * 12f64.sqrt();
    let fy_n = (noisy_n / FORCE_QUANTUM_N).round() * FORCE_QUANTUM_N;
    [t_s, y_m, fy_n, target_y_m, 0.0]
}

/// User + system CPU time of `/proc/<pid>`, s (`pid` may be `self`).
fn proc_cpu_s(pid: &str) -> anyhow::Result<f64> {
    let path = format!("/proc/{pid}/stat");
    let stat = std::fs::read_to_string(&path).with_context(|| format!("cannot read {path}"))?;
    // Fields after the command name (which may contain spaces) start at field 3 (state);
    // utime and stime are fields 14 and 15.
    let rest = stat
        .rsplit_once(')')
        .map(|(_, r)| r)
        .ok_or_else(|| anyhow!("unexpected {path}"))?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let field = |i: usize| -> anyhow::Result<f64> {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .ok_or_else(|| anyhow!("unexpected {path}"))
    };
    Ok((field(11)? + field(12)?) / USER_HZ)
}

/// (`VmHWM`, `VmRSS`) of the process, MiB.
fn proc_rss_mib(pid: u32) -> anyhow::Result<(f64, f64)> {
    let path = format!("/proc/{pid}/status");
    let status = std::fs::read_to_string(&path).with_context(|| format!("cannot read {path}"))?;
    let kib = |key: &str| -> anyhow::Result<f64> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .ok_or_else(|| anyhow!("no {key} in {path}"))
    };
    Ok((kib("VmHWM:")? / 1024.0, kib("VmRSS:")? / 1024.0))
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let l = Latency::of((1..=1000).map(f64::from).collect());
        assert_eq!(
            (l.p50_ms, l.p99_ms, l.p999_ms, l.max_ms),
            (500.0, 990.0, 999.0, 1000.0)
        );
        assert_eq!(Latency::of(Vec::new()).n, 0);
    }

    #[test]
    fn the_generated_samples_fit_the_home_agents_layout_and_time_base() {
        assert_eq!(channel_layout(Role::Home, 1).len(), N_CHANNELS);
        let s = sample(300);
        assert!((s[0] - 0.3).abs() < 1e-12, "t_s is the sample index in ms");
        assert!(s.iter().all(|v| v.is_finite()));
        assert_eq!(s[4], 0.0, "no shaping");
    }

    #[test]
    fn generation_ends_on_a_whole_batch() {
        let start = Instant::now();
        let mut g = Generator {
            start,
            next: 0,
            stop_at: None,
        };
        let end = start + Duration::from_millis(1234);
        let at = |ms| start + Duration::from_millis(ms);
        assert_eq!(g.due(at(500), Some(end), 100), 500);
        assert_eq!(g.stop_at, None);
        assert_eq!(g.due(at(1235), Some(end), 100), 1235);
        assert_eq!(g.stop_at, Some(1300));
        assert_eq!(g.due(at(6000), Some(end), 100), 1300);
        g.next = 1300;
        assert!(g.done());
    }

    #[test]
    fn own_cpu_time_is_readable() {
        assert!(proc_cpu_s("self").expect("readable") >= 0.0);
        let (peak, now) = proc_rss_mib(std::process::id()).expect("readable");
        assert!(peak >= now && now > 0.0);
    }
}
