//! Command line and environment configuration (`clap`, every option also an environment
//! variable). Owns the defaults and their limits; knows nothing about HTTP or SQL.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{ArgAction, Args, Parser, Subcommand};

use crate::auth::password::{HashLimit, HashParams};
use crate::clinic::estimates::EstimateSettings;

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
    /// Set a therapist's password, read from standard input (one line); ends their browser
    /// sessions and revokes their personal API tokens.
    SetPassword {
        #[arg(long)]
        email: String,
        #[command(flatten)]
        db: DatabaseArgs,
    },
}

#[derive(Debug, Clone, Args)]
pub struct DatabaseArgs {
    /// Database URL: `sqlite://FILE` (the file is created if missing) or
    /// `postgres://USER:PASSWORD@HOST/DATABASE` (the database must exist); migrated at start.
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
    /// NATS server of the clinic's replicas (`nats://host:4222`): live frames, agent control
    /// messages and agent presence travel between the `server serve` processes that share one
    /// PostgreSQL database (`server::cluster`). Without it this is the only replica.
    #[arg(long, env = "TANDEM_NATS_URL")]
    pub nats_url: Option<String>,
    /// This replica's name among the replicas (default: host name and process id).
    #[arg(long, env = "TANDEM_REPLICA_ID", requires = "nats_url")]
    pub replica_id: Option<String>,
    /// Most password hashes computed at once at sign-in (each holds ~19 MiB);
    /// default: one per CPU.
    #[arg(long, env = "TANDEM_PASSWORD_HASH_CONCURRENCY", value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub password_hash_concurrency: Option<u32>,
    /// How long a sign-in waits for a free hashing slot before it is answered 503, ms.
    #[arg(long, env = "TANDEM_PASSWORD_HASH_WAIT_MS", default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub password_hash_wait_ms: u64,
    /// How often the scheduler looks at automatic TOOL sessions (starts them at their time,
    /// completes them at their end, marks them missed), ms.
    #[arg(long, env = "TANDEM_SCHEDULER_INTERVAL_MS", default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=3_600_000))]
    pub scheduler_interval_ms: u64,
    /// Time between two live estimates of a running TIL session's therapist impedance, ms
    /// (at most 2 Hz; stretched to 4× an estimate's computing time when that is longer).
    #[arg(long, env = "TANDEM_LIVE_IDENTIFICATION_INTERVAL_MS", default_value_t = 500, value_parser = clap::value_parser!(u64).range(500..=60_000))]
    pub live_identification_interval_ms: u64,
    /// The live view says a TIL session has enough data when every 95 % interval of M, B and
    /// K is within ± this share of its estimate (0.1 = ±10 %).
    #[arg(long, env = "TANDEM_LIVE_IDENTIFICATION_HALF_WIDTH", default_value_t = 0.10, value_parser = half_width)]
    pub live_identification_half_width: f64,
    #[command(flatten)]
    pub web: WebArgs,
}

impl WebArgs {
    /// The dashboard directory to serve, if any.
    pub fn dir(&self) -> Option<PathBuf> {
        if self.no_web {
            return None;
        }
        Some(self.web_dir.clone().unwrap_or_else(default_web_dir))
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
    /// Sign-in attempts allowed per (client address, email) in a
    /// [`Settings::login_failure_window`] without a success; more are answered 429 until the
    /// window ends. Other clients, and the same client with other emails, are unaffected.
    pub max_login_failures: i64,
    /// Failed sign-ins allowed per client address over all emails in a window (credential
    /// stuffing from one address); successes do not count.
    pub max_client_login_failures: i64,
    pub login_failure_window: Duration,
    /// Parameters for new password hashes.
    pub password_hashing: HashParams,
    /// Bound on concurrent sign-in hashes and on the wait for one (then 503).
    pub password_hash_limit: HashLimit,
    /// The scheduler's period ([`crate::jobs::scheduler`]).
    pub scheduler_interval: Duration,
    /// The live identification's rate and "enough data" rule
    /// ([`crate::jobs::live_identification`]).
    pub live_identification: EstimateSettings,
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
            max_login_failures: 10,
            max_client_login_failures: 100,
            login_failure_window: Duration::from_secs(15 * 60),
            password_hashing: HashParams::production(),
            password_hash_limit: HashLimit::for_this_machine(),
            scheduler_interval: Duration::from_secs(1),
            live_identification: EstimateSettings::default(),
        }
    }

    pub fn from_serve_args(args: &ServeArgs) -> Self {
        Self {
            session_idle: Duration::from_secs(args.session_idle_s),
            session_absolute: Duration::from_secs(args.session_absolute_s),
            request_timeout: Duration::from_secs(args.request_timeout_s),
            body_limit_bytes: args.body_limit_bytes,
            cookie_secure: args.cookie_secure,
            password_hash_limit: HashLimit::new(
                args.password_hash_concurrency
                    .map_or_else(|| HashLimit::for_this_machine().permits(), |n| n as usize),
                Duration::from_millis(args.password_hash_wait_ms),
            ),
            scheduler_interval: Duration::from_millis(args.scheduler_interval_ms),
            live_identification: EstimateSettings {
                interval_ms: args.live_identification_interval_ms,
                half_width: args.live_identification_half_width,
            },
            ..Self::production()
        }
    }
}

/// `--live-identification-half-width`: a share in (0, 1].
fn half_width(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("must be in (0, 1], got {v}"))
    }
}

/// The default dashboard directory: `<workspace>/web/dist`, relative to this crate's sources.
pub fn default_web_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("web")
        .join("dist")
}
