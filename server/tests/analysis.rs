//! `POST /api/v1/analysis/*` answer what the `lar` CLI prints for the same input (both go
//! through `lar_core::cases`), with the thesis's numbers on the bundled examples, and name the
//! field of malformed (400) and invalid (422) input.

#[path = "api/harness.rs"]
#[allow(dead_code)]
mod harness;

use harness::*;
use lar_core::cases;
use lar_core::identify::Method as IdMethod;
use reqwest::{Client, StatusCode};
use serde_json::{Value, json};

fn example(name: &str) -> String {
    let path = format!("{}/../examples/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

async fn post_text(c: &Client, url: &str, content_type: &str, body: String) -> (StatusCode, Value) {
    let resp = c
        .post(url)
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("sent");
    let status = resp.status();
    let text = resp.text().await.expect("body");
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

fn close(v: &Value, want: f64, rel: f64) -> bool {
    v.as_f64()
        .is_some_and(|g| (g - want).abs() <= rel * want.abs())
}

#[tokio::test]
async fn identify_matches_the_cli_on_the_example_session() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let csv = example("session_1dof.csv");
    for method in ["pooled", "thesis"] {
        let url = s.url(&format!("/api/v1/analysis/identify?method={method}"));
        let (status, body) = post_text(&c, &url, "text/csv", csv.clone()).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(body["method"], method);
        assert!(body["elapsed_s"].as_f64().is_some());
        let m = if method == "pooled" {
            IdMethod::Pooled
        } else {
            IdMethod::Thesis
        };
        let cli =
            serde_json::to_value(cases::identify::identify_report(&csv, m).expect("CLI report"))
                .expect("JSON");
        assert_eq!(body["axes"], cli["axes"], "{method}");
        let y = &body["axes"]["y"];
        // Table 3.1 average arm simulated in the example (pooled 5 %, thesis 15 %).
        let tol = if method == "pooled" { 0.05 } else { 0.15 };
        for (key, truth) in [("m", 1.92), ("b", 55.54), ("k", 1454.52)] {
            assert!(close(&y[key], truth, tol), "{method} {key}: {}", y[key]);
        }
        println!("{method}: M {} B {} K {}", y["m"], y["b"], y["k"]);
    }
    // A 60 s 2-DOF session (2.5 MB) is within the body limit.
    let url = s.url("/api/v1/analysis/identify");
    let (status, body) = post_text(&c, &url, "text/csv", example("session_2dof.csv")).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert!(body["axes"]["x"]["m"].is_f64() && body["axes"]["y"]["m"].is_f64());
}

#[tokio::test]
async fn desired_impedance_and_stability_match_the_cli_on_the_examples() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let url = s.url("/api/v1/analysis/desired-impedance");
    for name in [
        "desired_impedance_1dof.json",
        "desired_impedance_1dof_printed.json",
        "desired_impedance_2dof.json",
    ] {
        let text = example(name);
        let (status, body) = post_text(&c, &url, "application/json", text.clone()).await;
        assert_eq!(status, StatusCode::OK, "{name}: {body}");
        let cli =
            serde_json::to_value(cases::desired_impedance::evaluate(&text).expect("CLI result"))
                .expect("JSON");
        assert_eq!(body, cli, "{name}");
    }
    // NOTES.md: (3.29) on the printed (3.25) gives 3.891 / 160.13 / 3467.4.
    let (_, printed) = post_text(
        &c,
        &url,
        "application/json",
        example("desired_impedance_1dof_printed.json"),
    )
    .await;
    let d = &printed["desired"];
    assert!(
        close(&d["m"], 3.891, 1e-3) && close(&d["b"], 160.13, 1e-3) && close(&d["k"], 3467.4, 1e-3),
        "{d}"
    );

    let url = s.url("/api/v1/analysis/stability");
    for (name, llewellyn, series_shunt) in [
        ("stability/bilateral_set1.json", true, true),
        ("stability/bilateral_set2.json", true, false),
        ("stability/trilateral.json", true, true),
    ] {
        let text = example(name);
        let (status, body) = post_text(&c, &url, "application/json", text.clone()).await;
        assert_eq!(status, StatusCode::OK, "{name}: {body}");
        assert_eq!(
            body,
            serde_json::to_value(cases::stability::evaluate(&text).expect("CLI")).expect("JSON"),
            "{name}"
        );
        assert_eq!(body["llewellyn"]["stable"], llewellyn, "{name}");
        assert_eq!(body["series_shunt"]["stable"], series_shunt, "{name}");
    }
}

/// (what, url, content type, body, expected status, expected field).
type BadInput<'a> = (
    &'a str,
    String,
    &'a str,
    String,
    StatusCode,
    Option<&'a str>,
);

