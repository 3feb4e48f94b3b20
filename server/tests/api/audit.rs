//! The audit log records every access to patient data and refuses UPDATE and DELETE; the
//! database runs with the pragmas the server asserts.

use reqwest::header::AUTHORIZATION;
use reqwest::{Method, StatusCode};
use serde_json::json;
use sqlx::ConnectOptions;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};

use crate::harness::*;

#[tokio::test]
async fn patient_data_access_is_audited_granted_or_denied() {
    let s = TestServer::spawn().await;
    let a = s.signed_in("a@clinic.test").await;
    let b = s.signed_in("b@clinic.test").await;
    let a_id: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT id FROM therapists WHERE email = 'a@clinic.test'"
    )
    .fetch_one(db)
    .await)
    .expect("a");
    let b_id: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT id FROM therapists WHERE email = 'b@clinic.test'"
    )
    .fetch_one(db)
    .await)
    .expect("b");
    let p = patient(&s, &a, "P").await;
    let (status, body) = call(
        &a,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["id"], p);
    assert_eq!(body["name"], "P");
    assert_eq!(body["therapist_id"], a_id);
    let (status, _) = call(
        &b,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, _) = call(
        &a,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/prescriptions")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);

    let rows = server::db::audit::all(&s.pool).await.expect("audit rows");
    let about_p: Vec<_> = rows.iter().filter(|r| r.patient_id == Some(p)).collect();
    let find = |therapist: i64, action: &str, outcome: &str| {
        about_p
            .iter()
            .any(|r| r.therapist_id == therapist && r.action == action && r.outcome == outcome)
    };
    assert!(find(a_id, "patient.create", "granted"), "{rows:?}");
    assert!(find(a_id, "patient.read", "granted"), "{rows:?}");
    assert!(find(b_id, "patient.read", "denied"), "{rows:?}");
    assert!(find(a_id, "prescription.list", "granted"), "{rows:?}");
    assert!(
        about_p
            .iter()
            .any(|r| r.route == "GET /api/v1/patients/{id}")
    );
    assert!(rows.windows(2).all(|w| w[0].at_ms <= w[1].at_ms));
}

#[tokio::test]
async fn the_audit_log_refuses_update_and_delete() {
    let s = TestServer::spawn().await;
    let a = s.signed_in("a@clinic.test").await;
    patient(&s, &a, "P").await;
    let before = server::db::audit::all(&s.pool).await.expect("rows");
    assert!(!before.is_empty());
    let err = server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE audit_log SET outcome = 'denied'"
    )
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect_err("update refused");
    assert!(err.to_string().contains("append-only"), "{err}");
    let err = server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "DELETE FROM audit_log"
    )
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect_err("delete refused");
    assert!(err.to_string().contains("append-only"), "{err}");
    assert_eq!(server::db::audit::all(&s.pool).await.expect("rows"), before);
}

#[tokio::test]
async fn every_connection_has_wal_full_sync_and_foreign_keys() {
    let s = TestServer::spawn().await;
    // Foreign keys are enforced (on both backends).
    let err = server::on_pool!(s.pool.write_pool(), |db| sqlx::query("INSERT INTO patients (therapist_id, name, date_of_birth, created_ms) VALUES (999, 'x', '1950-01-01', 0)")
        .execute(db)
        .await.map(|r| r.rows_affected()))
        .expect_err("dangling therapist refused");
    assert!(
        err.to_string().to_lowercase().contains("foreign key"),
        "{err}"
    );

    // Several connections at once, so the check is not about one lucky connection.
    let mut conns = Vec::new();
    let server::db::Pool::Sqlite(pool) = s.pool.read() else {
        return; // Pragmas are SQLite's; PostgreSQL is always durable and enforces keys.
    };
    for _ in 0..3 {
        conns.push(pool.acquire().await.expect("conn"));
    }
    for conn in &mut conns {
        let p = server::db::read_pragmas(conn).await.expect("pragmas");
        assert_eq!(p.journal_mode, "wal");
        assert_eq!(p.synchronous, 2);
        assert_eq!(p.foreign_keys, 1);
        server::db::check_pragmas(&p).expect("accepted");
    }
    // A connection without them is refused by the check.
    let dir = tempfile::tempdir().expect("dir");
    let mut weak = SqliteConnectOptions::new()
        .filename(dir.path().join("weak.db"))
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Delete)
        .synchronous(SqliteSynchronous::Normal)
        .foreign_keys(false)
        .connect()
        .await
        .expect("weak connection");
    let p = server::db::read_pragmas(&mut weak).await.expect("pragmas");
    let err = server::db::check_pragmas(&p).expect_err("refused");
    assert!(err.to_string().contains("journal_mode"), "{err}");
}

