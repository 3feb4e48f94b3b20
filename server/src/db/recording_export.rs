//! Reading a session's recording for export: its layout and its blocks in sequence order, a
//! page at a time, so a long session is streamed instead of loaded whole.

use super::{Db, Pool};

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Layout {
    pub sample_rate_hz: f64,
    /// JSON array of channel names.
    pub channels: String,
    pub created_ms: i64,
}

pub async fn layout(db: &Db, session_id: i64) -> sqlx::Result<Option<Layout>> {
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_as!(
                Layout,
                "SELECT sample_rate_hz, channels, created_ms FROM recordings WHERE session_id = ?",
                session_id
            )
            .fetch_optional(db)
            .await
        }
        Pool::Postgres(db) => {
            sqlx::query_as::<_, Layout>(
                "SELECT sample_rate_hz, channels, created_ms FROM recordings WHERE session_id = $1",
            )
            .bind(session_id)
            .fetch_optional(db)
            .await
        }
    }
}

/// Up to `limit` blocks with `seq > after_seq`, in sequence order.
pub async fn blocks_after(
    db: &Db,
    session_id: i64,
    after_seq: i64,
    limit: i64,
) -> sqlx::Result<Vec<super::recordings::BlockRow>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        super::recordings::BlockRow,
        "SELECT seq, first_sample, n_samples, data FROM recording_blocks WHERE session_id = ? AND seq > ? ORDER BY seq LIMIT ?",
        session_id,
        after_seq,
        limit
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, super::recordings::BlockRow>(
        "SELECT seq, first_sample, n_samples, data FROM recording_blocks WHERE session_id = $1 AND seq > $2 ORDER BY seq LIMIT $3",
    )
    .bind(session_id)
    .bind(after_seq)
    .bind(limit)
    .fetch_all(db)
    .await,
    }
}
