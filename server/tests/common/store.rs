//! What the end-to-end tests read back from the database (the test's own pool on the server's
//! file): a session's stored recording blocks and their decoded samples. Writes nothing.
#![allow(dead_code)] // each test crate uses a different subset

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// `(seq, first_sample, n_samples)` of a session's stored blocks, in seq order.
pub async fn block_rows(pool: &server::db::Db, sid: i64) -> Vec<(i64, i64, i64)> {
    server::on_pool!(pool.read(), |db| sqlx::query_as::<_, (i64, i64, i64)>(
        "SELECT seq, first_sample, n_samples FROM recording_blocks WHERE session_id = $1 ORDER BY seq",
    )
    .bind(sid)
    .fetch_all(db)
    .await)
    .expect("blocks")
}

/// How many samples of a session are stored (the sum over its blocks; 0 before the first).
pub async fn stored_sample_count(pool: &server::db::Db, sid: i64) -> i64 {
    server::on_pool!(pool.read(), |db| sqlx::query_scalar::<_, i64>(
        "SELECT CAST(COALESCE(SUM(n_samples), 0) AS BIGINT) FROM recording_blocks WHERE session_id = $1",
    )
    .bind(sid)
    .fetch_one(db)
    .await)
    .expect("db")
}

/// Poll until the session has at least `n` stored blocks; returns them.
pub async fn wait_blocks(
    pool: &server::db::Db,
    sid: i64,
    n: usize,
    timeout: Duration,
) -> Vec<(i64, i64, i64)> {
    let end = Instant::now() + timeout;
    loop {
        let rows = block_rows(pool, sid).await;
        if rows.len() >= n {
            return rows;
        }
        assert!(
            Instant::now() < end,
            "session {sid}: {} of {n} blocks stored after {timeout:?}",
            rows.len()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// A session's recording decoded from the database: its channel names and, per sample in
/// block order, `(sample index, values)`.
pub async fn stored_samples(
    pool: &server::db::Db,
    sid: i64,
) -> (Vec<String>, Vec<(u64, Vec<f64>)>) {
    let (channels,) = server::on_pool!(pool.read(), |db| sqlx::query_as::<_, (String,)>(
        "SELECT channels FROM recordings WHERE session_id = $1"
    )
    .bind(sid)
    .fetch_one(db)
    .await)
    .expect("recording");
    let channels: Vec<String> = serde_json::from_str(&channels).expect("channel list");
    let rows = server::on_pool!(pool.read(), |db| sqlx::query_as::<_, (Vec<u8>,)>(
        "SELECT data FROM recording_blocks WHERE session_id = $1 ORDER BY seq",
    )
    .bind(sid)
    .fetch_all(db)
    .await)
    .expect("blocks");
    let mut out = Vec::new();
    for (data,) in rows {
        let b = server::recording::Block::decode(&data).expect("a stored block decodes");
        assert_eq!(b.columns.len(), channels.len(), "block width");
        for i in 0..b.n_samples() {
            out.push((
                b.first_sample + i as u64,
                b.columns.iter().map(|c| c[i]).collect(),
            ));
        }
    }
    (channels, out)
}

/// The stored channel `name` of a session's recording at full rate, by sample index.
pub async fn stored_channel(pool: &server::db::Db, sid: i64, name: &str) -> BTreeMap<u64, f64> {
    let (channels, samples) = stored_samples(pool, sid).await;
    let k = channels.iter().position(|c| c == name).expect(name);
    samples.into_iter().map(|(i, v)| (i, v[k])).collect()
}

/// File a pooled Y-axis identification (M 1.9, B 55, K 1450 with 95 % intervals 1.8–2.0,
/// 50–60, 1400–1500) for TIL session `til`, with the minimal recording it belongs to.
pub async fn store_til_identification(pool: &server::db::Db, til: i64) {
    server::on_pool!(pool.write_pool(), |db| sqlx::query("INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES ($1, 1000.0, '[\"t_s\",\"y_m\",\"fy_n\"]', 0)")
        .bind(til)
        .execute(db)
        .await.map(|r| r.rows_affected()))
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
    server::db::identifications::upsert(pool, &row, server::db::now_ms())
        .await
        .expect("identification");
}
