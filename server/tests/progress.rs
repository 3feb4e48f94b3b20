//! `GET /patients/{id}/progress` against the real server: a TOOL session uploaded by the real
//! agent link client (home layout, known pushes, a known tracking lag, a known peak force) and
//! a TIL session with a stored identification come back as the figures they were built from,
//! in JSON and in the CSV download; another therapist gets 404.

use reqwest::{Method, StatusCode};
use serde_json::Value;

mod common;
use common::*;

/// 3 s at 1 kHz: three 8 N pushes (0.3–0.6 s of each second), 0.5 N otherwise; the position
/// lags the 1 mm reference by 0.1 mm after the first 0.5 s (the handover, 0.5 mm before).
fn home_sample(index: u64) -> [f64; 5] {
    let t = index as f64 * 1e-3;
    let f = if (0.3..0.6).contains(&(t % 1.0)) {
        8.0
    } else {
        0.5
    };
    let y = if index < 500 { 0.0015 } else { 0.0011 };
    [t, y, f, 0.001, 0.0]
}

#[tokio::test]
async fn progress_reports_the_figures_the_sessions_were_built_from() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, Default::default());
    let t = therapist(&c, &s, "progress@clinic.test").await;
    let other = therapist(&c, &s, "other@clinic.test").await;
    prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    // A TOOL session, uploaded by the home agent's link.
    let tool = session(&t, &s, "TOOL", None).await;
    start(&t, &s, tool).await;
    let home = home_uploader(&c, &s, &t.home_token);
    home.upload(&c.pool, tool, 3000, home_sample).await;
    stop_session(&t.client, &s, tool).await;
    // A TIL session with a stored (pooled) identification of the Y axis.
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let til = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, til).await;
    stop_session(&t.client, &s, til).await;
    store_til_identification(&c.pool, til).await;
    let url = s.url(&format!("/api/v1/patients/{}/progress", t.patient_id));
    let (st, p) = call(&t.client, Method::GET, &url, None).await;
    assert_eq!(st, StatusCode::OK, "{p}");
    let tp = &p["tool"][0];
    assert_eq!(tp["session_id"], tool, "{p}");
    assert_eq!(tp["state"], "completed");
    assert_eq!(tp["pushes"], 3, "{tp}");
    assert!(
        (tp["peak_force_n"].as_f64().expect("peak") - 8.0).abs() < 1e-9,
        "{tp}"
    );
    assert!(
        (tp["tracking_max_m"].as_f64().expect("max") - 1e-4).abs() < 1e-9,
        "{tp}"
    );
    assert!(
        (tp["tracking_rms_m"].as_f64().expect("rms") - 1e-4).abs() < 1e-9,
        "{tp}"
    );
    assert_eq!(tp["safety_events"], 0);
    let ip = &p["til"][0];
    assert_eq!(ip["session_id"], til, "{p}");
    assert_eq!(ip["axes"][0]["axis"], "y");
    assert_eq!(ip["axes"][0]["k"], 1450.0);
    assert_eq!(ip["axes"][0]["k_ci"]["lo"], 1400.0);
    let weeks = p["weeks"].as_array().expect("weeks");
    assert!(!weeks.is_empty());
    assert_eq!(weeks.last().expect("this week")["done"], 1, "{weeks:?}");
    // The CSV download: one row per TIL axis and per TOOL session.
    let resp = t
        .client
        .get(format!("{url}?format=csv"))
        .send()
        .await
        .expect("csv");
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(
        resp.headers()["content-type"]
            .to_str()
            .is_ok_and(|c| c.starts_with("text/csv"))
    );
    let text = resp.text().await.expect("text");
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        lines[0].starts_with("kind,session_id,started_at,axis,m_kg"),
        "{text}"
    );
    assert_eq!(lines.len(), 3, "{text}");
    assert!(
        lines[1].starts_with(&format!("TIL,{til},")) && lines[1].contains(",y,1.9,55,1450,"),
        "{text}"
    );
    assert!(
        lines[2].starts_with(&format!("TOOL,{tool},")) && lines[2].contains(",completed,"),
        "{text}"
    );
    let (st, err) = call(&t.client, Method::GET, &format!("{url}?format=xml"), None).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{err}");
    assert_eq!(err["error"]["field"], "format");
    let (st, _): (StatusCode, Value) = call(&other.client, Method::GET, &url, None).await;
    assert_eq!(st, StatusCode::NOT_FOUND);
    home.shutdown().await;
}
