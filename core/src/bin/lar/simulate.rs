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
// `--impedance -3.89,…` or `--seconds -5` reach our own checks (which name the limit), not
// clap's "unexpected argument".
#[command(allow_negative_numbers = true)]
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
    #[command(flatten)]
    pub noise: NoiseArgs,
    #[arg(long)]
    pub out: String,
}

/// The simulated therapist's sway and the master's sensors, to see what the identification's
/// error comes from (each option absent: the simulator's default, which the JSON reports).
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct NoiseArgs {
    /// Therapist's postural sway, N rms (default 0.1; 0 = none).
    #[arg(long)]
    pub sway_rms_n: Option<f64>,
    /// Corner of the sway's spectrum, Hz (default 0.5).
    #[arg(long)]
    pub sway_corner_hz: Option<f64>,
    /// Master encoder counts per revolution (default 16384, ≈ 0.1 mm at the handle).
    #[arg(long)]
    pub encoder_counts: Option<f64>,
    /// Master F/T sensor noise, N rms (default 0.05; 0 = none).
    #[arg(long)]
    pub force_noise_n: Option<f64>,
    /// Master F/T sensor quantum, N (default 1/40; 0 = none).
    #[arg(long)]
    pub force_quantum_n: Option<f64>,
}

impl NoiseArgs {
    /// Apply the given options to the session and its axes; errors name the option and its
    /// limit.
    fn apply(&self, cfg: &mut SessionConfig, axes: &mut [&mut AxisConfig]) -> Result<(), LarError> {
        use lar_core::error::{non_negative, positive};
        if let Some(v) = self.encoder_counts {
            if !(v.is_finite() && v >= 1.0) {
                return Err(LarError::invalid(
                    "encoder_counts",
                    format!("must be a finite count >= 1, got {v}"),
                ));
            }
            cfg.sensors.encoder_counts_per_rev = v;
        }
        if let Some(v) = self.force_noise_n {
            cfg.sensors.force_noise_rms_n = non_negative("force_noise_n", v)?;
        }
        if let Some(v) = self.force_quantum_n {
            cfg.sensors.force_resolution_n = non_negative("force_quantum_n", v)?;
        }
        for axis in axes {
            if let Some(v) = self.sway_rms_n {
                axis.sway.rms_n = non_negative("sway_rms_n", v)?;
            }
            if let Some(v) = self.sway_corner_hz {
                axis.sway.corner_hz = positive("sway_corner_hz", v)?;
            }
        }
        Ok(())
    }
}

/// What [`NoiseArgs`] make of a session, as the JSON reports it.
pub fn noise_json(cfg: &SessionConfig, axis: &AxisConfig) -> Value {
    json!({
        "sway_rms_n": axis.sway.rms_n,
        "sway_corner_hz": axis.sway.corner_hz,
        "encoder_counts": cfg.sensors.encoder_counts_per_rev,
        "force_noise_n": cfg.sensors.force_noise_rms_n,
        "force_quantum_n": cfg.sensors.force_resolution_n,
    })
}

/// Build the simulated session the arguments describe, with its noise settings as JSON.
pub fn simulate(args: &SimulateArgs) -> Result<(SimulatedSession, Value), CliError> {
    lar_core::error::non_negative("voluntary", args.voluntary)?;
    lar_core::error::non_negative("delay_ms", args.delay_ms)?;
    let corr = |arm: Msd| {
        (args.voluntary > 0.0).then_some(VoluntaryCorrection {
            stiffness_n_m: args.voluntary * arm.k_n_m,
            delay_s: args.delay_ms / 1000.0,
        })
    };
    let mut cfg = SessionConfig::new(args.seconds, args.seed);
    // The session's `duration_s` is this command's `--seconds`.
    let named = |e: LarError| match e {
        LarError::Invalid { field, reason } if field == "duration_s" => {
            LarError::invalid("seconds", reason)
        }
        e => e,
    };
    let (session, noise) = match args.dof {
        1 => {
            let arm = Msd::table_3_1_average();
            let mut axis = AxisConfig::screwdriving(arm, corr(arm));
            args.noise.apply(&mut cfg, &mut [&mut axis])?;
            let noise = noise_json(&cfg, &axis);
            (
                simulate_screwdriving(&cfg, &axis, (3.0, 15.0)).map_err(named)?,
                noise,
            )
        }
        2 => {
            let x = Msd::arm(3.379, 25.15, 980.552)?;
            let y = Msd::arm(0.518, 12.96, 112.617)?;
            let (mut x_axis, mut y_axis) = (
                AxisConfig::peg_in_hole_x(x, corr(x)),
                AxisConfig::peg_in_hole_y(y, corr(y)),
            );
            args.noise
                .apply(&mut cfg, &mut [&mut x_axis, &mut y_axis])?;
            let noise = noise_json(&cfg, &x_axis);
            (
                simulate_peg_in_hole(&cfg, &x_axis, &y_axis, (5.0, 15.0)).map_err(named)?,
                noise,
            )
        }
        other => {
            return Err(LarError::invalid("dof", format!("must be 1 or 2, got {other}")).into());
        }
    };
    Ok((session, noise))
}

pub fn run(args: &SimulateArgs) -> Result<Value, CliError> {
    let (session, noise) = simulate(args)?;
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
        "noise": noise,
        "truth": axes,
    }))
}
