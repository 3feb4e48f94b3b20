//! `lar simulate`: write a simulated TIL session CSV (lar_core::sim) with known arm impedance.

use crate::CliError;
use clap::Args;
use lar_core::LarError;
use lar_core::sim::{
    AxisConfig, Msd, SessionConfig, SimulatedSession, VoluntaryCorrection, simulate_peg_in_hole,
    simulate_screwdriving,
};
use serde_json::{Value, json};

/// Simulate a session: 1-DOF screwdriving (Table 3.1 average arm) or 2-DOF peg-in-hole (4.60).
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// 1 (screwdriving, `t,y,fy`) or 2 (peg-in-hole, `t,x,y,fx,fy`).
    #[arg(long, default_value_t = 1)]
    pub dof: u8,
    /// Voluntary corrective stiffness as a fraction of the arm's K (0 = none), acting on the
    /// position error delayed by `--delay-ms`.
    #[arg(long, default_value_t = 0.0)]
    pub voluntary: f64,
    #[arg(long, default_value_t = 180.0)]
    pub delay_ms: f64,
    #[arg(long)]
    pub out: String,
}

/// Build the simulated session the arguments describe.
pub fn simulate(args: &SimulateArgs) -> Result<SimulatedSession, CliError> {
    lar_core::error::non_negative("voluntary", args.voluntary)?;
    lar_core::error::non_negative("delay_ms", args.delay_ms)?;
    let corr = |arm: Msd| {
        (args.voluntary > 0.0).then_some(VoluntaryCorrection {
            stiffness_n_m: args.voluntary * arm.k_n_m,
            delay_s: args.delay_ms / 1000.0,
        })
    };
    let cfg = SessionConfig::new(args.seconds, args.seed);
    let session = match args.dof {
        1 => {
            let arm = Msd::table_3_1_average();
            simulate_screwdriving(&cfg, &AxisConfig::screwdriving(arm, corr(arm)), (3.0, 15.0))?
        }
        2 => {
            let x = Msd::arm(3.379, 25.15, 980.552)?;
            let y = Msd::arm(0.518, 12.96, 112.617)?;
            simulate_peg_in_hole(
                &cfg,
                &AxisConfig::peg_in_hole_x(x, corr(x)),
                &AxisConfig::peg_in_hole_y(y, corr(y)),
                (5.0, 15.0),
            )?
        }
        other => {
            return Err(LarError::invalid("dof", format!("must be 1 or 2, got {other}")).into());
        }
    };
    Ok(session)
}

pub fn run(args: &SimulateArgs) -> Result<Value, CliError> {
    let session = simulate(args)?;
    std::fs::write(&args.out, session.to_csv())
        .map_err(|e| CliError::Other(format!("cannot write `{}`: {e}", args.out)))?;
    let axes: serde_json::Map<String, Value> = session
        .axes
        .iter()
        .map(|a| {
            (
                a.name.clone(),
                json!({
                    "m": a.arm.m_kg, "b": a.arm.b_n_s_m, "k": a.arm.k_n_m,
                    "voluntary": a.voluntary, "push_onsets_s": a.push_onsets_s,
                }),
            )
        })
        .collect();
    Ok(json!({
        "out": args.out,
        "samples": session.t_s.len(),
        "sample_rate_hz": session.sample_rate_hz,
        "seed": args.seed,
        "truth": axes,
    }))
}
