//! `tandem bench-ingest` end to end: the real binary starts the real server as a child, drives
//! a few in-process agent link clients over loopback and verifies the database. Asserts the
//! bookkeeping (nothing lost, nothing duplicated, every acknowledged sample stored), never
//! timings.

mod common;

use std::process::Command;

use serde_json::Value;

/// Run `tandem bench-ingest --json` against the test server binary with `args`; its report.
/// Fails the test, with both outputs, unless the bench succeeds.
fn bench_ingest(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args([
            "bench-ingest",
            "--json",
            "--server-bin",
            common::server_exe().to_str().expect("utf-8 path"),
        ])
        .args(args)
        .output()
        .expect("bench runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bench failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("one JSON object")
}

#[test]
fn a_short_run_stores_every_acknowledged_sample_exactly_once() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data_dir = dir.path().to_str().expect("utf-8 path");
    let r = bench_ingest(&[
        "--agents",
        "3",
        "--seconds",
        "2",
        "--warmup-s",
        "1",
        "--drain-s",
        "30",
        "--data-dir",
        data_dir,
    ]);
    assert_eq!(r["agents"], 3);
    assert_eq!(r["verified"], true, "{r}");
    assert_eq!(r["lost_samples"], 0, "{r}");
    assert_eq!(r["duplicate_blocks"], 0, "{r}");
    assert_eq!(r["failed_agents"], 0, "{r}");
    let generated = r["generated_samples"].as_u64().expect("generated");
    // 3 agents at 1 kHz for 3 s of warm-up and measurement (less only if the VM stalled).
    assert!(generated > 3 * 1000, "{r}");
    assert_eq!(r["acked_samples"].as_u64(), Some(generated), "{r}");
    assert_eq!(r["stored_samples"].as_u64(), Some(generated), "{r}");
    assert_eq!(
        r["server"]["batches_by_outcome"]["stored"].as_u64(),
        Some(generated / 100),
        "{r}"
    );
    assert!(r["ack_latency"]["n"].as_u64().is_some_and(|n| n > 0), "{r}");
    assert!(
        r["server"]["rss_peak_mib"]
            .as_f64()
            .is_some_and(|m| m > 0.0),
        "{r}"
    );
    // The database was left in --data-dir and holds what the report says.
    assert!(dir.path().join("bench.db").exists());
}

#[test]
fn bad_arguments_are_refused_naming_the_flag() {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["bench-ingest", "--agents", "0"])
        .output()
        .expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--agents"));
}

/// The clinic's own writes while agents stream: every session start and stop is answered 2xx
/// (they queue with the telemetry group commits instead of racing them for SQLite's lock).
/// Asserts the outcome, never the latency.
#[test]
fn rest_writes_succeed_while_agents_stream() {
    let r = bench_ingest(&[
        "--agents",
        "40",
        "--seconds",
        "4",
        "--warmup-s",
        "1",
        "--drain-s",
        "60",
        "--rest-sessions",
        "30",
    ]);
    assert_eq!(r["verified"], true, "{r}");
    assert_eq!(r["rest"]["sessions"], 30, "{r}");
    assert_eq!(
        r["rest"]["calls"], 60,
        "every session started and stopped: {r}"
    );
    assert_eq!(r["rest"]["failed"], 0, "{r}");
    assert_eq!(r["rest"]["latency"]["n"], 60, "{r}");
}

/// Pids of running processes whose command line contains `needle`.
fn processes_with(needle: &str) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.filter_map(|e| {
        let e = e.ok()?;
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        (cmd.contains(needle) && cmd.contains(" serve ")).then_some(pid)
    })
    .collect()
}

/// An interrupted bench stops its server child instead of leaving it running.
#[test]
fn an_interrupted_bench_stops_its_server_child() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut bench = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args([
            "bench-ingest",
            "--server-bin",
            common::server_exe().to_str().expect("utf-8 path"),
            "--agents",
            "2",
            "--seconds",
            "600",
            "--data-dir",
        ])
        .arg(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("bench starts");
    let needle = dir.path().join("bench.db").display().to_string();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while processes_with(&needle).is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "the server child did not start"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let status = Command::new("kill")
        .args(["-TERM", &bench.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let exit = bench.wait().expect("bench exits");
    assert!(!exit.success(), "an interrupted bench reports failure");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let left = processes_with(&needle);
        if left.is_empty() {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "server child still running after the bench exited: {left:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// `bench-codec` on the database a short ingest run left: every stored block round-trips bit
/// for bit, and the compact encoding is what the database holds.
#[test]
fn bench_codec_measures_the_blocks_a_run_stored() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data_dir = dir.path().to_str().expect("utf-8 path");
    let ingest = bench_ingest(&[
        "--agents",
        "2",
        "--seconds",
        "2",
        "--warmup-s",
        "1",
        "--data-dir",
        data_dir,
    ]);
    let url = format!("sqlite://{}", dir.path().join("bench.db").display());
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["bench-codec", "--repeat", "1", "--json", "--database", &url])
        .output()
        .expect("bench-codec runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(r["bit_exact"], true, "{r}");
    assert_eq!(r["samples"], ingest["stored_samples"], "{r}");
    let stored = r["stored_bytes_per_sample"].as_f64().expect("stored");
    let compact = r["compact_bytes_per_sample"].as_f64().expect("compact");
    let raw = r["raw_bytes_per_sample"].as_f64().expect("raw");
    assert!(
        (stored - compact).abs() < 1e-9,
        "the server stores TDB2: {r}"
    );
    assert!(compact < raw, "{r}");
    assert!(
        (ingest["stored_bytes_per_sample"]
            .as_f64()
            .expect("ingest figure")
            - stored)
            .abs()
            < 1e-9,
        "bench-ingest reports the same bytes/sample: {r} {ingest}"
    );
}

#[test]
fn bench_codec_refuses_a_missing_database_without_creating_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("missing.db");
    let url = format!("sqlite://{}", path.display());
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["bench-codec", "--database", &url])
        .output()
        .expect("bench-codec runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--database"));
    assert!(!path.exists(), "no empty database left behind");
}

#[test]
fn replicas_without_a_shared_postgres_database_are_refused_naming_the_flags() {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["bench-ingest", "--agents", "1", "--replicas", "2"])
        .args([
            "--server-bin",
            common::server_exe().to_str().expect("utf-8"),
        ])
        .output()
        .expect("bench runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--replicas 2 needs --database postgres://… and --nats-url"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["bench-ingest", "--database", "mysql://u:secret@h/db"])
        .output()
        .expect("bench runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--database must be a postgres:// URL"),
        "{err}"
    );
    assert!(!err.contains("secret"), "the password is not echoed: {err}");
}
