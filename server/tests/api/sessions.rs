//! The session state machine, one running TIL per therapist, TOOL replay of approved
//! prescriptions, prescription versions and the schedule.

use reqwest::{Method, StatusCode};
use serde_json::json;

use crate::harness::*;

#[tokio::test]
async fn state_machine_allows_only_scheduled_running_completed_or_aborted() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    let start = s.url(&format!("/api/v1/sessions/{sid}/start"));
    let stop = s.url(&format!("/api/v1/sessions/{sid}/stop"));

    let (status, body) = call(
        &c,
        Method::POST,
        &stop,
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "stop while scheduled: {body}");
    assert_eq!(body["error"]["code"], "conflict");

    let (status, body) = call(&c, Method::POST, &start, None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["state"], "running");
    assert!(body["started_at"].is_string());
    let (status, _) = call(&c, Method::POST, &start, None).await;
    assert_eq!(status, StatusCode::CONFLICT, "start while running");

    let (status, body) = call(&c, Method::POST, &stop, Some(json!({"outcome": "aborted"}))).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("reason"));
    let (status, body) = call(
        &c,
        Method::POST,
        &stop,
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["state"], "completed");
    assert!(body["ended_at"].is_string());

    let (status, _) = call(
        &c,
        Method::POST,
        &stop,
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "stop when completed");
    let (status, _) = call(&c, Method::POST, &start, None).await;
    assert_eq!(status, StatusCode::CONFLICT, "restart when completed");

    // Aborting records the reason.
    let sid2 = session(&s, &c, p, "TIL").await;
    call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid2}/start")),
        None,
    )
    .await;
    let (status, body) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid2}/stop")),
        Some(json!({"outcome": "aborted", "reason": "patient reported shoulder pain"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["state"], "aborted");
    assert_eq!(body["abort_reason"], "patient reported shoulder pain");

    // The schema refuses illegal transitions even outside the API.
    let err = server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE sessions SET state = 'running' WHERE id = $1"
    )
    .bind(sid)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect_err("completed -> running refused");
    assert!(
        err.to_string().contains("illegal session state transition"),
        "{err}"
    );
}