#[tokio::test]
async fn malformed_and_invalid_input_is_named() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let identify = s.url("/api/v1/analysis/identify");
    let desired = s.url("/api/v1/analysis/desired-impedance");
    let stability = s.url("/api/v1/analysis/stability");
    let mut missing_m: Value =
        serde_json::from_str(&example("desired_impedance_1dof.json")).expect("json");
    missing_m["therapist"]
        .as_object_mut()
        .expect("obj")
        .remove("m");
    let mut negative_link: Value =
        serde_json::from_str(&example("desired_impedance_1dof.json")).expect("json");
    negative_link["slave"]["link"] = json!(-0.2);
    // Issue 12, finding 7: a 500 when clarabel found no solution (therapist.m = 9.2e18).
    let absurd_mass = {
        let mut v: Value =
            serde_json::from_str(&example("desired_impedance_1dof.json")).expect("json");
        v["therapist"]["m"] = json!(9.2e18);
        v.to_string()
    };
    let cases: Vec<BadInput<'_>> = vec![
        ("ragged CSV row", identify.clone(), "text/csv", "t,y,fy\n0,0,1\n0.001,0\n".into(), StatusCode::BAD_REQUEST, Some("row 2")),
        ("non-numeric CSV value", identify.clone(), "text/csv", "t,y,fy\n0,0,1\n0.001,abc,2\n".into(), StatusCode::UNPROCESSABLE_ENTITY, Some("row 2, column y")),
        ("missing CSV column", identify.clone(), "text/csv", "t,y\n0,1\n0.001,2\n".into(), StatusCode::UNPROCESSABLE_ENTITY, Some("fy")),
        ("non-uniform t", identify.clone(), "text/csv", "t,y,fy\n0,0,1\n0.001,0,2\n0.0025,0,2\n0.003,0,1\n".into(), StatusCode::UNPROCESSABLE_ENTITY, Some("row 3, column t")),
        ("no perturbations", identify.clone(), "text/csv", "t,y,fy\n0,0,0\n0.001,0,0\n0.002,0,0\n".into(), StatusCode::UNPROCESSABLE_ENTITY, None),
        ("unknown method", format!("{identify}?method=magic"), "text/csv", example("session_1dof.csv"), StatusCode::UNPROCESSABLE_ENTITY, Some("method")),
        ("JSON syntax", desired.clone(), "application/json", "{\"dof\": 1, ".into(), StatusCode::BAD_REQUEST, None),
        ("missing field", desired.clone(), "application/json", missing_m.to_string(), StatusCode::UNPROCESSABLE_ENTITY, Some("therapist.m")),
        ("negative link", desired.clone(), "application/json", negative_link.to_string(), StatusCode::UNPROCESSABLE_ENTITY, Some("slave.link")),
        ("absurd therapist mass", desired.clone(), "application/json", absurd_mass, StatusCode::UNPROCESSABLE_ENTITY, Some("reduction")),
        ("bad dof", desired.clone(), "application/json", r#"{"dof": 3}"#.into(), StatusCode::UNPROCESSABLE_ENTITY, Some("dof")),
        ("JSON syntax", stability.clone(), "application/json", "{\"network\": ".into(), StatusCode::BAD_REQUEST, None),
        ("missing gain", stability.clone(), "application/json",
            r#"{"network":{"kind":"bilateral-peb","master":{"m":0.015,"b":0.01},"slave":{"m":0.015,"b":0.01},"gains":{"kvm":0.1,"kpm":20,"kvs":0.1}},"terminations":[{"kind":"passive"},{"kind":"passive"}]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY, Some("network.gains.kps")),
        ("one termination", stability.clone(), "application/json",
            r#"{"network":{"kind":"dfr-1dof"},"terminations":[{"kind":"passive"}]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY, Some("terminations")),
    ];
    for (what, url, content_type, body, want, field_name) in cases {
        let (status, answer) = post_text(&c, &url, content_type, body).await;
        assert_eq!(status, want, "{what}: {answer}");
        let code = if want == StatusCode::BAD_REQUEST {
            "malformed"
        } else {
            "invalid"
        };
        assert_eq!(answer["error"]["code"], code, "{what}: {answer}");
        if let Some(f) = field_name {
            assert_eq!(field(&answer), Some(f), "{what}: {answer}");
        }
    }
    // Authenticated like every other route.
    let anonymous = plain_client();
    for url in [&identify, &desired, &stability] {
        let (status, _) = post_text(&anonymous, url, "application/json", "{}".into()).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "{url}");
    }
}
