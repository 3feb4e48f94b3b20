//! Clinical notes: append-only text a therapist adds to a patient or one of its sessions.

use super::{Db, on_pool};

/// A stored note.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Note {
    pub id: i64,
    pub patient_id: i64,
    pub session_id: Option<i64>,
    pub therapist_id: i64,
    /// The author's name, for the timeline.
    pub author: String,
    pub text: String,
    pub created_ms: i64,
}

pub async fn insert(
    db: &Db,
    patient_id: i64,
    session_id: Option<i64>,
    therapist_id: i64,
    text: &str,
    now_ms: i64,
) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let id: i64 = on_pool!(turn.pool(), |db| sqlx::query_scalar(
        "INSERT INTO clinical_notes (patient_id, session_id, therapist_id, text, created_ms) \
         VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(patient_id)
    .bind(session_id)
    .bind(therapist_id)
    .bind(text)
    .bind(now_ms)
    .fetch_one(db)
    .await)?;
    Ok(id)
}

/// The note query with its author, completed by a constant `WHERE …` (no values in the text).
macro_rules! select_notes {
    ($rest:literal) => {
        concat!(
            "SELECT n.id, n.patient_id, n.session_id, n.therapist_id, t.name AS author, ",
            "n.text, n.created_ms FROM clinical_notes n JOIN therapists t ON t.id = n.therapist_id ",
            $rest
        )
    };
}

/// The patient's notes (of the patient and of its sessions), oldest first.
pub async fn of_patient(db: &Db, patient_id: i64) -> sqlx::Result<Vec<Note>> {
    on_pool!(db.read(), |db| sqlx::query_as(select_notes!(
        "WHERE n.patient_id = $1 ORDER BY n.id"
    ))
    .bind(patient_id)
    .fetch_all(db)
    .await)
}

/// The session's notes, oldest first.
pub async fn of_session(db: &Db, session_id: i64) -> sqlx::Result<Vec<Note>> {
    on_pool!(db.read(), |db| sqlx::query_as(select_notes!(
        "WHERE n.session_id = $1 ORDER BY n.id"
    ))
    .bind(session_id)
    .fetch_all(db)
    .await)
}

pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<Note>> {
    on_pool!(db.read(), |db| sqlx::query_as(select_notes!(
        "WHERE n.id = $1"
    ))
    .bind(id)
    .fetch_optional(db)
    .await)
}
