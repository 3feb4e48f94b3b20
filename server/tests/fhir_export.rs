//! `GET /patients/{id}/fhir` checked by the field's own models: a patient with a TIL session
//! (stored identification) and an uploaded TOOL session is exported by the real server and the
//! bundle is validated with the Python `fhir.resources` (R4) plus a check that every reference
//! resolves inside it (`scripts/fhir_check.py`); the record is pseudonymous unless
//! `?identified=true` (audit-logged); an Observation without `status` is refused by the checker.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use agent::rt::buffers::telemetry;
use agent::server_link::spool::Spool;
use agent::server_link::{BatchConfig, TelemetrySample, spawn_batcher};
use reqwest::{Method, StatusCode};
use serde_json::Value;

mod common;
use common::*;

const HOME: [&str; 5] = ["t_s", "y_m", "fy_n", "target_y_m", "shaping"];

fn python() -> String {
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

fn fhir_check(python: &str, bundle: &Value) -> Value {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("bundle.json");
    std::fs::write(&file, bundle.to_string()).expect("write");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(python)
        .arg(root.join("scripts/fhir_check.py"))
        .arg(&file)
        .output()
        .expect("fhir_check.py runs");
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "fhir_check.py printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn resources<'a>(b: &'a Value, ty: &str) -> Vec<&'a Value> {
    b["entry"]
        .as_array()
        .map(|es| {
            es.iter()
                .map(|e| &e["resource"])
                .filter(|r| r["resourceType"] == ty)
                .collect()
        })
        .unwrap_or_default()
}

#[tokio::test]
async fn the_fhir_bundle_validates_with_fhir_resources_and_its_references_resolve() {
    let py = python();
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "fhir@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    // TOOL session with a recording.
    let tool = session(&t, &s, "TOOL", None).await;
    start(&t, &s, tool).await;
    let (tx, rx) = telemetry::<TelemetrySample<5>>(1 << 16);
    let spool = Arc::new(Spool::open(c.spool_dir.join("home"), 1 << 30).expect("spool"));
    let mut cfg = BatchConfig::new(HOME.iter().map(|s| (*s).to_owned()).collect(), 1000.0);
    cfg.max_batch_age = Duration::from_millis(50);
    let batcher = spawn_batcher(rx, cfg, spool.clone()).expect("batcher");
    let h = link(&s.ws_url(), &t.home_token, spool, batcher.notify.clone());
    for i in 0..2000u64 {
        let f = if (i / 300) % 2 == 1 { 7.0 } else { 0.3 };
        assert!(tx.push(TelemetrySample {
            session_id: tool,
            index: i,
            values: [i as f64 * 1e-3, 0.0011, f, 0.001, 0.0],
        }));
    }
    let end = Instant::now() + WAIT;
    while stored_sample_count(&c.pool, tool).await < 2000 {
        assert!(Instant::now() < end, "stored in time");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    stop_session(&t.client, &s, tool).await;
    // TIL session with a stored identification.
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let til = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, til).await;
    stop_session(&t.client, &s, til).await;
    sqlx::query("INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES (?, 1000.0, '[\"t_s\",\"y_m\",\"fy_n\"]', 0)")
        .bind(til)
        .execute(&c.pool)
        .await
        .expect("recording");
    let row = server::db::identifications::Identification {
        id: 0,
        session_id: til,
        axis: "y".into(),
        method: "pooled".into(),
        m: 1.9,
        b: 55.0,
        k: 1450.0,
        m_ci_lo: Some(1.8),
        m_ci_hi: Some(2.0),
        b_ci_lo: Some(50.0),
        b_ci_hi: Some(60.0),
        k_ci_lo: Some(1400.0),
        k_ci_hi: Some(1500.0),
        ci_level: Some(0.95),
        window_start_s: 1.0,
        window_end_s: 50.0,
        vaf_percent: 97.0,
        created_ms: 0,
    };
    server::db::identifications::upsert(&c.pool, &row, server::db::now_ms())
        .await
        .expect("identification");
    // A planned session too (an Encounter in status planned).
    session(&t, &s, "TOOL", None).await;

    let url = s.url(&format!("/api/v1/patients/{}/fhir", t.patient_id));
    let resp = t.client.get(&url).send().await.expect("fhir");
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "application/fhir+json");
    let bundle: Value = resp.json().await.expect("json");
    let verdict = fhir_check(&py, &bundle);
    assert_eq!(verdict["ok"], true, "{verdict}");
    for (ty, at_least) in [
        ("Patient", 1),
        ("Practitioner", 1),
        ("Device", 4),
        ("Encounter", 3),
        ("Procedure", 1),
        ("Observation", 1),
        ("CodeSystem", 1),
    ] {
        assert!(
            verdict["resources"][ty].as_u64().unwrap_or(0) >= at_least,
            "{ty}: {verdict}"
        );
    }
    // Pseudonymous by default.
    let patient = resources(&bundle, "Patient")[0];
    assert!(
        patient.get("name").is_none() && patient.get("birthDate").is_none(),
        "{patient}"
    );
    let obs = resources(&bundle, "Observation")[0];
    let k = &obs["component"][2];
    assert_eq!(k["valueQuantity"]["code"], "N/m");
    assert_eq!(k["valueQuantity"]["system"], "http://unitsofmeasure.org");
    assert_eq!(k["referenceRange"][0]["low"]["value"], 1400.0);
    let enc = resources(&bundle, "Encounter");
    assert!(enc.iter().all(|e| e["class"]["code"] == "VR"));
    assert!(enc.iter().any(|e| e["status"] == "planned"));
    // The full record, audited as such.
    let (st, full) = call(
        &t.client,
        Method::GET,
        &format!("{url}?identified=true"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{full}");
    assert_eq!(resources(&full, "Patient")[0]["name"][0]["text"], "P");
    assert_eq!(resources(&full, "Patient")[0]["birthDate"], "1950-01-01");
    let audited: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM audit_log WHERE action = 'patient.fhir.identified'",
    )
    .fetch_one(&c.pool)
    .await
    .expect("audit");
    assert_eq!(audited, 1);
    // Broken on purpose: an Observation without status, and a dangling reference.
    let mut broken = bundle.clone();
    for e in broken["entry"].as_array_mut().expect("entries") {
        if e["resource"]["resourceType"] == "Observation" {
            e["resource"]
                .as_object_mut()
                .expect("object")
                .remove("status");
        }
    }
    let bad = fhir_check(&py, &broken);
    assert_eq!(bad["ok"], false, "{bad}");
    assert!(
        bad["error"].as_str().is_some_and(|e| e.contains("status")),
        "{bad}"
    );
    let mut dangling = bundle.clone();
    for e in dangling["entry"].as_array_mut().expect("entries") {
        if e["resource"]["resourceType"] == "Procedure" {
            e["resource"]["subject"]["reference"] = Value::from("Patient/nobody");
        }
    }
    let bad = fhir_check(&py, &dangling);
    assert_eq!(bad["ok"], false, "{bad}");
    assert!(
        bad["error"]
            .as_str()
            .is_some_and(|e| e.contains("Patient/nobody")),
        "{bad}"
    );
    h.shutdown().await;
    drop(batcher);
}
