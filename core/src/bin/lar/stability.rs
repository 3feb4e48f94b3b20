//! `lar stability --input CASE.json`: absolute stability of a teleoperator with passive, active
//! or strictly passive terminations (thesis chapter 5). Argument handling only: the case format
//! and the report are `lar_core::cases::stability`.

use crate::{CliError, read_input};
use lar_core::cases::stability::StabilityReport;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The case file (JSON).
    #[arg(long)]
    pub input: String,
}

pub fn run(args: &Args) -> Result<StabilityReport, CliError> {
    let text = read_input(&args.input)?;
    lar_core::cases::stability::evaluate(&text).map_err(|e| crate::case(&args.input, e))
}
