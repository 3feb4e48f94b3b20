//! The REST calls the end-to-end tests share: filing and approving prescriptions, creating,
//! starting and stopping sessions, against either server (`Server` in-process or the handle of
//! a `server serve` child). The `_session` forms return the raw answer (for tests of refusals);
//! the short forms assert success. Database reads are in `store.rs`.
#![allow(dead_code)] // each test crate uses a different subset

use reqwest::{Client, Method, StatusCode};
use serde_json::{Value, json};

use super::{Server, Therapist, call};

/// File and approve a 1-DOF screwdriving prescription (`[M, B, K]` on Y) for `patient_id`.
pub async fn prescribe(client: &Client, s: &Server, patient_id: i64, [m, b, k]: [f64; 3]) -> i64 {
    let axes = json!([{"axis": "y", "m": m, "b": b, "k": k}]);
    prescribe_axes(client, s, patient_id, "screwdriving", axes).await
}

/// File and approve a prescription of `task` with the impedance `axes` (the API's JSON array of
/// `{axis, m, b, k}`) for `patient_id`, expecting 201 then 200; its id.
pub async fn prescribe_axes(
    client: &Client,
    s: &Server,
    patient_id: i64,
    task: &str,
    axes: Value,
) -> i64 {
    let (st, p) = call(
        client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{patient_id}/prescriptions")),
        Some(json!({"task": task, "axes": axes})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let id = p["id"].as_i64().expect("id");
    let (st, p) = call(
        client,
        Method::POST,
        &s.url(&format!("/api/v1/prescriptions/{id}/approve")),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{p}");
    id
}

/// `POST /sessions` for a screwdriving session, 10:00–11:00 on 2026-12-14; the raw answer.
pub async fn create_session(
    client: &Client,
    s: &Server,
    patient_id: i64,
    kind: &str,
    home: i64,
    master: Option<i64>,
) -> (StatusCode, Value) {
    create_task_session(client, s, patient_id, "screwdriving", kind, home, master).await
}

/// `POST /sessions` for a session of `task`, 10:00–11:00 on 2026-12-14; the raw answer.
pub async fn create_task_session(
    client: &Client,
    s: &Server,
    patient_id: i64,
    task: &str,
    kind: &str,
    home: i64,
    master: Option<i64>,
) -> (StatusCode, Value) {
    call(
        client,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(json!({
            "patient_id": patient_id, "task": task, "kind": kind,
            "scheduled_start": "2026-12-14T10:00:00Z",
            "scheduled_end": "2026-12-14T11:00:00Z",
            "home_agent_id": home, "master_agent_id": master
        })),
    )
    .await
}

/// A screwdriving session of `kind` for the therapist's patient on its home agent (and
/// `master` for TIL), expecting 201; its id.
pub async fn session(t: &Therapist, s: &Server, kind: &str, master: Option<i64>) -> i64 {
    let (st, body) = create_session(&t.client, s, t.patient_id, kind, t.home_id, master).await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    body["id"].as_i64().expect("id")
}

/// `POST /sessions/{id}/start`; the raw answer.
pub async fn start_session(client: &Client, s: &Server, id: i64) -> (StatusCode, Value) {
    call(
        client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{id}/start")),
        None,
    )
    .await
}

/// `POST /sessions/{id}/start`, expecting 200.
pub async fn start(t: &Therapist, s: &Server, id: i64) {
    let (st, body) = start_session(&t.client, s, id).await;
    assert_eq!(st, StatusCode::OK, "{body}");
}

/// `POST /sessions/{id}/stop` with outcome `completed`, expecting 200.
pub async fn stop_session(client: &Client, s: &Server, id: i64) {
    let (st, body) = call(
        client,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{id}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{body}");
}

/// `GET /sessions/{id}/recording?format=csv`, expecting 200; the CSV text.
pub async fn recording_csv(client: &Client, s: &Server, sid: i64) -> String {
    let resp = client
        .get(s.url(&format!("/api/v1/sessions/{sid}/recording?format=csv")))
        .send()
        .await
        .expect("export");
    assert_eq!(resp.status(), StatusCode::OK);
    resp.text().await.expect("csv")
}
