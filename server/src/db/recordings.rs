//! Recordings: one row per session with the channel layout, and telemetry blocks keyed by
//! (session, sequence number) so a resent block is recognised and dropped. Blocks are stored
//! in the [`crate::recording`] encoding; this module does not look inside them.
//!
//! [`store_batches`] is the agent link's ingest: many sessions' batches in one write
//! transaction (group commit, driven by `crate::agents::ingest`).

use std::collections::HashMap;

use sqlx::{Connection, PgConnection, PgPool, SqliteConnection};

use super::{BeginWrite, Db, Pool, on_pool};

/// Create the recording of `session_id` if it does not exist yet; an existing one must have
/// the same layout. Returns whether the layouts agree.
pub async fn ensure(
    db: &Db,
    session_id: i64,
    sample_rate_hz: f64,
    channels_json: &str,
    now_ms: i64,
) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES (?, ?, ?, ?) ON CONFLICT (session_id) DO NOTHING",
        session_id,
        sample_rate_hz,
        channels_json,
        now_ms
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES ($1, $2, $3, $4) ON CONFLICT (session_id) DO NOTHING",
    )
    .bind(session_id)
    .bind(sample_rate_hz)
    .bind(channels_json)
    .bind(now_ms)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    let (rate, channels): (f64, String) = on_pool!(turn.pool(), |db| sqlx::query_as(
        "SELECT sample_rate_hz, channels FROM recordings WHERE session_id = $1"
    )
    .bind(session_id)
    .fetch_one(db)
    .await)?;
    Ok(rate == sample_rate_hz && channels == channels_json)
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
    db: &Db,
    session_id: i64,
    seq: i64,
    first_sample: i64,
    n_samples: i64,
    data: &[u8],
    now_ms: i64,
) -> sqlx::Result<Stored> {
    let turn = db.writing().await;
    let done = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "INSERT INTO recording_blocks (session_id, seq, first_sample, n_samples, data, received_ms) VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (session_id, seq) DO NOTHING",
        session_id,
        seq,
        first_sample,
        n_samples,
        data,
        now_ms
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "INSERT INTO recording_blocks (session_id, seq, first_sample, n_samples, data, received_ms) VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (session_id, seq) DO NOTHING",
    )
    .bind(session_id)
    .bind(seq)
    .bind(first_sample)
    .bind(n_samples)
    .bind(data)
    .bind(now_ms)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(if done == 1 {
        Stored::New
    } else {
        Stored::Duplicate
    })
}

/// Outcome of one batch of [`store_batches`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BatchOutcome {
    Stored(Stored),
    /// The session's recording has another sample rate or channel layout.
    LayoutMismatch,
    /// The batch breaks the stream's continuity rules (docs/protocol.md, "Telemetry rules"):
    /// `field` names the frame field, `reason` the limit. Nothing of it was stored.
    Refused {
        field: &'static str,
        reason: String,
    },
}

/// How far a block may end ahead of the session's clock: its samples may reach at most
/// `(elapsed since start + this) × rate` (covers the agent's 2 s restart offset and clock
/// skew; bounds a `first_sample` jump).
pub const MAX_LEAD_S: f64 = 60.0;

/// After the stop, a block is still taken when it *starts* at most this long after the stop on
/// the session's clock (`first_sample / rate ≤ ended − started + this`): the agent's last
/// partial batch and what its spool kept while it was offline were recorded before the stop
/// reached it; samples recorded later are refused.
pub const STOP_GRACE_S: f64 = 2.0;

/// What the continuity rules need of one session, read once per group for every session in
/// it (two statements per group instead of three per batch: the writer's statements are
/// serial round trips to SQLite's thread, and at 500 agents they were its whole budget), then
/// advanced in memory by each block the group stores.
#[derive(Debug, Clone)]
struct Stream {
    state: String,
    started_ms: Option<i64>,
    ended_ms: Option<i64>,
    /// `(seq, first_sample + n_samples)` of the last stored block (in this transaction).
    last: Option<(i64, i64)>,
}

/// Rows of [`streams`]: `(id, state, started_ms, ended_ms)` of each session, and
/// `(session_id, seq, end)` of its last stored block.
type StreamRows = (
    Vec<(i64, String, Option<i64>, Option<i64>)>,
    Vec<(i64, i64, i64)>,
);

