//! Patients, each assigned to one therapist.

use super::Db;
use sqlx::SqlitePool;

#[derive(Debug, Clone)]
pub struct Patient {
    pub id: i64,
    pub therapist_id: i64,
    pub name: String,
    pub date_of_birth: String,
    pub notes: String,
    pub created_ms: i64,
}

pub async fn create(
    db: &Db,
    therapist_id: i64,
    name: &str,
    date_of_birth: &str,
    notes: &str,
    now_ms: i64,
) -> sqlx::Result<Patient> {
    let turn = db.writing().await;
    let db = turn.pool();
    let done = sqlx::query!(
        "INSERT INTO patients (therapist_id, name, date_of_birth, notes, created_ms) VALUES (?, ?, ?, ?, ?)",
        therapist_id,
        name,
        date_of_birth,
        notes,
        now_ms
    )
    .execute(db)
    .await?;
    Ok(Patient {
        id: done.last_insert_rowid(),
        therapist_id,
        name: name.to_owned(),
        date_of_birth: date_of_birth.to_owned(),
        notes: notes.to_owned(),
        created_ms: now_ms,
    })
}

/// The patient `id` whoever their therapist is (callers check ownership).
pub async fn get(db: &SqlitePool, id: i64) -> sqlx::Result<Option<Patient>> {
    sqlx::query_as!(
        Patient,
        r#"SELECT id AS "id!", therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await
}

pub async fn list_for_therapist(db: &SqlitePool, therapist_id: i64) -> sqlx::Result<Vec<Patient>> {
    sqlx::query_as!(
        Patient,
        r#"SELECT id AS "id!", therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE therapist_id = ? ORDER BY id"#,
        therapist_id
    )
    .fetch_all(db)
    .await
}
