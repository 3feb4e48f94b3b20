//! Therapists, sign-in attempts, browser sessions and personal API tokens.

use super::{BeginWrite, Db, Pool, on_pool};

#[derive(Debug, Clone, sqlx::FromRow)]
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
    match turn.pool() {
        Pool::Sqlite(db) => Ok(sqlx::query!(
            "INSERT INTO therapists (email, name, password_hash, created_ms) VALUES (?, ?, ?, ?)",
            email,
            name,
            password_hash,
            now_ms
        )
        .execute(db)
        .await?
        .last_insert_rowid()),
        Pool::Postgres(db) => sqlx::query_scalar(
            "INSERT INTO therapists (email, name, password_hash, created_ms) VALUES ($1, $2, $3, $4) RETURNING id",
        )
        .bind(email)
        .bind(name)
        .bind(password_hash)
        .bind(now_ms)
        .fetch_one(db)
        .await,
    }
}

pub async fn therapist_by_email(db: &Db, email: &str) -> sqlx::Result<Option<Therapist>> {
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_as!(
                Therapist,
                r#"SELECT id AS "id!", email, name, password_hash FROM therapists WHERE email = ?"#,
                email
            )
            .fetch_optional(db)
            .await
        }
        // COLLATE NOCASE on SQLite; the unique index is on lower(email) here.
        Pool::Postgres(db) => sqlx::query_as::<_, Therapist>(
            "SELECT id, email, name, password_hash FROM therapists WHERE lower(email) = lower($1)",
        )
        .bind(email)
        .fetch_optional(db)
        .await,
    }
}

pub async fn therapist_by_id(db: &Db, id: i64) -> sqlx::Result<Option<Therapist>> {
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_as!(
                Therapist,
                r#"SELECT id AS "id!", email, name, password_hash FROM therapists WHERE id = ?"#,
                id
            )
            .fetch_optional(db)
            .await
        }
        Pool::Postgres(db) => {
            sqlx::query_as::<_, Therapist>(
                "SELECT id, email, name, password_hash FROM therapists WHERE id = $1",
            )
            .bind(id)
            .fetch_optional(db)
            .await
        }
    }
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
    // The bare column names of the DO UPDATE refer to the existing row (qualified for
    // PostgreSQL, which would find them ambiguous with `excluded`).
    let counted: Option<i64> = on_pool!(turn.pool(), |db| sqlx::query_scalar(
        "INSERT INTO login_throttle AS t (client, account_hash, attempts, window_start_ms) \
         VALUES ($1, $2, 1, $3) \
         ON CONFLICT (client, account_hash) DO UPDATE SET \
           attempts = CASE WHEN t.window_start_ms <= $4 THEN 1 ELSE t.attempts + 1 END, \
           window_start_ms = CASE WHEN t.window_start_ms <= $4 THEN $3 ELSE t.window_start_ms END \
         WHERE t.attempts < $5 OR t.window_start_ms <= $4 \
         RETURNING attempts",
    )
    .bind(client)
    .bind(account_hash)
    .bind(now_ms)
    .bind(window_cutoff_ms)
    .bind(limit)
    .fetch_optional(db)
    .await)?;
    Ok(counted.is_some() && limit > 0)
}

/// When the current attempt window of `client` for `account_hash` started.
pub async fn login_window_start(
    db: &Db,
    client: &str,
    account_hash: &[u8],
) -> sqlx::Result<Option<i64>> {
    on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT window_start_ms FROM login_throttle WHERE client = $1 AND account_hash = $2",
    )
    .bind(client)
    .bind(account_hash)
    .fetch_optional(db)
    .await)
}

/// Give back an attempt counted by [`reserve_login_attempt`] that was never checked.
pub async fn release_login_attempt(db: &Db, client: &str, account_hash: &[u8]) -> sqlx::Result<()> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| sqlx::query(
        "UPDATE login_throttle SET attempts = attempts - 1 \
         WHERE client = $1 AND account_hash = $2 AND attempts > 0",
    )
    .bind(client)
    .bind(account_hash)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))?;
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
    on_pool!(turn.pool(), |db| sqlx::query(
        "DELETE FROM login_throttle \
         WHERE (client = $1 AND account_hash = $2) OR window_start_ms <= $3",
    )
    .bind(client)
    .bind(account_hash)
    .bind(window_cutoff_ms)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))?;
    Ok(())
}

pub async fn create_auth_session(
    db: &Db,
    token_hash: &[u8],
    therapist_id: i64,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "INSERT INTO auth_sessions (token_hash, therapist_id, created_ms, last_seen_ms) VALUES (?, ?, ?, ?)",
        token_hash,
        therapist_id,
        now_ms,
        now_ms
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "INSERT INTO auth_sessions (token_hash, therapist_id, created_ms, last_seen_ms) VALUES ($1, $2, $3, $4)",
    )
    .bind(token_hash)
    .bind(therapist_id)
    .bind(now_ms)
    .bind(now_ms)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(())
}

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct AuthSession {
    pub therapist_id: i64,
    pub created_ms: i64,
    pub last_seen_ms: i64,
}

pub async fn auth_session(db: &Db, token_hash: &[u8]) -> sqlx::Result<Option<AuthSession>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        AuthSession,
        "SELECT therapist_id, created_ms, last_seen_ms FROM auth_sessions WHERE token_hash = ?",
        token_hash
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, AuthSession>(
        "SELECT therapist_id, created_ms, last_seen_ms FROM auth_sessions WHERE token_hash = $1",
    )
    .bind(token_hash)
    .fetch_optional(db)
    .await,
    }
}

