//! End-to-end tests of `lar desired-impedance` on the bundled example cases: the thesis's
//! numbers where NOTES.md says they reproduce, and named errors for malformed cases.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

fn run(case: &Path) -> (bool, Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lar"))
        .args(["desired-impedance", "--input"])
        .arg(case)
        .output()
        .expect("lar runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let value = serde_json::from_str(&stdout).unwrap_or(Value::Null);
    (
        out.status.success(),
        value,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn run_json(case: &Value) -> (bool, Value, String) {
    let dir = tempfile_dir();
    let path = dir.join(format!("case-{}.json", rand_suffix()));
    std::fs::write(&path, serde_json::to_string(case).expect("serialise")).expect("write");
    let r = run(&path);
    let _ = std::fs::remove_file(&path);
    r
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join("lar-cli-tests");
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn rand_suffix() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    format!(
        "{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

fn close(got: &Value, want: f64, rel: f64) -> bool {
    got.as_f64()
        .is_some_and(|g| (g - want).abs() <= rel * want.abs())
}

#[test]
fn printed_coefficients_reduce_to_the_thesis_msd() {
    // (3.29) on the printed (3.25): NOTES.md gives 3.891 / 160.13 / 3467.4.
    let (ok, v, err) = run(&examples().join("desired_impedance_1dof_printed.json"));
    assert!(ok, "{err}");
    let d = &v["desired"];
    assert!(close(&d["m"], 3.891, 1e-3), "{d}");
    assert!(close(&d["b"], 160.13, 1e-3), "{d}");
    assert!(close(&d["k"], 3467.4, 1e-3), "{d}");
    assert_eq!(v["passive"], Value::Bool(true));
}

#[test]
fn computed_zd_matches_3_25_after_normalisation() {
    let (ok, v, err) = run(&examples().join("desired_impedance_1dof.json"));
    assert!(ok, "{err}");
    let num: Vec<f64> = serde_json::from_value(v["zd"]["num"].clone()).expect("num");
    let den: Vec<f64> = serde_json::from_value(v["zd"]["den"].clone()).expect("den");
    assert_eq!((num.len(), den.len()), (5, 4));
    assert_eq!(den[3], 0.0);
    // NOTES.md: scaled so the denominator's s¹ coefficient is −143.766.
    let k = -143.766 / den[2];
    let want_num = [-0.0229, -15.247, -1097.66, -36367.0, -4.987e5];
    let want_den = [0.0226, -3.842];
    for (g, w) in num.iter().zip(want_num) {
        assert!(
            (g * k - w).abs() <= 0.005 * w.abs(),
            "num {g} → {} vs {w}",
            g * k
        );
    }
    for (g, w) in den.iter().zip(want_den) {
        assert!(
            (g * k - w).abs() <= 0.005 * w.abs(),
            "den {g} → {} vs {w}",
            g * k
        );
    }
    assert_eq!(v["response"].as_array().map(Vec::len), Some(5));
}

#[test]
fn two_dof_case_reproduces_the_notes_fit() {
    let (ok, v, err) = run(&examples().join("desired_impedance_2dof.json"));
    assert!(ok, "{err}");
    let d = &v["desired"];
    for (axis, m, b, k) in [("x", 10.3, 226.0, 3.4e3), ("y", 3.0, 49.0, 3.9e2)] {
        assert!(close(&d[axis]["m"], m, 0.05), "{axis}: {d}");
        assert!(close(&d[axis]["b"], b, 0.05), "{axis}: {d}");
        assert!(close(&d[axis]["k"], k, 0.05), "{axis}: {d}");
        assert!(d[axis]["zeta"].as_f64().expect("zeta") >= 0.6 - 1e-9);
    }
    assert_eq!(v["passive"], Value::Bool(true));
    assert!(v["response"][0]["xy"].is_array());
}

fn base_case() -> Value {
    let text = std::fs::read_to_string(examples().join("desired_impedance_1dof.json"))
        .expect("example exists");
    serde_json::from_str(&text).expect("example is JSON")
}

#[test]
fn two_dof_matrices_that_are_not_physical_are_refused_naming_the_entry() {
    let base = || -> Value {
        let text = std::fs::read_to_string(examples().join("desired_impedance_2dof.json"))
            .expect("example exists");
        serde_json::from_str(&text).expect("example is JSON")
    };
    type Edit<'a> = &'a dyn Fn(&mut Value);
    let cases: [(Edit<'_>, &str, &str); 6] = [
        (
            &|c| c["therapist"]["m"][0][0] = (-3.0).into(),
            "therapist.m[0][0]",
            "> 0",
        ),
        (
            &|c| c["therapist"]["k"][1][1] = (-112.0).into(),
            "therapist.k[1][1]",
            ">= 0",
        ),
        (
            &|c| c["therapist"]["b"][0][0] = (-25.0).into(),
            "therapist.b[0][0]",
            ">= 0",
        ),
        (
            &|c| c["therapist"]["m"][0][1] = 5.0.into(),
            "therapist.m[0][1]",
            "symmetric",
        ),
        (
            &|c| c["slave"]["mass_matrix"][0][0] = (-1.35).into(),
            "slave.mass_matrix[0][0]",
            "> 0",
        ),
        (
            &|c| {
                c["therapist"]["k"][0][1] = 2000.0.into();
                c["therapist"]["k"][1][0] = 2000.0.into();
            },
            "therapist.k",
            "positive semidefinite",
        ),
    ];
    for (edit, field, rule) in cases {
        let mut case = base();
        edit(&mut case);
        let (ok, _, err) = run_json(&case);
        assert!(!ok, "case naming {field} must fail");
        assert!(
            err.contains(field) && err.contains(rule),
            "`{field}` {rule}: {err}"
        );
    }
}

#[test]
fn malformed_cases_name_the_field() {
    let mut missing = base_case();
    missing["therapist"]
        .as_object_mut()
        .expect("object")
        .remove("m");
    let mut wrong_type = base_case();
    wrong_type["controller"]["kv"] = Value::String("fast".into());
    let mut negative_link = base_case();
    negative_link["slave"]["link"] = serde_json::json!(-0.2);
    let mut no_passive = base_case();
    no_passive["reduction"]["k_max"] = serde_json::json!(-1.0);
    let mut bad_dof = base_case();
    bad_dof["dof"] = serde_json::json!(3);
    let mut bad_hz = base_case();
    bad_hz["report_hz"] = serde_json::json!([1.0, -2.0]);
    let mut unknown = base_case();
    unknown["therapist"]["mass"] = serde_json::json!(1.0);
    let mut zero_kf = base_case();
    zero_kf["controller"]["kf"] = serde_json::json!(0.0);
    let mut bad_inertia = base_case();
    bad_inertia["slave"]["inertia"] = serde_json::json!(-0.072);
    let mut bad_method = base_case();
    bad_method["reduction"]["method"] = serde_json::json!("least-squares");
    for (case, field) in [
        (missing, "therapist.m"),
        (wrong_type, "controller.kv"),
        (negative_link, "slave.link"),
        (no_passive, "reduction.k_max"),
        (bad_dof, "dof"),
        (bad_hz, "report_hz[1]"),
        (unknown, "therapist.mass"),
        (bad_method, "reduction.method"),
        // Named as the case names them, not as the teleoperator model does.
        (zero_kf, "`controller.kf`"),
        (bad_inertia, "`slave.inertia`"),
    ] {
        let (ok, _, err) = run_json(&case);
        assert!(!ok, "case naming {field} must fail");
        assert!(err.contains(field), "stderr must name `{field}`: {err}");
    }
}

#[test]
fn syntax_errors_and_missing_files_fail_cleanly() {
    let path = tempfile_dir().join(format!("broken-{}.json", rand_suffix()));
    std::fs::write(&path, "{\"dof\": 1, ").expect("write");
    let (ok, _, err) = run(&path);
    assert!(!ok);
    assert!(err.contains("malformed JSON"), "{err}");
    let (ok, _, err) = run(Path::new("/nonexistent/case.json"));
    assert!(!ok);
    assert!(err.contains("cannot read"), "{err}");
}
