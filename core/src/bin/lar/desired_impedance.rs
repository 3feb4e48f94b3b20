//! `lar desired-impedance --input CASE.json`: the therapist's identified impedance → the desired
//! impedance Z_d the slave displayed in TIL ((3.23) 1-DOF, (4.46) 2-DOF) → a passive,
//! well-damped mass-spring-damper for TOOL replay (3.29 or 4.58–4.59).
//!
//! Argument handling only: the case is `lar_core::cases::desired_impedance`.

use crate::{CliError, read_input};
use lar_core::cases::desired_impedance::DesiredImpedance;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The case, as JSON (see README: `lar desired-impedance`).
    #[arg(long)]
    input: String,
}

pub fn run(args: &Args) -> Result<DesiredImpedance, CliError> {
    let text = read_input(&args.input)?;
    lar_core::cases::desired_impedance::evaluate(&text).map_err(|e| crate::case(&args.input, e))
}
