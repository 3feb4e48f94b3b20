//! Table-driven over every authenticated route: missing or wrong credentials give 401, and
//! another therapist's patient (or anything of theirs) gives 404 without changing it.

use std::collections::BTreeSet;

use reqwest::header::{AUTHORIZATION, COOKIE};
use reqwest::{Client, Method, StatusCode};
use serde_json::{Value, json};

use crate::harness::*;

/// What therapist B sees on therapist A's resources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Foreign {
    /// The route names one of A's resources: 404.
    NotFound,
    /// The route is about B's own data (lists, new resources of B): success, nothing of A's.
    OwnData,
}

struct Route {
    method: Method,
    template: &'static str,
    path: String,
    body: Option<Value>,
    foreign: Foreign,
}

fn example(name: &str) -> String {
    let path = format!("{}/../examples/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn example_json(name: &str) -> Value {
    serde_json::from_str(&example(name)).expect("example is JSON")
}

struct World {
    a_patient: i64,
    a_session: i64,
    a_prescription: i64,
    /// A safety event of A's patient (reported by A's master agent in A's session).
    a_safety_event: i64,
    /// One of A's personal API tokens.
    a_token: i64,
}

fn routes(w: &World) -> Vec<Route> {
    let p = w.a_patient;
    let sid = w.a_session;
    let rx = w.a_prescription;
    let ev = w.a_safety_event;
    let tok = w.a_token;
    let r = |method: Method,
             template: &'static str,
             path: String,
             body: Option<Value>,
             foreign: Foreign| Route {
        method,
        template,
        path,
        body,
        foreign,
    };
    use Foreign::*;
    vec![
        r(
            Method::POST,
            "/api/v1/auth/logout",
            "/api/v1/auth/logout".into(),
            None,
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/auth/tokens",
            "/api/v1/auth/tokens".into(),
            Some(json!({"name": "t"})),
            OwnData,
        ),
        r(
            Method::GET,
            "/api/v1/auth/tokens",
            "/api/v1/auth/tokens".into(),
            None,
            OwnData,
        ),
        r(
            Method::DELETE,
            "/api/v1/auth/tokens/{id}",
            format!("/api/v1/auth/tokens/{tok}"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/patients",
            "/api/v1/patients".into(),
            None,
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/patients",
            "/api/v1/patients".into(),
            Some(json!({"name": "P", "date_of_birth": "1960-01-01", "notes": ""})),
            OwnData,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}",
            format!("/api/v1/patients/{p}"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}/notes",
            format!("/api/v1/patients/{p}/notes"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/patients/{id}/notes",
            format!("/api/v1/patients/{p}/notes"),
            Some(json!({"text": "B was here"})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/notes",
            format!("/api/v1/sessions/{sid}/notes"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/notes",
            format!("/api/v1/sessions/{sid}/notes"),
            Some(json!({"text": "B was here"})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/agents",
            "/api/v1/agents".into(),
            None,
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/agents",
            "/api/v1/agents".into(),
            Some(json!({"name": "home", "role": "home", "patient_id": p})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/tasks",
            "/api/v1/tasks".into(),
            None,
            OwnData,
        ),
        r(
            Method::GET,
            "/api/v1/sessions",
            "/api/v1/sessions".into(),
            None,
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/sessions",
            "/api/v1/sessions".into(),
            Some(session_body(p, "TIL")),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}",
            format!("/api/v1/sessions/{sid}"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/start",
            format!("/api/v1/sessions/{sid}/start"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/stop",
            format!("/api/v1/sessions/{sid}/stop"),
            Some(json!({"outcome": "completed"})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}/fhir",
            format!("/api/v1/patients/{p}/fhir"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}/progress",
            format!("/api/v1/patients/{p}/progress"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}/plan",
            format!("/api/v1/patients/{p}/plan"),
            None,
            NotFound,
        ),
        r(
            Method::PUT,
            "/api/v1/patients/{id}/plan",
            format!("/api/v1/patients/{p}/plan"),
            Some(
                json!({"task": "screwdriving", "minutes_per_session": 20, "slots": [{"weekday": 1, "time": "09:00"}], "valid_from": "2027-01-04", "valid_until": "2027-01-10"}),
            ),
            NotFound,
        ),
        r(
            Method::PATCH,
            "/api/v1/sessions/{id}",
            format!("/api/v1/sessions/{sid}"),
            Some(
                json!({"scheduled_start": "2026-12-21T09:00:00Z", "scheduled_end": "2026-12-21T09:30:00Z"}),
            ),
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/cancel",
            format!("/api/v1/sessions/{sid}/cancel"),
            Some(json!({"reason": "test"})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/events",
            format!("/api/v1/sessions/{sid}/events"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/estop",
            format!("/api/v1/sessions/{sid}/estop"),
            Some(json!({"reason": "test"})),
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/reset-estop",
            format!("/api/v1/sessions/{sid}/reset-estop"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/identification",
            format!("/api/v1/sessions/{sid}/identification"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/identification/live",
            format!("/api/v1/sessions/{sid}/identification/live"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/sessions/{id}/identify",
            format!("/api/v1/sessions/{sid}/identify"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/recording",
            format!("/api/v1/sessions/{sid}/recording?format=csv"),
            None,
            NotFound,
        ),
        // The analysis routes hold no patient data: B computes on its own input.
        r(
            Method::POST,
            "/api/v1/analysis/identify",
            "/api/v1/analysis/identify".into(),
            Some(Value::String(example("session_1dof.csv"))),
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/analysis/desired-impedance",
            "/api/v1/analysis/desired-impedance".into(),
            Some(example_json("desired_impedance_1dof.json")),
            OwnData,
        ),
        r(
            Method::POST,
            "/api/v1/analysis/stability",
            "/api/v1/analysis/stability".into(),
            Some(example_json("stability/bilateral_set1.json")),
            OwnData,
        ),
        r(
            Method::GET,
            "/api/v1/patients/{id}/prescriptions",
            format!("/api/v1/patients/{p}/prescriptions"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/patients/{id}/prescriptions",
            format!("/api/v1/patients/{p}/prescriptions"),
            Some(prescription_body()),
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/prescriptions/{id}/approve",
            format!("/api/v1/prescriptions/{rx}/approve"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/prescriptions/{id}/preview",
            format!("/api/v1/prescriptions/{rx}/preview"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/validation",
            format!("/api/v1/sessions/{sid}/validation?max_points=100"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/safety-events",
            "/api/v1/safety-events".into(),
            None,
            OwnData,
        ),
        r(
            Method::GET,
            "/api/v1/safety-events",
            format!("/api/v1/safety-events?session_id={sid}"),
            None,
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/safety-events",
            format!("/api/v1/safety-events?patient_id={p}&unacknowledged=true"),
            None,
            NotFound,
        ),
        r(
            Method::POST,
            "/api/v1/safety-events/{id}/ack",
            format!("/api/v1/safety-events/{ev}/ack"),
            Some(json!({"note": "seen"})),
            NotFound,
        ),
        r(
            Method::GET,
            "/api/v1/schedule",
            "/api/v1/schedule?from=2026-12-15T00:00:00Z&to=2026-12-16T00:00:00Z".into(),
            None,
            OwnData,
        ),
    ]
}

/// Routes that need no credentials.
const PUBLIC: &[(&str, &str)] = &[
    ("POST", "/api/v1/auth/login"),
    ("GET", "/healthz"),
    ("GET", "/metrics"),
];

async fn send(
    client: &Client,
    s: &TestServer,
    route: &Route,
    header: Option<(reqwest::header::HeaderName, String)>,
) -> (StatusCode, Value) {
    let mut req = client.request(route.method.clone(), s.url(&route.path));
    if let Some((name, value)) = header {
        req = req.header(name, value);
    }
    match &route.body {
        // A text body is a session CSV.
        Some(Value::String(text)) => {
            req = req.header("content-type", "text/csv").body(text.clone());
        }
        Some(b) => req = req.json(b),
        None => {}
    }
    let resp = req.send().await.expect("sent");
    let status = resp.status();
    let body = resp.json().await.unwrap_or(Value::Null);
    (status, body)
}

async fn world(s: &TestServer) -> (World, String) {
    let a = s.signed_in("a@clinic.test").await;
    let a_patient = patient(s, &a, "Alice's patient").await;
    let a_session = session(s, &a, a_patient, "TIL").await;
    let a_prescription = prescription(s, &a, a_patient).await;
    // A's master agent (no patient of its own) reports a trip in A's session.
    let (status, body) = call(
        &a,
        Method::POST,
        &s.url("/api/v1/agents"),
        Some(json!({"name": "a master", "role": "master"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    let a_master = body["agent"]["id"].as_i64().expect("agent id");
    let a_safety_event = server::db::link::insert_safety_event(
        &s.pool,
        a_master,
        Some(a_session),
        "force_limit",
        1.5,
        "value 41 limit 40",
        1,
    )
    .await
    .expect("safety event");
    let (status, body) = call(
        &a,
        Method::POST,
        &s.url("/api/v1/auth/tokens"),
        Some(json!({"name": "a script"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    let a_token = body["id"].as_i64().expect("token id");
    s.therapist("b@clinic.test").await;
    let b = cookie_client();
    let (status, _) = call(
        &b,
        Method::POST,
        &s.url("/api/v1/auth/login"),
        Some(json!({"email": "b@clinic.test", "password": PASSWORD})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, body) = call(
        &b,
        Method::POST,
        &s.url("/api/v1/auth/tokens"),
        Some(json!({"name": "b script"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED);
    let b_token = body["token"].as_str().expect("token").to_owned();
    (
        World {
            a_patient,
            a_session,
            a_prescription,
            a_safety_event,
            a_token,
        },
        b_token,
    )
}

#[tokio::test]
async fn the_table_covers_every_authenticated_route_in_the_openapi_document() {
    let s = TestServer::spawn().await;
    let (status, doc) = call(
        &plain_client(),
        Method::GET,
        &s.url("/api/v1/openapi.json"),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for method in ["get", "post", "put", "patch", "delete"] {
            if item.get(method).is_some() {
                documented.insert((method.to_uppercase(), path.clone()));
            }
        }
    }
    let w = World {
        a_patient: 1,
        a_session: 1,
        a_prescription: 1,
        a_safety_event: 1,
        a_token: 1,
    };
    let mut tabled: BTreeSet<(String, String)> = routes(&w)
        .iter()
        .map(|r| (r.method.to_string(), r.template.to_owned()))
        .collect();
    tabled.extend(
        PUBLIC
            .iter()
            .map(|(m, p)| ((*m).to_owned(), (*p).to_owned())),
    );
    assert_eq!(documented, tabled);
}

#[tokio::test]
async fn every_route_rejects_missing_or_wrong_credentials_with_401() {
    let s = TestServer::spawn().await;
    let (w, _) = world(&s).await;
    let wrong: Vec<Option<(reqwest::header::HeaderName, String)>> = vec![
        None,
        Some((AUTHORIZATION, "Bearer tdm_pat_not-a-real-token".into())),
        Some((AUTHORIZATION, "Basic YTpi".into())),
        Some((AUTHORIZATION, "Bearer ".into())),
        Some((COOKIE, "tandem_session=forged-session-id".into())),
    ];
    let client = plain_client();
    for route in routes(&w) {
        for header in &wrong {
            let (status, body) = send(&client, &s, &route, header.clone()).await;
            assert_eq!(
                status,
                StatusCode::UNAUTHORIZED,
                "{} {} with {header:?}: {body}",
                route.method,
                route.path
            );
            assert_eq!(
                body["error"]["code"], "unauthenticated",
                "{} {}",
                route.method, route.path
            );
        }
    }
}

#[tokio::test]
async fn another_therapists_data_is_404_and_left_untouched() {
    let s = TestServer::spawn().await;
    let (w, b_token) = world(&s).await;
    let client = plain_client();
    let bearer = Some((AUTHORIZATION, format!("Bearer {b_token}")));
    for route in routes(&w) {
        let (status, body) = send(&client, &s, &route, bearer.clone()).await;
        match route.foreign {
            Foreign::NotFound => {
                assert_eq!(
                    status,
                    StatusCode::NOT_FOUND,
                    "{} {}: {body}",
                    route.method,
                    route.path
                );
                assert_eq!(body["error"]["code"], "not_found");
            }
            Foreign::OwnData => {
                assert!(
                    status.is_success(),
                    "{} {}: {status} {body}",
                    route.method,
                    route.path
                );
                if let Some(items) = body.as_array() {
                    for item in items {
                        assert_ne!(
                            item["patient_id"].as_i64(),
                            Some(w.a_patient),
                            "{} leaks {item}",
                            route.path
                        );
                        assert_ne!(
                            item["id"]
                                .as_i64()
                                .filter(|_| route.template == "/api/v1/patients"),
                            Some(w.a_patient)
                        );
                    }
                }
            }
        }
    }
    // A's resources are as they were.
    let state: String = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT state FROM sessions WHERE id = $1"
    )
    .bind(w.a_session)
    .fetch_one(db)
    .await)
    .expect("session");
    assert_eq!(state, "scheduled");
    let status: String = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT status FROM prescriptions WHERE id = $1"
    )
    .bind(w.a_prescription)
    .fetch_one(db)
    .await)
    .expect("prescription");
    assert_eq!(status, "proposed");
    let n: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM safety_event_acks"
    )
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(n, 0, "A's safety event is not acknowledged by B");
    let n: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM prescriptions WHERE patient_id = $1"
    )
    .bind(w.a_patient)
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(n, 1);
    let n: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM agents WHERE patient_id = $1"
    )
    .bind(w.a_patient)
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(n, 1, "only the home agent A registered for A's session");
    let n: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE patient_id = $1"
    )
    .bind(w.a_patient)
    .fetch_one(db)
    .await)
    .expect("count");
    assert_eq!(n, 1);
}
