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
    assert!(
        err.to_string().to_lowercase().contains("foreign key"),
        "{err}"
    );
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

fn batch(session_id: i64, seq: i64, rate_hz: f64) -> recordings::NewBatch {
    let k = u64::try_from(seq).expect("non-negative");
    recordings::NewBatch {
        session_id,
        sample_rate_hz: rate_hz,
        channels_json: r#"["t_s","y_m","f_n"]"#.to_owned(),
        seq,
        first_sample: seq * 1000,
        n_samples: 1000,
        data: second(k).encode().expect("encode"),
    }
}

async fn started_session(s: &TestServer, c: &reqwest::Client, p: i64) -> i64 {
    let sid = session(s, c, p, "TIL").await;
    let (status, body) = call(
        c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    assert_eq!(status, reqwest::StatusCode::OK, "{body}");
    sid
}

#[tokio::test]
async fn a_group_commit_stores_many_sessions_batches_once_or_nothing() {
    use recordings::{BatchOutcome, GroupError, KnownLayouts};
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let a = started_session(&s, &c, p).await;
    // One running TIL per therapist: the second session is another therapist's.
    let c2 = s.signed_in("b@clinic.test").await;
    let q = patient(&s, &c2, "Q").await;
    let b = started_session(&s, &c2, q).await;
    let mut known = KnownLayouts::new();
    let mut conn = recordings::ingest_connection(&s.pool)
        .await
        .expect("connection");

    // Two sessions in one transaction; a resend inside the same group is a duplicate; a batch
    // with another sample rate than its recording's first is refused without failing the rest.
    let group = [
        batch(a, 0, 1000.0),
        batch(b, 0, 1000.0),
        batch(a, 0, 1000.0),
        batch(a, 1, 1000.0),
        batch(b, 1, 500.0),
    ];
    let refs: Vec<_> = group.iter().collect();
    let out = recordings::store_batches(&mut conn, &refs, &mut known, 0)
        .await
        .expect("committed");
    assert_eq!(
        out,
        [
            BatchOutcome::Stored(Stored::New),
            BatchOutcome::Stored(Stored::New),
            BatchOutcome::Stored(Stored::Duplicate),
            BatchOutcome::Stored(Stored::New),
            BatchOutcome::LayoutMismatch,
        ]
    );
    assert_eq!(known.len(), 2, "both layouts learned after the commit");
    // With the layouts cached: duplicates and mismatches are still recognised.
    let again = [batch(a, 1, 1000.0), batch(b, 2, 500.0), batch(b, 2, 1000.0)];
    let refs: Vec<_> = again.iter().collect();
    let out = recordings::store_batches(&mut conn, &refs, &mut known, 0)
        .await
        .expect("committed");
    assert_eq!(
        out,
        [
            BatchOutcome::Stored(Stored::Duplicate),
            BatchOutcome::LayoutMismatch,
            BatchOutcome::Stored(Stored::New),
        ]
    );

    // The continuity rules see the blocks stored earlier in the same group: an overlap with
    // the block just stored, a seq below it and the same seq with other samples are refused,
    // and the group goes on.
    let mut overlapping = batch(b, 4, 1000.0);
    overlapping.first_sample = 3500;
    let mut other_samples = batch(b, 3, 1000.0);
    other_samples.data = second(7).encode().expect("encode");
    let mut behind = batch(b, 1, 1000.0);
    behind.first_sample = 5000;
    let rules = [
        batch(b, 3, 1000.0),
        overlapping,
        other_samples,
        batch(b, 5, 1000.0),
    ];
    let refs: Vec<_> = rules.iter().collect();
    let out = recordings::store_batches(&mut conn, &refs, &mut known, 0)
        .await
        .expect("committed");
    let fields: Vec<_> = out
        .iter()
        .map(|o| match o {
            BatchOutcome::Refused { field, .. } => *field,
            BatchOutcome::Stored(Stored::New) => "new",
            _ => "other",
        })
        .collect();
    assert_eq!(fields, ["new", "first_sample", "seq", "new"], "{out:?}");
    let refs = [&behind];
    let out = recordings::store_batches(&mut conn, &refs, &mut known, 0)
        .await
        .expect("committed");
    assert!(
        matches!(&out[0], BatchOutcome::Refused { field: "seq", reason } if reason.contains("not after the last stored seq 5")),
        "{out:?}"
    );

    // A batch that cannot be stored (no such session) rolls the whole group back.
    let bad = [batch(a, 2, 1000.0), batch(9999, 0, 1000.0)];
    let refs: Vec<_> = bad.iter().collect();
    match recordings::store_batches(&mut conn, &refs, &mut known, 0).await {
        Err(GroupError::Batch { index: 1, source }) => {
            assert!(
                source.to_string().to_lowercase().contains("foreign key"),
                "{source}"
            );
        }
        other => panic!("expected batch 1 to fail, got {other:?}"),
    }
    assert!(!known.contains_key(&9999));
    let seqs = |sid| {
        let pool = s.pool.clone();
        async move {
            recordings::blocks(&pool, sid)
                .await
                .expect("blocks")
                .iter()
                .map(|r| r.seq)
                .collect::<Vec<_>>()
        }
    };
    assert_eq!(
        seqs(a).await,
        [0, 1],
        "a's seq 2 was rolled back with the group"
    );
    assert_eq!(seqs(b).await, [0, 2, 3, 5]);
}

#[tokio::test]
async fn the_ingest_writer_answers_each_batch_and_isolates_a_failing_one() {
    use recordings::BatchOutcome;
    use server::agents::ingest::{Ingest, IngestSettings};
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let a = started_session(&s, &c, p).await;
    let metrics = std::sync::Arc::new(server::metrics::Metrics::new());
    let ingest = Ingest::spawn(s.pool.clone(), IngestSettings::default(), metrics);
    // Submitted together, so they usually share a group; the outcomes are the same either way.
    let (x, y, z, w) = tokio::join!(
        ingest.store(batch(a, 0, 1000.0)),
        ingest.store(batch(9999, 0, 1000.0)),
        ingest.store(batch(a, 1, 1000.0)),
        ingest.store(batch(a, 0, 1000.0)),
    );
    assert_eq!(x.expect("stored"), BatchOutcome::Stored(Stored::New));
    let err = y.expect_err("no such session");
    assert!(
        err.to_string().to_lowercase().contains("foreign key"),
        "{err}"
    );
    assert_eq!(z.expect("stored"), BatchOutcome::Stored(Stored::New));
    assert_eq!(
        w.expect("answered"),
        BatchOutcome::Stored(Stored::Duplicate)
    );
    let rows = recordings::blocks(&s.pool, a).await.expect("blocks");
    assert_eq!(rows.iter().map(|r| r.seq).collect::<Vec<_>>(), [0, 1]);
}
