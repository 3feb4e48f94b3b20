//! Versioned prescriptions (desired impedance for a patient's robot).

use super::{BeginWrite, Db, Pool, on_pool};

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Prescription {
    pub id: i64,
    pub patient_id: i64,
    pub task_id: i64,
    pub version: i64,
    pub status: String,
    pub impedance: String,
    pub z_d: Option<String>,
    pub source_session_id: Option<i64>,
    pub passive: i64,
    pub zeta_min: f64,
    pub created_by: i64,
    pub created_ms: i64,
    pub approved_by: Option<i64>,
    pub approved_ms: Option<i64>,
    pub dispatched_to: Option<i64>,
    pub dispatched_ms: Option<i64>,
    pub superseded_by: Option<i64>,
}

#[derive(Debug, Clone)]
pub struct NewPrescription<'a> {
    pub patient_id: i64,
    pub task_id: i64,
    pub impedance: &'a str,
    pub z_d: Option<&'a str>,
    pub source_session_id: Option<i64>,
    pub passive: bool,
    pub zeta_min: f64,
    pub created_by: i64,
}

/// Inside a write transaction `$tx` (either backend, in an [`on_pool!`] arm): file the proposed
/// prescription `$p` as its patient's next version, evaluating to its id. `?` propagates the
/// errors. Shared by [`create`] and the identification job's result
/// (`identification_jobs::finish_with_prescription`), which must file it in the same
/// transaction as the job's state.
macro_rules! insert_proposed {
    ($tx:ident, $p:expr, $now_ms:expr) => {{
        let p: &$crate::db::prescriptions::NewPrescription<'_> = $p;
        let version: i64 = sqlx::query_scalar(
            "SELECT COALESCE(MAX(version), 0) + 1 AS v FROM prescriptions WHERE patient_id = $1",
        )
        .bind(p.patient_id)
        .fetch_one(&mut *$tx)
        .await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO prescriptions (patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms) VALUES ($1, $2, $3, 'proposed', $4, $5, $6, $7, $8, $9, $10) RETURNING id",
        )
        .bind(p.patient_id)
        .bind(p.task_id)
        .bind(version)
        .bind(p.impedance)
        .bind(p.z_d)
        .bind(p.source_session_id)
        .bind(i64::from(p.passive))
        .bind(p.zeta_min)
        .bind(p.created_by)
        .bind($now_ms)
        .fetch_one(&mut *$tx)
        .await?;
        id
    }};
}
pub(crate) use insert_proposed;

/// File a proposed prescription as the patient's next version.
pub async fn create(db: &Db, p: &NewPrescription<'_>, now_ms: i64) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| {
        let mut tx = db.begin_write().await?;
        let id = insert_proposed!(tx, p, now_ms);
        tx.commit().await?;
        Ok(id)
    })
}

pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<Prescription>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Prescription,
        r#"SELECT id AS "id!", patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Prescription>(
        "SELECT id AS id, patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(db)
    .await,
    }
}

pub async fn list_for_patient(db: &Db, patient_id: i64) -> sqlx::Result<Vec<Prescription>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Prescription,
        r#"SELECT id AS "id!", patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE patient_id = ? ORDER BY version"#,
        patient_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Prescription>(
        "SELECT id AS id, patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE patient_id = $1 ORDER BY version",
    )
    .bind(patient_id)
    .fetch_all(db)
    .await,
    }
}

/// The approved prescription for this patient and task, if any.
pub async fn approved_for(db: &Db, patient_id: i64, task_id: i64) -> sqlx::Result<Option<i64>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_scalar!(
        r#"SELECT id AS "id!" FROM prescriptions WHERE patient_id = ? AND task_id = ? AND status = 'approved'"#,
        patient_id,
        task_id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_scalar(
        "SELECT id AS id FROM prescriptions WHERE patient_id = $1 AND task_id = $2 AND status = 'approved'",
    )
    .bind(patient_id)
    .bind(task_id)
    .fetch_optional(db)
    .await,
    }
}

/// proposed → approved, superseding the previously approved one of the same patient and task,
/// in one transaction. `Ok(false)` if it was not proposed.
pub async fn approve(db: &Db, id: i64, approved_by: i64, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| {
        let mut tx = db.begin_write().await?;
        let Some((patient_id, task_id)) = sqlx::query_as::<_, (i64, i64)>(
            "SELECT patient_id, task_id FROM prescriptions WHERE id = $1 AND status = 'proposed'",
        )
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?
        else {
            return Ok(false);
        };
        sqlx::query(
        "UPDATE prescriptions SET status = 'superseded', superseded_by = $1 WHERE patient_id = $2 AND task_id = $3 AND status = 'approved'",
    )
    .bind(id)
    .bind(patient_id)
    .bind(task_id)
        .execute(&mut *tx)
        .await?;
        sqlx::query(
        "UPDATE prescriptions SET status = 'approved', approved_by = $1, approved_ms = $2 WHERE id = $3 AND status = 'proposed'",
    )
    .bind(approved_by)
    .bind(now_ms)
    .bind(id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
    })
}
