//! The `tandem` command line (`clap`): `tandem demo`, `tandem bench-ingest` and
//! `tandem bench-codec`. Owns the
//! flags and their defaults and limits; the work is in [`crate::demo`] and [`crate::bench`].

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use server::config::WebArgs;

#[derive(Debug, Parser)]
#[command(
    name = "tandem",
    version,
    about = "Tandem developer tools: the demo clinic and load benchmarks"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// A self-contained demonstration: fresh database, demo therapist, three patients, real
    /// `agent` processes on simulated robots, and the dashboard.
    Demo(DemoArgs),
    /// Load test of telemetry ingest: starts the `server` binary as a `serve` child process
    /// on a fresh database and drives in-process home agents (the agent's own link client,
    /// spool and batcher; 1 kHz TOOL telemetry) over loopback; prints throughput, ack
    /// latency, the server's CPU and memory, and verifies in the database that every
    /// acknowledged sample is stored exactly once.
    BenchIngest(BenchIngestArgs),
    /// The stored block codec on a real recording: re-encodes every block of a database (e.g.
    /// the demo's `data/demo-*.db`) raw (`TDB1`) and compact (`TDB2`), checks that each
    /// decodes to the same bits, and prints bytes per sample and encode and decode speed.
    BenchCodec(BenchCodecArgs),
}

#[derive(Debug, Clone, Args)]
pub struct BenchCodecArgs {
    /// The database whose recordings to use (`sqlite://…`), opened as the server opens it
    /// (migrated if older); its blocks are only read.
    #[arg(long)]
    pub database: String,
    /// Timed passes over all blocks (the median pass is reported).
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub repeat: u32,
    #[arg(long, default_value_t = false)]
    pub json: bool,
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
    /// Clinic writes under ingest load: this many extra TOOL sessions (of patients whose agents
    /// stay offline) are started and stopped through the REST API, spread over the measured
    /// window; every call's status and latency is reported.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=10_000))]
    pub rest_sessions: u32,
    #[arg(long, default_value_t = false)]
    pub json: bool,
    /// Directory for the bench database (default: a fresh temporary directory, removed after).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Where the agents' spools go: one temporary directory each, removed after. Default:
    /// `/dev/shm` where it exists (memory: in a clinic each agent fsyncs its spool on its own
    /// disk; a hundred of them on the server's disk would queue the server's commits behind
    /// thousands of fsyncs a second), else the system's temporary directory.
    #[arg(long)]
    pub spool_dir: Option<PathBuf>,
    /// The `server` binary to start as the child (default: `server` next to this `tandem`
    /// binary, built with cargo first when missing under `cargo run`).
    #[arg(long)]
    pub server_bin: Option<PathBuf>,
    /// Extra argument for the child's `serve` (repeatable), e.g.
    /// `--serve-arg=--ingest-max-group-batches=1`.
    #[arg(long, allow_hyphen_values = true)]
    pub serve_arg: Vec<String>,
    /// A PostgreSQL server to bench on (`postgres://USER:PASSWORD@HOST:PORT/DB`, any database
    /// there): the bench creates a fresh database on it, runs the same load on one SQLite
    /// server first for comparison (unless `--no-sqlite-baseline`), and prints both reports.
    #[arg(long)]
    pub database: Option<String>,
    /// `server serve` replicas sharing the PostgreSQL database, the agents spread evenly over
    /// them (needs `--database postgres://…` and `--nats-url` beyond 1).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub replicas: u32,
    /// The replicas' NATS server (`nats://HOST:PORT`).
    #[arg(long)]
    pub nats_url: Option<String>,
    /// With `--database postgres://…`: skip the SQLite run of the same load.
    #[arg(long, default_value_t = false)]
    pub no_sqlite_baseline: bool,
}

#[derive(Debug, Clone, Args)]
pub struct DemoArgs {
    /// Address to listen on; port 0 picks a free port (the chosen address is printed as
    /// `TANDEM_DEMO_URL=http://…` on standard output).
    #[arg(long, env = "TANDEM_BIND", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Directory for the demo database and the agents' spools (default: `./data`); each run
    /// creates `demo-<unix time>.db` and `demo-<unix time>-agents/` there.
    #[arg(long, default_value = "data")]
    pub data_dir: PathBuf,
    /// The `agent` binary (default: next to this `tandem` binary, built with cargo first when
    /// missing under `cargo run`).
    #[arg(long, env = "TANDEM_AGENT_BIN")]
    pub agent_bin: Option<PathBuf>,
    /// Do not build `web/dist` when it is missing.
    #[arg(long, default_value_t = false)]
    pub no_build_web: bool,
    #[command(flatten)]
    pub web: WebArgs,
}
