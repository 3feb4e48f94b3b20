//! `server bench-ingest`: sustained telemetry ingest of N simulated home agents at 1 kHz.
//!
//! 1. A fresh database (the bench's own directory); one therapist created there (the admin
//!    path), then the real server started as a child: `<server> serve --bind 127.0.0.1:0
//!    --database … --no-web`. Its address is read from its `serving addr=…` log line.
//! 2. Through the REST API: per agent a patient, a home agent (token), an approved
//!    screwdriving prescription and a TOOL session.
//! 3. Each simulated agent connects to `/api/v1/agents/ws` with its token and speaks the real
//!    protocol (`lar_core::protocol::link`): `hello`, answers the prescription dispatch,
//!    heartbeats; when the session is started (`session_assigned` + `start`) it reports
//!    `state_change{running}` and cuts a [`TelemetryFrame`] of `batch_ms` samples every
//!    `batch_ms` (channels of a 1-DOF TOOL home agent: `t_s, y_m, fy_n, target_y_m`, f64), with at
//!    most `max_in_flight` unacknowledged like the real agent's window. Each ack's latency is
//!    measured from the send (and from the cut, which adds any wait for the window).
//! 4. After the warm-up (excluded from every figure) the run is measured for `seconds`; then
//!    generation stops and outstanding acks are awaited for up to `drain_s`.
//! 5. The database is checked: per session, stored blocks = acknowledged batches, stored
//!    samples = acknowledged samples, no (session, seq) twice.
//!
//! Server CPU is `utime + stime` from `/proc/<pid>/stat` over the measured window, memory the
//! peak resident set (`VmHWM` of `/proc/<pid>/status`). Linux only.
//!
//! Owns the load generator and the report. Must not touch server internals: it talks to the
//! child over HTTP and websockets only, and reads the database only through `crate::db`.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use futures_util::{SinkExt, StreamExt};
use lar_core::protocol::link::{
    AgentMessage, AgentState, LINK_VERSION, MAX_MESSAGE_BYTES, SampleType, ServerMessage,
    TelemetryFrame,
};
use serde::Serialize;
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

use crate::auth::password::HashParams;
use crate::config::BenchIngestArgs;
use crate::db;

/// Sample rate of the simulated agents, Hz (the agent's loop rate).
pub const SAMPLE_RATE_HZ: f64 = 1000.0;
/// `/proc/<pid>/stat` times are in USER_HZ clock ticks, fixed at 100 per second by the Linux
/// ABI (independent of the kernel's CONFIG_HZ).
const USER_HZ: f64 = 100.0;
const EMAIL: &str = "bench@tandem.example";
const PASSWORD: &str = "bench-ingest password";
/// The channels of a 1-DOF TOOL home agent (`docs/protocol.md`, telemetry channels).
const CHANNELS: [&str; 4] = ["t_s", "y_m", "fy_n", "target_y_m"];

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
    pub server: ServerUsage,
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
    /// `verified` and ack p99 ≤ 50 ms.
    pub target_met: bool,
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
            "bench-ingest: {} agents × {} Hz, batches of {} samples every {} ms, window {}, {} s measured after {} s warm-up\n",
            self.agents,
            SAMPLE_RATE_HZ,
            self.batch_samples,
            self.batch_ms,
            self.max_in_flight,
            self.seconds,
            self.warmup_s
        );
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
        let mut outcomes: Vec<_> = self.server.batches_by_outcome.iter().collect();
        outcomes.sort();
        out += &format!(
            "{:<24} {outcomes:?} in {} commits ({:.1} batches per commit) {:?}\n",
            "server batches",
            self.server.ingest_commits,
            self.server.batches_per_commit,
            self.server.serve_args
        );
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
        for p in &self.problems {
            out += &format!("problem: {p}\n");
        }
        out += &format!(
            "verified (every acked sample stored exactly once, none lost): {}\ntarget (verified and ack p99 ≤ 50 ms): {}\n",
            self.verified, self.target_met
        );
        out
    }
}

