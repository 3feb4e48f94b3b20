//! `lar bench`: time both our identification methods against the scipy peer
//! (`identify_scipy.py`) on the same session CSVs, in one command, at several session lengths
//! (simulated in a child process). Peak memory is a child process's VmHWM (peak RSS) over one
//! identification, after resetting it through `/proc/self/clear_refs` once the CSV is parsed
//! (Linux; `null` where unavailable). Each method's cold first call is timed in a fresh child
//! process too; the speed-ups compare warm calls (one untimed call first on each side).

use crate::CliError;
use crate::identify::MethodArg;
use clap::Args;
use lar_core::cases::identify::{Session, identify_session, parse_session_csv};
use lar_core::identify::{IdentifyConfig, Method};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Benchmark both identification methods against the scipy peer in one run, on simulated 1-DOF
/// sessions of several lengths (or on `--input`).
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Session CSV; default: simulated 1-DOF sessions (seed 1) of each of `--minutes`.
    #[arg(long)]
    pub input: Option<String>,
    /// Session lengths to simulate, minutes (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,2,5,10")]
    pub minutes: Vec<f64>,
    /// Timed repetitions of each identification on a 1-minute session (ours and the peer's,
    /// after one untimed call each); a session of m minutes gets `max(min(8, repeat), repeat / m)`.
    #[arg(long, default_value_t = 20)]
    pub repeat: usize,
    /// Peer script; default `../shared/peer/identify_scipy.py` relative to the workspace root
    /// (searched upwards from the workspace root and the current directory).
    #[arg(long)]
    pub peer: Option<String>,
    /// The peer's python (with numpy and scipy: `scripts/peer-venv.sh` prints one).
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Internal: print the peak RSS of one identification of this CSV per method, and exit.
    #[arg(long, hide = true)]
    pub memory_probe: Option<String>,
    /// Internal: print the time of one identification of this CSV with `--probe-method` in this
    /// fresh process (after parsing), and exit.
    #[arg(long, hide = true)]
    pub first_call_probe: Option<String>,
    #[arg(long, hide = true, value_enum, default_value = "thesis")]
    pub probe_method: MethodArg,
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

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

/// Our identification of `session` with `method`: one untimed warm-up call (its time reported
/// as `warmup_s`; the thread's scratch buffers and FFT plans for this length are set up there,
/// though an earlier method or length in this process may have set up some of them), then
/// `repeat` timed calls: their median, min and mean wall time. The cold first call is timed in
/// a fresh process ([`first_call_in_child`]).
fn time_ours(session: &Session, method: Method, repeat: usize) -> Result<(Value, Value), CliError> {
    let cfg = IdentifyConfig::default();
    let start = Instant::now();
    let mut result = identify_session(session, method, &cfg)?;
    let warmup_s = start.elapsed().as_secs_f64();
    let mut times = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let start = Instant::now();
        result = identify_session(session, method, &cfg)?;
        times.push(start.elapsed().as_secs_f64());
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    times.sort_by(f64::total_cmp);
    Ok((
        json!({
            "warmup_s": warmup_s,
            "median_s": median(&times),
            "min_s": times[0],
            "mean_s": mean,
        }),
        serde_json::to_value(result).unwrap_or(Value::Null),
    ))
}

/// One run of the peer on `input` with `--repeat repeat`: its mean time per identification and
/// its axes.
fn run_peer(
    args: &BenchArgs,
    peer: &Path,
    input: &Path,
    repeat: usize,
) -> Result<(f64, Value), CliError> {
    let output = Command::new(&args.python)
        .arg(peer)
        .arg(input)
        .arg("--repeat")
        .arg(repeat.to_string())
        .output()
        .map_err(|e| CliError::Other(format!("cannot run `{}`: {e}", args.python)))?;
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
    Ok((
        peer_s,
        peer_json.get("axes").cloned().unwrap_or(Value::Null),
    ))
}

/// The peer timed as ours is: its mean over `repeat` calls after a first one. The script
/// reports only the mean over all its calls, so it runs twice, with `--repeat 1` (the first
/// call, `first_s`) and with `--repeat repeat + 1`; the calls after the first took
/// `(repeat + 1)·mean − first` together. Should that come out at no time at all (the two runs'
/// first calls differed by more than the rest took), the plain mean stands and
/// `mean_is_after_first` is false.
fn time_peer(
    args: &BenchArgs,
    peer: &Path,
    input: &Path,
    repeat: usize,
) -> Result<(Value, Value), CliError> {
    let (first_s, _) = run_peer(args, peer, input, 1)?;
    let (all_mean_s, axes) = run_peer(args, peer, input, repeat + 1)?;
    let after_first_s = (((repeat + 1) as f64) * all_mean_s - first_s) / repeat as f64;
    // Two separate runs: a first call slower in the first run than in the second could make
    // the difference meaningless; then the plain mean stands.
    let after_first = after_first_s > 0.0;
    let mean_s = if after_first {
        after_first_s
    } else {
        all_mean_s
    };
    Ok((
        json!({
            "first_s": first_s,
            "mean_s": mean_s,
            "mean_is_after_first": after_first,
            "mean_with_first_s": all_mean_s,
        }),
        axes,
    ))
}