/// [`StreamRows`] on SQLite: the ids as one JSON array (`json_each`), one statement each.
async fn stream_rows_sqlite(
    tx: &mut SqliteConnection,
    session_ids: &[i64],
) -> sqlx::Result<StreamRows> {
    let ids = serde_json::Value::from(session_ids.to_vec()).to_string();
    let sessions = sqlx::query_as(
        "SELECT id, state, started_ms, ended_ms FROM sessions WHERE id IN (SELECT value FROM json_each($1))",
    )
    .bind(&ids)
    .fetch_all(&mut *tx)
    .await?;
    let last = sqlx::query_as(
        "SELECT s.value, b.seq, b.first_sample + b.n_samples FROM json_each($1) s \
         JOIN recording_blocks b ON b.session_id = s.value \
         AND b.seq = (SELECT MAX(seq) FROM recording_blocks WHERE session_id = s.value)",
    )
    .bind(&ids)
    .fetch_all(&mut *tx)
    .await?;
    Ok((sessions, last))
}

/// [`StreamRows`] on PostgreSQL: the ids as one `BIGINT[]`.
async fn stream_rows_postgres(
    tx: &mut PgConnection,
    session_ids: &[i64],
) -> sqlx::Result<StreamRows> {
    let sessions =
        sqlx::query_as("SELECT id, state, started_ms, ended_ms FROM sessions WHERE id = ANY($1)")
            .bind(session_ids)
            .fetch_all(&mut *tx)
            .await?;
    let last = sqlx::query_as(
        "SELECT s.id, b.seq, b.first_sample + b.n_samples FROM unnest($1::BIGINT[]) AS s (id) \
         JOIN recording_blocks b ON b.session_id = s.id \
         AND b.seq = (SELECT MAX(seq) FROM recording_blocks WHERE session_id = s.id)",
    )
    .bind(session_ids)
    .fetch_all(&mut *tx)
    .await?;
    Ok((sessions, last))
}

/// The [`Stream`] of each session of `rows` ([`StreamRows`]).
fn streams((sessions, last): StreamRows) -> HashMap<i64, Stream> {
    let mut out: HashMap<i64, Stream> = sessions
        .into_iter()
        .map(|(id, state, started_ms, ended_ms)| {
            (
                id,
                Stream {
                    state,
                    started_ms,
                    ended_ms,
                    last: None,
                },
            )
        })
        .collect();
    for (id, seq, end) in last {
        if let Some(st) = out.get_mut(&id) {
            st.last = Some((seq, end));
        }
    }
    out
}

/// Continuity of one new block against its session's [`Stream`]: the session has started;
/// `seq` is above every stored seq; `first_sample` is at or after the end of the last stored
/// block; the block ends within [`MAX_LEAD_S`] of the session's elapsed time at the block's
/// rate; after the stop, it starts before the stop (within [`STOP_GRACE_S`]).
fn continuity(st: &Stream, b: &NewBatch, now_ms: i64) -> Option<(&'static str, String)> {
    let state = &st.state;
    let Some(started_ms) = st.started_ms else {
        return Some((
            "session_id",
            format!("the session is {state} and has not started: no telemetry yet"),
        ));
    };
    if state != "running" {
        let stop_s = (st.ended_ms.unwrap_or(now_ms) - started_ms).max(0) as f64 / 1000.0;
        let first_s = b.first_sample as f64 / b.sample_rate_hz;
        if first_s > stop_s + STOP_GRACE_S {
            return Some((
                "first_sample",
                format!(
                    "the session is {state}: it stopped {stop_s:.3} s after its start, this block starts at {first_s:.3} s (at most {STOP_GRACE_S} s after the stop)"
                ),
            ));
        }
    }
    if let Some((last_seq, end)) = st.last {
        if b.seq <= last_seq {
            return Some((
                "seq",
                format!(
                    "seq {} is not after the last stored seq {last_seq} (seq must increase)",
                    b.seq
                ),
            ));
        }
        if b.first_sample < end {
            return Some((
                "first_sample",
                format!(
                    "first_sample {} overlaps the stored samples (the previous block ends at {end}; first_sample must be >= {end})",
                    b.first_sample
                ),
            ));
        }
    }
    let elapsed_s = (now_ms - started_ms).max(0) as f64 / 1000.0;
    let max_end = ((elapsed_s + MAX_LEAD_S) * b.sample_rate_hz).ceil();
    let block_end = b.first_sample.saturating_add(b.n_samples);
    if block_end as f64 > max_end {
        return Some((
            "first_sample",
            format!(
                "first_sample {} + n_samples {} = {block_end} is beyond the session's clock: at most {max_end} ({elapsed_s:.1} s since start + {MAX_LEAD_S} s at {} Hz)",
                b.first_sample, b.n_samples, b.sample_rate_hz
            ),
        ));
    }
    None
}

