//! Identified arm impedance per axis and method, linked to the recording it came from. Rows
//! are written by the identification job (thesis 3.3) and read by the API.

use super::{Db, Pool};

#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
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
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query_scalar!(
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
    .await,
        Pool::Postgres(db) => sqlx::query_scalar(
        "INSERT INTO identifications (session_id, axis, method, m, b, k, m_ci_lo, m_ci_hi, b_ci_lo, b_ci_hi, k_ci_lo, k_ci_hi, ci_level, window_start_s, window_end_s, vaf_percent, created_ms)
           VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17)
           ON CONFLICT (session_id, axis, method) DO UPDATE SET
             m = excluded.m, b = excluded.b, k = excluded.k,
             m_ci_lo = excluded.m_ci_lo, m_ci_hi = excluded.m_ci_hi,
             b_ci_lo = excluded.b_ci_lo, b_ci_hi = excluded.b_ci_hi,
             k_ci_lo = excluded.k_ci_lo, k_ci_hi = excluded.k_ci_hi,
             ci_level = excluded.ci_level, window_start_s = excluded.window_start_s,
             window_end_s = excluded.window_end_s, vaf_percent = excluded.vaf_percent,
             created_ms = excluded.created_ms
           RETURNING id AS id",
    )
    .bind(row.session_id)
    .bind(&row.axis)
    .bind(&row.method)
    .bind(row.m)
    .bind(row.b)
    .bind(row.k)
    .bind(row.m_ci_lo)
    .bind(row.m_ci_hi)
    .bind(row.b_ci_lo)
    .bind(row.b_ci_hi)
    .bind(row.k_ci_lo)
    .bind(row.k_ci_hi)
    .bind(row.ci_level)
    .bind(row.window_start_s)
    .bind(row.window_end_s)
    .bind(row.vaf_percent)
    .bind(now_ms)
    .fetch_one(db)
    .await,
    }
}

pub async fn for_session(db: &Db, session_id: i64) -> sqlx::Result<Vec<Identification>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Identification,
        r#"SELECT id AS "id!", session_id, axis, method, m, b, k, m_ci_lo, m_ci_hi, b_ci_lo, b_ci_hi, k_ci_lo, k_ci_hi, ci_level, window_start_s, window_end_s, vaf_percent, created_ms
           FROM identifications WHERE session_id = ? ORDER BY axis, method"#,
        session_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Identification>(
        "SELECT id AS id, session_id, axis, method, m, b, k, m_ci_lo, m_ci_hi, b_ci_lo, b_ci_hi, k_ci_lo, k_ci_hi, ci_level, window_start_s, window_end_s, vaf_percent, created_ms
           FROM identifications WHERE session_id = $1 ORDER BY axis, method",
    )
    .bind(session_id)
    .fetch_all(db)
    .await,
    }
}
