//! Patients, each assigned to one therapist.

use super::{Db, Pool, on_pool};

#[derive(Debug, Clone, sqlx::FromRow)]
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
    let id: i64 = on_pool!(turn.pool(), |db| {
        sqlx::query_scalar(
        "INSERT INTO patients (therapist_id, name, date_of_birth, notes, created_ms) VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(therapist_id)
    .bind(name)
    .bind(date_of_birth)
    .bind(notes)
    .bind(now_ms)
    .fetch_one(db)
    .await
    })?;
    Ok(Patient {
        id,
        therapist_id,
        name: name.to_owned(),
        date_of_birth: date_of_birth.to_owned(),
        notes: notes.to_owned(),
        created_ms: now_ms,
    })
}

/// The patient `id` whoever their therapist is (callers check ownership).
pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<Patient>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Patient,
        r#"SELECT id AS "id!", therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Patient>(
        "SELECT id AS id, therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(db)
    .await,
    }
}

pub async fn list_for_therapist(db: &Db, therapist_id: i64) -> sqlx::Result<Vec<Patient>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Patient,
        r#"SELECT id AS "id!", therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE therapist_id = ? ORDER BY id"#,
        therapist_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Patient>(
        "SELECT id AS id, therapist_id, name, date_of_birth, notes, created_ms FROM patients WHERE therapist_id = $1 ORDER BY id",
    )
    .bind(therapist_id)
    .fetch_all(db)
    .await,
    }
}
