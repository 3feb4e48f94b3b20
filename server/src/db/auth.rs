//! Therapists, sign-in attempts, browser sessions and personal API tokens.

use super::Db;
use sqlx::SqlitePool;

#[derive(Debug, Clone)]
pub struct Therapist {
    pub id: i64,
    pub email: String,
    pub name: String,
    pub password_hash: String,
}

pub async fn create_therapist(
    db: &Db,
    email: &str,
    name: &str,
    password_hash: &str,
    now_ms: i64,
) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let db = turn.pool();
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

/// Count one sign-in attempt of `client` for `account_hash`, atomically, unless it already
/// has `limit` attempts in the window that started after `window_cutoff_ms` (a window
/// started at or before it is over and restarts at `now_ms`). `true`: counted, go ahead;
/// `false`: throttled, nothing counted.
pub async fn reserve_login_attempt(
    db: &Db,
    client: &str,
    account_hash: &[u8],
    now_ms: i64,
    window_cutoff_ms: i64,
    limit: i64,
) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let db = turn.pool();
    let counted: Option<i64> = sqlx::query_scalar(
        "INSERT INTO login_throttle (client, account_hash, attempts, window_start_ms) \
         VALUES (?1, ?2, 1, ?3) \
         ON CONFLICT (client, account_hash) DO UPDATE SET \
           attempts = CASE WHEN window_start_ms <= ?4 THEN 1 ELSE attempts + 1 END, \
           window_start_ms = CASE WHEN window_start_ms <= ?4 THEN ?3 ELSE window_start_ms END \
         WHERE attempts < ?5 OR window_start_ms <= ?4 \
         RETURNING attempts",
    )
    .bind(client)
    .bind(account_hash)
    .bind(now_ms)
    .bind(window_cutoff_ms)
    .bind(limit)
    .fetch_optional(db)
    .await?;
    Ok(counted.is_some() && limit > 0)
}

/// When the current attempt window of `client` for `account_hash` started.
pub async fn login_window_start(
    db: &SqlitePool,
    client: &str,
    account_hash: &[u8],
) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar(
        "SELECT window_start_ms FROM login_throttle WHERE client = ? AND account_hash = ?",
    )
    .bind(client)
    .bind(account_hash)
    .fetch_optional(db)
    .await
}

/// Give back an attempt counted by [`reserve_login_attempt`] that was never checked.
pub async fn release_login_attempt(db: &Db, client: &str, account_hash: &[u8]) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query(
        "UPDATE login_throttle SET attempts = attempts - 1 \
         WHERE client = ? AND account_hash = ? AND attempts > 0",
    )
    .bind(client)
    .bind(account_hash)
    .execute(db)
    .await?;
    Ok(())
}

/// A successful sign-in: forget the attempts of `client` for `account_hash`, and any
/// window that ended at or before `window_cutoff_ms` (of any client).
pub async fn clear_login_attempts(
    db: &Db,
    client: &str,
    account_hash: &[u8],
    window_cutoff_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query(
        "DELETE FROM login_throttle \
         WHERE (client = ? AND account_hash = ?) OR window_start_ms <= ?",
    )
    .bind(client)
    .bind(account_hash)
    .bind(window_cutoff_ms)
    .execute(db)
    .await?;
    Ok(())
}

pub async fn create_auth_session(
    db: &Db,
    token_hash: &[u8],
    therapist_id: i64,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let db = turn.pool();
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

pub async fn touch_auth_session(db: &Db, token_hash: &[u8], now_ms: i64) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query!(
        "UPDATE auth_sessions SET last_seen_ms = ? WHERE token_hash = ?",
        now_ms,
        token_hash
    )
    .execute(db)
    .await?;
    Ok(())
}

pub async fn delete_auth_session(db: &Db, token_hash: &[u8]) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query!("DELETE FROM auth_sessions WHERE token_hash = ?", token_hash)
        .execute(db)
        .await?;
    Ok(())
}

