//! Command line and environment configuration (`clap`, every option also an environment
//! variable). Owns the defaults and their limits; knows nothing about HTTP or SQL.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{ArgAction, Args, Parser, Subcommand};

use crate::auth::password::HashParams;

#[derive(Debug, Parser)]
#[command(name = "server", version, about = "Tandem hospital server")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the REST API.
    Serve(ServeArgs),
    /// Administrative tasks on the database.
    #[command(subcommand)]
    Admin(AdminCommand),
    /// A self-contained demonstration: fresh database, demo therapist, three patients, real
    /// `agent` processes on simulated robots, and the dashboard.
    Demo(DemoArgs),
    /// Load test of telemetry ingest: starts this binary as a `serve` child process on a
    /// fresh database and drives simulated home agents (real link protocol, 1 kHz TOOL
    /// telemetry) over loopback; prints throughput, ack latency, the server's CPU and memory,
    /// and verifies in the database that every acknowledged sample is stored exactly once.
    BenchIngest(BenchIngestArgs),
}

#[derive(Debug, Clone, Args)]
pub struct BenchIngestArgs {
    /// Simulated agent connections (one patient, home agent and running TOOL session each).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=2000))]
    pub agents: u32,
    /// Measured duration, s (after the warm-up).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub seconds: u64,
    /// Warm-up before the measurement, s: streamed, acknowledged and verified, but excluded
    /// from throughput, latency and CPU figures.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(0..=600))]
    pub warmup_s: u64,
    /// Batch period, ms = samples per batch at 1 kHz (the agent's default is 100).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub batch_ms: u64,
    /// Unacknowledged batches allowed per agent (the agent's default is 32).
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub max_in_flight: u64,
    /// Time allowed after the measurement for outstanding acks, s; what is still unacked then
    /// counts as lost.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=600))]
    pub drain_s: u64,
    /// Print the summary as one JSON object instead of a table.
    #[arg(long, default_value_t = false)]
    pub json: bool,
    /// Directory for the bench database (default: a fresh temporary directory, removed after).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// The `server` binary to start as the child (default: this executable).
    #[arg(long)]
    pub server_bin: Option<PathBuf>,
    /// Extra argument for the child's `serve` (repeatable), e.g.
    /// `--serve-arg=--ingest-max-group-batches=1`.
    #[arg(long, allow_hyphen_values = true)]
    pub serve_arg: Vec<String>,
}

#[derive(Debug, Clone, Args)]
pub struct WebArgs {
    /// Directory of the built dashboard (`npm run build` in `web/`), served at `/`.
    /// Default: `<workspace>/web/dist`.
    #[arg(long, env = "TANDEM_WEB_DIR")]
    pub web_dir: Option<PathBuf>,
    /// Serve the API only, no dashboard.
    #[arg(long, default_value_t = false)]
    pub no_web: bool,
}

#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    /// Address to listen on; port 0 picks a free port (the chosen address is printed as
    /// `TANDEM_DEMO_URL=http://…` on standard output).
    #[arg(long, env = "TANDEM_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Directory for the demo database and the agents' spools (default: `./data`); each run
    /// creates `demo-<unix time>.db` and `demo-<unix time>-spool/` there.
    #[arg(long, default_value = "data")]
    pub data_dir: PathBuf,
    /// The `agent` binary (default: next to this `server` binary).
    #[arg(long, env = "TANDEM_AGENT_BIN")]
    pub agent_bin: Option<PathBuf>,
    /// Do not build `web/dist` when it is missing.
    #[arg(long, default_value_t = false)]
    pub no_build_web: bool,
    #[command(flatten)]
    pub web: WebArgs,
}

#[derive(Debug, Subcommand)]
pub enum AdminCommand {
    /// Create a therapist account; the password is read from standard input (one line).
    CreateTherapist {
        #[arg(long)]
        email: String,
        #[arg(long)]
        name: String,
        #[command(flatten)]
        db: DatabaseArgs,
    },
}

