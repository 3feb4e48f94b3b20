//! `agent`: the Tandem home agent binary. Parses the command line and boots; everything else is
//! in the `agent` library (`cli`, `rt`, `drivers`, `teleop_link`).

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    agent::cli::run(agent::cli::Cli::parse())
}
