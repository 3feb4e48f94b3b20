//! Recordings: one row per session with the channel layout, and telemetry blocks keyed by
//! (session, sequence number) so a resent block is recognised and dropped. Blocks are stored
//! in the [`crate::recording`] encoding; this module does not look inside them.

use sqlx::SqlitePool;

/// Create the recording of `session_id` if it does not exist yet; an existing one must have
/// the same layout. Returns whether the layouts agree.
pub async fn ensure(
    db: &SqlitePool,
    session_id: i64,
    sample_rate_hz: f64,
    channels_json: &str,
    now_ms: i64,
) -> sqlx::Result<bool> {
    sqlx::query!(
        "INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES (?, ?, ?, ?) ON CONFLICT (session_id) DO NOTHING",
        session_id,
        sample_rate_hz,
        channels_json,
        now_ms
    )
    .execute(db)
    .await?;
    let row = sqlx::query!(
        "SELECT sample_rate_hz, channels FROM recordings WHERE session_id = ?",
        session_id
    )
    .fetch_one(db)
    .await?;
    Ok(row.sample_rate_hz == sample_rate_hz && row.channels == channels_json)
}

/// Whether a block was stored or was a duplicate of one already stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    New,
    Duplicate,
}

/// Store one encoded block; a block whose (session, seq) is already stored is dropped.
/// Committed before it returns, so an acknowledgement may follow.
pub async fn insert_block(
    db: &SqlitePool,
    session_id: i64,
    seq: i64,
    first_sample: i64,
    n_samples: i64,
    data: &[u8],
    now_ms: i64,
) -> sqlx::Result<Stored> {
    let done = sqlx::query!(
        "INSERT INTO recording_blocks (session_id, seq, first_sample, n_samples, data, received_ms) VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (session_id, seq) DO NOTHING",
        session_id,
        seq,
        first_sample,
        n_samples,
        data,
        now_ms
    )
    .execute(db)
    .await?;
    Ok(if done.rows_affected() == 1 {
        Stored::New
    } else {
        Stored::Duplicate
    })
}

#[derive(Debug, Clone)]
pub struct BlockRow {
    pub seq: i64,
    pub first_sample: i64,
    pub n_samples: i64,
    pub data: Vec<u8>,
}

/// The session's blocks in sequence order.
pub async fn blocks(db: &SqlitePool, session_id: i64) -> sqlx::Result<Vec<BlockRow>> {
    sqlx::query_as!(
        BlockRow,
        "SELECT seq, first_sample, n_samples, data FROM recording_blocks WHERE session_id = ? ORDER BY seq",
        session_id
    )
    .fetch_all(db)
    .await
}

/// The highest stored sequence number, for resuming after a restart.
pub async fn last_seq(db: &SqlitePool, session_id: i64) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar!(
        r#"SELECT MAX(seq) AS "seq: i64" FROM recording_blocks WHERE session_id = ?"#,
        session_id
    )
    .fetch_one(db)
    .await
}

/// What is stored of a session's recording, for checking an upload against what was sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BlockSummary {
    pub blocks: i64,
    pub distinct_seqs: i64,
    pub samples: i64,
    /// Smallest `first_sample` (0 for a recording that starts at the beginning).
    pub min_first_sample: i64,
    /// Largest `first_sample + n_samples`: equal to `samples` when the blocks are contiguous
    /// from 0 without overlap.
    pub end_sample: i64,
}

/// Counts of the session's stored blocks (all zero when none).
pub async fn block_summary(db: &SqlitePool, session_id: i64) -> sqlx::Result<BlockSummary> {
    let (blocks, distinct_seqs, samples, min_first_sample, end_sample) =
        sqlx::query_as::<_, (i64, i64, i64, i64, i64)>(
            "SELECT COUNT(*), COUNT(DISTINCT seq), COALESCE(SUM(n_samples), 0), COALESCE(MIN(first_sample), 0), COALESCE(MAX(first_sample + n_samples), 0) FROM recording_blocks WHERE session_id = ?",
        )
        .bind(session_id)
        .fetch_one(db)
        .await?;
    Ok(BlockSummary {
        blocks,
        distinct_seqs,
        samples,
        min_first_sample,
        end_sample,
    })
}