/// Drop every session of any therapist that is past its idle or absolute limit.
pub async fn purge_expired_sessions(
    db: &Db,
    idle_before_ms: i64,
    created_before_ms: i64,
) -> sqlx::Result<u64> {
    let turn = db.writing().await;
    let db = turn.pool();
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
    db: &Db,
    therapist_id: i64,
    name: &str,
    token_hash: &[u8],
    now_ms: i64,
    expires_ms: i64,
) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let db = turn.pool();
    let done = sqlx::query(
        "INSERT INTO api_tokens (therapist_id, name, token_hash, created_ms, expires_ms) VALUES (?, ?, ?, ?, ?)",
    )
    .bind(therapist_id)
    .bind(name)
    .bind(token_hash)
    .bind(now_ms)
    .bind(expires_ms)
    .execute(db)
    .await?;
    Ok(done.last_insert_rowid())
}

/// The therapist owning the API token with this hash, if it is neither revoked nor expired at
/// `now_ms`, marking it used.
pub async fn use_api_token(db: &Db, token_hash: &[u8], now_ms: i64) -> sqlx::Result<Option<i64>> {
    let turn = db.writing().await;
    let db = turn.pool();
    sqlx::query_scalar(
        "UPDATE api_tokens SET last_used_ms = ?1 WHERE token_hash = ?2 \
         AND revoked_ms IS NULL AND (expires_ms IS NULL OR expires_ms > ?1) RETURNING therapist_id",
    )
    .bind(now_ms)
    .bind(token_hash)
    .fetch_optional(db)
    .await
}

/// A personal API token as listed to its owner (never the token or its hash).
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct ApiToken {
    pub id: i64,
    pub name: String,
    pub created_ms: i64,
    pub last_used_ms: Option<i64>,
    pub expires_ms: Option<i64>,
    pub revoked_ms: Option<i64>,
}

/// The therapist's tokens, newest first.
pub async fn api_tokens_of(db: &SqlitePool, therapist_id: i64) -> sqlx::Result<Vec<ApiToken>> {
    sqlx::query_as(
        "SELECT id, name, created_ms, last_used_ms, expires_ms, revoked_ms FROM api_tokens \
         WHERE therapist_id = ? ORDER BY id DESC",
    )
    .bind(therapist_id)
    .fetch_all(db)
    .await
}

/// Revoke the therapist's token `id` (idempotent); `false` when it is not theirs.
pub async fn revoke_api_token(
    db: &Db,
    therapist_id: i64,
    id: i64,
    now_ms: i64,
) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let db = turn.pool();
    let done = sqlx::query(
        "UPDATE api_tokens SET revoked_ms = COALESCE(revoked_ms, ?) WHERE id = ? AND therapist_id = ?",
    )
    .bind(now_ms)
    .bind(id)
    .bind(therapist_id)
    .execute(db)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Revoke every token of the therapist (a password change, a deactivation); how many were
/// live.
pub async fn revoke_all_api_tokens(db: &Db, therapist_id: i64, now_ms: i64) -> sqlx::Result<u64> {
    let turn = db.writing().await;
    let db = turn.pool();
    let done = sqlx::query(
        "UPDATE api_tokens SET revoked_ms = ? WHERE therapist_id = ? AND revoked_ms IS NULL",
    )
    .bind(now_ms)
    .bind(therapist_id)
    .execute(db)
    .await?;
    Ok(done.rows_affected())
}

/// A new password for `therapist_id`, in one transaction with what it ends: every browser
/// session and every personal API token of the therapist (whoever knew the old password may
/// hold either). Returns the tokens revoked.
pub async fn set_password(
    db: &Db,
    therapist_id: i64,
    password_hash: &str,
    now_ms: i64,
) -> sqlx::Result<u64> {
    let turn = db.writing().await;
    let db = turn.pool();
    let mut tx = db.begin_with(super::BEGIN_WRITE).await?;
    sqlx::query("UPDATE therapists SET password_hash = ? WHERE id = ?")
        .bind(password_hash)
        .bind(therapist_id)
        .execute(&mut *tx)
        .await?;
    sqlx::query("DELETE FROM auth_sessions WHERE therapist_id = ?")
        .bind(therapist_id)
        .execute(&mut *tx)
        .await?;
    let revoked = sqlx::query(
        "UPDATE api_tokens SET revoked_ms = ? WHERE therapist_id = ? AND revoked_ms IS NULL",
    )
    .bind(now_ms)
    .bind(therapist_id)
    .execute(&mut *tx)
    .await?
    .rows_affected();
    tx.commit().await?;
    Ok(revoked)
}