/// One telemetry batch to store: the recording's layout (fixed by the session's first batch)
/// and one encoded block.
#[derive(Debug, Clone)]
pub struct NewBatch {
    pub session_id: i64,
    pub sample_rate_hz: f64,
    /// JSON array of the channel names.
    pub channels_json: String,
    pub seq: i64,
    pub first_sample: i64,
    pub n_samples: i64,
    pub data: Vec<u8>,
}

/// Layouts `(sample_rate_hz, channels_json)` of recordings known to be committed, by session.
/// A recording's layout never changes once created, so a cached entry stays true; it saves
/// the ensure-and-compare statements on every batch after a session's first.
pub type KnownLayouts = HashMap<i64, (f64, String)>;

/// Why [`store_batches`] stored nothing.
#[derive(Debug, thiserror::Error)]
pub enum GroupError {
    /// The statements of `batches[index]` failed; the transaction was rolled back.
    #[error("storing batch {index} of the group failed: {source}")]
    Batch { index: usize, source: sqlx::Error },
    /// Beginning or committing the transaction failed.
    #[error("the group's transaction failed: {0}")]
    Transaction(sqlx::Error),
}

/// The ingest writer's connection. SQLite: a connection of its own, detached from the pool
/// (so the pool keeps all its connections for requests), with automatic WAL checkpoints
/// **off**: a checkpoint copies the WAL into the database file and syncs it inside whichever
/// commit crosses the threshold, which would stall a whole group of acks; [`checkpoint_wal`]
/// does it off the commit path instead. PostgreSQL: a pooled connection per group.
#[derive(Debug)]
pub enum IngestConnection {
    Sqlite(SqliteConnection),
    Postgres(PgPool),
}

pub async fn ingest_connection(db: &Db) -> sqlx::Result<IngestConnection> {
    match db.write_pool() {
        Pool::Sqlite(pool) => {
            let mut conn = pool.acquire().await?.detach();
            sqlx::query("PRAGMA wal_autocheckpoint = 0")
                .execute(&mut conn)
                .await?;
            Ok(IngestConnection::Sqlite(conn))
        }
        Pool::Postgres(pool) => Ok(IngestConnection::Postgres(pool.clone())),
    }
}

/// Copy committed WAL content into the database file without blocking writers or readers
/// (`PRAGMA wal_checkpoint(PASSIVE)`). Returns (busy, WAL frames, frames checkpointed); on
/// PostgreSQL, which checkpoints by itself, `None`.
pub async fn checkpoint_wal(db: &Db) -> sqlx::Result<Option<(i64, i64, i64)>> {
    match db.write_pool() {
        Pool::Sqlite(pool) => {
            sqlx::query_as::<_, (i64, i64, i64)>("PRAGMA wal_checkpoint(PASSIVE)")
                .fetch_one(pool)
                .await
                .map(Some)
        }
        Pool::Postgres(_) => Ok(None),
    }
}