/// One session: both our methods and the peer, with the speed-ups: the peer's mean over the
/// calls after its first / our mean over the calls after our warm-up call; and the first
/// calls', each side's in a fresh process (`speedup_first_call`).
fn bench_one(
    args: &BenchArgs,
    peer: &Path,
    input: &Path,
    label: String,
    repeat: usize,
) -> Result<Value, CliError> {
    let text = crate::read_input(&input.display().to_string())?;
    let session = parse_session_csv(&text)?;
    drop(text);
    let samples = session.axes.first().map_or(0, |a| a.position_m.len());
    let (thesis, thesis_axes) = time_ours(&session, Method::Thesis, repeat)?;
    let (pooled, pooled_axes) = time_ours(&session, Method::Pooled, repeat)?;
    let (peer_times, peer_axes) = time_peer(args, peer, input, repeat)?;
    let peer_s = peer_times
        .get("mean_s")
        .and_then(Value::as_f64)
        .unwrap_or(f64::NAN);
    let peak = peak_rss_in_child(input)?;
    let first_thesis = first_call_in_child(input, Method::Thesis)?;
    let first_pooled = first_call_in_child(input, Method::Pooled)?;
    let with_peak = |mut ours: Value, method: Method, first_s: f64| {
        if let Some(o) = ours.as_object_mut() {
            o.insert(
                "peak_rss_kib".into(),
                peak.get(method.name()).cloned().unwrap_or(Value::Null),
            );
            o.insert("first_s".into(), json!(first_s));
        }
        ours
    };
    let (thesis, pooled) = (
        with_peak(thesis, Method::Thesis, first_thesis),
        with_peak(pooled, Method::Pooled, first_pooled),
    );
    let speedup = |ours: &Value| {
        ours.get("mean_s")
            .and_then(Value::as_f64)
            .map(|t| peer_s / t)
    };
    let peer_first_s = peer_times.get("first_s").and_then(Value::as_f64);
    let first_speedup = |ours: &Value| {
        let t = ours.get("first_s").and_then(Value::as_f64)?;
        Some(peer_first_s? / t)
    };
    Ok(json!({
        "input": label,
        "samples": samples,
        "repeat": repeat,
        "thesis": thesis,
        "pooled": pooled,
        "peer_mean_s": peer_s,
        "peer": peer_times,
        "speedup": {"thesis": speedup(&thesis), "pooled": speedup(&pooled)},
        "speedup_first_call": {
            "thesis": first_speedup(&thesis),
            "pooled": first_speedup(&pooled),
        },
        "axes": {"thesis": thesis_axes, "pooled": pooled_axes, "peer": peer_axes},
    }))
}

