//! MCAP exports checked by the field's own reader: a TOOL recording uploaded through the real
//! agent link client is exported by the real server and read back by the Python `mcap` package
//! (`scripts/mcap_check.py`: CRCs validated, every message against its channel's JSON Schema,
//! counts per topic against the stored samples, the `tandem.session` metadata); a truncated
//! copy is reported as such. The reader's venv comes from `scripts/checkers-venv.sh` (pinned in
//! `scripts/checkers-requirements.txt`, installed from PyPI on first use).

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use agent::rt::buffers::telemetry;
use agent::server_link::spool::Spool;
use agent::server_link::{BatchConfig, TelemetrySample, spawn_batcher};
use serde_json::{Value, json};

mod common;
use common::*;

const HOME: [&str; 5] = ["t_s", "y_m", "fy_n", "target_y_m", "shaping"];
const N: u64 = 2500;

fn reader_python() -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new("bash")
        .arg(root.join("scripts/checkers-venv.sh"))
        .output()
        .expect("scripts/checkers-venv.sh runs");
    assert!(
        out.status.success(),
        "scripts/checkers-venv.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

fn check(python: &str, file: &Path, expected: &Value) -> Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(python)
        .arg(root.join("scripts/mcap_check.py"))
        .arg(file)
        .arg(expected.to_string())
        .output()
        .expect("mcap_check.py runs");
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "mcap_check.py printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

#[tokio::test]
async fn the_python_mcap_reader_reads_every_message_and_reports_a_truncated_file() {
    let python = reader_python();
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "mcap@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    let sid = session(&t, &s, "TOOL", None).await;
    start(&t, &s, sid).await;
    let (tx, rx) = telemetry::<TelemetrySample<5>>(1 << 16);
    let spool = Arc::new(Spool::open(c.spool_dir.join("home"), 1 << 30).expect("spool"));
    let mut cfg = BatchConfig::new(HOME.iter().map(|s| (*s).to_owned()).collect(), 1000.0);
    cfg.max_batch_age = Duration::from_millis(50);
    let batcher = spawn_batcher(rx, cfg, spool.clone()).expect("batcher");
    let h = link(&s.ws_url(), &t.home_token, spool, batcher.notify.clone());
    for i in 0..N {
        let t_s = i as f64 * 1e-3;
        let values = [
            t_s,
            (t_s * 3.0).sin() * 1e-3,
            5.0 * (t_s * 2.0).sin(),
            1e-3,
            0.0,
        ];
        assert!(tx.push(TelemetrySample {
            session_id: sid,
            index: i,
            values,
        }));
    }
    let end = Instant::now() + WAIT;
    while stored_sample_count(&c.pool, sid).await < N as i64 {
        assert!(Instant::now() < end, "the upload is stored in time");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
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
    let counts: serde_json::Map<String, Value> =
        HOME.iter().map(|c| (format!("/{c}"), json!(N))).collect();
    let expected = json!({
        "counts": counts,
        "metadata": {"session_id": sid.to_string(), "kind": "TOOL", "task": "screwdriving",
            "patient": format!("patient-{}", t.patient_id), "prescription_version": "1",
            "home_agent_id": t.home_id.to_string()}
    });
    let ok = check(&python, &file, &expected);
    assert_eq!(ok["ok"], true, "{ok}");
    assert_eq!(ok["messages"], json!(N * HOME.len() as u64), "{ok}");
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
    h.shutdown().await;
    drop(batcher);
}
