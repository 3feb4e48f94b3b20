//! `lar`: the learn-and-replay analysis CLI. JSON on stdout, errors on stderr, non-zero exit on
//! failure. Each subcommand lives in its own module and only parses input, calls `lar_core`, and
//! returns a JSON value; printing and exit codes are handled once, here.

use clap::{Parser, Subcommand};
use lar_core::LarError;
use std::process::ExitCode;

mod bench;
mod identify;
mod simulate;

/// Learn-and-replay telerehabilitation analysis: identification, desired impedance, stability.
#[derive(Debug, Parser)]
#[command(name = "lar", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Identify the therapist's arm impedance from a session CSV (thesis 3.3, 4.3).
    Identify(identify::IdentifyArgs),
    /// Write a simulated TIL session CSV with a known arm impedance.
    Simulate(simulate::SimulateArgs),
    /// Time our identification against the scipy peer on the same CSV.
    Bench(bench::BenchArgs),
}

/// Everything a subcommand can fail with; printed once, on stderr, by `main`.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Lar(#[from] LarError),
    #[error("cannot read `{path}`: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("malformed JSON in `{path}`: {source}")]
    Json {
        path: String,
        source: serde_json::Error,
    },
    #[error("{0}")]
    Other(String),
}

/// Read a whole input file, naming it on failure.
pub fn read_input(path: &str) -> Result<String, CliError> {
    std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_owned(),
        source,
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: Result<serde_json::Value, CliError> = match cli.command {
        Command::Identify(args) => identify::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Bench(args) => bench::run(&args),
    };
    match result {
        Ok(value) => {
            let Ok(text) = serde_json::to_string_pretty(&value) else {
                eprintln!("lar: cannot serialise the result");
                return ExitCode::FAILURE;
            };
            println!("{text}");
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("lar: {err}");
            ExitCode::FAILURE
        }
    }
}
