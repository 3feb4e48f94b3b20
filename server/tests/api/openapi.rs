//! The OpenAPI document describes every route the server answers.

use reqwest::{Method, StatusCode};

use crate::harness::*;

#[tokio::test]
async fn openapi_lists_every_route_with_its_methods() {
    let s = TestServer::spawn().await;
    let (status, doc) = call(
        &plain_client(),
        Method::GET,
        &s.url("/api/v1/openapi.json"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert!(doc["openapi"].as_str().expect("version").starts_with("3."));
    let expected = [
        ("post", "/api/v1/auth/login"),
        ("post", "/api/v1/auth/logout"),
        ("post", "/api/v1/auth/tokens"),
        ("get", "/api/v1/auth/tokens"),
        ("delete", "/api/v1/auth/tokens/{id}"),
        ("get", "/api/v1/patients"),
        ("post", "/api/v1/patients"),
        ("get", "/api/v1/patients/{id}"),
        ("get", "/api/v1/patients/{id}/notes"),
        ("post", "/api/v1/patients/{id}/notes"),
        ("get", "/api/v1/sessions/{id}/notes"),
        ("post", "/api/v1/sessions/{id}/notes"),
        ("get", "/api/v1/agents"),
        ("post", "/api/v1/agents"),
        ("get", "/api/v1/tasks"),
        ("get", "/api/v1/sessions"),
        ("post", "/api/v1/sessions"),
        ("get", "/api/v1/sessions/{id}"),
        ("patch", "/api/v1/sessions/{id}"),
        ("get", "/api/v1/patients/{id}/plan"),
        ("get", "/api/v1/patients/{id}/progress"),
        ("get", "/api/v1/patients/{id}/fhir"),
        ("put", "/api/v1/patients/{id}/plan"),
        ("post", "/api/v1/sessions/{id}/cancel"),
        ("get", "/api/v1/sessions/{id}/events"),
        ("post", "/api/v1/sessions/{id}/start"),
        ("post", "/api/v1/sessions/{id}/stop"),
        ("post", "/api/v1/sessions/{id}/estop"),
        ("post", "/api/v1/sessions/{id}/reset-estop"),
        ("get", "/api/v1/sessions/{id}/identification"),
        ("get", "/api/v1/sessions/{id}/identification/live"),
        ("post", "/api/v1/sessions/{id}/identify"),
        ("get", "/api/v1/sessions/{id}/recording"),
        ("get", "/api/v1/sessions/{id}/validation"),
        ("get", "/api/v1/safety-events"),
        ("post", "/api/v1/safety-events/{id}/ack"),
        ("post", "/api/v1/analysis/identify"),
        ("post", "/api/v1/analysis/desired-impedance"),
        ("post", "/api/v1/analysis/stability"),
        ("get", "/api/v1/patients/{id}/prescriptions"),
        ("post", "/api/v1/patients/{id}/prescriptions"),
        ("post", "/api/v1/prescriptions/{id}/approve"),
        ("post", "/api/v1/prescriptions/{id}/preview"),
        ("get", "/api/v1/schedule"),
        ("get", "/healthz"),
        ("get", "/metrics"),
    ];
    for (method, path) in expected {
        let op = &doc["paths"][path][method];
        assert!(op.is_object(), "{method} {path} missing");
        assert!(
            op["responses"].is_object(),
            "{method} {path} has no responses"
        );
    }
    let n_ops: usize = doc["paths"]
        .as_object()
        .expect("paths")
        .values()
        .map(|item| {
            item.as_object().map_or(0, |o| {
                o.keys()
                    .filter(|k| ["get", "post", "put", "patch", "delete"].contains(&k.as_str()))
                    .count()
            })
        })
        .sum();
    assert_eq!(n_ops, expected.len(), "no undocumented extras");
    // Every documented path is actually served (none answers the JSON 404 of unknown routes).
    for (method, path) in expected {
        let concrete = path.replace("{id}", "1");
        let m = Method::from_bytes(method.to_uppercase().as_bytes()).expect("method");
        let (status, body) = call(&plain_client(), m, &s.url(&concrete), None).await;
        assert!(
            !(status == StatusCode::NOT_FOUND && body["error"]["message"] == "route not found"),
            "{method} {path} is not routed"
        );
    }
    assert!(doc["components"]["securitySchemes"]["cookie"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
    assert!(doc["components"]["schemas"]["ErrorBody"].is_object());
}