/// The body of [`store_batches`] in transaction `$tx`, once per backend (the statements are
/// the same `$N` SQL on both; `$stream_rows` reads the group's [`StreamRows`]).
macro_rules! store_batches_in {
    ($tx:ident, $stream_rows:ident, $batches:ident, $known:ident, $now_ms:ident) => {{
        let mut $tx = $tx;
        let (batches, known, now_ms) = ($batches, $known, $now_ms);
            let mut outcomes = Vec::with_capacity(batches.len());
            let mut learned: Vec<(i64, f64, &str)> = Vec::new();
            let mut ids: Vec<i64> = batches.iter().map(|b| b.session_id).collect();
            ids.sort_unstable();
            ids.dedup();
            let mut streams = streams(
                $stream_rows(&mut $tx, &ids)
                    .await
                    .map_err(GroupError::Transaction)?,
            );
            for (index, b) in batches.iter().enumerate() {
                let fail = |source| GroupError::Batch { index, source };
                // A resend of a stored block is acknowledged again (also after the stop); the same
                // seq with other samples is refused. Only a seq at or below the last stored one can
                // be stored already.
                let maybe_stored = streams
                    .get(&b.session_id)
                    .and_then(|st| st.last)
                    .is_some_and(|(last_seq, _)| b.seq <= last_seq);
                let stored = if maybe_stored {
                    // Whether the stored block with this (session, seq) is the same block.
                    let row: Option<(i64, i64, Vec<u8>)> = sqlx::query_as(
                        "SELECT first_sample, n_samples, data FROM recording_blocks WHERE session_id = $1 AND seq = $2",
                    )
                    .bind(b.session_id)
                    .bind(b.seq)
                    .fetch_optional(&mut *$tx)
                    .await
                    .map_err(fail)?;
                    row.map(|(first, n, data)| first == b.first_sample && n == b.n_samples && data == b.data)
                } else {
                    None
                };
                match stored {
                    Some(true) => {
                        outcomes.push(BatchOutcome::Stored(Stored::Duplicate));
                        continue;
                    }
                    Some(false) => {
                        outcomes.push(BatchOutcome::Refused {
                            field: "seq",
                            reason: format!(
                                "seq {} is already stored with other samples (first_sample, n_samples or data differ)",
                                b.seq
                            ),
                        });
                        continue;
                    }
                    None => {}
                }
                // A missing session fails at the insert (foreign key), as before.
                if let Some(st) = streams.get(&b.session_id)
                    && let Some((field, reason)) = continuity(st, b, now_ms)
                {
                    outcomes.push(BatchOutcome::Refused { field, reason });
                    continue;
                }
                let layout = match known.get(&b.session_id) {
                    Some((rate, channels)) => Some((*rate, channels.as_str())),
                    None => learned
                        .iter()
                        .find(|(s, _, _)| *s == b.session_id)
                        .map(|(_, rate, channels)| (*rate, *channels)),
                };
                let same = match layout {
                    Some((rate, channels)) => rate == b.sample_rate_hz && channels == b.channels_json,
                    None => {
                        sqlx::query(
                            "INSERT INTO recordings (session_id, sample_rate_hz, channels, created_ms) VALUES ($1, $2, $3, $4) ON CONFLICT (session_id) DO NOTHING",
                        )
                        .bind(b.session_id)
                        .bind(b.sample_rate_hz)
                        .bind(&b.channels_json)
                        .bind(now_ms)
                        .execute(&mut *$tx)
                        .await
                        .map_err(fail)?;
                        let (rate, channels): (f64, String) = sqlx::query_as(
                            "SELECT sample_rate_hz, channels FROM recordings WHERE session_id = $1",
                        )
                        .bind(b.session_id)
                        .fetch_one(&mut *$tx)
                        .await
                        .map_err(fail)?;
                        let same = rate == b.sample_rate_hz && channels == b.channels_json;
                        if same {
                            learned.push((b.session_id, b.sample_rate_hz, b.channels_json.as_str()));
                        }
                        same
                    }
                };
                if !same {
                    outcomes.push(BatchOutcome::LayoutMismatch);
                    continue;
                }
                let done = sqlx::query(
                    "INSERT INTO recording_blocks (session_id, seq, first_sample, n_samples, data, received_ms) VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (session_id, seq) DO NOTHING",
                )
                .bind(b.session_id)
                .bind(b.seq)
                .bind(b.first_sample)
                .bind(b.n_samples)
                .bind(&b.data)
                .bind(now_ms)
                .execute(&mut *$tx)
                .await
                .map_err(fail)?
                .rows_affected();
                if let Some(st) = streams.get_mut(&b.session_id) {
                    st.last = Some((b.seq, b.first_sample.saturating_add(b.n_samples)));
                }
                outcomes.push(BatchOutcome::Stored(if done == 1 {
                    Stored::New
                } else {
                    Stored::Duplicate
                }));
            }
            $tx.commit().await.map_err(GroupError::Transaction)?;
            for (session_id, rate, channels) in learned {
                known.insert(session_id, (rate, channels.to_owned()));
            }
            Ok(outcomes)
    }};
}

