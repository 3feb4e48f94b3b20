//! Group commit of telemetry: one writer task stores the batches of every agent connection.
//!
//! A connection hands its decoded, encoded batch to [`Ingest::store`] and waits for the
//! outcome before it acks (and before it reads its next message, as before). The writer takes
//! the first waiting batch and every other batch already queued (up to
//! [`IngestSettings::max_group_batches`] / [`IngestSettings::max_group_bytes`]) and stores
//! them in **one** `BEGIN IMMEDIATE` transaction (`db::recordings::store_batches`); only
//! after that commit does any of them get its outcome. So the WAL is synced once per group
//! instead of once per batch, while "ack only after commit" and the (session, seq) dedupe hold
//! per batch exactly as before. No timer: a group is whatever arrived while the previous
//! commit ran, so an idle server commits a lone batch at once.
//!
//! Each group is one turn among the database's writers ([`crate::db::Db::writing`]): REST
//! writes queue with the groups, first come first served, instead of losing SQLite's
//! busy-wait race to back-to-back group commits.
//!
//! The writer has a connection of its own with automatic WAL checkpoints off; a checkpointer
//! task copies the WAL into the database file (`PRAGMA wal_checkpoint(PASSIVE)`, which blocks
//! no writer) every [`IngestSettings::checkpoint_interval`] after commits, so no group of acks
//! waits for a checkpoint.
//!
//! A batch whose statements fail is answered with the error (its connection closes with 1011
//! and the agent resends) and the rest of the group is retried in a new transaction without
//! it; a failed commit fails every batch of the group (nothing of it was stored).
//!
//! Owns the writer task and its queue. Must not own SQL (in `crate::db::recordings`) or the
//! protocol (in [`super::conn`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::db::Db;
use crate::db::recordings::IngestConnection;
use tokio::sync::{mpsc, oneshot};

use crate::db;
use crate::db::recordings::{BatchOutcome, GroupError, KnownLayouts, NewBatch};
use crate::metrics::Metrics;

/// Limits of one group commit.
#[derive(Debug, Clone, Copy)]
pub struct IngestSettings {
    /// Batches queued for the writer before connections wait to enqueue.
    pub queue: usize,
    /// Most batches in one transaction.
    pub max_group_batches: usize,
    /// Most block bytes in one transaction (a group always takes at least one batch).
    pub max_group_bytes: usize,
    /// How often the WAL is checkpointed while batches are being committed. Few large
    /// checkpoints disturb the commits' syncs less than many small ones (bench-ingest, 100
    /// agents: ack p99 43 ms at 0.5 s, 5 ms at 5 s); the WAL grows by what is committed in
    /// one interval (≈ 17 MiB at 100 agents).
    pub checkpoint_interval: Duration,
}

impl Default for IngestSettings {
    fn default() -> Self {
        Self {
            queue: 1024,
            max_group_batches: 512,
            max_group_bytes: 32 << 20,
            checkpoint_interval: Duration::from_secs(5),
        }
    }
}

/// Why a batch was not stored.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct IngestError(Arc<str>);

type Reply = oneshot::Sender<Result<BatchOutcome, IngestError>>;

/// Handle to the writer task; cheap to clone. The task ends when the last handle is dropped.
#[derive(Debug, Clone)]
pub struct Ingest {
    tx: mpsc::Sender<(NewBatch, Reply)>,
}

impl Ingest {
    /// Start the writer on the current tokio runtime.
    pub fn spawn(db: Db, settings: IngestSettings, metrics: Arc<Metrics>) -> Self {
        let (tx, rx) = mpsc::channel(settings.queue.max(1));
        let commits = Arc::new(AtomicU64::new(0));
        tokio::spawn(checkpointer(
            db.clone(),
            settings.checkpoint_interval,
            commits.clone(),
            tx.downgrade(),
        ));
        tokio::spawn(writer(db, settings, metrics, commits, rx));
        Self { tx }
    }