#[tokio::test]
async fn health_and_metrics_report_requests_by_route_and_status() {
    let s = TestServer::spawn().await;
    let c = plain_client();
    let (status, body) = call(&c, Method::GET, &s.url("/healthz"), None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["status"], "ok");
    let a = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &a, "P").await;
    call(
        &a,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}")),
        None,
    )
    .await;
    let resp = c
        .get(s.url("/api/v1/patients"))
        .header(AUTHORIZATION, "Bearer nope")
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);
    let text = c
        .get(s.url("/metrics"))
        .send()
        .await
        .expect("sent")
        .text()
        .await
        .expect("text");
    assert!(text.contains(r#"tandem_http_requests_total{method="GET",route="/api/v1/patients/{id}",status="200"} 1"#), "{text}");
    assert!(
        text.contains(
            r#"tandem_http_requests_total{method="GET",route="/api/v1/patients",status="401"} 1"#
        ),
        "{text}"
    );
    assert!(
        text.contains(
            r#"tandem_http_requests_total{method="POST",route="/api/v1/patients",status="201"} 1"#
        ),
        "{text}"
    );
    assert!(
        text.contains("tandem_http_request_duration_seconds_bucket"),
        "{text}"
    );
    let _ = json!(null);
}

/// Issue 12, finding 6: denied session accesses (read, start, stop, e-stop, recording,
/// validation) left no audit row, and e-stop and its reset were never audited.
#[tokio::test]
async fn denied_session_accesses_and_every_safety_action_are_audited() {
    let s = TestServer::spawn().await;
    let a = s.signed_in("a@clinic.test").await;
    let b = s.signed_in("b@clinic.test").await;
    let id_of = |email: &'static str| {
        let pool = s.pool.clone();
        async move {
            server::on_pool!(pool.read(), |db| sqlx::query_scalar::<_, i64>(
                "SELECT id FROM therapists WHERE email = $1"
            )
            .bind(email)
            .fetch_one(db)
            .await)
            .expect("therapist")
        }
    };
    let (a_id, b_id) = (id_of("a@clinic.test").await, id_of("b@clinic.test").await);
    let p = patient(&s, &a, "P").await;
    let sid = session(&s, &a, p, "TIL").await;
    let probes: [(Method, String, Option<serde_json::Value>, &str); 7] = [
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}"),
            None,
            "session.read",
        ),
        (
            Method::POST,
            format!("/api/v1/sessions/{sid}/start"),
            None,
            "session.start",
        ),
        (
            Method::POST,
            format!("/api/v1/sessions/{sid}/stop"),
            Some(json!({"outcome": "completed"})),
            "session.stop",
        ),
        (
            Method::POST,
            format!("/api/v1/sessions/{sid}/estop"),
            Some(json!({"reason": "probe"})),
            "session.estop",
        ),
        (
            Method::POST,
            format!("/api/v1/sessions/{sid}/reset-estop"),
            None,
            "session.reset_estop",
        ),
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}/recording?format=csv"),
            None,
            "recording.export",
        ),
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}/validation"),
            None,
            "session.validation",
        ),
    ];
    for (method, path, body, _) in &probes {
        let (status, answer) = call(&b, method.clone(), &s.url(path), body.clone()).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{method} {path}: {answer}");
    }
    let rows = server::db::audit::all(&s.pool).await.expect("audit rows");
    let denied: Vec<_> = rows
        .iter()
        .filter(|r| r.therapist_id == b_id && r.outcome == "denied" && r.patient_id == Some(p))
        .collect();
    for (method, path, _, action) in &probes {
        assert!(
            denied.iter().any(|r| r.action == *action),
            "no denied audit row for {method} {path} ({action}): {denied:?}"
        );
    }
    // The owner's e-stop and its reset are audited as granted.
    for (path, body) in [
        (
            format!("/api/v1/sessions/{sid}/estop"),
            Some(json!({"reason": "patient distressed"})),
        ),
        (format!("/api/v1/sessions/{sid}/reset-estop"), None),
    ] {
        let (status, answer) = call(&a, Method::POST, &s.url(&path), body).await;
        assert_eq!(status, StatusCode::OK, "{path}: {answer}");
    }
    let rows = server::db::audit::all(&s.pool).await.expect("audit rows");
    for action in ["session.estop", "session.reset_estop"] {
        assert!(
            rows.iter().any(|r| r.therapist_id == a_id
                && r.action == action
                && r.outcome == "granted"
                && r.patient_id == Some(p)),
            "{action} not audited"
        );
    }
}