pub async fn touch_auth_session(db: &Db, token_hash: &[u8], now_ms: i64) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "UPDATE auth_sessions SET last_seen_ms = ? WHERE token_hash = ?",
            now_ms,
            token_hash
        )
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
        Pool::Postgres(db) => {
            sqlx::query("UPDATE auth_sessions SET last_seen_ms = $1 WHERE token_hash = $2")
                .bind(now_ms)
                .bind(token_hash)
                .execute(db)
                .await
                .map(|r| r.rows_affected())
        }
    }?;
    Ok(())
}

pub async fn delete_auth_session(db: &Db, token_hash: &[u8]) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => {
            sqlx::query!("DELETE FROM auth_sessions WHERE token_hash = ?", token_hash)
                .execute(db)
                .await
                .map(|r| r.rows_affected())
        }
        Pool::Postgres(db) => sqlx::query("DELETE FROM auth_sessions WHERE token_hash = $1")
            .bind(token_hash)
            .execute(db)
            .await
            .map(|r| r.rows_affected()),
    }?;
    Ok(())
}

/// Drop every session of any therapist that is past its idle or absolute limit.
pub async fn purge_expired_sessions(
    db: &Db,
    idle_before_ms: i64,
    created_before_ms: i64,
) -> sqlx::Result<u64> {
    let turn = db.writing().await;
    let done = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "DELETE FROM auth_sessions WHERE last_seen_ms < ? OR created_ms < ?",
            idle_before_ms,
            created_before_ms
        )
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
        Pool::Postgres(db) => {
            sqlx::query("DELETE FROM auth_sessions WHERE last_seen_ms < $1 OR created_ms < $2")
                .bind(idle_before_ms)
                .bind(created_before_ms)
                .execute(db)
                .await
                .map(|r| r.rows_affected())
        }
    }?;
    Ok(done)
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
    let id: i64 = on_pool!(turn.pool(), |db| {
        sqlx::query_scalar(
        "INSERT INTO api_tokens (therapist_id, name, token_hash, created_ms, expires_ms) VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(therapist_id)
    .bind(name)
    .bind(token_hash)
    .bind(now_ms)
    .bind(expires_ms)
    .fetch_one(db)
    .await
    })?;
    Ok(id)
}

/// The therapist owning the API token with this hash, if it is neither revoked nor expired at
/// `now_ms`, marking it used.
pub async fn use_api_token(db: &Db, token_hash: &[u8], now_ms: i64) -> sqlx::Result<Option<i64>> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| sqlx::query_scalar(
        "UPDATE api_tokens SET last_used_ms = $1 WHERE token_hash = $2 \
         AND revoked_ms IS NULL AND (expires_ms IS NULL OR expires_ms > $1) RETURNING therapist_id",
    )
    .bind(now_ms)
    .bind(token_hash)
    .fetch_optional(db)
    .await)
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
pub async fn api_tokens_of(db: &Db, therapist_id: i64) -> sqlx::Result<Vec<ApiToken>> {
    on_pool!(db.read(), |db| sqlx::query_as(
        "SELECT id, name, created_ms, last_used_ms, expires_ms, revoked_ms FROM api_tokens \
         WHERE therapist_id = $1 ORDER BY id DESC",
    )
    .bind(therapist_id)
    .fetch_all(db)
    .await)
}

/// Revoke the therapist's token `id` (idempotent); `false` when it is not theirs.
pub async fn revoke_api_token(
    db: &Db,
    therapist_id: i64,
    id: i64,
    now_ms: i64,
) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let done = on_pool!(turn.pool(), |db| {
        sqlx::query(
        "UPDATE api_tokens SET revoked_ms = COALESCE(revoked_ms, $1) WHERE id = $2 AND therapist_id = $3",
    )
    .bind(now_ms)
    .bind(id)
    .bind(therapist_id)
    .execute(db)
    .await.map(|r| r.rows_affected())
    })?;
    Ok(done == 1)
}

/// Revoke every token of the therapist (a password change, a deactivation); how many were
/// live.
pub async fn revoke_all_api_tokens(db: &Db, therapist_id: i64, now_ms: i64) -> sqlx::Result<u64> {
    let turn = db.writing().await;
    let done = on_pool!(turn.pool(), |db| sqlx::query(
        "UPDATE api_tokens SET revoked_ms = $1 WHERE therapist_id = $2 AND revoked_ms IS NULL",
    )
    .bind(now_ms)
    .bind(therapist_id)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))?;
    Ok(done)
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
    on_pool!(turn.pool(), |db| {
        let mut tx = db.begin_write().await?;
        sqlx::query("UPDATE therapists SET password_hash = $1 WHERE id = $2")
            .bind(password_hash)
            .bind(therapist_id)
            .execute(&mut *tx)
            .await?;
        sqlx::query("DELETE FROM auth_sessions WHERE therapist_id = $1")
            .bind(therapist_id)
            .execute(&mut *tx)
            .await?;
        let revoked = sqlx::query(
            "UPDATE api_tokens SET revoked_ms = $1 WHERE therapist_id = $2 AND revoked_ms IS NULL",
        )
        .bind(now_ms)
        .bind(therapist_id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(revoked)
    })
}