#[tokio::test]
async fn a_second_running_til_is_409_while_tool_sessions_keep_running() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p1 = patient(&s, &c, "P1").await;
    let p2 = patient(&s, &c, "P2").await;
    let p3 = patient(&s, &c, "P3").await;
    let til1 = session(&s, &c, p1, "TIL").await;
    let til2 = session(&s, &c, p2, "TIL").await;
    let tool2 = session(&s, &c, p2, "TOOL").await;
    let tool3 = session(&s, &c, p3, "TOOL").await;
    let start = |id: i64| s.url(&format!("/api/v1/sessions/{id}/start"));

    let (status, _) = call(&c, Method::POST, &start(til1), None).await;
    assert_eq!(status, StatusCode::OK);
    let (status, body) = call(&c, Method::POST, &start(til2), None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");

    // TOOL replays need an approved prescription.
    let (status, body) = call(&c, Method::POST, &start(tool2), None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    for p in [p2, p3] {
        let rx = prescription(&s, &c, p).await;
        let (status, body) = call(
            &c,
            Method::POST,
            &s.url(&format!("/api/v1/prescriptions/{rx}/approve")),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
    }
    let (status, body) = call(&c, Method::POST, &start(tool2), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert!(body["prescription_id"].is_i64());
    let (status, _) = call(&c, Method::POST, &start(tool3), None).await;
    assert_eq!(status, StatusCode::OK);

    // Still one TIL at a time, with both TOOL sessions running.
    let (status, _) = call(&c, Method::POST, &start(til2), None).await;
    assert_eq!(status, StatusCode::CONFLICT);
    let (status, _) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{til1}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(&c, Method::POST, &start(til2), None).await;
    assert_eq!(status, StatusCode::OK);

    // The schedule shows who is where.
    let (status, body) = call(
        &c,
        Method::GET,
        &s.url("/api/v1/schedule?from=2026-12-15T00:00:00Z&to=2026-12-16T00:00:00Z"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let entries = body.as_array().expect("array");
    assert_eq!(entries.len(), 4);
    let running: Vec<_> = entries.iter().filter(|e| e["state"] == "running").collect();
    assert_eq!(running.len(), 3);
    assert!(
        entries
            .iter()
            .any(|e| e["session_id"] == til2 && e["patient_name"] == "P2" && e["kind"] == "TIL")
    );
    // A window that holds none of them (running ones are always listed).
    let (_, body) = call(
        &c,
        Method::GET,
        &s.url("/api/v1/schedule?from=2027-01-01T00:00:00Z&to=2027-01-02T00:00:00Z"),
        None,
    )
    .await;
    assert!(
        body.as_array()
            .expect("array")
            .iter()
            .all(|e| e["state"] == "running")
    );
}

#[tokio::test]
async fn approving_a_new_version_supersedes_the_old_one() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let v1 = prescription(&s, &c, p).await;
    let v2 = prescription(&s, &c, p).await;
    let approve = |id: i64| s.url(&format!("/api/v1/prescriptions/{id}/approve"));
    let (status, body) = call(&c, Method::POST, &approve(v1), None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["status"], "approved");
    assert_eq!(body["version"], 1);
    let (status, _) = call(&c, Method::POST, &approve(v1), None).await;
    assert_eq!(status, StatusCode::CONFLICT);
    let (status, body) = call(&c, Method::POST, &approve(v2), None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["version"], 2);
    let (status, body) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/prescriptions")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let list = body.as_array().expect("array");
    assert_eq!(list.len(), 2);
    assert_eq!(list[0]["status"], "superseded");
    assert_eq!(list[0]["superseded_by"], v2);
    assert_eq!(list[1]["status"], "approved");
    assert!(list[1]["passive"].as_bool().expect("bool"));
    let zeta = list[1]["zeta_min"].as_f64().expect("zeta");
    assert!((zeta - 60.0 / (2.0 * (1.2f64 * 900.0).sqrt())).abs() < 1e-12);
    let (status, _) = call(&c, Method::POST, &approve(v1), None).await;
    assert_eq!(
        status,
        StatusCode::CONFLICT,
        "a superseded prescription cannot be approved"
    );
}

#[tokio::test]
async fn agents_get_a_token_once_and_home_agents_need_a_patient() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let url = s.url("/api/v1/agents");
    let (status, body) = call(
        &c,
        Method::POST,
        &url,
        Some(json!({"name": "home 1", "role": "home"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("patient_id"));
    let (status, body) = call(
        &c,
        Method::POST,
        &url,
        Some(json!({"name": "master", "role": "master", "patient_id": p})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("patient_id"));
    let (status, body) = call(
        &c,
        Method::POST,
        &url,
        Some(json!({"name": "home 1", "role": "home", "patient_id": p})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    let token = body["token"].as_str().expect("token").to_owned();
    assert!(token.starts_with("tdm_agt_"));
    let home = body["agent"]["id"].as_i64().expect("id");
    let (status, body) = call(&c, Method::GET, &url, None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(
        !body.to_string().contains(&token),
        "the token is never shown again"
    );
    let stored = server::db::agents::by_token_hash(&s.pool, &server::auth::secret::hash(&token))
        .await
        .expect("query")
        .expect("found by hash");
    assert_eq!(stored.id, home);

    // Sessions check the agents they name.
    let (status, body) = call(
        &c,
        Method::POST,
        &url,
        Some(json!({"name": "master", "role": "master"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED);
    let master = body["agent"]["id"].as_i64().expect("id");
    let mut til = session_body(p, "TIL");
    til["home_agent_id"] = json!(home);
    til["master_agent_id"] = json!(master);
    let (status, body) = call(
        &c,
        Method::POST,
        &s.url("/api/v1/sessions"),
        Some(til.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    assert_eq!(body["master_agent_id"], master);
    til["home_agent_id"] = json!(master);
    let (status, body) = call(&c, Method::POST, &s.url("/api/v1/sessions"), Some(til)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("home_agent_id"));
    let mut tool = session_body(p, "TOOL");
    tool["master_agent_id"] = json!(master);
    let (status, body) = call(&c, Method::POST, &s.url("/api/v1/sessions"), Some(tool)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(field(&body), Some("master_agent_id"));
}

#[tokio::test]
async fn concurrent_til_starts_admit_exactly_one() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let mut ids = Vec::new();
    for i in 0..6 {
        let p = patient(&s, &c, &format!("P{i}")).await;
        ids.push(session(&s, &c, p, "TIL").await);
    }
    let starts = ids.iter().map(|id| {
        let c = c.clone();
        let url = s.url(&format!("/api/v1/sessions/{id}/start"));
        async move { call(&c, Method::POST, &url, None).await.0 }
    });
    let statuses = futures_join_all(starts).await;
    let ok = statuses.iter().filter(|s| **s == StatusCode::OK).count();
    let conflict = statuses
        .iter()
        .filter(|s| **s == StatusCode::CONFLICT)
        .count();
    assert_eq!((ok, conflict), (1, ids.len() - 1), "{statuses:?}");
    let running: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE state = 'running'"
    )
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(running, 1);
}

/// Run the futures concurrently on the runtime and collect their outputs in order.
async fn futures_join_all<F>(futures: impl Iterator<Item = F>) -> Vec<F::Output>
where
    F: std::future::Future + Send + 'static,
    F::Output: Send + 'static,
{
    let handles: Vec<_> = futures.map(tokio::spawn).collect();
    let mut out = Vec::with_capacity(handles.len());
    for h in handles {
        out.push(h.await.expect("task"));
    }
    out
}

#[tokio::test]
async fn concurrent_prescriptions_get_distinct_versions() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let url = s.url(&format!("/api/v1/patients/{p}/prescriptions"));
    let posts = (0..8).map(|_| {
        let c = c.clone();
        let url = url.clone();
        async move { call(&c, Method::POST, &url, Some(prescription_body())).await }
    });
    let results = futures_join_all(posts).await;
    let mut versions: Vec<i64> = results
        .iter()
        .map(|(status, body)| {
            assert_eq!(*status, StatusCode::CREATED, "{body}");
            body["version"].as_i64().expect("version")
        })
        .collect();
    versions.sort_unstable();
    assert_eq!(versions, (1..=8).collect::<Vec<_>>());
}
