//! Work that runs off the request path: the identification job of a finished TIL session
//! ([`identification`]). Long computations run on tokio's blocking pool
//! (`spawn_blocking`), never on the async runtime's workers. Owns no SQL (that is
//! [`crate::db`]) and no HTTP types.

pub mod identification;

use crate::AppState;

/// Restart the jobs that were pending when the server last stopped.
pub async fn resume_pending(state: &AppState) {
    match crate::db::identification_jobs::pending(&state.db).await {
        Ok(ids) => {
            for id in ids {
                identification::spawn(state.clone(), id);
            }
        }
        Err(e) => tracing::warn!(error = %e, "cannot list pending identification jobs"),
    }
}