/// `lar simulate` in a child process, so the simulation's memory is never part of this
/// process's peak RSS.
fn simulate_in_child(seconds: f64, out: &Path) -> Result<(), CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Other(format!("cannot find the lar executable: {e}")))?;
    let output = Command::new(exe)
        .args(["simulate", "--seed", "1", "--dof", "1", "--seconds"])
        .arg(seconds.to_string())
        .arg("--out")
        .arg(out)
        .output()
        .map_err(|e| CliError::Other(format!("cannot run `lar simulate`: {e}")))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(CliError::Other(format!(
            "`lar simulate` failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        )))
    }
}

/// `lar bench ARGS… INPUT` in a child process (with `env` set), its stdout as JSON; `what`
/// names the probe in errors.
fn probe_in_child(
    what: &str,
    args: &[&str],
    input: &Path,
    env: &[(&str, &str)],
) -> Result<Value, CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Other(format!("cannot find the lar executable: {e}")))?;
    let out = Command::new(exe)
        .arg("bench")
        .args(args)
        .arg(input)
        .envs(env.iter().copied())
        .output()
        .map_err(|e| CliError::Other(format!("cannot run the {what}: {e}")))?;
    if !out.status.success() {
        return Err(CliError::Other(format!(
            "the {what} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    serde_json::from_slice(&out.stdout).map_err(|source| CliError::Json {
        path: format!("{what} stdout"),
        source,
    })
}

/// One identification of `input` with `method` in a fresh child process (`--first-call-probe`):
/// the cold first call, with rayon's pool, the FFT plans and every buffer set up in it, as the
/// peer's first call is in its fresh Python process.
fn first_call_in_child(input: &Path, method: Method) -> Result<f64, CliError> {
    let v = probe_in_child(
        "first-call probe",
        &["--probe-method", method.name(), "--first-call-probe"],
        input,
        &[],
    )?;
    v.get("first_s")
        .and_then(Value::as_f64)
        .ok_or_else(|| CliError::Other("the first-call probe printed no `first_s`".into()))
}

/// Child mode (`--first-call-probe CSV`): the time of one identification in this process.
fn first_call_probe(path: &str, method: Method) -> Result<Value, CliError> {
    let session = parse_session_csv(&crate::read_input(path)?)?;
    let start = Instant::now();
    identify_session(&session, method, &IdentifyConfig::default())?;
    Ok(json!({"first_s": start.elapsed().as_secs_f64()}))
}

/// glibc raises its mmap threshold to the size of the largest buffer freed so far, after which
/// freed buffers stay in the heap and count in VmHWM: peak memory is measured in a child process
/// with the threshold fixed at its 128 KiB default, so the peak is the identification's own (the
/// times are measured here, with the allocator as it runs in production).
const TUNABLES: &str = "glibc.malloc.mmap_threshold=131072";

/// Child mode (`--memory-probe CSV`): the peak RSS of one identification with each method,
/// after the CSV is parsed.
fn memory_probe(path: &str) -> Result<Value, CliError> {
    let session = parse_session_csv(&crate::read_input(path)?)?;
    let cfg = IdentifyConfig::default();
    let mut out = serde_json::Map::new();
    for method in [Method::Thesis, Method::Pooled] {
        let reset = reset_peak_rss();
        identify_session(&session, method, &cfg)?;
        out.insert(
            method.name().to_owned(),
            json!(if reset { vm_hwm_kib() } else { None }),
        );
    }
    Ok(Value::Object(out))
}

/// [`memory_probe`] of `input` in a child process with [`TUNABLES`].
fn peak_rss_in_child(input: &Path) -> Result<Value, CliError> {
    probe_in_child(
        "memory probe",
        &["--memory-probe"],
        input,
        &[("GLIBC_TUNABLES", TUNABLES)],
    )
}

pub fn run(args: &BenchArgs) -> Result<Value, CliError> {
    if let Some(path) = &args.memory_probe {
        return memory_probe(path);
    }
    if let Some(path) = &args.first_call_probe {
        return first_call_probe(path, args.probe_method.into());
    }
    if args.repeat == 0 {
        return Err(lar_core::LarError::invalid("repeat", "must be >= 1").into());
    }
    if let Some(m) = args
        .minutes
        .iter()
        .find(|m| !(m.is_finite() && **m > 0.0 && **m <= 60.0))
    {
        return Err(lar_core::LarError::invalid(
            "minutes",
            format!("each length must be in (0, 60] minutes, got {m}"),
        )
        .into());
    }
    let peer = find_peer(args.peer.as_deref())?;
    let mut runs = Vec::new();
    if let Some(p) = &args.input {
        runs.push(bench_one(
            args,
            &peer,
            Path::new(p),
            p.clone(),
            args.repeat,
        )?);
    } else {
        for &minutes in &args.minutes {
            let path = std::env::temp_dir()
                .join(format!("lar-bench-{}-{minutes}min.csv", std::process::id()));
            simulate_in_child(60.0 * minutes, &path)?;
            let repeat = ((args.repeat as f64 / minutes).round() as usize).max(8.min(args.repeat));
            let run = bench_one(
                args,
                &peer,
                &path,
                format!("simulated {minutes} min 1-DOF session (seed 1)"),
                repeat,
            );
            let _ = std::fs::remove_file(&path);
            runs.push(run?);
        }
    }
    // How the time grows with the data: our mean time per million samples at each length.
    let per_msample = |method: &str| -> Vec<Value> {
        runs.iter()
            .filter_map(|r| {
                let t = r.get(method)?.get("mean_s")?.as_f64()?;
                let n = r.get("samples")?.as_f64()?;
                Some(json!(t / n * 1e6))
            })
            .collect()
    };
    let load_average = std::fs::read_to_string("/proc/loadavg").ok().and_then(|l| {
        l.split_whitespace()
            .next()
            .and_then(|v| v.parse::<f64>().ok())
    });
    Ok(json!({
        "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "threads": rayon::current_num_threads(),
        "peak_rss_glibc_tunables": TUNABLES,
        "load_average_1min": load_average,
        "peer": peer.display().to_string(),
        "runs": runs,
        "seconds_per_million_samples": {
            "thesis": per_msample("thesis"),
            "pooled": per_msample("pooled"),
        },
    }))
}
