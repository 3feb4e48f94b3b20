//! Recordings store about one second of 1 kHz telemetry per row and drop resent blocks.

use reqwest::Method;
use server::db::recordings::{self, Stored};
use server::recording::{Block, SampleType};

use crate::harness::*;

fn second(k: u64) -> Block {
    let n = 1000;
    let t: Vec<f64> = (0..n).map(|i| (k * 1000 + i) as f64 * 1e-3).collect();
    let y: Vec<f64> = t.iter().map(|t| 0.02 * (3.0 * t).sin()).collect();
    let f: Vec<f64> = t.iter().map(|t| 5.0 * (3.0 * t).cos()).collect();
    Block {
        sample_type: SampleType::F64,
        first_sample: k * 1000,
        columns: vec![t, y, f],
    }
}

#[tokio::test]
async fn blocks_are_keyed_by_session_and_sequence_and_decode_back() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    let channels = r#"["t_s","y_m","f_n"]"#;
    assert!(
        recordings::ensure(&s.pool, sid, 1000.0, channels, 0)
            .await
            .expect("ensure")
    );
    assert!(
        recordings::ensure(&s.pool, sid, 1000.0, channels, 0)
            .await
            .expect("idempotent")
    );
    assert!(
        !recordings::ensure(&s.pool, sid, 500.0, channels, 0)
            .await
            .expect("layout differs")
    );

    for k in 0..3u64 {
        let block = second(k);
        let bytes = block.encode().expect("encode");
        let seq = i64::try_from(k).expect("fits");
        let stored = recordings::insert_block(&s.pool, sid, seq, seq * 1000, 1000, &bytes, 0)
            .await
            .expect("insert");
        assert_eq!(stored, Stored::New);
    }
    // A resend after reconnect is dropped, whatever its payload.
    let again = second(1).encode().expect("encode");
    assert_eq!(
        recordings::insert_block(&s.pool, sid, 1, 1000, 1000, &again, 0)
            .await
            .expect("insert"),
        Stored::Duplicate
    );
    assert_eq!(
        recordings::last_seq(&s.pool, sid).await.expect("seq"),
        Some(2)
    );
    let rows = recordings::blocks(&s.pool, sid).await.expect("blocks");
    assert_eq!(rows.len(), 3, "one row per second of 1 kHz data");
    for (k, row) in rows.iter().enumerate() {
        let block = Block::decode(&row.data).expect("decode");
        assert_eq!(block, second(k as u64));
        assert_eq!(row.n_samples, 1000);
    }
    // Blocks need a recording, and a recording needs a session.
    let err = recordings::insert_block(&s.pool, 9999, 0, 0, 1000, &again, 0)
        .await
        .expect_err("no recording");
    assert!(err.to_string().contains("FOREIGN KEY"), "{err}");
}

#[tokio::test]
async fn identification_is_served_once_filed_and_only_to_the_sessions_therapist() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    let url = s.url(&format!("/api/v1/sessions/{sid}/identification"));
    let (status, body) = call(&c, Method::GET, &url, None).await;
    assert_eq!(status, reqwest::StatusCode::NOT_FOUND, "{body}");

    assert!(
        recordings::ensure(&s.pool, sid, 1000.0, r#"["t_s","y_m","f_n"]"#, 0)
            .await
            .expect("recording")
    );
    let row = server::db::identifications::Identification {
        id: 0,
        session_id: sid,
        axis: "y".into(),
        method: "window-ls".into(),
        m: 1.1,
        b: 12.0,
        k: 310.0,
        m_ci_lo: Some(1.0),
        m_ci_hi: Some(1.2),
        b_ci_lo: Some(11.0),
        b_ci_hi: Some(13.0),
        k_ci_lo: None,
        k_ci_hi: None,
        ci_level: Some(0.95),
        window_start_s: 2.0,
        window_end_s: 2.4,
        vaf_percent: 97.5,
        created_ms: 0,
    };
    server::db::identifications::upsert(&s.pool, &row, 1)
        .await
        .expect("filed");
    // Filing again replaces, not duplicates.
    server::db::identifications::upsert(
        &s.pool,
        &server::db::identifications::Identification { k: 320.0, ..row },
        2,
    )
    .await
    .expect("refiled");
    let (status, body) = call(&c, Method::GET, &url, None).await;
    assert_eq!(status, reqwest::StatusCode::OK, "{body}");
    let axes = body["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 1);
    assert_eq!(axes[0]["k"], 320.0);
    assert_eq!(axes[0]["m_ci"]["lo"], 1.0);
    assert!(axes[0]["k_ci"].is_null());
    assert_eq!(axes[0]["vaf_percent"], 97.5);
}
