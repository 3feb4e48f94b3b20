//! Identified arm impedance per axis and method, linked to the recording it came from. Rows
//! are written by the identification job (thesis 3.3) and read by the API.

use super::Db;
use sqlx::SqlitePool;

#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub id: i64,
    pub session_id: i64,
    pub axis: String,
    pub method: String,
    pub m: f64,
    pub b: f64,
    pub k: f64,
    pub m_ci_lo: Option<f64>,
    pub m_ci_hi: Option<f64>,
    pub b_ci_lo: Option<f64>,
    pub b_ci_hi: Option<f64>,
    pub k_ci_lo: Option<f64>,
    pub k_ci_hi: Option<f64>,
    pub ci_level: Option<f64>,
    pub window_start_s: f64,
    pub window_end_s: f64,
    pub vaf_percent: f64,
    pub created_ms: i64,
}

/// Store one axis's result (`id` and `created_ms` of `row` are ignored). A result for the same
/// (session, axis, method) replaces the earlier one.
pub async fn upsert(db: &Db, row: &Identification, now_ms: i64) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query_scalar!(
        r#"INSERT INTO identifications (session_id, axis, method, m, b, k, m_ci_lo, m_ci_hi, b_ci_lo, b_ci_hi, k_ci_lo, k_ci_hi, ci_level, window_start_s, window_end_s, vaf_percent, created_ms)
           VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
           ON CONFLICT (session_id, axis, method) DO UPDATE SET
             m = excluded.m, b = excluded.b, k = excluded.k,
             m_ci_lo = excluded.m_ci_lo, m_ci_hi = excluded.m_ci_hi,
             b_ci_lo = excluded.b_ci_lo, b_ci_hi = excluded.b_ci_hi,
             k_ci_lo = excluded.k_ci_lo, k_ci_hi = excluded.k_ci_hi,
             ci_level = excluded.ci_level, window_start_s = excluded.window_start_s,
             window_end_s = excluded.window_end_s, vaf_percent = excluded.vaf_percent,
             created_ms = excluded.created_ms
           RETURNING id AS "id!""#,
        row.session_id,
        row.axis,
        row.method,
        row.m,
        row.b,
        row.k,
        row.m_ci_lo,
        row.m_ci_hi,
        row.b_ci_lo,
        row.b_ci_hi,
        row.k_ci_lo,
        row.k_ci_hi,
        row.ci_level,
        row.window_start_s,
        row.window_end_s,
        row.vaf_percent,
        now_ms
    )
    .fetch_one(db)
    .await
}

pub async fn for_session(db: &SqlitePool, session_id: i64) -> sqlx::Result<Vec<Identification>> {
    sqlx::query_as!(
        Identification,
        r#"SELECT id AS "id!", session_id, axis, method, m, b, k, m_ci_lo, m_ci_hi, b_ci_lo, b_ci_hi, k_ci_lo, k_ci_hi, ci_level, window_start_s, window_end_s, vaf_percent, created_ms
           FROM identifications WHERE session_id = ? ORDER BY axis, method"#,
        session_id
    )
    .fetch_all(db)
    .await
}
