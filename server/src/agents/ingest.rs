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
//! A batch whose statements fail is answered with the error (its connection closes with 1011
//! and the agent resends) and the rest of the group is retried in a new transaction without
//! it; a failed commit fails every batch of the group (nothing of it was stored).
//!
//! Owns the writer task and its queue. Must not own SQL (in `crate::db::recordings`) or the
//! protocol (in [`super::conn`]).

use std::sync::Arc;

use sqlx::SqlitePool;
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
}

impl Default for IngestSettings {
    fn default() -> Self {
        Self {
            queue: 1024,
            max_group_batches: 512,
            max_group_bytes: 32 << 20,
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
    pub fn spawn(db: SqlitePool, settings: IngestSettings, metrics: Arc<Metrics>) -> Self {
        let (tx, rx) = mpsc::channel(settings.queue.max(1));
        tokio::spawn(writer(db, settings, metrics, rx));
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

async fn writer(
    db: SqlitePool,
    settings: IngestSettings,
    metrics: Arc<Metrics>,
    mut rx: mpsc::Receiver<(NewBatch, Reply)>,
) {
    let mut known = KnownLayouts::new();
    let mut group: Vec<(NewBatch, Reply)> = Vec::new();
    while let Some(first) = rx.recv().await {
        let mut bytes = first.0.data.len();
        group.push(first);
        while group.len() < settings.max_group_batches && bytes < settings.max_group_bytes {
            let Ok(next) = rx.try_recv() else {
                break;
            };
            bytes += next.0.data.len();
            group.push(next);
        }
        if commit_group(&db, &mut known, &mut group).await {
            metrics.link.ingest_commits.inc();
        }
    }
}

/// Store `group` (emptied on return), answering every batch. Whether a transaction committed.
async fn commit_group(
    db: &SqlitePool,
    known: &mut KnownLayouts,
    group: &mut Vec<(NewBatch, Reply)>,
) -> bool {
    loop {
        let batches: Vec<&NewBatch> = group.iter().map(|(b, _)| b).collect();
        match db::recordings::store_batches(db, &batches, known, db::now_ms()).await {
            Ok(outcomes) => {
                for ((_, reply), outcome) in group.drain(..).zip(outcomes) {
                    let _ = reply.send(Ok(outcome));
                }
                return true;
            }
            Err(GroupError::Batch { index, source }) => {
                let (bad, reply) = group.remove(index);
                tracing::error!(session_id = bad.session_id, seq = bad.seq, error = %source, "storing a telemetry batch failed");
                known.remove(&bad.session_id);
                let _ = reply.send(Err(IngestError(source.to_string().into())));
                if group.is_empty() {
                    return false;
                }
            }
            Err(GroupError::Transaction(e)) => {
                let e = IngestError(e.to_string().into());
                for (_, reply) in group.drain(..) {
                    let _ = reply.send(Err(e.clone()));
                }
                return false;
            }
        }
    }
}
