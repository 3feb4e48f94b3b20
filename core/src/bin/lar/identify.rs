//! `lar identify`: the therapist's arm impedance from a recorded session CSV (thesis 3.3, 4.3).
//! Argument handling only: parsing, validation and the report are `lar_core::cases::identify`.

use crate::CliError;
use clap::{Args, ValueEnum};
use lar_core::cases::identify::{IdentifyReport, identify_report};
use lar_core::identify::Method;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum MethodArg {
    /// Thesis 3.3 / Fig. 3.5: per-perturbation fits at the selected window.
    Thesis,
    /// Pooled least squares with a delayed-correction regressor and bootstrap CIs (default).
    Pooled,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::Thesis => Method::Thesis,
            MethodArg::Pooled => Method::Pooled,
        }
    }
}

/// Identify the arm impedance (M, B, K per axis) from a session CSV.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Session CSV: header `t,y,fy` (1-DOF) or `t,x,y,fx,fy` (2-DOF); SI units (s, m, N); f = force
    /// applied by the therapist on the handle; uniform sampling.
    #[arg(long)]
    pub input: String,
    #[arg(long, value_enum, default_value = "pooled")]
    pub method: MethodArg,
}

pub fn run(args: &IdentifyArgs) -> Result<IdentifyReport, CliError> {
    let text = crate::read_input(&args.input)?;
    identify_report(&text, args.method.into()).map_err(|e| crate::case(&args.input, e))
}
