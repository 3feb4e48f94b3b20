//! Clinical notes (issue 13, item 4): append-only, with author and time, on a patient and on a
//! session, listed in the patient's timeline; another therapist's patient or session is 404.

use reqwest::{Method, StatusCode};
use serde_json::json;

use crate::harness::*;

#[tokio::test]
async fn notes_are_appended_with_author_and_time_and_listed_in_the_patients_timeline() {
    let s = TestServer::spawn().await;
    let a = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &a, "P").await;
    let sid = session(&s, &a, p, "TIL").await;
    let post = |path: String, text: &'static str| {
        let (a, s) = (&a, &s);
        async move {
            call(
                a,
                Method::POST,
                &s.url(&path),
                Some(json!({ "text": text })),
            )
            .await
        }
    };
    let (status, first) = post(
        format!("/api/v1/patients/{p}/notes"),
        "  Shoulder pain after long sessions.  ",
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{first}");
    assert_eq!(
        first["text"], "Shoulder pain after long sessions.",
        "trimmed"
    );
    assert_eq!(first["session_id"], serde_json::Value::Null);
    assert_eq!(first["author"], "Test Therapist");
    assert!(
        first["created_at"]
            .as_str()
            .is_some_and(|t| t.ends_with('Z'))
    );
    let (status, second) = post(
        format!("/api/v1/sessions/{sid}/notes"),
        "Few perturbations in the first minute.",
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{second}");
    assert_eq!(second["session_id"], json!(sid));
    assert_eq!(second["patient_id"], json!(p));

    let (status, timeline) = call(
        &a,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/notes")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{timeline}");
    let ids: Vec<_> = timeline
        .as_array()
        .expect("array")
        .iter()
        .map(|n| n["id"].clone())
        .collect();
    assert_eq!(
        ids,
        [first["id"].clone(), second["id"].clone()],
        "oldest first, both kinds"
    );
    let (status, of_session) = call(
        &a,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/notes")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(of_session.as_array().map(Vec::len), Some(1));

    // Bad text: empty, invisible only, too long.
    for text in ["", "\u{200B}", &"x".repeat(4001)] {
        let (status, err) = call(
            &a,
            Method::POST,
            &s.url(&format!("/api/v1/patients/{p}/notes")),
            Some(json!({ "text": text })),
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
        assert_eq!(err["error"]["field"], "text");
    }
    // Append-only in the database itself.
    for sql in [
        "UPDATE clinical_notes SET text = 'edited'",
        "DELETE FROM clinical_notes",
    ] {
        let err = server::on_pool!(s.pool.write_pool(), |db| sqlx::query(sql)
            .execute(db)
            .await
            .map(|r| r.rows_affected()))
        .expect_err(sql);
        assert!(err.to_string().contains("append-only"), "{err}");
    }
    // Another therapist sees none of it and cannot add to it.
    let b = s.signed_in("b@clinic.test").await;
    let (status, _) = call(
        &b,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/notes")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, _) = call(
        &b,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/notes")),
        Some(json!({"text": "B was here"})),
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let n: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM clinical_notes"
    )
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(n, 2);
}
