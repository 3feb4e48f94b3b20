//! `lar bench` end to end, with a stand-in for the scipy peer (a Python script that reports fixed
//! times and logs how it was called), so the bookkeeping is checked exactly: the peer runs
//! twice (`--repeat 1`, then `--repeat n+1`), its calls after the first are
//! `((n+1)·mean − first)/n`, and the speed-ups divide the peer's times by ours. No wall-clock
//! time is asserted, only how the reported figures relate.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn lar() -> Command {
    Command::new(env!("CARGO_BIN_EXE_lar"))
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lar-cli-bench-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A peer that reports `first` seconds per call when run with `--repeat 1` and `later`
/// otherwise, and appends its arguments to `calls.log` beside it.
fn stand_in_peer(dir: &Path, first: f64, later: f64) -> PathBuf {
    let script = dir.join("peer.py");
    std::fs::write(
        &script,
        format!(
            r#"import json, os, sys
with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "calls.log"), "a") as f:
    f.write(" ".join(sys.argv[1:]) + "\n")
repeat = int(sys.argv[sys.argv.index("--repeat") + 1])
print(json.dumps({{"identify_seconds": {first} if repeat == 1 else {later},
                  "axes": {{"y": {{"m": 1.0, "b": 2.0, "k": 3.0}}}}}}))
"#,
        ),
    )
    .expect("write the stand-in peer");
    script
}

fn session_csv(dir: &Path) -> PathBuf {
    let csv = dir.join("session.csv");
    let out = lar()
        .args(["simulate", "--seed", "2", "--seconds", "12", "--out"])
        .arg(&csv)
        .output()
        .expect("lar simulate runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    csv
}

fn bench(dir: &Path, csv: &Path, peer: &Path, repeat: usize) -> Value {
    let out = lar()
        .arg("bench")
        .arg("--input")
        .arg(csv)
        .args([
            "--repeat",
            &repeat.to_string(),
            "--python",
            "python3",
            "--peer",
        ])
        .arg(peer)
        .output()
        .expect("lar bench runs");
    assert!(
        out.status.success(),
        "lar bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("stdout is JSON");
    let log = std::fs::read_to_string(dir.join("calls.log")).expect("the peer was called");
    let calls: Vec<&str> = log.lines().collect();
    assert_eq!(calls.len(), 2, "the peer runs twice: {calls:?}");
    assert!(calls[0].ends_with("--repeat 1"), "{calls:?}");
    assert!(
        calls[1].ends_with(&format!("--repeat {}", repeat + 1)),
        "{calls:?}"
    );
    v
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut at = v;
    for key in path {
        at = &at[*key];
    }
    at.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is a number in {v}"))
}

#[test]
fn the_peer_is_timed_after_its_first_call_and_the_speedups_divide_its_times_by_ours() {
    let dir = scratch_dir("after-first");
    let csv = session_csv(&dir);
    let peer = stand_in_peer(&dir, 0.5, 0.3);
    let v = bench(&dir, &csv, &peer, 4);
    let run = &v["runs"][0];
    assert_eq!(run["repeat"], 4);
    assert_eq!(run["samples"], 12_000);
    assert_eq!(f(run, &["peer", "first_s"]), 0.5);
    assert_eq!(f(run, &["peer", "mean_with_first_s"]), 0.3);
    let after_first = (5.0 * 0.3 - 0.5) / 4.0;
    assert!((f(run, &["peer", "mean_s"]) - after_first).abs() < 1e-15);
    assert_eq!(run["peer"]["mean_is_after_first"], true);
    assert_eq!(f(run, &["peer_mean_s"]), f(run, &["peer", "mean_s"]));
    for method in ["thesis", "pooled"] {
        let (mean, first) = (f(run, &[method, "mean_s"]), f(run, &[method, "first_s"]));
        let (median, min) = (f(run, &[method, "median_s"]), f(run, &[method, "min_s"]));
        assert!(
            mean > 0.0 && first > 0.0 && min > 0.0 && min <= median,
            "{run}"
        );
        let speedup = f(run, &["speedup", method]);
        assert!(
            (speedup - after_first / mean).abs() <= 1e-12 * speedup,
            "{run}"
        );
        let first_speedup = f(run, &["speedup_first_call", method]);
        assert!((first_speedup - 0.5 / first).abs() <= 1e-12 * first_speedup);
        assert!(run["axes"][method]["y"]["m"].as_f64().is_some(), "{run}");
        // Peak RSS where the kernel lets a process reset it, `null` elsewhere.
        let peak = &run[method]["peak_rss_kib"];
        let resettable = std::fs::write("/proc/self/clear_refs", "5").is_ok();
        assert!(
            if resettable {
                peak.as_f64().is_some_and(|k| k > 0.0)
            } else {
                peak.is_null()
            },
            "{run}"
        );
    }
    assert_eq!(run["axes"]["peer"]["y"]["k"], 3.0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn when_the_two_peer_runs_disagree_its_plain_mean_stands() {
    // A first call of 2 s, then 0.1 s per call over 3 + 1 calls: the calls after the first
    // would have taken (4 · 0.1 − 2) / 3 < 0 s, which is no time at all.
    let dir = scratch_dir("disagree");
    let csv = session_csv(&dir);
    let peer = stand_in_peer(&dir, 2.0, 0.1);
    let v = bench(&dir, &csv, &peer, 3);
    let run = &v["runs"][0];
    assert_eq!(f(run, &["peer", "mean_s"]), 0.1);
    assert_eq!(run["peer"]["mean_is_after_first"], false);
    assert!(f(run, &["speedup", "thesis"]) > 0.0);
    let _ = std::fs::remove_dir_all(&dir);
}
