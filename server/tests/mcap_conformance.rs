//! MCAP exports checked by the field's own reader: a TOOL recording uploaded through the real
//! agent link client is exported by the real server and read back by the Python `mcap` package
//! (`scripts/mcap_check.py`: CRCs validated, every message against its channel's JSON Schema,
//! counts per topic against the stored samples, the `tandem.session` metadata); a truncated
//! copy is reported as such. The reader's venv comes from `scripts/checkers-venv.sh` (pinned in
//! `scripts/checkers-requirements.txt`, installed from PyPI on first use).

use std::path::Path;

use serde_json::{Value, json};

mod common;
use common::checkers::{checkers_python, run_check};
use common::*;

const N: u64 = 2500;

fn check(python: &str, file: &Path, expected: &Value) -> Value {
    let expected = expected.to_string();
    run_check(
        python,
        "mcap_check.py",
        &[file.as_os_str(), expected.as_ref()],
    )
}

#[tokio::test]
async fn the_python_mcap_reader_reads_every_message_and_reports_a_truncated_file() {
    let python = checkers_python();
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "mcap@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    let home = home_uploader(&c, &s, &t.home_token);
    home.upload(&c.pool, sid, N, |i| {
        let t_s = i as f64 * 1e-3;
        [
            t_s,
            (t_s * 3.0).sin() * 1e-3,
            5.0 * (t_s * 2.0).sin(),
            1e-3,
            0.0,
        ]
    })
    .await;
    stop_session(&t.client, &s, sid).await;
    let resp = t
        .client
        .get(s.url(&format!("/api/v1/sessions/{sid}/recording?format=mcap")))
        .send()
        .await
        .expect("export");
    assert_eq!(resp.status(), reqwest::StatusCode::OK);
    let bytes = resp.bytes().await.expect("body");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("session.mcap");
    std::fs::write(&file, &bytes).expect("write");
    let counts: serde_json::Map<String, Value> = HOME_1DOF
        .iter()
        .map(|c| (format!("/{c}"), json!(N)))
        .collect();
    let expected = json!({
        "counts": counts,
        "metadata": {"session_id": sid.to_string(), "kind": "TOOL", "task": "screwdriving",
            "patient": format!("patient-{}", t.patient_id), "prescription_version": "1",
            "home_agent_id": t.home_id.to_string()}
    });
    let ok = check(&python, &file, &expected);
    assert_eq!(ok["ok"], true, "{ok}");
    assert_eq!(ok["messages"], json!(N * HOME_1DOF.len() as u64), "{ok}");
    assert!(
        ok["metadata"]["software"]
            .as_str()
            .is_some_and(|v| v.starts_with("tandem-server ")),
        "{ok}"
    );
    // Cut in the middle of a chunk: the reader says so.
    let cut = dir.path().join("truncated.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let bad = check(&python, &cut, &expected);
    assert_eq!(bad["ok"], false, "{bad}");
    assert!(!bad["error"].as_str().unwrap_or("").is_empty(), "{bad}");
    home.shutdown().await;
}
