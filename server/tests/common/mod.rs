//! The harness shared by the server's end-to-end tests of the agent link: the real server on
//! 127.0.0.1 (`server::run` on its own tokio runtime and thread, so a test can kill it and start
//! another on the same database and port), a signed-in therapist with a patient and a
//! registered home agent, and a JSON request helper. Its parts, all but `procs` re-exported
//! here: `checkers` (the field's readers of our exports), `rest` (prescriptions and sessions over the REST API), `store` (the recording as
//! stored), `live` (a dashboard on the live view), `link` (in-process agent links) and `procs`
//! (`server serve` and `agent run` child processes).
#![allow(dead_code)] // each test crate uses a different subset

pub mod checkers;
mod link;
mod live;
pub mod procs;
mod rest;
mod store;

#[allow(unused_imports)] // as `dead_code` above: not every test crate uses every part
pub use link::*;
#[allow(unused_imports)]
pub use live::*;
#[allow(unused_imports)]
pub use rest::*;
#[allow(unused_imports)]
pub use store::*;

use std::net::SocketAddr;
use std::time::Duration;

use reqwest::{Client, Method, StatusCode};
use serde_json::{Value, json};
use server::agents::LinkSettings;
use server::auth::password::HashParams;
use server::live::LiveSettings;
use server::{AppState, Settings};

pub const PASSWORD: &str = "correct horse battery";
pub const WAIT: Duration = Duration::from_secs(20);

pub fn settings() -> Settings {
    Settings {
        password_hashing: HashParams::insecure_fast_for_tests(),
        cookie_secure: false,
        scheduler_interval: Duration::from_millis(100),
        ..Settings::production()
    }
}

pub fn link_settings() -> LinkSettings {
    LinkSettings {
        heartbeat_interval: Duration::from_millis(200),
        missed_heartbeats: 3,
        ..LinkSettings::default()
    }
}

/// A server on its own runtime; [`Server::kill`] drops that runtime (every task, connection
/// and uncommitted transaction with it), as a crash would.
pub struct Server {
    pub addr: SocketAddr,
    pub kill: Option<std::sync::mpsc::Sender<()>>,
    pub thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    pub fn start(db_url: &str, addr: Option<SocketAddr>, live: LiveSettings) -> Self {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (kill_tx, kill_rx) = std::sync::mpsc::channel::<()>();
        let url = db_url.to_owned();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .expect("server runtime");
            rt.block_on(async {
                let pool = server::db::connect(&url).await.expect("database opens");
                let bind = addr.unwrap_or_else(|| "127.0.0.1:0".parse().expect("addr"));
                let mut listener = None;
                for _ in 0..100 {
                    match tokio::net::TcpListener::bind(bind).await {
                        Ok(l) => {
                            listener = Some(l);
                            break;
                        }
                        Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
                    }
                }
                let listener = listener.expect("bind");
                ready_tx
                    .send(listener.local_addr().expect("addr"))
                    .expect("ready");
                let state = AppState::with_link(pool, settings(), link_settings(), live);
                tokio::spawn(async move {
                    let _ = server::run(listener, state, std::future::pending()).await;
                });
            });
            let _ = kill_rx.recv();
            rt.shutdown_background();
        });
        let addr = ready_rx.recv().expect("server started");
        Self {
            addr,
            kill: Some(kill_tx),
            thread: Some(thread),
        }
    }

    pub fn kill(mut self) {
        self.stop();
    }

    pub fn stop(&mut self) {
        if let Some(k) = self.kill.take() {
            let _ = k.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    pub fn ws_url(&self) -> String {
        format!("ws://{}/api/v1/agents/ws", self.addr)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

pub struct Clinic {
    pub _dir: tempfile::TempDir,
    pub db_url: String,
    /// The test's own pool on the same file (for assertions).
    pub pool: server::db::Db,
    pub spool_dir: std::path::PathBuf,
}

pub async fn clinic() -> Clinic {
    let dir = tempfile::tempdir().expect("temp dir");
    let db_url = server::db::test_database_url(dir.path()).await;
    let pool = server::db::connect(&db_url).await.expect("db");
    let spool_dir = dir.path().join("spool");
    Clinic {
        _dir: dir,
        db_url,
        pool,
        spool_dir,
    }
}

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
    let resp = req.send().await.expect("request");
    let status = resp.status();
    let text = resp.text().await.expect("body");
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// A signed-in therapist with one patient and its home agent.
pub struct Therapist {
    pub client: Client,
    pub cookie: String,
    pub patient_id: i64,
    pub home_id: i64,
    pub home_token: String,
}

pub async fn therapist(c: &Clinic, s: &Server, email: &str) -> Therapist {
    server::auth::create_therapist(
        &c.pool,
        email,
        "T",
        PASSWORD.to_owned(),
        HashParams::insecure_fast_for_tests(),
    )
    .await
    .expect("therapist");
    let client = Client::builder()
        .cookie_store(true)
        .build()
        .expect("client");
    let resp = client
        .post(s.url("/api/v1/auth/login"))
        .json(&json!({"email": email, "password": PASSWORD}))
        .send()
        .await
        .expect("login");
    assert_eq!(resp.status(), StatusCode::OK);
    let cookie = resp
        .headers()
        .get("set-cookie")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .expect("cookie")
        .to_owned();
    let (st, p) = call(
        &client,
        Method::POST,
        &s.url("/api/v1/patients"),
        Some(json!({"name":"P","date_of_birth":"1950-01-01","notes":""})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    let patient_id = p["id"].as_i64().expect("id");
    let (home_id, home_token) = register(&client, s, "home", Some(patient_id)).await;
    Therapist {
        client,
        cookie,
        patient_id,
        home_id,
        home_token,
    }
}

pub async fn register(
    client: &Client,
    s: &Server,
    role: &str,
    patient: Option<i64>,
) -> (i64, String) {
    let (st, a) = call(
        client,
        Method::POST,
        &s.url("/api/v1/agents"),
        Some(json!({"name": role, "role": role, "patient_id": patient})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{a}");
    (
        a["agent"]["id"].as_i64().expect("id"),
        a["token"].as_str().expect("token").to_owned(),
    )
}

impl Server {
    /// A handle on a server this harness did not start in-process (a `server serve` child, see
    /// [`procs::ServerProc`]): its URLs only; dropping it stops nothing.
    pub fn at(addr: SocketAddr) -> Self {
        Self {
            addr,
            kill: None,
            thread: None,
        }
    }
}