/// Run the benchmark.
pub async fn run(args: &BenchIngestArgs) -> anyhow::Result<Report> {
    let loadavg_before = loadavg();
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
    let db_path = dir.join("bench.db");
    if db_path.exists() {
        bail!(
            "{} exists; the bench needs a fresh database",
            db_path.display()
        );
    }
    let db_url = format!("sqlite://{}", db_path.display());
    {
        let pool = db::connect(&db_url).await?;
        crate::auth::create_therapist(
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
        None => std::env::current_exe().context("cannot find the server executable")?,
    };
    let mut child = Child::start(&bin, &db_url, &args.serve_arg).await?;
    let result = drive(args, batch_samples, &mut child, &db_url).await;
    let usage_tail = child.stop().await;
    let mut report = result?;
    report.server.warn_lines = usage_tail.0;
    report.server.log_tail = usage_tail.1;
    report.loadavg_before = loadavg_before;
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
    generated_samples: u64,
    acked: Vec<Acked>,
    duplicate_acks: u64,
    rejected: u64,
    error: Option<String>,
}

async fn drive(
    args: &BenchIngestArgs,
    batch_samples: usize,
    child: &mut Child,
    db_url: &str,
) -> anyhow::Result<Report> {
    let base = format!("http://{}", child.addr);
    let ws_url = format!("ws://{}/api/v1/agents/ws", child.addr);
    let api = Api::login(&base).await?;
    let mut setups = Vec::new();
    for i in 0..args.agents {
        setups.push(api.agent_with_session(i).await?);
    }

    // Connect every agent; each reports when welcomed, then waits for its session's start.
    let phases = Arc::new(Phases::default());
    let mut welcomed = Vec::new();
    let mut started = Vec::new();
    let mut tasks = Vec::new();
    for s in &setups {
        let (w_tx, w_rx) = tokio::sync::oneshot::channel();
        let (s_tx, s_rx) = tokio::sync::oneshot::channel();
        welcomed.push(w_rx);
        started.push(s_rx);
        let sim = SimAgent {
            ws_url: ws_url.clone(),
            setup: s.clone(),
            batch_samples,
            batch_period: Duration::from_millis(args.batch_ms),
            max_in_flight: usize::try_from(args.max_in_flight).unwrap_or(usize::MAX),
            phases: phases.clone(),
        };
        tasks.push(tokio::spawn(sim.run(w_tx, s_tx)));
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
    let cpu0 = proc_cpu_s(&child.pid.to_string())?;
    let gen0 = proc_cpu_s("self")?;
    tokio::time::sleep_until(end.into()).await;
    let cpu1 = proc_cpu_s(&child.pid.to_string())?;
    let gen1 = proc_cpu_s("self")?;
    let window_s = end.duration_since(warmup_end).as_secs_f64();
    let (rss_peak_mib, rss_end_mib) = proc_rss_mib(child.pid)?;

    let mut outcomes = Vec::new();
    for t in tasks {
        outcomes.push(t.await.unwrap_or_else(|e| AgentOutcome {
            error: Some(format!("agent task failed: {e}")),
            ..AgentOutcome::default()
        }));
    }
    let (batches_by_outcome, ingest_commits) = api.batch_outcomes().await.unwrap_or_default();
    let committed_batches = batches_by_outcome.get("stored").copied().unwrap_or(0)
        + batches_by_outcome.get("duplicate").copied().unwrap_or(0);
    let loadavg_after = loadavg();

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
    pool.close().await;
    let lost = generated.saturating_sub(acked_samples);
    let verified = problems.is_empty() && lost == 0 && duplicate_blocks == 0;
    let ack_latency = Latency::of(ack_ms);
    Ok(Report {
        agents: args.agents,
        seconds: args.seconds,
        warmup_s: args.warmup_s,
        batch_ms: args.batch_ms,
        batch_samples,
        max_in_flight: args.max_in_flight,
        offered_samples_per_s: f64::from(args.agents) * SAMPLE_RATE_HZ,
        sustained_samples_per_s: window_samples as f64 / window_s,
        target_met: verified && ack_latency.n > 0 && ack_latency.p99_ms <= 50.0,
        ack_latency,
        batch_age_at_ack: Latency::of(age_ms),
        server: ServerUsage {
            pid: child.pid,
            cpu_s: cpu1 - cpu0,
            cpu_percent: (cpu1 - cpu0) / window_s * 100.0,
            rss_peak_mib,
            rss_end_mib,
            batches_by_outcome,
            ingest_commits,
            batches_per_commit: committed_batches as f64 / ingest_commits.max(1) as f64,
            serve_args: args.serve_arg.clone(),
            warn_lines: 0,
            log_tail: Vec::new(),
        },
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

/// The REST calls of the set-up, as the signed-in bench therapist.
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

    /// `tandem_agent_batches_total` by outcome, and `tandem_agent_ingest_commits_total`.
    async fn batch_outcomes(&self) -> anyhow::Result<(HashMap<String, u64>, u64)> {
        let text = self
            .client
            .get(format!("{}/metrics", self.base))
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

/// One simulated home agent: the link protocol of `agent::server_link` (hello, heartbeats,
/// validation answers, a bounded in-flight window, ack bookkeeping) without the robot.
struct SimAgent {
    ws_url: String,
    setup: AgentSetup,
    batch_samples: usize,
    batch_period: Duration,
    max_in_flight: usize,
    phases: Arc<Phases>,
}

/// A cut batch waiting for the window or for its ack.
struct Pending {
    n: u64,
    cut: Instant,
    sent: Option<Instant>,
    bytes: Option<Vec<u8>>,
}

impl SimAgent {
    async fn run(
        self,
        welcomed: tokio::sync::oneshot::Sender<()>,
        started: tokio::sync::oneshot::Sender<()>,
    ) -> AgentOutcome {
        let mut out = AgentOutcome::default();
        if let Err(e) = self.session(&mut out, welcomed, started).await {
            out.error = Some(format!("{e:#}"));
        }
        out
    }

    async fn session(
        &self,
        out: &mut AgentOutcome,
        welcomed: tokio::sync::oneshot::Sender<()>,
        started: tokio::sync::oneshot::Sender<()>,
    ) -> anyhow::Result<()> {
        let mut req = self.ws_url.as_str().into_client_request()?;
        req.headers_mut().insert(
            "authorization",
            format!("Bearer {}", self.setup.token).parse()?,
        );
        let config = WebSocketConfig::default()
            .max_message_size(Some(MAX_MESSAGE_BYTES))
            .max_frame_size(Some(MAX_MESSAGE_BYTES));
        let (ws, _) = tokio::time::timeout(
            Duration::from_secs(30),
            tokio_tungstenite::connect_async_with_config(req, Some(config), true),
        )
        .await
        .map_err(|_| anyhow!("connect timed out"))??;
        let (mut sink, mut stream) = ws.split();
        let send_json = |m: &AgentMessage| -> anyhow::Result<Message> {
            Ok(Message::text(serde_json::to_string(m)?))
        };
        sink.send(send_json(&AgentMessage::Hello {
            protocol_version: LINK_VERSION,
            agent_version: format!("bench-ingest {}", env!("CARGO_PKG_VERSION")),
            capabilities: ["telemetry_v1", "role:home", "dof:1", "tool_v1"]
                .map(str::to_owned)
                .to_vec(),
            agent_id: None,
            til_endpoint: None,
        })?)
        .await?;

        let mut welcomed = Some(welcomed);
        let mut started = Some(started);
        let mut heartbeat: Option<tokio::time::Interval> = None;
        let mut cutter: Option<tokio::time::Interval> = None;
        let mut generating = false;
        let mut next_sample = 0u64;
        let mut next_seq = 0u64;
        // seq → batch, in seq order; `sent_upto` = number of leading batches sent.
        let mut pending: VecDeque<(u64, Pending)> = VecDeque::new();
        let mut in_flight: HashMap<u64, Pending> = HashMap::new();
        let mut acked_seqs = std::collections::HashSet::new();
        let channels: Vec<String> = CHANNELS.map(str::to_owned).to_vec();
        loop {
            let give_up = self.phases.give_up.get().copied();
            tokio::select! {
                msg = stream.next() => {
                    let Some(msg) = msg else { bail!("the server closed the connection") };
                    let text = match msg? {
                        Message::Text(t) => t,
                        Message::Close(c) => bail!("the server closed the connection: {c:?}"),
                        _ => continue,
                    };
                    match serde_json::from_str::<ServerMessage>(&text)? {
                        ServerMessage::Welcome { heartbeat_interval_ms, .. } => {
                            let mut hb = tokio::time::interval(Duration::from_millis(heartbeat_interval_ms.max(100)));
                            hb.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                            heartbeat = Some(hb);
                            if let Some(w) = welcomed.take() {
                                let _ = w.send(());
                            }
                        }
                        ServerMessage::PrescriptionDispatch(p) => {
                            sink.send(send_json(&AgentMessage::PrescriptionValidation {
                                prescription_id: p.prescription_id,
                                version: p.version,
                                accepted: true,
                                error: None,
                            })?).await?;
                        }
                        ServerMessage::Start { session_id } if session_id == self.setup.session_id && !generating && started.is_some() => {
                            sink.send(send_json(&AgentMessage::StateChange {
                                session_id: Some(session_id),
                                state: AgentState::Running,
                                detail: None,
                            })?).await?;
                            let mut c = tokio::time::interval(self.batch_period);
                            // The loop keeps its 1 kHz: after a stall, batches are cut back to back.
                            c.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
                            c.tick().await;
                            cutter = Some(c);
                            generating = true;
                            if let Some(s) = started.take() {
                                let _ = s.send(());
                            }
                        }
                        ServerMessage::TelemetryAck { session_id, seq } if session_id == self.setup.session_id => {
                            let now = Instant::now();
                            if let Some(p) = in_flight.remove(&seq) {
                                acked_seqs.insert(seq);
                                out.acked.push(Acked { n: p.n, cut: p.cut, sent: p.sent.unwrap_or(p.cut), acked: now });
                            } else if acked_seqs.contains(&seq) {
                                out.duplicate_acks += 1;
                            } else {
                                bail!("ack for batch {seq}, which was never sent");
                            }
                        }
                        ServerMessage::TelemetryReject { seq, error, .. } => {
                            out.rejected += 1;
                            in_flight.remove(&seq);
                            bail!("batch {seq} rejected: {}: {}", error.field, error.reason);
                        }
                        ServerMessage::Error { code, message } => bail!("server error {code}: {message}"),
                        _ => {}
                    }
                }
                _ = async { heartbeat.as_mut().expect("guarded").tick().await }, if heartbeat.is_some() => {
                    sink.send(send_json(&AgentMessage::Heartbeat { t_ms: db::now_ms() })?).await?;
                }
                _ = async { cutter.as_mut().expect("guarded").tick().await }, if generating => {
                    let cut = Instant::now();
                    if self.phases.end.get().is_some_and(|end| cut >= *end) {
                        generating = false;
                        cutter = None;
                    } else {
                        let frame = signal_frame(self.setup.session_id, next_seq, next_sample, self.batch_samples, &channels);
                        let bytes = frame.encode().map_err(|e| anyhow!("encoding a frame: {e}"))?;
                        let n = self.batch_samples as u64;
                        pending.push_back((next_seq, Pending { n, cut, sent: None, bytes: Some(bytes) }));
                        out.generated_samples += n;
                        next_seq += 1;
                        next_sample += n;
                    }
                }
                () = async { tokio::time::sleep_until(give_up.expect("guarded").into()).await }, if give_up.is_some() => {
                    // Drain time is over: whatever is unacked now is lost.
                    break;
                }
            }
            // Fill the window in seq order.
            while in_flight.len() < self.max_in_flight {
                let Some((seq, mut p)) = pending.pop_front() else {
                    break;
                };
                let Some(bytes) = p.bytes.take() else {
                    continue;
                };
                p.sent = Some(Instant::now());
                in_flight.insert(seq, p);
                sink.send(Message::binary(bytes)).await?;
            }
            if started.is_none() && !generating && pending.is_empty() && in_flight.is_empty() {
                break;
            }
        }
        let _ = sink.send(Message::Close(None)).await;
        Ok(())
    }
}

/// One batch of the simulated replay: a 0.5 Hz, 5 cm target motion tracked with a small lag,
/// and the patient force the impedance would need (cheap closed forms, so generation stays a
/// small part of the generator's CPU).
fn signal_frame(
    session_id: i64,
    seq: u64,
    first_sample: u64,
    n: usize,
    channels: &[String],
) -> TelemetryFrame {
    let mut t = Vec::with_capacity(n);
    let mut y = Vec::with_capacity(n);
    let mut fy = Vec::with_capacity(n);
    let mut target = Vec::with_capacity(n);
    let w = std::f64::consts::TAU * 0.5;
    for k in 0..n as u64 {
        let t_s = (first_sample + k) as f64 / SAMPLE_RATE_HZ;
        let (s, c) = (w * t_s).sin_cos();
        let target_y_m = 0.05 * s;
        let y_m = target_y_m - 0.002 * c;
        t.push(t_s);
        y.push(y_m);
        target.push(target_y_m);
        // m·ÿ + b·ẏ + k·y with the thesis' (3.29) impedance.
        fy.push(-3.89 * w * w * target_y_m + 160.14 * 0.05 * w * c + 3467.36 * y_m);
    }
    TelemetryFrame {
        session_id,
        seq,
        first_sample,
        sample_rate_hz: SAMPLE_RATE_HZ,
        sample_type: SampleType::F64,
        channels: channels.to_vec(),
        columns: vec![t, y, fy, target],
    }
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
    fn the_simulated_frame_is_valid_and_continues_the_sample_index() {
        let ch: Vec<String> = CHANNELS.map(str::to_owned).to_vec();
        let f = signal_frame(7, 3, 300, 100, &ch);
        let decoded = TelemetryFrame::decode(&f.encode().expect("encodes")).expect("decodes");
        assert_eq!(decoded.n_samples(), 100);
        assert!((decoded.columns[0][0] - 0.3).abs() < 1e-12);
        assert!(decoded.columns.iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn own_cpu_time_is_readable() {
        assert!(proc_cpu_s("self").expect("readable") >= 0.0);
        let (peak, now) = proc_rss_mib(std::process::id()).expect("readable");
        assert!(peak >= now && now > 0.0);
    }
}
