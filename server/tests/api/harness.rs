//! Test harness: a real server per test, clients, and request helpers.

use std::net::SocketAddr;

use reqwest::{Client, Method, StatusCode};
use serde_json::{Value, json};
use server::auth::password::HashParams;
use server::{AppState, Settings};
use tokio::sync::oneshot;

pub const PASSWORD: &str = "correct horse battery";

pub struct TestServer {
    pub addr: SocketAddr,
    pub pool: server::db::Db,
    pub settings: Settings,
    _dir: tempfile::TempDir,
    _stop: oneshot::Sender<()>,
}

/// Test settings: production limits, but cheap password hashes (clearly not for real use)
/// and a non-`Secure` cookie so plain-HTTP loopback clients send it back.
pub fn test_settings() -> Settings {
    Settings {
        password_hashing: HashParams::insecure_fast_for_tests(),
        cookie_secure: false,
        ..Settings::production()
    }
}

impl TestServer {
    pub async fn spawn() -> Self {
        Self::spawn_with(test_settings()).await
    }

    pub async fn spawn_with(settings: Settings) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let url = server::db::test_database_url(dir.path()).await;
        let pool = server::db::connect(&url)
            .await
            .expect("database opens and migrates");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("local addr");
        let (stop, stopped) = oneshot::channel::<()>();
        let state = AppState::new(pool.clone(), settings.clone());
        tokio::spawn(async move {
            server::run(listener, state, async {
                let _ = stopped.await;
            })
            .await
            .expect("server runs");
        });
        Self {
            addr,
            pool,
            settings,
            _dir: dir,
            _stop: stop,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    pub async fn therapist(&self, email: &str) -> i64 {
        server::auth::create_therapist(
            &self.pool,
            email,
            "Test Therapist",
            PASSWORD.to_owned(),
            self.settings.password_hashing,
        )
        .await
        .expect("therapist created")
    }

    /// A therapist signed in through a cookie-keeping client.
    pub async fn signed_in(&self, email: &str) -> Client {
        self.therapist(email).await;
        let client = cookie_client();
        let (status, body) = call(
            &client,
            Method::POST,
            &self.url("/api/v1/auth/login"),
            Some(json!({"email": email, "password": PASSWORD})),
        )
        .await;
        assert_eq!(status, StatusCode::OK, "login: {body}");
        client
    }
}

pub fn cookie_client() -> Client {
    Client::builder()
        .cookie_store(true)
        .build()
        .expect("client")
}

pub fn plain_client() -> Client {
    Client::builder().build().expect("client")
}

/// Send `body` as JSON (if any) and return the status and the JSON answer (Null if none).
pub async fn call(
    client: &Client,
    method: Method,
    url: &str,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let mut req = client.request(method, url);
    if let Some(b) = body {
        req = req.json(&b);
    }
    let resp = req.send().await.expect("request sent");
    let status = resp.status();
    let text = resp.text().await.expect("body read");
    let value = if text.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or(Value::String(text))
    };
    (status, value)
}

/// The `error.field` of an error answer.
pub fn field(body: &Value) -> Option<&str> {
    body["error"]["field"].as_str()
}

/// A patient of the client's therapist; returns its id.
pub async fn patient(s: &TestServer, c: &Client, name: &str) -> i64 {
    let (status, body) = call(
        c,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name": name, "date_of_birth": "1950-03-04", "notes": "left arm"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    body["id"].as_i64().expect("id")
}

pub fn session_body(patient_id: i64, kind: &str) -> Value {
    json!({
        "patient_id": patient_id,
        "task": "screwdriving",
        "kind": kind,
        "scheduled_start": "2026-12-15T09:00:00Z",
        "scheduled_end": "2026-12-15T10:00:00Z",
    })
}

/// A scheduled session of `kind` for the patient, with a new home agent of the patient (and a
/// new master agent for TIL), so that it can start.
pub async fn session(s: &TestServer, c: &Client, patient_id: i64, kind: &str) -> i64 {
    let mut body = session_body(patient_id, kind);
    body["home_agent_id"] = json!(agent(s, c, "home", Some(patient_id)).await);
    if kind == "TIL" {
        body["master_agent_id"] = json!(agent(s, c, "master", None).await);
    }
    let (status, body) = call(c, Method::POST, &s.url("/api/v1/sessions"), Some(body)).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    assert_eq!(body["state"], "scheduled");
    body["id"].as_i64().expect("id")
}

pub fn prescription_body() -> Value {
    // ζ = 60 / (2 √(1.2 · 900)) ≈ 0.913
    json!({"task": "screwdriving", "axes": [{"axis": "y", "m": 1.2, "b": 60.0, "k": 900.0}]})
}

pub async fn prescription(s: &TestServer, c: &Client, patient_id: i64) -> i64 {
    let (status, body) = call(
        c,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{patient_id}/prescriptions")),
        Some(prescription_body()),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    body["id"].as_i64().expect("id")
}

/// Register an agent of `role` (for `patient` when home); its id.
pub async fn agent(s: &TestServer, c: &Client, role: &str, patient: Option<i64>) -> i64 {
    let (status, body) = call(
        c,
        Method::POST,
        &s.url("/api/v1/agents"),
        Some(json!({"name": role, "role": role, "patient_id": patient})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    body["agent"]["id"].as_i64().expect("agent id")
}