#[derive(Debug, Clone, Args)]
pub struct DatabaseArgs {
    /// SQLite database URL; the file is created and migrated at start.
    #[arg(
        long = "database",
        env = "TANDEM_DATABASE_URL",
        default_value = "sqlite://data/tandem.db"
    )]
    pub database_url: String,
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "TANDEM_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    #[command(flatten)]
    pub db: DatabaseArgs,
    /// A browser session ends after this many seconds without a request.
    #[arg(long, env = "TANDEM_SESSION_IDLE_S", default_value_t = 30 * 60)]
    pub session_idle_s: u64,
    /// A browser session ends this many seconds after sign-in, whatever its use.
    #[arg(long, env = "TANDEM_SESSION_ABSOLUTE_S", default_value_t = 12 * 3600)]
    pub session_absolute_s: u64,
    /// Requests taking longer are answered 408.
    #[arg(long, env = "TANDEM_REQUEST_TIMEOUT_S", default_value_t = 30)]
    pub request_timeout_s: u64,
    /// Largest accepted request body.
    #[arg(long, env = "TANDEM_BODY_LIMIT_BYTES", default_value_t = 1 << 20)]
    pub body_limit_bytes: usize,
    /// Mark the session cookie `Secure` (leave on unless serving plain HTTP on loopback).
    #[arg(long, env = "TANDEM_COOKIE_SECURE", default_value_t = true, action = ArgAction::Set)]
    pub cookie_secure: bool,
    /// Most telemetry batches committed in one transaction (group commit of all agents'
    /// batches waiting when the writer is free; 1 = one transaction per batch).
    #[arg(long, env = "TANDEM_INGEST_MAX_GROUP_BATCHES", default_value_t = 512, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub ingest_max_group_batches: u32,
    /// How often the WAL is checkpointed into the database file while telemetry is being
    /// committed, ms (off the commit path; automatic checkpoints inside commits are off).
    #[arg(long, env = "TANDEM_INGEST_CHECKPOINT_MS", default_value_t = 5000, value_parser = clap::value_parser!(u64).range(10..=3_600_000))]
    pub ingest_checkpoint_ms: u64,
    #[command(flatten)]
    pub web: WebArgs,
}

impl WebArgs {
    /// The dashboard directory to serve, if any.
    pub fn dir(&self) -> Option<PathBuf> {
        if self.no_web {
            return None;
        }
        Some(self.web_dir.clone().unwrap_or_else(crate::web::default_dir))
    }
}

/// Runtime settings derived from the command line (tests build them directly).
#[derive(Debug, Clone)]
pub struct Settings {
    pub session_idle: Duration,
    pub session_absolute: Duration,
    pub request_timeout: Duration,
    pub body_limit_bytes: usize,
    pub cookie_secure: bool,
    /// Failed sign-ins allowed per account in any [`Settings::login_failure_window`].
    pub max_login_failures: i64,
    pub login_failure_window: Duration,
    /// Parameters for new password hashes.
    pub password_hashing: HashParams,
}

impl Settings {
    /// Production defaults: argon2id at [`HashParams::production`].
    pub fn production() -> Self {
        Self {
            session_idle: Duration::from_secs(30 * 60),
            session_absolute: Duration::from_secs(12 * 3600),
            request_timeout: Duration::from_secs(30),
            body_limit_bytes: 1 << 20,
            cookie_secure: true,
            max_login_failures: 100,
            login_failure_window: Duration::from_secs(3600),
            password_hashing: HashParams::production(),
        }
    }

    pub fn from_serve_args(args: &ServeArgs) -> Self {
        Self {
            session_idle: Duration::from_secs(args.session_idle_s),
            session_absolute: Duration::from_secs(args.session_absolute_s),
            request_timeout: Duration::from_secs(args.request_timeout_s),
            body_limit_bytes: args.body_limit_bytes,
            cookie_secure: args.cookie_secure,
            ..Self::production()
        }
    }
}
