//! Who is calling: password hashing ([`password`]), random secrets and their hashes
//! ([`secret`]), and the [`Caller`] extractor that accepts either a personal API token
//! (`Authorization: Bearer`) or the browser session cookie. Owns expiry of browser sessions;
//! knows nothing about patients.

pub mod password;
pub mod secret;

use axum::extract::FromRequestParts;
use axum::http::header::AUTHORIZATION;
use axum::http::request::Parts;
use axum_extra::extract::CookieJar;

use crate::AppState;
use crate::db;
use crate::http::error::ApiError;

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

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let now = db::now_ms();
        // An Authorization header, when present, decides alone: a bad token never falls back
        // to the cookie.
        if let Some(value) = parts.headers.get(AUTHORIZATION) {
            let token = value
                .to_str()
                .ok()
                .and_then(|v| v.strip_prefix("Bearer "))
                .map(str::trim)
                .filter(|t| t.starts_with(API_TOKEN_PREFIX))
                .ok_or(ApiError::Unauthenticated)?;
            let hash = secret::hash(token);
            let therapist_id = db::auth::use_api_token(&state.db, &hash, now)
                .await?
                .ok_or(ApiError::Unauthenticated)?;
            return Ok(Self { therapist_id });
        }
        let jar = CookieJar::from_headers(&parts.headers);
        let cookie = jar.get(SESSION_COOKIE).ok_or(ApiError::Unauthenticated)?;
        let hash = secret::hash(cookie.value());
        let session = db::auth::auth_session(&state.db, &hash)
            .await?
            .ok_or(ApiError::Unauthenticated)?;
        let idle_ms = duration_ms(state.settings.session_idle);
        let absolute_ms = duration_ms(state.settings.session_absolute);
        if now - session.last_seen_ms > idle_ms || now - session.created_ms > absolute_ms {
            db::auth::delete_auth_session(&state.db, &hash).await?;
            return Err(ApiError::Unauthenticated);
        }
        // Refresh the idle clock at most once a second to keep writes down.
        if now - session.last_seen_ms >= 1000 {
            db::auth::touch_auth_session(&state.db, &hash, now).await?;
        }
        Ok(Self {
            therapist_id: session.therapist_id,
        })
    }
}

pub fn duration_ms(d: std::time::Duration) -> i64 {
    i64::try_from(d.as_millis()).unwrap_or(i64::MAX)
}

/// Shortest accepted password.
pub const MIN_PASSWORD_CHARS: usize = 10;

/// Create a therapist account (admin CLI and tests): validates the fields and hashes the
/// password on the blocking pool.
pub async fn create_therapist(
    pool: &sqlx::SqlitePool,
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
