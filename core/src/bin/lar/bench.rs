//! `lar bench`: time our identification against the scipy peer (`identify_scipy.py`) on the same
//! session CSV, in one command. Peak memory is the process's VmHWM (peak RSS) over our runs,
//! after resetting it through `/proc/self/clear_refs` (Linux); `null` where unavailable.

use crate::CliError;
use crate::identify::MethodArg;
use crate::simulate::{SimulateArgs, simulate};
use clap::Args;
use lar_core::cases::identify::{identify_session, parse_session_csv};
use lar_core::identify::{IdentifyConfig, Method};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Benchmark `lar identify` against the scipy peer on a 60 s 1-DOF session.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Session CSV; default: simulate a 60 s 1-DOF session (seed 1) into a temporary file.
    #[arg(long)]
    pub input: Option<String>,
    /// Repetitions of the identification (ours and the peer's).
    #[arg(long, default_value_t = 20)]
    pub repeat: usize,
    /// Our method to time; `thesis` is the same algorithm as the peer.
    #[arg(long, value_enum, default_value = "thesis")]
    pub method: MethodArg,
    /// Peer script; default `../shared/peer/identify_scipy.py` relative to the workspace root
    /// (searched upwards from the workspace root and the current directory).
    #[arg(long)]
    pub peer: Option<String>,
    #[arg(long, default_value = "python3")]
    pub python: String,
}

fn vm_hwm_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The peer script: `--peer` as given, else the first `shared/peer/identify_scipy.py` found in
/// an ancestor of the workspace root (compile-time) or of the current directory.
fn find_peer(explicit: Option<&str>) -> Result<PathBuf, CliError> {
    if let Some(p) = explicit {
        let path = PathBuf::from(p);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(CliError::Other(format!("peer script `{p}` not found")))
        };
    }
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf);
    let cwd = std::env::current_dir().ok();
    let rel = Path::new("shared/peer/identify_scipy.py");
    for start in workspace.iter().chain(cwd.iter()) {
        for dir in start.ancestors() {
            let candidate = dir.join(rel);
            if candidate.is_file() {
                return Ok(candidate);
            }
        }
    }
    Err(CliError::Other(
        "peer script not found (looked for ../shared/peer/identify_scipy.py above the workspace root and the current directory); pass --peer".into(),
    ))
}

pub fn run(args: &BenchArgs) -> Result<Value, CliError> {
    if args.repeat == 0 {
        return Err(lar_core::LarError::invalid("repeat", "must be >= 1").into());
    }
    let peer = find_peer(args.peer.as_deref())?;
    let (input, generated) = match &args.input {
        Some(p) => (PathBuf::from(p), false),
        None => {
            let path = std::env::temp_dir().join(format!("lar-bench-{}.csv", std::process::id()));
            let sim = SimulateArgs {
                seconds: 60.0,
                seed: 1,
                dof: 1,
                voluntary: 0.0,
                delay_ms: 180.0,
                out: path.display().to_string(),
            };
            std::fs::write(&path, simulate(&sim)?.to_csv())
                .map_err(|e| CliError::Other(format!("cannot write `{}`: {e}", path.display())))?;
            (path, true)
        }
    };
    let input_str = input.display().to_string();
    let text = crate::read_input(&input_str)?;
    let session = parse_session_csv(&text)?;
    let method: Method = args.method.into();
    let cfg = IdentifyConfig::default();

    let peak_reset = reset_peak_rss();
    let mut times = Vec::with_capacity(args.repeat);
    let mut result = None;
    for _ in 0..args.repeat {
        let start = Instant::now();
        let r = identify_session(&session, method, &cfg)?;
        times.push(start.elapsed().as_secs_f64());
        result = Some(r);
    }
    let peak_kib = if peak_reset { vm_hwm_kib() } else { None };
    times.sort_by(f64::total_cmp);
    let median = if times.len() % 2 == 1 {
        times[times.len() / 2]
    } else {
        0.5 * (times[times.len() / 2 - 1] + times[times.len() / 2])
    };

    let output = Command::new(&args.python)
        .arg(&peer)
        .arg(&input)
        .arg("--repeat")
        .arg(args.repeat.to_string())
        .output()
        .map_err(|e| CliError::Other(format!("cannot run `{}`: {e}", args.python)))?;
    if generated {
        let _ = std::fs::remove_file(&input);
    }
    if !output.status.success() {
        return Err(CliError::Other(format!(
            "peer `{}` failed ({}): {}",
            peer.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let peer_json: Value =
        serde_json::from_slice(&output.stdout).map_err(|source| CliError::Json {
            path: format!("{} (stdout)", peer.display()),
            source,
        })?;
    let Some(peer_s) = peer_json.get("identify_seconds").and_then(Value::as_f64) else {
        return Err(CliError::Other(
            "peer output has no `identify_seconds`".into(),
        ));
    };
    let load_average = std::fs::read_to_string("/proc/loadavg").ok().and_then(|l| {
        l.split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    });
    Ok(json!({
        "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "load_average_1min": load_average,
        "input": if generated { "simulated 60 s 1-DOF session (seed 1)".to_owned() } else { input_str },
        "samples": session.axes.first().map_or(0, |a| a.position_m.len()),
        "repeat": args.repeat,
        "ours": {
            "method": method.name(),
            "median_s": median,
            "min_s": times[0],
            "peak_rss_kib": peak_kib,
            "axes": result,
        },
        "peer": {
            "script": peer.display().to_string(),
            "identify_seconds": peer_s,
            "axes": peer_json.get("axes"),
        },
        "speedup_vs_median": peer_s / median,
        "speedup_vs_min": peer_s / times[0],
    }))
}
