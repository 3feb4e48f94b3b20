//! `lar stability` end to end: the committed chapter 5 case studies and malformed input.

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/stability")
        .join(name)
}

fn run(path: &std::path::Path) -> (bool, Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lar"))
        .arg("stability")
        .arg("--input")
        .arg(path)
        .output()
        .expect("the lar binary runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let json = if out.status.success() {
        serde_json::from_slice(&out.stdout).expect("stdout is JSON")
    } else {
        Value::Null
    };
    (out.status.success(), json, stderr)
}

fn stable(v: &Value, key: &str) -> bool {
    v[key]["stable"].as_bool().expect("a verdict with `stable`")
}

#[test]
fn bilateral_set_1_is_stable_under_both_criteria() {
    let (ok, v, err) = run(&example("bilateral_set1.json"));
    assert!(ok, "{err}");
    assert!(stable(&v, "llewellyn") && stable(&v, "series_shunt"));
    assert!(v["closed_form"]["stable"].as_bool().expect("(5.16)"));
    assert!(v["series_shunt"]["margin"].as_f64().expect("margin") > 0.0);
    assert!(v["series_shunt"]["failed_condition"].is_null());
    assert!(v["symmetrization"].is_null());
}

#[test]
fn bilateral_set_2_passes_llewellyn_but_fails_series_shunt() {
    let (ok, v, err) = run(&example("bilateral_set2.json"));
    assert!(ok, "{err}");
    assert!(stable(&v, "llewellyn"));
    assert!(!stable(&v, "series_shunt"));
    assert!(!v["closed_form"]["stable"].as_bool().expect("(5.16)"));
    assert!(v["series_shunt"]["margin"].as_f64().expect("margin") < 0.0);
    let failed = v["series_shunt"]["failed_condition"]
        .as_str()
        .expect("named");
    assert!(failed.contains("(5.5)"), "{failed}");
    // The binding frequency is the grid's low edge (the ω → 0 limit of (5.16)).
    assert!(v["series_shunt"]["worst_omega"].as_f64().expect("ω") < 0.002);
}

#[test]
fn trilateral_example_is_stable_and_symmetrisable() {
    let (ok, v, err) = run(&example("trilateral.json"));
    assert!(ok, "{err}");
    assert!(stable(&v, "llewellyn") && stable(&v, "series_shunt"));
    assert!(v["closed_form"]["stable"].as_bool().expect("(5.20)"));
    assert!(v["symmetrization"]["holds"].as_bool().expect("(5.6)"));
    // The stricter branch-consistent reading is reported alongside, with a warning.
    assert!(!stable(&v, "series_shunt_consistent_branch"));
    assert_eq!(v["warnings"].as_array().expect("list").len(), 1);
}

fn run_text(name: &str, text: &str) -> (bool, String) {
    let dir = std::env::temp_dir().join(format!("lar-cli-stability-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write case");
    let (ok, _, err) = run(&path);
    (ok, err)
}

#[test]
fn malformed_cases_exit_non_zero_naming_the_field() {
    let cases = [
        (
            "missing_kps.json",
            r#"{"network":{"kind":"bilateral-peb","master":{"m":0.015,"b":0.01},
               "slave":{"m":0.015,"b":0.01},"gains":{"kvm":0.1,"kpm":20,"kvs":0.1}},
               "terminations":[{"kind":"passive"},{"kind":"passive"}]}"#,
            "network.gains.kps",
        ),
        (
            "bad_class.json",
            r#"{"network":{"kind":"bilateral-peb","master":{"m":0.015,"b":0.01},
               "slave":{"m":0.015,"b":0.01},"gains":{"kvm":0.1,"kpm":20,"kvs":0.1,"kps":12}},
               "terminations":[{"kind":"passive"},{"kind":"XSP","value":1}]}"#,
            "terminations[1].kind",
        ),
        (
            "negative_mass.json",
            r#"{"network":{"kind":"trilateral-peb","masses":[0.015,-1,0.015],"alpha":0.5,
               "gains":{"kvm1":0.1,"kpm1":4,"kvm2":0.1,"kpm2":4,"kvs":0.2,"kps":8}},
               "terminations":[{"kind":"passive"},{"kind":"passive"},{"kind":"INP","value":0.1}]}"#,
            "network.masses[1]",
        ),
        (
            "zero_den.json",
            r#"{"network":{"kind":"impedance-matrix","z":[[{"num":[1],"den":[1]},{"num":[1],"den":[0]}],
               [{"num":[1],"den":[1]},{"num":[1],"den":[1]}]]},
               "terminations":[{"kind":"passive"},{"kind":"passive"}]}"#,
            "network.z[0][1].den",
        ),
        (
            "bad_grid.json",
            r#"{"network":{"kind":"dfr-1dof"},
               "terminations":[{"kind":"passive"},{"kind":"passive"}],
               "omega_rad_s":{"min":10,"max":1,"points":100}}"#,
            "omega_rad_s.max",
        ),
        (
            "too_few_terminations.json",
            r#"{"network":{"kind":"dfr-1dof"},"terminations":[{"kind":"passive"}]}"#,
            "terminations",
        ),
    ];
    for (name, text, field) in cases {
        let (ok, err) = run_text(name, text);
        assert!(!ok, "{name} should fail");
        assert!(
            err.contains(&format!("`{field}`")),
            "{name}: stderr {err:?} lacks `{field}`"
        );
    }
}

