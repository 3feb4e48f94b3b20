//! `lar`: the learn-and-replay analysis CLI. JSON on stdout, errors on stderr, non-zero exit on
//! failure. Each subcommand lives in its own module and only parses input, calls `lar_core`, and
//! returns a JSON value; printing and exit codes are handled once, here.

mod desired_impedance;
mod stability;

use clap::{Parser, Subcommand};
use lar_core::LarError;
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

/// Parse JSON into `T`, naming the path of the offending field (e.g. `therapist.m`) on failure.
pub fn parse_json<T: serde::de::DeserializeOwned>(path: &str, text: &str) -> Result<T, CliError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|err| {
        let mut field = err.path().to_string();
        let inner = err.into_inner();
        // serde names a missing field only in its message; make it part of the path.
        let message = inner.to_string();
        if let Some((name, _)) = message
            .strip_prefix("missing field `")
            .and_then(|rest| rest.split_once('`'))
        {
            field = if field == "." {
                name.to_owned()
            } else {
                format!("{field}.{name}")
            };
        }
        if inner.is_syntax() || inner.is_eof() || field == "." || field.is_empty() {
            CliError::Json {
                path: path.to_owned(),
                source: inner,
            }
        } else {
            CliError::Lar(LarError::invalid(field, inner.to_string()))
        }
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result: Result<serde_json::Value, CliError> = match cli.command {
        Command::DesiredImpedance(args) => desired_impedance::run(&args),
        Command::Stability(args) => stability::run(&args),
    };
    match result {
        Ok(value) => {
            let Ok(text) = serde_json::to_string_pretty(&value) else {
                eprintln!("lar: cannot serialise the result");
                return ExitCode::FAILURE;
            };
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
