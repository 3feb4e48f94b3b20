//! `lar sweep` end to end: the pooled estimator's accuracy on every seed 1–20 of simulated
//! 60 s screwdriving sessions (Table 3.1's average arm; `lar simulate` then `lar identify` of the
//! written CSV), with and without a delayed voluntary correction (K/4 after 180 ms). The floors
//! are the README's worst cases, so a regression on any seed fails.

use serde_json::Value;
use std::process::Command;

fn sweep(voluntary: &str, method: &str) -> Value {
    sweep_20(voluntary, method, &[])
}

/// Seeds 1–20 with `extra` options.
fn sweep_20(voluntary: &str, method: &str, extra: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_lar"))
        .args([
            "sweep",
            "--first",
            "1",
            "--last",
            "20",
            "--voluntary",
            voluntary,
        ])
        .args(["--method", method])
        .args(extra)
        .output()
        .expect("the lar binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

/// Every seed identified, reliable, and within `floor` (relative) on M, B and K.
fn assert_every_seed_within(v: &Value, floor: [f64; 3], what: &str) {
    assert_eq!(
        v["failures"].as_array().map(Vec::len),
        Some(0),
        "{what}: {}",
        v["failures"]
    );
    let seeds = v["per_seed"].as_array().expect("per_seed");
    assert_eq!(seeds.len(), 20, "{what}");
    for s in seeds {
        let e = &s["relative_error"]["y"];
        for (k, f) in ["m", "b", "k"].iter().zip(floor) {
            let rel = e[k].as_f64().expect("an error");
            assert!(
                rel.abs() <= f,
                "{what}, seed {}: {k} off by {:.2} % (floor {:.1} %)",
                s["seed"],
                100.0 * rel,
                100.0 * f
            );
        }
        assert_eq!(
            e["reliable"],
            Value::Bool(true),
            "{what}, seed {}",
            s["seed"]
        );
    }
}

#[test]
fn pooled_is_within_its_floors_on_every_seed_without_voluntary_correction() {
    let v = sweep("0", "pooled");
    assert_every_seed_within(&v, [0.06, 0.03, 0.02], "pooled, no correction");
    // The median is well inside the worst case.
    let med = &v["summary"]["y"]["median_abs"];
    assert!(med["m"].as_f64().expect("median") < 0.03, "{med}");
}

#[test]
fn pooled_is_within_its_floors_on_every_seed_with_a_delayed_voluntary_correction() {
    let v = sweep("0.25", "pooled");
    assert_every_seed_within(&v, [0.095, 0.04, 0.02], "pooled, K/4 after 180 ms");
}

/// First principles: without the therapist's sway and with an ideal encoder, what is left (F/T
/// noise and quantum, filtering) costs the pooled estimator well under its floors, with or
/// without the correction; the run reports the noise it simulated.
#[test]
fn without_sway_and_encoder_quantum_the_arm_is_recovered_to_a_percent_or_two() {
    let quiet = ["--sway-rms-n", "0", "--encoder-counts", "1e9"];
    let v = sweep_20("0", "pooled", &quiet);
    assert_eq!(v["noise"]["sway_rms_n"], 0.0, "{}", v["noise"]);
    assert_eq!(v["noise"]["encoder_counts"], 1e9, "{}", v["noise"]);
    assert_eq!(v["noise"]["force_noise_n"], 0.05, "{}", v["noise"]);
    assert_every_seed_within(&v, [0.01, 0.005, 0.005], "no sway, ideal encoder");
    let v = sweep_20("0.25", "pooled", &quiet);
    assert_every_seed_within(&v, [0.02, 0.01, 0.01], "no sway, ideal encoder, K/4");
}

#[test]
fn sweep_rejects_an_empty_seed_range_naming_the_field() {
    let out = Command::new(env!("CARGO_BIN_EXE_lar"))
        .args(["sweep", "--first", "5", "--last", "4"])
        .output()
        .expect("the lar binary runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("last"), "{err}");
}

fn sweep_with(extra: &[&str]) -> (bool, Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lar"))
        .args(["sweep", "--first", "1", "--last", "2"])
        .args(extra)
        .output()
        .expect("the lar binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let v = if out.status.success() {
        serde_json::from_slice(&out.stdout).expect("stdout is JSON")
    } else {
        Value::Null
    };
    (out.status.success(), v, stderr)
}

/// A successful sweep of seeds 1–2 with `extra`.
fn sweep_ok(extra: &[&str]) -> Value {
    let (ok, v, err) = sweep_with(extra);
    assert!(ok, "{extra:?}: {err}");
    v
}

#[test]
fn each_sweep_option_reaches_the_estimator_and_is_reported() {
    let with = |voluntary: &str, option: &[&str]| {
        let mut args = vec!["--voluntary", voluntary];
        args.extend_from_slice(option);
        sweep_ok(&args)
    };
    let (plain, corrected) = (with("0", &[]), with("0.25", &[]));
    // Each option alone changes the estimates on the same seeds (the errors differ from the
    // defaults'), and the run reports the setting it used.
    for (voluntary, option, key, value) in [
        (
            "0",
            &["--window-ms", "1200"][..],
            "window_ms",
            Value::from(1200),
        ),
        ("0", &["--trend"][..], "per_window_trend", Value::Bool(true)),
        ("0", &["--no-whitening"][..], "drift_corner_hz", Value::Null),
        (
            "0",
            &["--drift-corner-hz", "0.5"][..],
            "drift_corner_hz",
            Value::from(0.5),
        ),
        (
            "0.25",
            &["--fixed-delay-ms", "180"][..],
            "delay_max_ms",
            Value::from(180),
        ),
    ] {
        let v = with(voluntary, option);
        assert_eq!(v["pooled"][key], value, "{option:?}: {}", v["pooled"]);
        let defaults = if voluntary == "0" { &plain } else { &corrected };
        assert_ne!(
            v["per_seed"], defaults["per_seed"],
            "{option:?} changed nothing"
        );
    }
    let v = with("0", &["--cutoff-hz", "6"]);
    assert_eq!(v["preprocess"]["cutoff_hz"], 6.0);
    assert_ne!(v["per_seed"], plain["per_seed"]);
    let fixed = with("0.25", &["--fixed-delay-ms", "180"]);
    assert_eq!(fixed["pooled"]["delay_min_ms"], 180);
    let rms = plain["summary"]["y"]["rms_abs"]["m"].as_f64().expect("rms");
    let worst = plain["summary"]["y"]["worst"]["m"]
        .as_f64()
        .expect("worst")
        .abs();
    assert!(rms > 0.0 && rms <= worst, "{}", plain["summary"]);
}

#[test]
fn sweep_rejects_bad_options_naming_the_option_and_its_limit() {
    for (args, field, limit) in [
        (
            &["--fixed-delay-ms", "900"][..],
            "fixed_delay_ms",
            "[1, 799]",
        ),
        (&["--window-ms", "1"][..], "window_ms", ">= 2"),
        (&["--cutoff-hz", "0"][..], "cutoff_hz", "(0, 500)"),
        (&["--cutoff-hz", "500"][..], "cutoff_hz", "Nyquist"),
        (&["--method", "thesis", "--trend"][..], "trend", "pooled"),
        (&["--drift-corner-hz=-1"][..], "drift_corner_hz", ">= 0"),
        (&["--sway-rms-n=-0.1"][..], "sway_rms_n", ">= 0"),
        (&["--sway-corner-hz", "0"][..], "sway_corner_hz", "> 0"),
        (&["--encoder-counts", "0.5"][..], "encoder_counts", ">= 1"),
        (&["--encoder-counts", "inf"][..], "encoder_counts", ">= 1"),
        (&["--force-noise-n=-1"][..], "force_noise_n", ">= 0"),
        // A negative number after a space reaches our check, not clap's "unexpected argument".
        (&["--force-noise-n", "-1"][..], "force_noise_n", ">= 0"),
        // A duration that is not finite is refused before any push is drawn (it ran away).
        (&["--seconds", "NaN"][..], "`seconds`", "finite"),
        (&["--seconds", "inf"][..], "`seconds`", "finite"),
        (&["--seconds", "-5"][..], "`seconds`", "> 0"),
        // Every seed failing (too short for two perturbations) is an error, not an empty summary.
        (
            &["--seconds", "1"][..],
            "no seed of 1..=2 could be identified",
            "seed 1",
        ),
        (
            &["--force-quantum-n", "NaN"][..],
            "force_quantum_n",
            "finite",
        ),
    ] {
        let (ok, _, err) = sweep_with(args);
        assert!(!ok, "{args:?} accepted");
        assert!(
            err.contains(field) && err.contains(limit),
            "{args:?}: {err}"
        );
    }
}
