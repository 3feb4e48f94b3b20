//! Who is calling: password hashing ([`password`]), random secrets and their hashes
//! ([`secret`]), and [`authenticate`], which accepts either a personal API token
//! (`Authorization: Bearer`) or the browser session cookie (the HTTP layer's `Caller`
//! extractor calls it). Owns expiry of browser sessions;
//! knows nothing about patients.

pub mod password;
pub mod secret;

use axum::http::HeaderMap;
use axum::http::header::AUTHORIZATION;
use axum_extra::extract::CookieJar;

use crate::db;

/// Name of the browser session cookie.
pub const SESSION_COOKIE: &str = "tandem_session";
/// Prefix of personal API tokens.
pub const API_TOKEN_PREFIX: &str = "tdm_pat_";
/// Prefix of agent tokens.
pub const AGENT_TOKEN_PREFIX: &str = "tdm_agt_";

/// An authenticated therapist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caller {
    pub therapist_id: i64,
}

/// Who sent `headers`: an `Authorization: Bearer tdm_pat_…` token, else the browser session
/// cookie (expired after `idle` without use or `absolute` since sign-in; refreshed at most
/// once a second). `None`: no valid credentials. An Authorization header, when present,
/// decides alone: a bad token never falls back to the cookie.
pub async fn authenticate(
    db: &crate::db::Db,
    headers: &HeaderMap,
    idle: std::time::Duration,
    absolute: std::time::Duration,
) -> sqlx::Result<Option<Caller>> {
    let now = db::now_ms();
    if let Some(value) = headers.get(AUTHORIZATION) {
        let Some(token) = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .filter(|t| t.starts_with(API_TOKEN_PREFIX))
        else {
            return Ok(None);
        };
        let hash = secret::hash(token);
        return Ok(db::auth::use_api_token(db, &hash, now)
            .await?
            .map(|therapist_id| Caller { therapist_id }));
    }
    let jar = CookieJar::from_headers(headers);
    let Some(cookie) = jar.get(SESSION_COOKIE) else {
        return Ok(None);
    };
    let hash = secret::hash(cookie.value());
    let Some(session) = db::auth::auth_session(db, &hash).await? else {
        return Ok(None);
    };
    if now - session.last_seen_ms > duration_ms(idle)
        || now - session.created_ms > duration_ms(absolute)
    {
        db::auth::delete_auth_session(db, &hash).await?;
        return Ok(None);
    }
    // Refresh the idle clock at most once a second to keep writes down.
    if now - session.last_seen_ms >= 1000 {
        db::auth::touch_auth_session(db, &hash, now).await?;
    }
    Ok(Some(Caller {
        therapist_id: session.therapist_id,
    }))
}

pub fn duration_ms(d: std::time::Duration) -> i64 {
    i64::try_from(d.as_millis()).unwrap_or(i64::MAX)
}

/// Shortest accepted password.
pub const MIN_PASSWORD_CHARS: usize = 10;

/// Create a therapist account (admin CLI and tests): validates the fields and hashes the
/// password on the blocking pool.
pub async fn create_therapist(
    pool: &crate::db::Db,
    email: &str,
    name: &str,
    password: String,
    params: password::HashParams,
) -> anyhow::Result<i64> {
    let email = email.trim();
    let name = name.trim();
    if !email.contains('@') || email.len() > 254 {
        anyhow::bail!("invalid email {email:?}");
    }
    if name.is_empty() {
        anyhow::bail!("the name must not be empty");
    }
    if password.chars().count() < MIN_PASSWORD_CHARS {
        anyhow::bail!("the password must have at least {MIN_PASSWORD_CHARS} characters");
    }
    let phc = password::hash(password, params).await?;
    match db::auth::create_therapist(pool, email, name, &phc, db::now_ms()).await {
        Ok(id) => Ok(id),
        Err(e) if db::is_unique_violation(&e) => {
            anyhow::bail!("a therapist with email {email} exists")
        }
        Err(e) => Err(e.into()),
    }
}

/// Set a therapist's password (at least [`MIN_PASSWORD_CHARS`] characters), ending every
/// browser session and revoking every personal API token of theirs. Returns (therapist id,
/// tokens revoked).
pub async fn set_password(
    pool: &crate::db::Db,
    email: &str,
    password: String,
    params: password::HashParams,
) -> anyhow::Result<(i64, u64)> {
    let email = email.trim();
    let Some(t) = db::auth::therapist_by_email(pool, email).await? else {
        anyhow::bail!("no therapist with email {email}");
    };
    if password.chars().count() < MIN_PASSWORD_CHARS {
        anyhow::bail!("the password must have at least {MIN_PASSWORD_CHARS} characters");
    }
    let phc = password::hash(password, params).await?;
    let revoked = db::auth::set_password(pool, t.id, &phc, db::now_ms()).await?;
    Ok((t.id, revoked))
}
