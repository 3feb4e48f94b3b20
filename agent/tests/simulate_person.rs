//! `agent simulate --phase til`'s simulated therapist options end to end: `--sway-rms-n` reaches
//! the simulated therapist (the handle wanders before the first push with sway and holds still
//! without it), is reported in the summary, and a bad value is refused naming the option.

use std::process::Command;

const AGENT: &str = env!("CARGO_BIN_EXE_agent");

/// Run a 2 s screwdriving TIL with `extra`; returns (summary's `therapist`, recorded positions
/// before the first push (t < 1.9 s), m).
fn til(extra: &[&str], record: &std::path::Path) -> (serde_json::Value, Vec<f64>) {
    let out = Command::new(AGENT)
        .args(["simulate", "--task", "screwdriving", "--phase", "til"])
        .args(["--seconds", "2", "--seed", "3", "--record"])
        .arg(record)
        .args(extra)
        .output()
        .expect("the agent binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["event"] == "summary")
        .expect("a summary line");
    let csv = std::fs::read_to_string(record).expect("the record");
    let positions = csv
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut cols = l.split(',').map(|c| c.parse::<f64>().expect("a number"));
            let (t, y) = (cols.next()?, cols.next()?);
            (t < 1.9).then_some(y)
        })
        .collect();
    (summary["therapist"].clone(), positions)
}

fn spread_m(y: &[f64]) -> f64 {
    let (lo, hi) = y
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    hi - lo
}

#[test]
fn sway_option_reaches_the_simulated_therapist() {
    let dir = tempfile::tempdir().expect("a temp dir");
    let (default, swaying) = til(&[], &dir.path().join("default.csv"));
    let (none, still) = til(&["--sway-rms-n", "0"], &dir.path().join("still.csv"));
    assert_eq!(default["sway_rms_n"], 0.1, "{default}");
    assert_eq!(none["sway_rms_n"], 0.0, "{none}");
    // 0.1 N of sway against K ≈ 1450 N/m moves the handle by tens of µm (several encoder
    // counts of ~0.1 mm at most); without it the handle holds its zero to within a count.
    let (with_sway, without) = (spread_m(&swaying), spread_m(&still));
    assert!(
        without <= 1.1e-4,
        "without sway the handle moved {without} m"
    );
    assert!(
        with_sway > without,
        "sway {with_sway} m vs none {without} m"
    );
}

#[test]
fn a_negative_sway_is_refused_naming_the_option() {
    let out = Command::new(AGENT)
        .args(["simulate", "--task", "screwdriving", "--phase", "til"])
        .args(["--seconds", "1", "--sway-rms-n=-0.1"])
        .output()
        .expect("the agent binary runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("sway_rms_n") && err.contains(">= 0"), "{err}");
}

#[test]
fn a_til_run_refuses_seconds_it_cannot_buffer_before_allocating() {
    for (args, expect) in [
        (
            vec![
                "simulate",
                "--task",
                "screwdriving",
                "--phase",
                "til",
                "--seconds",
                "1e9",
            ],
            "(0, 3600]",
        ),
        (
            vec![
                "simulate",
                "--task",
                "screwdriving",
                "--phase",
                "til",
                "--seconds",
                "NaN",
            ],
            "got NaN",
        ),
        (
            vec![
                "run",
                "--role",
                "pair",
                "--mode",
                "til",
                "--clock",
                "sim",
                "--no-realtime",
                "--seconds",
                "7200",
            ],
            "simulated clock",
        ),
    ] {
        let out = Command::new(AGENT)
            .args(&args)
            .output()
            .expect("the agent binary runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("seconds") && err.contains(expect),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn a_negative_number_after_a_space_reaches_the_check_that_names_the_limit() {
    for (args, expect) in [
        (
            vec![
                "simulate",
                "--task",
                "screwdriving",
                "--phase",
                "tool",
                "--impedance",
                "-3.89,160.14,3467.36",
            ],
            "impedance.mass_kg",
        ),
        (
            vec![
                "simulate",
                "--task",
                "screwdriving",
                "--phase",
                "til",
                "--therapist",
                "-1.92,55.54,1454.52",
            ],
            "arm.m_kg",
        ),
    ] {
        let out = Command::new(AGENT)
            .args(&args)
            .args(["--seconds", "1"])
            .output()
            .expect("the agent binary runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} accepted");
        assert!(
            err.contains(expect) && !err.contains("unexpected argument"),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn an_impedance_given_to_the_til_phase_is_refused_not_ignored() {
    let out = Command::new(AGENT)
        .args([
            "simulate",
            "--task",
            "screwdriving",
            "--phase",
            "til",
            "--seconds",
            "1",
        ])
        .args(["--impedance", "3.89,160.14,3467.36"])
        .output()
        .expect("the agent binary runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("impedance") && err.contains("--phase tool"),
        "{err}"
    );
}
