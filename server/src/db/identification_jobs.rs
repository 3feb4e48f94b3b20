//! Identification jobs (one per TIL session; pending → done | failed) and the details of the
//! identifications they file (`identifications.reliable`, `identifications.details`).
//! Written by [`crate::jobs`], read by the API.

use super::{BeginWrite, Db, Pool, on_pool};

#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct Job {
    pub session_id: i64,
    pub status: String,
    pub error_code: Option<String>,
    pub error_message: Option<String>,
    pub error_field: Option<String>,
    pub prescription_id: Option<i64>,
    pub derivation: Option<String>,
    pub requested_ms: i64,
    pub finished_ms: Option<i64>,
}

/// Claim the job of `session_id`: creates it as pending, or turns a failed one pending again.
/// `true` if the caller now owns a pending job and must run it; `false` if it is already
/// pending or done (nothing to do: re-requests never duplicate work).
pub async fn claim(db: &Db, session_id: i64, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let claimed = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query_scalar!(
        r#"INSERT INTO identification_jobs (session_id, status, requested_ms) VALUES (?1, 'pending', ?2)
           ON CONFLICT (session_id) DO UPDATE SET status = 'pending', error_code = NULL,
             error_message = NULL, error_field = NULL, requested_ms = ?2, finished_ms = NULL
           WHERE identification_jobs.status = 'failed'
           RETURNING session_id AS "session_id!""#,
        session_id,
        now_ms
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_scalar(
        "INSERT INTO identification_jobs (session_id, status, requested_ms) VALUES ($1, 'pending', $2)
           ON CONFLICT (session_id) DO UPDATE SET status = 'pending', error_code = NULL,
             error_message = NULL, error_field = NULL, requested_ms = $2, finished_ms = NULL
           WHERE identification_jobs.status = 'failed'
           RETURNING session_id AS session_id",
    )
    .bind(session_id)
    .bind(now_ms)
    .fetch_optional(db)
    .await,
    }?;
    Ok(claimed.is_some())
}

pub async fn get(db: &Db, session_id: i64) -> sqlx::Result<Option<Job>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Job,
        r#"SELECT session_id AS "session_id!", status, error_code, error_message, error_field, prescription_id, derivation, requested_ms, finished_ms
           FROM identification_jobs WHERE session_id = ?"#,
        session_id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Job>(
        "SELECT session_id AS session_id, status, error_code, error_message, error_field, prescription_id, derivation, requested_ms, finished_ms
           FROM identification_jobs WHERE session_id = $1",
    )
    .bind(session_id)
    .fetch_optional(db)
    .await,
    }
}

/// Sessions whose job is pending (to resume after a restart).
pub async fn pending(db: &Db) -> sqlx::Result<Vec<i64>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_scalar!(
        r#"SELECT session_id AS "session_id!" FROM identification_jobs WHERE status = 'pending' ORDER BY requested_ms"#
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_scalar(
        "SELECT session_id AS session_id FROM identification_jobs WHERE status = 'pending' ORDER BY requested_ms",
    )
    .fetch_all(db)
    .await,
    }
}

pub async fn fail(
    db: &Db,
    session_id: i64,
    code: &str,
    message: &str,
    field: Option<&str>,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "UPDATE identification_jobs SET status = 'failed', error_code = ?, error_message = ?, error_field = ?, finished_ms = ? WHERE session_id = ? AND status = 'pending'",
        code,
        message,
        field,
        now_ms,
        session_id
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "UPDATE identification_jobs SET status = 'failed', error_code = $1, error_message = $2, error_field = $3, finished_ms = $4 WHERE session_id = $5 AND status = 'pending'",
    )
    .bind(code)
    .bind(message)
    .bind(field)
    .bind(now_ms)
    .bind(session_id)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(())
}

/// The details of one stored identification (after [`super::identifications::upsert`]).
pub async fn set_details(
    db: &Db,
    identification_id: i64,
    reliable: bool,
    details_json: &str,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let reliable = i64::from(reliable);
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "UPDATE identifications SET reliable = ?, details = ? WHERE id = ?",
            reliable,
            details_json,
            identification_id
        )
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
        Pool::Postgres(db) => {
            sqlx::query("UPDATE identifications SET reliable = $1, details = $2 WHERE id = $3")
                .bind(reliable)
                .bind(details_json)
                .bind(identification_id)
                .execute(db)
                .await
                .map(|r| r.rows_affected())
        }
    }?;
    Ok(())
}

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Details {
    pub id: i64,
    pub reliable: Option<i64>,
    pub details: Option<String>,
}

pub async fn details_for_session(db: &Db, session_id: i64) -> sqlx::Result<Vec<Details>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Details,
        r#"SELECT id AS "id!", reliable, details FROM identifications WHERE session_id = ? ORDER BY axis, method"#,
        session_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Details>(
        "SELECT id AS id, reliable, details FROM identifications WHERE session_id = $1 ORDER BY axis, method",
    )
    .bind(session_id)
    .fetch_all(db)
    .await,
    }
}

/// File the job's proposed prescription as the patient's next version and mark the job done,
/// in one transaction. Returns the prescription id, or `None` (nothing written) when the job
/// is no longer pending (another run finished first).
pub async fn finish_with_prescription(
    db: &Db,
    session_id: i64,
    p: &super::prescriptions::NewPrescription<'_>,
    derivation_json: &str,
    now_ms: i64,
) -> sqlx::Result<Option<i64>> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| {
        let mut tx = db.begin_write().await?;
        let still_pending: Option<i64> = sqlx::query_scalar(
        "SELECT session_id AS session_id FROM identification_jobs WHERE session_id = $1 AND status = 'pending'",
    )
    .bind(session_id)
        .fetch_optional(&mut *tx)
        .await?;
        if still_pending.is_none() {
            return Ok(None);
        }
        let prescription_id = super::prescriptions::insert_proposed!(tx, p, now_ms);
        sqlx::query(
        "UPDATE identification_jobs SET status = 'done', prescription_id = $1, derivation = $2, finished_ms = $3 WHERE session_id = $4 AND status = 'pending'",
    )
    .bind(prescription_id)
    .bind(derivation_json)
    .bind(now_ms)
    .bind(session_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Some(prescription_id))
    })
}
