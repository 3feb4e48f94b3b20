//! Work that runs off the request path: the identification job of a finished TIL session
//! ([`identification`]), the live identification of a running one ([`live_identification`])
//! and the scheduler of automatic TOOL sessions ([`scheduler`]). Long computations run on tokio's blocking pool
//! (`spawn_blocking`), never on the async runtime's workers. Owns no SQL (that is
//! [`crate::db`]) and no HTTP types; the job is queued by the clinic's `SessionStopped` event
//! ([`identification::Trigger`]) or by `POST /sessions/{id}/identify`.

pub mod identification;
pub mod live_identification;
pub mod scheduler;

use crate::db::Db;

/// Restart the jobs that were pending when the server last stopped.
pub async fn resume_pending(db: &Db) {
    match crate::db::identification_jobs::pending(db).await {
        Ok(ids) => {
            for id in ids {
                identification::spawn(db.clone(), id);
            }
        }
        Err(e) => tracing::warn!(error = %e, "cannot list pending identification jobs"),
    }
}
