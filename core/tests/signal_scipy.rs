//! `lar_core::signal` against scipy/numpy reference outputs (thesis 3.3 preprocessing).
//!
//! The fixture `fixtures/signal_scipy.json` is written by `fixtures/gen_signal_fixture.py`
//! (seeded; scipy and numpy versions recorded in the file). Tolerance, for every array: the
//! largest absolute difference divided by the largest absolute value of the scipy array must
//! be below 1e-6 (`max_i |ours_i - scipy_i| / max_i |scipy_i| < 1e-6`). Where scipy's own
//! rounding dominates that difference (SG weights for 101/6, ba filtfilt at Wn = 0.01) the
//! fixture also holds an exact reference, which ours must match far more tightly.

use lar_core::signal::{Butterworth, SavitzkyGolay, gradient, savgol_filter};
use serde_json::Value;

const TOLERANCE: f64 = 1e-6;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/signal_scipy.json"
    );
    let text = std::fs::read_to_string(path).expect("fixture is committed next to this test");
    serde_json::from_str(&text).expect("fixture is valid JSON")
}

fn array(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("fixture entry is an array")
        .iter()
        .map(|x| x.as_f64().expect("fixture entry is a number"))
        .collect()
}

/// `max |ours - scipy| / max |scipy|`.
fn relative_error(ours: &[f64], scipy: &[f64]) -> f64 {
    assert_eq!(ours.len(), scipy.len(), "length differs from scipy");
    let scale = scipy.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = ours
        .iter()
        .zip(scipy)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    worst / scale
}

fn check(what: &str, ours: &[f64], scipy: &[f64]) {
    let err = relative_error(ours, scipy);
    eprintln!("{what:32} max relative error {err:.2e}");
    assert!(
        err < TOLERANCE,
        "{what}: relative error {err:e} >= {TOLERANCE:e}"
    );
}

fn thesis_butterworth(fx: &Value) -> Butterworth {
    let order = fx["butter"]["order"].as_u64().expect("order") as usize;
    let cutoff_hz = fx["butter"]["cutoff_hz"].as_f64().expect("cutoff");
    let fs_hz = fx["fs_hz"].as_f64().expect("fs");
    Butterworth::lowpass(order, cutoff_hz, fs_hz).expect("thesis design is valid")
}

#[test]
fn savgol_weights_match_exact_rational_weights_and_scipy() {
    // scipy's float lstsq on the raw Vandermonde (powers up to 50^6) loses ~3e-8 absolute on
    // the 101/6 weights, which is where the ~6e-7 savgol disagreement below comes from; ours
    // must match the exact rational weights far more tightly.
    let fx = fixture();
    for (key, w, p) in [("101_6", 101, 6), ("31_3", 31, 3)] {
        let ours = SavitzkyGolay::new(w, p).expect("valid");
        let exact = array(&fx["savgol_exact_coeffs"][key]);
        let err = relative_error(ours.coeffs(), &exact);
        eprintln!("savgol {key} weights vs exact      max relative error {err:.2e}");
        assert!(err < 1e-12, "{key}: {err:e}");
        check(
            &format!("savgol {key} weights vs scipy"),
            ours.coeffs(),
            &array(&fx["scipy_savgol_coeffs"][key]),
        );
    }
}

#[test]
fn butter_coefficients_match_scipy() {
    let fx = fixture();
    let f = thesis_butterworth(&fx);
    check("butter b", f.b(), &array(&fx["butter"]["b"]));
    check("butter a", f.a(), &array(&fx["butter"]["a"]));
}

#[test]
fn butter_sos_cascade_equals_scipy_sos_cascade() {
    // The sections are normalised differently from scipy's (see `Butterworth::sos`); their
    // products must agree. Compare the frequency responses of the two cascades.
    let fx = fixture();
    let f = thesis_butterworth(&fx);
    let scipy_sos: Vec<Vec<f64>> = fx["butter"]["sos"]
        .as_array()
        .expect("sos rows")
        .iter()
        .map(array)
        .collect();
    let fs_hz = f.sample_rate_hz();
    for i in 0..=100 {
        let freq_hz = i as f64 * 2.0;
        let z1 =
            num_complex::Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * freq_hz / fs_hz);
        let h_scipy: num_complex::Complex64 = scipy_sos
            .iter()
            .map(|s| (s[0] + z1 * s[1] + z1 * z1 * s[2]) / (s[3] + z1 * s[4] + z1 * z1 * s[5]))
            .product();
        let h = f.frequency_response(freq_hz);
        assert!(
            (h - h_scipy).norm() <= 1e-9 * h_scipy.norm().max(1e-6),
            "{freq_hz} Hz: {h} vs {h_scipy}"
        );
    }
}

#[test]
fn filters_and_gradient_match_scipy_on_every_signal() {
    let fx = fixture();
    let butter = thesis_butterworth(&fx);
    let dt_s = 1.0 / fx["fs_hz"].as_f64().expect("fs");
    let signals = fx["signals"].as_object().expect("signals");
    assert!(signals.len() >= 2);
    for (name, s) in signals {
        let x = array(&s["x"]);
        let sg = savgol_filter(&x, 101, 6).expect("valid");
        check(
            &format!("{name}: savgol 101/6"),
            &sg,
            &array(&s["savgol_101_6"]),
        );
        let sg31 = SavitzkyGolay::new(31, 3)
            .expect("valid")
            .apply(&x)
            .expect("valid");
        check(
            &format!("{name}: savgol 31/3"),
            &sg31,
            &array(&s["savgol_31_3"]),
        );
        let ff = butter.filtfilt(&x).expect("valid");
        check(&format!("{name}: filtfilt"), &ff, &array(&s["filtfilt"]));
        // Against the 40-digit evaluation of the same ba filtfilt, the sections are exact to
        // rounding, while scipy's float ba filtfilt is ~1.5e-8 off it.
        let err = relative_error(&ff, &array(&s["filtfilt_exact"]));
        eprintln!(
            "{:32} max relative error {err:.2e}",
            format!("{name}: filtfilt vs exact")
        );
        assert!(
            err < 1e-11,
            "{name}: filtfilt vs 40-digit reference: {err:e}"
        );
        let lf = butter.lfilter(&x).expect("valid");
        check(&format!("{name}: lfilter"), &lf, &array(&s["lfilter"]));
        let pipeline = butter.filtfilt(&sg).expect("valid");
        check(
            &format!("{name}: savgol -> filtfilt"),
            &pipeline,
            &array(&s["pipeline"]),
        );
        check(
            &format!("{name}: gradient(x)"),
            &gradient(&x, dt_s),
            &array(&s["gradient_x"]),
        );
        let v = gradient(&pipeline, dt_s);
        check(
            &format!("{name}: gradient(pipeline)"),
            &v,
            &array(&s["gradient_pipeline"]),
        );
        check(
            &format!("{name}: gradient(gradient(pipeline))"),
            &gradient(&v, dt_s),
            &array(&s["gradient2_pipeline"]),
        );
    }
}

#[test]
fn streaming_state_equals_batch_lfilter() {
    let fx = fixture();
    let butter = thesis_butterworth(&fx);
    let x = array(&fx["signals"]["long"]["x"]);
    let mut state = butter.state();
    let streamed: Vec<f64> = x.iter().map(|&v| state.step(v)).collect();
    check(
        "long: streaming step",
        &streamed,
        &array(&fx["signals"]["long"]["lfilter"]),
    );
}
