//! Registered devices (home and master agents). Tokens are stored as SHA-256 only.

use super::{Db, Pool};

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Agent {
    pub id: i64,
    pub therapist_id: i64,
    pub patient_id: Option<i64>,
    pub name: String,
    pub role: String,
    pub created_ms: i64,
    pub last_seen_ms: Option<i64>,
}

pub async fn create(
    db: &Db,
    therapist_id: i64,
    patient_id: Option<i64>,
    name: &str,
    role: &str,
    token_hash: &[u8],
    now_ms: i64,
) -> sqlx::Result<Agent> {
    let turn = db.writing().await;
    let id = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "INSERT INTO agents (therapist_id, patient_id, name, role, token_hash, created_ms) VALUES (?, ?, ?, ?, ?, ?)",
            therapist_id,
            patient_id,
            name,
            role,
            token_hash,
            now_ms
        )
        .execute(db)
        .await?
        .last_insert_rowid(),
        Pool::Postgres(db) => {
            sqlx::query_scalar(
                "INSERT INTO agents (therapist_id, patient_id, name, role, token_hash, created_ms) VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
            )
            .bind(therapist_id)
            .bind(patient_id)
            .bind(name)
            .bind(role)
            .bind(token_hash)
            .bind(now_ms)
            .fetch_one(db)
            .await?
        }
    };
    Ok(Agent {
        id,
        therapist_id,
        patient_id,
        name: name.to_owned(),
        role: role.to_owned(),
        created_ms: now_ms,
        last_seen_ms: None,
    })
}

pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<Agent>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
            Agent,
            r#"SELECT id AS "id!", therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE id = ?"#,
            id
        )
        .fetch_optional(db)
        .await,
        Pool::Postgres(db) => {
            sqlx::query_as::<_, Agent>(
                "SELECT id, therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE id = $1",
            )
            .bind(id)
            .fetch_optional(db)
            .await
        }
    }
}

pub async fn list_for_therapist(db: &Db, therapist_id: i64) -> sqlx::Result<Vec<Agent>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
            Agent,
            r#"SELECT id AS "id!", therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE therapist_id = ? ORDER BY id"#,
            therapist_id
        )
        .fetch_all(db)
        .await,
        Pool::Postgres(db) => {
            sqlx::query_as::<_, Agent>(
                "SELECT id, therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE therapist_id = $1 ORDER BY id",
            )
            .bind(therapist_id)
            .fetch_all(db)
            .await
        }
    }
}

/// The agent holding the token with this hash (for the agent link).
pub async fn by_token_hash(db: &Db, token_hash: &[u8]) -> sqlx::Result<Option<Agent>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
            Agent,
            r#"SELECT id AS "id!", therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE token_hash = ?"#,
            token_hash
        )
        .fetch_optional(db)
        .await,
        Pool::Postgres(db) => {
            sqlx::query_as::<_, Agent>(
                "SELECT id, therapist_id, patient_id, name, role, created_ms, last_seen_ms FROM agents WHERE token_hash = $1",
            )
            .bind(token_hash)
            .fetch_optional(db)
            .await
        }
    }
}
