//! The `agent` command line: clap definitions and the subcommand bodies. `main.rs` only parses
//! and boots. Subcommands: `bench` (real-time timing of the loop next to a bare loop). `run
//! --driver sim|udp|ati-netft` is added by the agent-run work on top of these modules.

use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use crate::rt::RealtimeRequest;
use crate::rt::bench::{BenchConfig, format_table, run_bench};

#[derive(Debug, Parser)]
#[command(name = "agent", version, about = "Tandem home agent")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Measure the 1 kHz loop's timing in real time next to a bare timing loop.
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Seconds per phase (bare loop, then the full loop).
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Loop period, µs.
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Busy-wait this long before each deadline, µs (0: sleep only).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// SCHED_FIFO priority to request (1..=99).
    #[arg(long, default_value_t = 80)]
    pub fifo_priority: i32,
    /// Do not request SCHED_FIFO or mlockall.
    #[arg(long)]
    pub no_realtime: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Run a parsed command line; errors are printed to stderr.
pub fn run(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Bench(args) => bench(&args),
    }
}

fn bench(args: &BenchArgs) -> ExitCode {
    let realtime = if args.no_realtime {
        RealtimeRequest {
            fifo_priority: None,
            lock_memory: false,
        }
    } else {
        RealtimeRequest {
            fifo_priority: Some(args.fifo_priority),
            lock_memory: true,
        }
    };
    let config = BenchConfig {
        seconds: args.seconds,
        period: Duration::from_micros(args.period_us),
        spin: Duration::from_micros(args.spin_us),
        realtime,
    };
    let report = match run_bench(config) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("agent bench: {e}");
            return ExitCode::from(2);
        }
    };
    if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("agent bench: cannot serialise report: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        print!("{}", format_table(&report));
    }
    ExitCode::SUCCESS
}
