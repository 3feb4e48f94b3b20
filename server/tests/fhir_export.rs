//! `GET /patients/{id}/fhir` checked by the field's own models: a patient with a TIL session
//! (stored identification) and an uploaded TOOL session is exported by the real server and the
//! bundle is validated with the Python `fhir.resources` (R4) plus a check that every reference
//! resolves inside it (`scripts/fhir_check.py`); the record is pseudonymous unless
//! `?identified=true` (audit-logged); an Observation without `status` is refused by the checker.

use reqwest::{Method, StatusCode};
use serde_json::Value;

mod common;
use common::checkers::{checkers_python, run_check};
use common::*;

fn fhir_check(python: &str, bundle: &Value) -> Value {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("bundle.json");
    std::fs::write(&file, bundle.to_string()).expect("write");
    run_check(python, "fhir_check.py", &[file.as_os_str()])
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
    let py = checkers_python();
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "fhir@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    // TOOL session with a recording.
    let tool = session(&t, &s, "TOOL", None).await;
    start(&t, &s, tool).await;
    let home = home_uploader(&c, &s, &t.home_token);
    home.upload(&c.pool, tool, 2000, |i| {
        let f = if (i / 300) % 2 == 1 { 7.0 } else { 0.3 };
        [i as f64 * 1e-3, 0.0011, f, 0.001, 0.0]
    })
    .await;
    stop_session(&t.client, &s, tool).await;
    // TIL session with a stored identification.
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let til = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, til).await;
    stop_session(&t.client, &s, til).await;
    store_til_identification(&c.pool, til).await;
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
    let audited: i64 = server::on_pool!(c.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM audit_log WHERE action = 'patient.fhir.identified'",
    )
    .fetch_one(db)
    .await)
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
    home.shutdown().await;
}