    /// Store one batch; returns once its group is committed (or failed).
    pub async fn store(&self, batch: NewBatch) -> Result<BatchOutcome, IngestError> {
        let (reply, outcome) = oneshot::channel();
        self.tx
            .send((batch, reply))
            .await
            .map_err(|_| IngestError("the ingest writer has stopped".into()))?;
        outcome
            .await
            .map_err(|_| IngestError("the ingest writer dropped the batch".into()))?
    }
}

/// Checkpoint the WAL after commits, until the writer's queue is gone.
async fn checkpointer(
    db: Db,
    interval: Duration,
    commits: Arc<AtomicU64>,
    alive: mpsc::WeakSender<(NewBatch, Reply)>,
) {
    let mut tick = tokio::time::interval(interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut done = 0;
    loop {
        tick.tick().await;
        let now = commits.load(Ordering::Relaxed);
        if now != done {
            done = now;
            if let Err(e) = db::recordings::checkpoint_wal(&db).await {
                tracing::warn!(error = %e, "WAL checkpoint failed");
            }
        }
        if alive.upgrade().is_none() {
            // Last one, so that nothing committed stays only in the WAL.
            if commits.load(Ordering::Relaxed) != done {
                let _ = db::recordings::checkpoint_wal(&db).await;
            }
            return;
        }
    }
}

async fn writer(
    db: Db,
    settings: IngestSettings,
    metrics: Arc<Metrics>,
    commits: Arc<AtomicU64>,
    mut rx: mpsc::Receiver<(NewBatch, Reply)>,
) {
    let mut known = KnownLayouts::new();
    let mut conn: Option<IngestConnection> = None;
    let mut group: Vec<(NewBatch, Reply)> = Vec::new();
    while let Some(first) = rx.recv().await {
        // Our turn among the database's writers (REST writes queue with us, first come first
        // served); what arrives while we wait joins this group.
        let turn = db.writing().await;
        let mut bytes = first.0.data.len();
        group.push(first);
        while group.len() < settings.max_group_batches && bytes < settings.max_group_bytes {
            let Ok(next) = rx.try_recv() else {
                break;
            };
            bytes += next.0.data.len();
            group.push(next);
        }
        if conn.is_none() {
            match db::recordings::ingest_connection(&db).await {
                Ok(c) => conn = Some(c),
                Err(e) => {
                    tracing::error!(error = %e, "no database connection for telemetry");
                    let e = IngestError(e.to_string().into());
                    for (_, reply) in group.drain(..) {
                        let _ = reply.send(Err(e.clone()));
                    }
                    continue;
                }
            }
        }
        let Some(c) = conn.as_mut() else {
            continue;
        };
        match commit_group(c, &mut known, &mut group).await {
            Committed::Yes => {
                metrics.link.ingest_commits.inc();
                commits.fetch_add(1, Ordering::Relaxed);
            }
            Committed::No => {}
            // A fresh connection for the next group.
            Committed::TransactionFailed => conn = None,
        }
        drop(turn);
    }
}

enum Committed {
    Yes,
    No,
    TransactionFailed,
}

/// Store `group` (emptied on return), answering every batch.
async fn commit_group(
    conn: &mut IngestConnection,
    known: &mut KnownLayouts,
    group: &mut Vec<(NewBatch, Reply)>,
) -> Committed {
    loop {
        let batches: Vec<&NewBatch> = group.iter().map(|(b, _)| b).collect();
        match db::recordings::store_batches(conn, &batches, known, db::now_ms()).await {
            Ok(outcomes) => {
                for ((_, reply), outcome) in group.drain(..).zip(outcomes) {
                    let _ = reply.send(Ok(outcome));
                }
                return Committed::Yes;
            }
            Err(GroupError::Batch { index, source }) => {
                let (bad, reply) = group.remove(index);
                tracing::error!(session_id = bad.session_id, seq = bad.seq, error = %source, "storing a telemetry batch failed");
                known.remove(&bad.session_id);
                let _ = reply.send(Err(IngestError(source.to_string().into())));
                if group.is_empty() {
                    return Committed::No;
                }
            }
            Err(GroupError::Transaction(e)) => {
                let e = IngestError(e.to_string().into());
                for (_, reply) in group.drain(..) {
                    let _ = reply.send(Err(e.clone()));
                }
                return Committed::TransactionFailed;
            }
        }
    }
}
