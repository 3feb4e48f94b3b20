//! Malformed requests are 400, out-of-range values 422 naming the field.

use lar_core::LarError;
use reqwest::header::CONTENT_TYPE;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use crate::harness::*;

async fn raw(
    s: &TestServer,
    c: &reqwest::Client,
    path: &str,
    content_type: &str,
    body: &str,
) -> (StatusCode, Value) {
    let resp = c
        .post(s.url(path))
        .header(CONTENT_TYPE, content_type)
        .body(body.to_owned())
        .send()
        .await
        .expect("sent");
    let status = resp.status();
    (status, resp.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn malformed_json_is_400_and_bad_values_are_422_with_the_field() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let json_ct = "application/json";

    for body in [
        r#"{"name": "P", "date_of_birth": "#,
        "not json",
        r#"{"name":"P","date_of_birth":"1950-01-01"} []"#,
    ] {
        let (status, err) = raw(&s, &c, "/api/v1/patients", json_ct, body).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{body}: {err}");
        assert_eq!(err["error"]["code"], "malformed");
    }
    let (status, _) = raw(
        &s,
        &c,
        "/api/v1/patients",
        "text/plain",
        r#"{"name":"P","date_of_birth":"1950-01-01"}"#,
    )
    .await;
    assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);

    let cases: Vec<(&str, Value, &str)> = vec![
        (
            "/api/v1/patients",
            json!({"date_of_birth": "1950-01-01"}),
            "name",
        ),
        (
            "/api/v1/patients",
            json!({"name": "  ", "date_of_birth": "1950-01-01"}),
            "name",
        ),
        (
            "/api/v1/patients",
            json!({"name": "P", "date_of_birth": 1950}),
            "date_of_birth",
        ),
        (
            "/api/v1/patients",
            json!({"name": "P", "date_of_birth": "1950-13-01"}),
            "date_of_birth",
        ),
        (
            "/api/v1/patients",
            json!({"name": "P", "date_of_birth": "2999-01-01"}),
            "date_of_birth",
        ),
        (
            "/api/v1/patients",
            json!({"name": "P", "date_of_birth": "1850-01-01"}),
            "date_of_birth",
        ),
        ("/api/v1/auth/tokens", json!({"name": ""}), "name"),
        (
            "/api/v1/agents",
            json!({"name": "x", "role": "robot"}),
            "role",
        ),
    ];
    for (path, body, want) in &cases {
        let (status, err) = call(&c, Method::POST, &s.url(path), Some(body.clone())).await;
        assert_eq!(
            status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{path} {body}: {err}"
        );
        assert_eq!(field(&err), Some(*want), "{path} {body}: {err}");
        assert_eq!(err["error"]["code"], "invalid");
    }

    let p = patient(&s, &c, "P").await;
    let mut sessions: Vec<(Value, &str)> = Vec::new();
    let mut b = session_body(p, "TIL");
    b["kind"] = json!("TEA");
    sessions.push((b, "kind"));
    let mut b = session_body(p, "TIL");
    b["scheduled_end"] = json!("2026-12-15T08:00:00Z");
    sessions.push((b, "scheduled_end"));
    let mut b = session_body(p, "TIL");
    b["scheduled_start"] = json!("tomorrow");
    sessions.push((b, "scheduled_start"));
    let mut b = session_body(p, "TIL");
    b["task"] = json!("juggling");
    sessions.push((b, "task"));
    let mut b = session_body(p, "TIL");
    b["scheduled_end"] = json!("2026-12-16T10:00:00Z");
    sessions.push((b, "scheduled_end"));
    for (body, want) in sessions {
        let (status, err) = call(
            &c,
            Method::POST,
            &s.url("/api/v1/sessions"),
            Some(body.clone()),
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {err}");
        assert_eq!(field(&err), Some(want), "{body}: {err}");
    }

    let rx_url = s.url(&format!("/api/v1/patients/{p}/prescriptions"));
    let axis = |m: f64, b: f64, k: f64| json!({"task": "screwdriving", "axes": [{"axis": "y", "m": m, "b": b, "k": k}]});
    let prescriptions: Vec<(Value, &str)> = vec![
        (axis(-1.0, 60.0, 900.0), "axes[0].m"),
        (axis(1.2, 0.0, 900.0), "axes[0].b"),
        (axis(1.2, 60.0, -5.0), "axes[0].k"),
        // ζ = 20 / (2 √(1.2 · 900)) ≈ 0.30 < 0.6
        (axis(1.2, 20.0, 900.0), "axes[0].b"),
        (
            json!({"task": "screwdriving", "axes": [{"axis": "y", "m": "heavy", "b": 1.0, "k": 1.0}]}),
            "axes[0].m",
        ),
        (
            json!({"task": "screwdriving", "axes": [{"axis": "x", "m": 1.2, "b": 60.0, "k": 900.0}]}),
            "axes[0].axis",
        ),
        (
            json!({"task": "peg_in_hole", "axes": [{"axis": "x", "m": 1.2, "b": 60.0, "k": 900.0}]}),
            "axes",
        ),
        (
            json!({"task": "screwdriving", "axes": [{"axis": "y", "b": 60.0, "k": 900.0}]}),
            "axes[0].m",
        ),
        // Issue 12, finding 7: `z_d` accepted any JSON.
        (
            json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 1.2, "b": 60.0, "k": 900.0}], "z_d": "anything"}),
            "z_d",
        ),
        (
            json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 1.2, "b": 60.0, "k": 900.0}], "z_d": {"dof": 2}}),
            "z_d.dof",
        ),
        (
            json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 1.2, "b": 60.0, "k": 900.0}], "z_d": {"dof": 1, "pad": "x".repeat(70_000)}}),
            "z_d",
        ),
    ];
    for (body, want) in prescriptions {
        let (status, err) = call(&c, Method::POST, &rx_url, Some(body.clone())).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {err}");
        assert_eq!(field(&err), Some(want), "{body}: {err}");
    }
    // One rule set with the home agent (core's `Prescription::validate`, the (4.59) bounds):
    // m = 10, b = 900, k = 20 000 is passive with ζ ≈ 1.0, and the agent refuses it for k, so
    // the server does too — same limit, same words.
    let agent_says = lar_core::control::Prescription::from_axes(&[[10.0, 900.0, 20_000.0]])
        .and_then(|p| p.validate(&lar_core::safety::ImpedanceBounds::THESIS))
        .expect_err("the agent refuses k = 20000");
    let peg = |k_y: f64| {
        json!({"task": "peg_in_hole", "axes": [
            {"axis": "x", "m": 10.35, "b": 226.0, "k": 3419.0},
            {"axis": "y", "m": 2.98, "b": 49.05 * (k_y / 386.0f64).sqrt(), "k": k_y}]})
    };
    for (body, want) in [
        (axis(10.0, 900.0, 20_000.0), "axes[0].k"),
        (axis(60.0, 900.0, 2_000.0), "axes[0].m"),
        (axis(3.0, 1_200.0, 5_000.0), "axes[0].b"),
        (peg(20_000.0), "axes[1].k"),
        // Issue 12, finding 4: no lower bounds — these were stored (ζ = ∞ as null) or accepted
        // by both sides and tripped the agent's acceleration limit within 139 cycles.
        (axis(5e-324, 60.0, 900.0), "axes[0].m"),
        (axis(1.2, 1e308, 900.0), "axes[0].b"),
        (axis(1e-6, 1.0, 1e-6), "axes[0].m"),
        (axis(1.2, 60.0, 1e-6), "axes[0].k"),
        // √(k/m) = √(9000/0.5) ≈ 134 rad/s > 60: stiffer than the robot can display.
        (axis(0.5, 200.0, 9_000.0), "axes[0].k"),
    ] {
        let (status, err) = call(&c, Method::POST, &rx_url, Some(body.clone())).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {err}");
        assert_eq!(field(&err), Some(want), "{body}: {err}");
    }
    let (_, err) = call(&c, Method::POST, &rx_url, Some(axis(10.0, 900.0, 20_000.0))).await;
    let LarError::Invalid { reason, .. } = &agent_says else {
        panic!("{agent_says:?}")
    };
    assert_eq!(
        err["error"]["message"].as_str(),
        Some(reason.as_str()),
        "{err}"
    );
    assert!(reason.contains("must be <= 10000"), "{reason}");

    let zeta_err = call(&c, Method::POST, &rx_url, Some(axis(1.2, 20.0, 900.0)))
        .await
        .1;
    assert!(
        zeta_err["error"]["message"]
            .as_str()
            .expect("message")
            .contains("0.6"),
        "{zeta_err}"
    );

    // Stop body and schedule query.
    let (status, err) = call(
        &c,
        Method::POST,
        &s.url("/api/v1/sessions/1/stop"),
        Some(json!({"outcome": "paused"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&err), Some("outcome"));
    for (query, want) in [
        ("to=2026-12-16T00:00:00Z", "from"),
        ("from=2026-12-15T00:00:00Z", "to"),
        ("from=yesterday&to=2026-12-16T00:00:00Z", "from"),
        ("from=2026-12-16T00:00:00Z&to=2026-12-15T00:00:00Z", "to"),
        ("from=2026-01-01T00:00:00Z&to=2026-12-15T00:00:00Z", "to"),
    ] {
        let (status, err) = call(
            &c,
            Method::GET,
            &s.url(&format!("/api/v1/schedule?{query}")),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{query}: {err}");
        assert_eq!(field(&err), Some(want), "{query}");
    }

    // Bad path parameters are malformed requests.
    let (status, err) = call(&c, Method::GET, &s.url("/api/v1/patients/abc"), None).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{err}");
    assert_eq!(err["error"]["code"], "malformed");
}

#[tokio::test]
async fn oversized_bodies_are_refused() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let notes = "x".repeat(s.settings.body_limit_bytes + 1);
    let (status, _) = call(
        &c,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name": "P", "date_of_birth": "1950-01-01", "notes": notes})),
    )
    .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    let (status, body) = raw(
        &s,
        &c,
        "/api/v1/patients",
        "application/json",
        &"x".repeat(s.settings.body_limit_bytes + 1),
    )
    .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(body["error"]["code"], "payload_too_large");
}

#[tokio::test]
async fn unknown_routes_and_internal_details_stay_json_and_generic() {
    let s = TestServer::spawn().await;
    let (status, body) = call(
        &plain_client(),
        Method::GET,
        &s.url("/api/v1/nothing-here"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(body["error"]["code"], "not_found");
    // Break the database under the server: errors become a fixed message.
    let c = s.signed_in("a@clinic.test").await;
    server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "DROP TABLE api_tokens"
    )
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("drop");
    let (status, body) = call(
        &c,
        Method::POST,
        &s.url("/api/v1/auth/tokens"),
        Some(json!({"name": "t"})),
    )
    .await;
    assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
    assert_eq!(body["error"]["code"], "internal");
    assert_eq!(body["error"]["message"], "internal server error");
    assert!(!body.to_string().contains("api_tokens"));
}

#[tokio::test]
async fn two_dof_prescriptions_are_checked_per_axis() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let url = s.url(&format!("/api/v1/patients/{p}/prescriptions"));
    // Near the 2-DOF values the thesis derives (NOTES: M≈10.3, B≈226, K≈3.4e3; M≈3.0, B≈49, K≈390).
    let ok = json!({"task": "peg_in_hole", "axes": [
        {"axis": "x", "m": 10.3, "b": 226.0, "k": 3400.0},
        {"axis": "y", "m": 3.0, "b": 49.0, "k": 390.0}]});
    let (status, body) = call(&c, Method::POST, &url, Some(ok)).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    assert_eq!(body["passive"], true);
    let zeta_x = 226.0 / (2.0 * (10.3f64 * 3400.0).sqrt());
    let zeta_y = 49.0 / (2.0 * (3.0f64 * 390.0).sqrt());
    assert!(zeta_x < zeta_y);
    assert!((body["zeta_min"].as_f64().expect("zeta") - zeta_x).abs() < 1e-12);
    assert_eq!(body["version"], 1);
    // ζ_y = 20 / (2 √(3 · 390)) ≈ 0.29
    let low = json!({"task": "peg_in_hole", "axes": [
        {"axis": "x", "m": 10.3, "b": 226.0, "k": 3400.0},
        {"axis": "y", "m": 3.0, "b": 20.0, "k": 390.0}]});
    let (status, body) = call(&c, Method::POST, &url, Some(low)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("axes[1].b"));
}

#[tokio::test]
async fn slow_requests_time_out_with_a_json_408() {
    let s = TestServer::spawn_with(server::Settings {
        request_timeout: std::time::Duration::from_nanos(1),
        ..test_settings()
    })
    .await;
    s.therapist("a@clinic.test").await;
    // Sign-in waits on the database and the blocking pool, so it cannot finish within 1 ns.
    let (status, body) = call(
        &plain_client(),
        Method::POST,
        &s.url("/api/v1/auth/login"),
        Some(json!({"email": "a@clinic.test", "password": PASSWORD})),
    )
    .await;
    assert_eq!(status, StatusCode::REQUEST_TIMEOUT);
    assert_eq!(body["error"]["code"], "timeout");
}

/// Issue 12, finding 7 (the smaller ones): names with NUL, a right-to-left override or only a
/// zero-width space; a 405 with an empty body; no `Cache-Control: no-store` on patient data; a
/// cross-origin POST with the session cookie accepted.
#[tokio::test]
async fn hostile_names_bare_405s_caching_and_cross_origin_writes_are_refused() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    for name in [
        "Ada\u{0}Lovelace",
        "Ada \u{202E}ecalevoL",
        "\u{200B}",
        " \u{FEFF} ",
    ] {
        let (status, err) = call(
            &c,
            Method::POST,
            &s.url("/api/v1/patients"),
            Some(json!({"name": name, "date_of_birth": "1950-03-04", "notes": ""})),
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{name:?}: {err}");
        assert_eq!(err["error"]["field"], "name", "{name:?}: {err}");
    }
    // A real name with a non-Latin script and a line-break-free apostrophe is fine.
    let p = patient(&s, &c, "Zoë O’Brien-Łukasiewicz").await;

    let resp = c
        .delete(s.url("/api/v1/patients"))
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::METHOD_NOT_ALLOWED);
    assert!(resp.headers().contains_key("allow"));
    let body: Value = resp.json().await.expect("a JSON body");
    assert_eq!(body["error"]["code"], "method_not_allowed");

    let resp = c
        .get(s.url(&format!("/api/v1/patients/{p}")))
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(
        resp.headers()
            .get("cache-control")
            .and_then(|v| v.to_str().ok()),
        Some("no-store")
    );

    let create = json!({"name": "Q", "date_of_birth": "1950-03-04", "notes": ""});
    for (header, value) in [
        ("origin", "http://evil.example"),
        ("sec-fetch-site", "cross-site"),
    ] {
        let resp = c
            .post(s.url("/api/v1/patients"))
            .header(header, value)
            .json(&create)
            .send()
            .await
            .expect("sent");
        assert_eq!(resp.status(), StatusCode::FORBIDDEN, "{header}: {value}");
        let body: Value = resp.json().await.expect("json");
        assert_eq!(body["error"]["code"], "cross_origin");
    }
    // The dashboard's own origin writes as before.
    let resp = c
        .post(s.url("/api/v1/patients"))
        .header("origin", format!("http://{}", s.addr))
        .header("sec-fetch-site", "same-origin")
        .json(&create)
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::CREATED);
}
