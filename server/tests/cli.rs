//! The `server` binary: `admin create-therapist` reads the password from stdin and hashes it
//! at production strength; `serve` creates and migrates the database, answers, and stops
//! cleanly on SIGTERM.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

#[tokio::test]
async fn admin_creates_a_therapist_who_can_sign_in_to_the_served_api() {
    let dir = tempfile::tempdir().expect("dir");
    let url = format!("sqlite://{}/nested/data/clinic.db", dir.path().display());
    let exe = env!("CARGO_BIN_EXE_server");

    let mut admin = Command::new(exe)
        .args([
            "admin",
            "create-therapist",
            "--email",
            "t@clinic.test",
            "--name",
            "T",
            "--database",
            &url,
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("admin runs");
    admin
        .stdin
        .take()
        .expect("stdin")
        .write_all(b"a long enough password\n")
        .expect("password written");
    let out = admin.wait_with_output().expect("admin exits");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("created therapist"));

    // A too-short password is refused.
    let mut short = Command::new(exe)
        .args([
            "admin",
            "create-therapist",
            "--email",
            "u@clinic.test",
            "--name",
            "U",
            "--database",
            &url,
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("admin runs");
    short
        .stdin
        .take()
        .expect("stdin")
        .write_all(b"short\n")
        .expect("written");
    assert!(!short.wait_with_output().expect("exits").status.success());

    let mut serve = Command::new(exe)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--database",
            &url,
            "--cookie-secure",
            "false",
        ])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("serve runs");
    let mut stderr = BufReader::new(serve.stderr.take().expect("stderr"));
    let mut addr = None;
    for _ in 0..50 {
        let mut line = String::new();
        if stderr.read_line(&mut line).expect("log line") == 0 {
            break;
        }
        if let Some(rest) = line.split("addr=").nth(1) {
            addr = rest.split_whitespace().next().map(str::to_owned);
            break;
        }
    }
    let addr = addr.expect("server logs its address");
    let client = reqwest::Client::new();
    let resp = client
        .post(format!("http://{addr}/api/v1/auth/login"))
        .json(&serde_json::json!({"email": "t@clinic.test", "password": "a long enough password"}))
        .send()
        .await
        .expect("login sent");
    assert_eq!(resp.status(), reqwest::StatusCode::OK);
    let health = client
        .get(format!("http://{addr}/healthz"))
        .send()
        .await
        .expect("sent");
    assert_eq!(health.status(), reqwest::StatusCode::OK);

    let pid = serve.id().to_string();
    let killed = Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill runs");
    assert!(killed.success());
    let status = serve.wait().expect("server exits");
    assert!(status.success(), "graceful shutdown exits 0: {status:?}");
}
