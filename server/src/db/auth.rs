//! Therapists, failed sign-ins, browser sessions and personal API tokens.

use sqlx::SqlitePool;

#[derive(Debug, Clone)]
pub struct Therapist {
    pub id: i64,
    pub email: String,
    pub name: String,
    pub password_hash: String,
}

pub async fn create_therapist(
    db: &SqlitePool,
    email: &str,
    name: &str,
    password_hash: &str,
    now_ms: i64,
) -> sqlx::Result<i64> {
    let done = sqlx::query!(
        "INSERT INTO therapists (email, name, password_hash, created_ms) VALUES (?, ?, ?, ?)",
        email,
        name,
        password_hash,
        now_ms
    )
    .execute(db)
    .await?;
    Ok(done.last_insert_rowid())
}

pub async fn therapist_by_email(db: &SqlitePool, email: &str) -> sqlx::Result<Option<Therapist>> {
    sqlx::query_as!(
        Therapist,
        r#"SELECT id AS "id!", email, name, password_hash FROM therapists WHERE email = ?"#,
        email
    )
    .fetch_optional(db)
    .await
}

pub async fn therapist_by_id(db: &SqlitePool, id: i64) -> sqlx::Result<Option<Therapist>> {
    sqlx::query_as!(
        Therapist,
        r#"SELECT id AS "id!", email, name, password_hash FROM therapists WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await
}

/// Failed sign-ins of `therapist_id` at or after `since_ms`.
pub async fn count_login_failures(
    db: &SqlitePool,
    therapist_id: i64,
    since_ms: i64,
) -> sqlx::Result<i64> {
    sqlx::query_scalar!(
        r#"SELECT COUNT(*) AS "n!: i64" FROM login_failures WHERE therapist_id = ? AND at_ms >= ?"#,
        therapist_id,
        since_ms
    )
    .fetch_one(db)
    .await
}

/// Record a failed sign-in and forget those older than `forget_before_ms`.
pub async fn record_login_failure(
    db: &SqlitePool,
    therapist_id: i64,
    now_ms: i64,
    forget_before_ms: i64,
) -> sqlx::Result<()> {
    let mut tx = db.begin_with(super::BEGIN_WRITE).await?;
    sqlx::query!(
        "INSERT INTO login_failures (therapist_id, at_ms) VALUES (?, ?)",
        therapist_id,
        now_ms
    )
    .execute(&mut *tx)
    .await?;
    sqlx::query!(
        "DELETE FROM login_failures WHERE therapist_id = ? AND at_ms < ?",
        therapist_id,
        forget_before_ms
    )
    .execute(&mut *tx)
    .await?;
    tx.commit().await
}

pub async fn create_auth_session(
    db: &SqlitePool,
    token_hash: &[u8],
    therapist_id: i64,
    now_ms: i64,
) -> sqlx::Result<()> {
    sqlx::query!(
        "INSERT INTO auth_sessions (token_hash, therapist_id, created_ms, last_seen_ms) VALUES (?, ?, ?, ?)",
        token_hash,
        therapist_id,
        now_ms,
        now_ms
    )
    .execute(db)
    .await?;
    Ok(())
}

#[derive(Debug, Clone)]
pub struct AuthSession {
    pub therapist_id: i64,
    pub created_ms: i64,
    pub last_seen_ms: i64,
}

pub async fn auth_session(db: &SqlitePool, token_hash: &[u8]) -> sqlx::Result<Option<AuthSession>> {
    sqlx::query_as!(
        AuthSession,
        "SELECT therapist_id, created_ms, last_seen_ms FROM auth_sessions WHERE token_hash = ?",
        token_hash
    )
    .fetch_optional(db)
    .await
}

pub async fn touch_auth_session(
    db: &SqlitePool,
    token_hash: &[u8],
    now_ms: i64,
) -> sqlx::Result<()> {
    sqlx::query!(
        "UPDATE auth_sessions SET last_seen_ms = ? WHERE token_hash = ?",
        now_ms,
        token_hash
    )
    .execute(db)
    .await?;
    Ok(())
}

pub async fn delete_auth_session(db: &SqlitePool, token_hash: &[u8]) -> sqlx::Result<()> {
    sqlx::query!("DELETE FROM auth_sessions WHERE token_hash = ?", token_hash)
        .execute(db)
        .await?;
    Ok(())
}

/// Drop every session of any therapist that is past its idle or absolute limit.
pub async fn purge_expired_sessions(
    db: &SqlitePool,
    idle_before_ms: i64,
    created_before_ms: i64,
) -> sqlx::Result<u64> {
    let done = sqlx::query!(
        "DELETE FROM auth_sessions WHERE last_seen_ms < ? OR created_ms < ?",
        idle_before_ms,
        created_before_ms
    )
    .execute(db)
    .await?;
    Ok(done.rows_affected())
}

pub async fn create_api_token(
    db: &SqlitePool,
    therapist_id: i64,
    name: &str,
    token_hash: &[u8],
    now_ms: i64,
) -> sqlx::Result<i64> {
    let done = sqlx::query!(
        "INSERT INTO api_tokens (therapist_id, name, token_hash, created_ms) VALUES (?, ?, ?, ?)",
        therapist_id,
        name,
        token_hash,
        now_ms
    )
    .execute(db)
    .await?;
    Ok(done.last_insert_rowid())
}

/// The therapist owning the API token with this hash, marking it used.
pub async fn use_api_token(
    db: &SqlitePool,
    token_hash: &[u8],
    now_ms: i64,
) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar!(
        "UPDATE api_tokens SET last_used_ms = ? WHERE token_hash = ? RETURNING therapist_id",
        now_ms,
        token_hash
    )
    .fetch_optional(db)
    .await
}
