//! `lar`: the learn-and-replay analysis CLI. JSON on stdout, errors on stderr, non-zero exit on
//! failure. Each subcommand lives in its own module and only parses input, calls `lar_core`, and
//! returns a serialisable result (the typed report of `lar_core::cases`, or a JSON value);
//! serialising (pretty JSON), printing and exit codes are handled once, here.

mod bench;
mod desired_impedance;
mod identify;
mod simulate;
mod stability;
mod sweep;

use clap::{Parser, Subcommand};
use lar_core::LarError;
use lar_core::cases::CaseError;
use std::process::ExitCode;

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
    /// Identification accuracy over many simulated seeds (median and worst error).
    Sweep(sweep::SweepArgs),
    /// Time our identification against the scipy peer on the same CSV.
    Bench(bench::BenchArgs),
    /// Desired impedance Z_d from an identified therapist arm, reduced to a passive MSD.
    DesiredImpedance(desired_impedance::Args),
    /// Absolute stability with passive, active or strictly passive terminations (chapter 5).
    Stability(stability::Args),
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
    #[error("malformed {format} in `{path}`: {message}")]
    Malformed {
        path: String,
        format: &'static str,
        message: String,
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

/// Parse a JSON case into `T` (`lar_core::cases::parse_json`), naming the file on syntax errors
/// and the JSON path (e.g. `therapist.m`) on data errors.
pub fn parse_json<T: serde::de::DeserializeOwned>(path: &str, text: &str) -> Result<T, CliError> {
    lar_core::cases::parse_json(text).map_err(|e| case(path, e))
}

/// A case error of the input file `path`.
pub fn case(path: &str, e: CaseError) -> CliError {
    match e {
        CaseError::Malformed {
            format,
            message,
            field,
        } => CliError::Malformed {
            path: path.to_owned(),
            format,
            message: match field {
                Some(f) => format!("{f}: {message}"),
                None => message,
            },
        },
        CaseError::Lar(e) => CliError::Lar(e),
    }
}

impl From<CaseError> for CliError {
    fn from(e: CaseError) -> Self {
        case("input", e)
    }
}

/// A subcommand's result as pretty JSON.
fn pretty<T: serde::Serialize>(result: Result<T, CliError>) -> Result<String, CliError> {
    serde_json::to_string_pretty(&result?)
        .map_err(|_| CliError::Other("cannot serialise the result".to_owned()))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: Result<String, CliError> = match cli.command {
        Command::Identify(args) => pretty(identify::run(&args)),
        Command::Simulate(args) => pretty(simulate::run(&args)),
        Command::Bench(args) => pretty(bench::run(&args)),
        Command::Sweep(args) => pretty(sweep::run(&args)),
        Command::DesiredImpedance(args) => pretty(desired_impedance::run(&args)),
        Command::Stability(args) => pretty(stability::run(&args)),
    };
    match result {
        Ok(text) => {
            // A closed pipe (`lar … | head`) is not an error worth a panic.
            use std::io::Write as _;
            match writeln!(std::io::stdout().lock(), "{text}") {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("lar: cannot write the result: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Err(err) => {
            eprintln!("lar: {err}");
            ExitCode::FAILURE
        }
    }
}