/// Store `batches` in **one** `BEGIN IMMEDIATE` transaction: per batch, create the session's
/// recording if needed, check the layout, recognise a resend (a (session, seq) already stored
/// with the same block is a duplicate, not stored again; also within the group; with another
/// block it is refused), check continuity (`continuity`: running session, increasing seq, no
/// overlap, bounded lead), insert the block. When this returns `Ok`, every
/// `Stored` outcome is committed (acks may follow); on `Err` nothing was stored. `known` is
/// used and, after the commit, extended with the recordings seen.
pub async fn store_batches(
    conn: &mut IngestConnection,
    batches: &[&NewBatch],
    known: &mut KnownLayouts,
    now_ms: i64,
) -> Result<Vec<BatchOutcome>, GroupError> {
    match conn {
        IngestConnection::Sqlite(conn) => {
            let tx = conn
                .begin_with(super::BEGIN_WRITE)
                .await
                .map_err(GroupError::Transaction)?;
            store_batches_in!(tx, stream_rows_sqlite, batches, known, now_ms)
        }
        IngestConnection::Postgres(pool) => {
            let tx = pool.begin_write().await.map_err(GroupError::Transaction)?;
            store_batches_in!(tx, stream_rows_postgres, batches, known, now_ms)
        }
    }
}

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct BlockRow {
    pub seq: i64,
    pub first_sample: i64,
    pub n_samples: i64,
    pub data: Vec<u8>,
}

/// The session's blocks in sequence order.
pub async fn blocks(db: &Db, session_id: i64) -> sqlx::Result<Vec<BlockRow>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        BlockRow,
        "SELECT seq, first_sample, n_samples, data FROM recording_blocks WHERE session_id = ? ORDER BY seq",
        session_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, BlockRow>(
        "SELECT seq, first_sample, n_samples, data FROM recording_blocks WHERE session_id = $1 ORDER BY seq",
    )
    .bind(session_id)
    .fetch_all(db)
    .await,
    }
}

/// The highest stored sequence number, for resuming after a restart.
pub async fn last_seq(db: &Db, session_id: i64) -> sqlx::Result<Option<i64>> {
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_scalar!(
                r#"SELECT MAX(seq) AS "seq: i64" FROM recording_blocks WHERE session_id = ?"#,
                session_id
            )
            .fetch_one(db)
            .await
        }
        Pool::Postgres(db) => {
            sqlx::query_scalar("SELECT MAX(seq) AS seq FROM recording_blocks WHERE session_id = $1")
                .bind(session_id)
                .fetch_one(db)
                .await
        }
    }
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
pub async fn block_summary(db: &Db, session_id: i64) -> sqlx::Result<BlockSummary> {
    let (blocks, distinct_seqs, samples, min_first_sample, end_sample) = on_pool!(
        db.read(),
        |db| {
            sqlx::query_as::<_, (i64, i64, i64, i64, i64)>(
            "SELECT COUNT(*), COUNT(DISTINCT seq), CAST(COALESCE(SUM(n_samples), 0) AS BIGINT), COALESCE(MIN(first_sample), 0), COALESCE(MAX(first_sample + n_samples), 0) FROM recording_blocks WHERE session_id = $1",
        )
        .bind(session_id)
        .fetch_one(db)
        .await
        }
    )?;
    Ok(BlockSummary {
        blocks,
        distinct_seqs,
        samples,
        min_first_sample,
        end_sample,
    })
}

/// Stored telemetry over every recording: (blocks, samples, bytes of block data).
pub async fn storage(db: &Db) -> sqlx::Result<(i64, i64, i64)> {
    on_pool!(db.read(), |db| {
        sqlx::query_as::<_, (i64, i64, i64)>(
        "SELECT COUNT(*), CAST(COALESCE(SUM(n_samples), 0) AS BIGINT), CAST(COALESCE(SUM(LENGTH(data)), 0) AS BIGINT) FROM recording_blocks",
    )
    .fetch_one(db)
    .await
    })
}

/// Every stored block's data, by session and sequence (benchmarks of the block codec).
pub async fn all_block_data(db: &Db) -> sqlx::Result<Vec<Vec<u8>>> {
    on_pool!(db.read(), |db| sqlx::query_scalar::<_, Vec<u8>>(
        "SELECT data FROM recording_blocks ORDER BY session_id, seq"
    )
    .fetch_all(db)
    .await)
}

/// The patient's TOOL sessions of the task that have a recording, newest first, at most
/// `limit`.
pub async fn recorded_tool_sessions(
    db: &Db,
    patient_id: i64,
    task_id: i64,
    limit: i64,
) -> sqlx::Result<Vec<i64>> {
    on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT s.id FROM sessions s JOIN recordings r ON r.session_id = s.id \
         WHERE s.patient_id = $1 AND s.task_id = $2 AND s.kind = 'TOOL' \
         ORDER BY COALESCE(s.started_ms, s.scheduled_start_ms) DESC, s.id DESC LIMIT $3",
    )
    .bind(patient_id)
    .bind(task_id)
    .bind(limit)
    .fetch_all(db)
    .await)
}
