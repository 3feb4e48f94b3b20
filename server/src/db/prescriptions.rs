//! Versioned prescriptions (desired impedance for a patient's robot).

use super::Db;
use sqlx::SqlitePool;

#[derive(Debug, Clone)]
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

/// File a proposed prescription as the patient's next version.
pub async fn create(db: &Db, p: &NewPrescription<'_>, now_ms: i64) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let db = turn.pool();
    let mut tx = db.begin_with(super::BEGIN_WRITE).await?;
    let version = sqlx::query_scalar!(
        r#"SELECT COALESCE(MAX(version), 0) + 1 AS "v!: i64" FROM prescriptions WHERE patient_id = ?"#,
        p.patient_id
    )
    .fetch_one(&mut *tx)
    .await?;
    let passive = i64::from(p.passive);
    let done = sqlx::query!(
        "INSERT INTO prescriptions (patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms) VALUES (?, ?, ?, 'proposed', ?, ?, ?, ?, ?, ?, ?)",
        p.patient_id,
        p.task_id,
        version,
        p.impedance,
        p.z_d,
        p.source_session_id,
        passive,
        p.zeta_min,
        p.created_by,
        now_ms
    )
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(done.last_insert_rowid())
}

pub async fn get(db: &SqlitePool, id: i64) -> sqlx::Result<Option<Prescription>> {
    sqlx::query_as!(
        Prescription,
        r#"SELECT id AS "id!", patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await
}

pub async fn list_for_patient(db: &SqlitePool, patient_id: i64) -> sqlx::Result<Vec<Prescription>> {
    sqlx::query_as!(
        Prescription,
        r#"SELECT id AS "id!", patient_id, task_id, version, status, impedance, z_d, source_session_id, passive, zeta_min, created_by, created_ms, approved_by, approved_ms, dispatched_to, dispatched_ms, superseded_by FROM prescriptions WHERE patient_id = ? ORDER BY version"#,
        patient_id
    )
    .fetch_all(db)
    .await
}

/// The approved prescription for this patient and task, if any.
pub async fn approved_for(
    db: &SqlitePool,
    patient_id: i64,
    task_id: i64,
) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar!(
        r#"SELECT id AS "id!" FROM prescriptions WHERE patient_id = ? AND task_id = ? AND status = 'approved'"#,
        patient_id,
        task_id
    )
    .fetch_optional(db)
    .await
}

/// proposed → approved, superseding the previously approved one of the same patient and task,
/// in one transaction. `Ok(false)` if it was not proposed.
pub async fn approve(db: &Db, id: i64, approved_by: i64, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let db = turn.pool();
    let mut tx = db.begin_with(super::BEGIN_WRITE).await?;
    let Some(row) = sqlx::query!(
        "SELECT patient_id, task_id FROM prescriptions WHERE id = ? AND status = 'proposed'",
        id
    )
    .fetch_optional(&mut *tx)
    .await?
    else {
        return Ok(false);
    };
    sqlx::query!(
        "UPDATE prescriptions SET status = 'superseded', superseded_by = ? WHERE patient_id = ? AND task_id = ? AND status = 'approved'",
        id,
        row.patient_id,
        row.task_id
    )
    .execute(&mut *tx)
    .await?;
    sqlx::query!(
        "UPDATE prescriptions SET status = 'approved', approved_by = ?, approved_ms = ? WHERE id = ? AND status = 'proposed'",
        approved_by,
        now_ms,
        id
    )
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(true)
}
