//! `lar sweep`: identification accuracy over many seeds — each seed is `lar simulate` then
//! `lar identify` of the written CSV (the same 6-digit rounding), in one process; per seed the
//! signed relative error of M, B, K against the simulated arm, then median and worst of |error|.

use crate::CliError;
use crate::identify::MethodArg;
use crate::simulate::{NoiseArgs, SimulateArgs, simulate};
use clap::Args;
use lar_core::LarError;
use lar_core::cases::identify::{identify_session, parse_session_csv};
use lar_core::identify::{IdentifyConfig, Method};
use lar_core::sim::SessionConfig;
use serde_json::{Value, json};

/// Identification accuracy over simulated sessions with seeds `--first..=--last`.
#[derive(Debug, Args)]
// `--impedance -3.89,…` or `--seconds -5` reach our own checks (which name the limit), not
// clap's "unexpected argument".
#[command(allow_negative_numbers = true)]
pub struct SweepArgs {
    #[arg(long, default_value_t = 1)]
    pub first: u64,
    #[arg(long, default_value_t = 20)]
    pub last: u64,
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// 1 (screwdriving) or 2 (peg-in-hole).
    #[arg(long, default_value_t = 1)]
    pub dof: u8,
    /// Voluntary corrective stiffness as a fraction of K (0 = none).
    #[arg(long, default_value_t = 0.0)]
    pub voluntary: f64,
    #[arg(long, default_value_t = 180.0)]
    pub delay_ms: f64,
    #[arg(long, value_enum, default_value = "pooled")]
    pub method: MethodArg,
    /// Pooled estimator: window after each onset, ms (default 800).
    #[arg(long)]
    pub window_ms: Option<u32>,
    /// Pooled estimator: give every window its own linear trend too.
    #[arg(long)]
    pub trend: bool,
    /// Low-pass corner of the preprocessing (both methods), Hz (default the thesis's 5).
    #[arg(long)]
    pub cutoff_hz: Option<f64>,
    /// Pooled estimator: corner of the drift whitening, Hz (0 = random-walk drift, the
    /// default).
    #[arg(long, conflicts_with = "no_whitening")]
    pub drift_corner_hz: Option<f64>,
    /// Pooled estimator: no drift whitening at all.
    #[arg(long)]
    pub no_whitening: bool,
    /// Pooled estimator: take the correction's delay as known (ms) instead of searching it.
    #[arg(long)]
    pub fixed_delay_ms: Option<u32>,
    #[command(flatten)]
    pub noise: NoiseArgs,
}

/// The identification settings the sweep's options describe (defaults where not given); errors
/// name the option and its limit.
fn config(args: &SweepArgs) -> Result<IdentifyConfig, LarError> {
    let mut cfg = IdentifyConfig::default();
    if matches!(Method::from(args.method), Method::Thesis) {
        let pooled_only = [
            ("window_ms", args.window_ms.is_some()),
            ("trend", args.trend),
            ("drift_corner_hz", args.drift_corner_hz.is_some()),
            ("no_whitening", args.no_whitening),
            ("fixed_delay_ms", args.fixed_delay_ms.is_some()),
        ];
        if let Some((name, _)) = pooled_only.iter().find(|(_, given)| *given) {
            return Err(LarError::invalid(
                *name,
                "is a setting of the pooled estimator; drop it or use --method pooled",
            ));
        }
    }
    if let Some(w) = args.window_ms {
        if w < 2 {
            return Err(LarError::invalid(
                "window_ms",
                format!("must be >= 2 ms, got {w}"),
            ));
        }
        cfg.pooled.window_ms = w;
    }
    cfg.pooled.per_window_trend |= args.trend;
    if let Some(fc) = args.cutoff_hz {
        let nyquist_hz = 0.5 * SessionConfig::new(args.seconds, args.first).sample_rate_hz;
        if !(fc.is_finite() && fc > 0.0 && fc < nyquist_hz) {
            return Err(LarError::invalid(
                "cutoff_hz",
                format!(
                    "must be in (0, {nyquist_hz}) Hz (the simulated sessions' Nyquist), got {fc}"
                ),
            ));
        }
        cfg.preprocess.cutoff_hz = fc;
    }
    if let Some(corner) = args.drift_corner_hz {
        lar_core::error::non_negative("drift_corner_hz", corner)?;
        cfg.pooled.drift_corner_hz = Some(corner);
    }
    if args.no_whitening {
        cfg.pooled.drift_corner_hz = None;
    }
    if let Some(d) = args.fixed_delay_ms {
        let window = cfg.pooled.window_ms;
        if !(1..window).contains(&d) {
            return Err(LarError::invalid(
                "fixed_delay_ms",
                format!(
                    "must be in [1, {}] ms (inside the window), got {d}",
                    window - 1
                ),
            ));
        }
        cfg.pooled.delay_min_ms = d;
        cfg.pooled.delay_max_ms = d;
    }
    Ok(cfg)
}