#[test]
fn impedance_matrix_input_matches_the_builder() {
    // (5.15) for gain set 2, entered entry by entry (descending coefficients, all over s).
    let text = r#"{"network":{"kind":"impedance-matrix","z":[
        [{"num":[0.015,0.11822,32],"den":[1,0]},{"num":[0.1,32],"den":[1,0]}],
        [{"num":[0.1,10],"den":[1,0]},{"num":[0.015,0.11822,10],"den":[1,0]}]]},
        "terminations":[{"kind":"INP","value":0.01},{"kind":"INP","value":0.01}]}"#;
    let dir = std::env::temp_dir().join(format!("lar-cli-stability-m-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("matrix.json");
    std::fs::write(&path, text).expect("write case");
    let (ok, v, err) = run(&path);
    assert!(ok, "{err}");
    assert!(stable(&v, "llewellyn") && !stable(&v, "series_shunt"));
    assert!(v["closed_form"].is_null());
}

#[test]
fn terminations_classified_from_a_transfer_function() {
    // Set 2 with both operators given as the thesis's virtual operator 1/(s+√12.5)²: its
    // Nyquist locus gives INP with SOP 0.01, so the verdict is set 2's.
    let k: f64 = 12.5;
    let op = format!(
        r#"{{"kind":"transfer-function","num":[1],"den":[1,{},{}],"side":"input"}}"#,
        2.0 * k.sqrt(),
        k
    );
    let text = format!(
        r#"{{"network":{{"kind":"bilateral-peb","master":{{"m":0.015,"b":0.01822}},
           "slave":{{"m":0.015,"b":0.01822}},"gains":{{"kvm":0.1,"kpm":32,"kvs":0.1,"kps":10}}}},
           "terminations":[{op},{op}]}}"#
    );
    let dir = std::env::temp_dir().join(format!("lar-cli-stability-tf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("tf.json");
    std::fs::write(&path, text).expect("write case");
    let (ok, v, err) = run(&path);
    assert!(ok, "{err}");
    let t = &v["terminations"][0];
    assert_eq!(t["kind"], "INP");
    assert!((t["value"].as_f64().expect("SOP") - 0.01).abs() < 1e-9);
    assert!(stable(&v, "llewellyn") && !stable(&v, "series_shunt"));
}

#[test]
fn closed_loop_poles_of_specific_terminations() {
    // The trilateral example with free users and the thesis's virtual environment
    // 1/(s+√1.25)²: Lemma 5.5 as printed passes, yet this coupled system has RHP poles.
    let k: f64 = 1.25;
    let mut case: Value = serde_json::from_str(
        &std::fs::read_to_string(example("trilateral.json")).expect("example"),
    )
    .expect("JSON");
    case["closed_loop_terminations"] = serde_json::json!([
        {"num": [0], "den": [1]},
        {"num": [0], "den": [1]},
        {"num": [1], "den": [1, 2.0 * k.sqrt(), k]}
    ]);
    let dir = std::env::temp_dir().join(format!("lar-cli-stability-cl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("cl.json");
    std::fs::write(&path, case.to_string()).expect("write case");
    let (ok, v, err) = run(&path);
    assert!(ok, "{err}");
    assert!(stable(&v, "series_shunt"));
    assert!(!v["closed_loop"]["stable"].as_bool().expect("closed loop"));
    assert!(v["closed_loop"]["max_real_part"].as_f64().expect("re") > 0.4);
}