/// Root mean square of `errors`.
fn rms(errors: &[f64]) -> f64 {
    (errors.iter().map(|e| e * e).sum::<f64>() / errors.len().max(1) as f64).sqrt()
}

fn median_worst(errors: &mut [f64]) -> (f64, f64) {
    errors.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    let n = errors.len();
    let mid = if n % 2 == 1 {
        errors[n / 2].abs()
    } else {
        0.5 * (errors[n / 2 - 1].abs() + errors[n / 2].abs())
    };
    (mid, errors[n - 1])
}

pub fn run(args: &SweepArgs) -> Result<Value, CliError> {
    if args.last < args.first {
        return Err(LarError::invalid("last", format!("must be >= first ({})", args.first)).into());
    }
    let method: Method = args.method.into();
    let cfg = config(args)?;
    let mut per_seed = Vec::new();
    // axis name → [M, B, K] signed relative errors over the seeds.
    let mut errors: std::collections::BTreeMap<String, [Vec<f64>; 3]> = Default::default();
    let mut failures = Vec::new();
    let mut noise = Value::Null;
    for seed in args.first..=args.last {
        let (sim, seed_noise) = simulate(&SimulateArgs {
            seconds: args.seconds,
            seed,
            dof: args.dof,
            voluntary: args.voluntary,
            delay_ms: args.delay_ms,
            noise: args.noise,
            out: String::new(),
        })?;
        noise = seed_noise;
        let session = parse_session_csv(&sim.to_csv())?;
        match identify_session(&session, method, &cfg) {
            Ok(axes) => {
                let mut row = serde_json::Map::new();
                for (name, est) in &axes {
                    let Some(truth) = sim.axis(name) else {
                        continue;
                    };
                    let rel = [
                        est.m / truth.arm.m_kg - 1.0,
                        est.b / truth.arm.b_n_s_m - 1.0,
                        est.k / truth.arm.k_n_m - 1.0,
                    ];
                    let e = errors.entry(name.clone()).or_default();
                    for (v, r) in e.iter_mut().zip(rel) {
                        v.push(r);
                    }
                    row.insert(
                        name.clone(),
                        json!({"m": rel[0], "b": rel[1], "k": rel[2], "reliable": est.reliable}),
                    );
                }
                per_seed.push(json!({"seed": seed, "relative_error": row}));
            }
            Err(e) => failures.push(json!({"seed": seed, "error": e.to_string()})),
        }
    }
    if per_seed.is_empty() {
        // Nothing to summarise: say why rather than print an empty summary and succeed.
        let first = failures.first().map_or(String::new(), |f| {
            format!("; seed {}: {}", f["seed"], f["error"])
        });
        return Err(LarError::invalid(
            "first",
            format!(
                "no seed of {}..={} could be identified{first}",
                args.first, args.last
            ),
        )
        .into());
    }
    let summary: serde_json::Map<String, Value> = errors
        .into_iter()
        .map(|(name, mut e)| {
            let [m, b, k] = &mut e;
            let rms_abs = json!({"m": rms(m), "b": rms(b), "k": rms(k)});
            let (mm, mw) = median_worst(m);
            let (bm, bw) = median_worst(b);
            let (km, kw) = median_worst(k);
            (
                name,
                json!({
                    "median_abs": {"m": mm, "b": bm, "k": km},
                    "rms_abs": rms_abs,
                    "worst": {"m": mw, "b": bw, "k": kw},
                }),
            )
        })
        .collect();
    Ok(json!({
        "method": method.name(),
        "seeds": [args.first, args.last],
        "seconds": args.seconds,
        "dof": args.dof,
        "voluntary": args.voluntary,
        "delay_ms": args.delay_ms,
        "noise": noise,
        "preprocess": cfg.preprocess,
        "pooled": cfg.pooled,
        "summary": summary,
        "failures": failures,
        "per_seed": per_seed,
    }))
}
