//! Sign-in, sign-out and personal API tokens.

use std::net::SocketAddr;

use axum::extract::{ConnectInfo, State};
use axum::http::StatusCode;
use axum::http::header::RETRY_AFTER;
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use axum_extra::extract::CookieJar;
use axum_extra::extract::cookie::{Cookie, SameSite};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::{rfc3339, text_field};
use crate::AppState;
use crate::auth::{API_TOKEN_PREFIX, Caller, SESSION_COOKIE, duration_ms, password, secret};
use crate::db;

#[derive(Debug, Deserialize, ToSchema)]
pub struct LoginRequest {
    pub email: String,
    pub password: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct TherapistOut {
    pub id: i64,
    pub email: String,
    pub name: String,
}

/// Sign in. Sets an HttpOnly, SameSite=Strict session cookie with a fresh session id (any
/// session the request carried is ended). Each (client address, email) pair may make
/// `max_login_failures` attempts per window without a success, and each client address
/// `max_client_login_failures` failures over all emails; more are answered 429 with
/// `Retry-After`, for known and unknown emails alike (other clients are unaffected, so nobody
/// can lock a therapist out). Password checks are bounded in number; when no slot frees up
/// within the queue wait the answer is 503 `busy` with `Retry-After`.
#[utoipa::path(post, path = "/auth/login", tag = "auth", request_body = LoginRequest,
    responses(
        (status = 200, body = TherapistOut, description = "Signed in; `Set-Cookie: tandem_session`"),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 422, body = ErrorBody), (status = 429, body = ErrorBody),
        (status = 503, body = ErrorBody)))]
pub async fn login(
    State(state): State<AppState>,
    peer: Option<Extension<ConnectInfo<SocketAddr>>>,
    jar: CookieJar,
    ApiJson(req): ApiJson<LoginRequest>,
) -> Result<(CookieJar, Json<TherapistOut>), Refusal> {
    let settings = &state.settings;
    let now = db::now_ms();
    let email = req.email.trim();
    // Served without connection info (in-process `oneshot` tests): one shared client key.
    let client = peer.map_or_else(
        || "unknown".to_owned(),
        |Extension(ConnectInfo(addr))| addr.ip().to_canonical().to_string(),
    );
    let account = secret::hash(&email.to_lowercase());
    let window_ms = duration_ms(settings.login_failure_window);
    let cutoff = now - window_ms;
    // Counted before anything is looked up or hashed: known and unknown emails take one path.
    // Two budgets: this (client, email) pair's, and the client's over all emails (its key is
    // the hash of the empty string, which no trimmed email has).
    let everyone = secret::hash("");
    for (key, limit) in [
        (&account, settings.max_login_failures),
        (&everyone, settings.max_client_login_failures),
    ] {
        if db::auth::reserve_login_attempt(&state.db, &client, key, now, cutoff, limit).await? {
            continue;
        }
        if key == &everyone {
            db::auth::release_login_attempt(&state.db, &client, &account).await?;
        }
        let started = db::auth::login_window_start(&state.db, &client, key)
            .await?
            .unwrap_or(now);
        let wait_ms = (started + window_ms - now).max(0);
        tracing::warn!(client = %client, "sign-in throttled: too many attempts");
        return Err(Refusal(
            ApiError::TooManyAttempts,
            Some(u64::try_from(wait_ms).unwrap_or(0).div_ceil(1000).max(1)),
        ));
    }
    let therapist = db::auth::therapist_by_email(&state.db, email).await?;
    // Unknown email: verify against a hash that matches nothing, at the same cost.
    let phc = therapist.as_ref().map_or_else(
        || password::dummy_phc(settings.password_hashing),
        |t| t.password_hash.clone(),
    );
    let verified =
        password::verify_limited(&settings.password_hash_limit, req.password, phc).await?;
    let Some(matches) = verified else {
        // Not checked: give both attempts back.
        db::auth::release_login_attempt(&state.db, &client, &account).await?;
        db::auth::release_login_attempt(&state.db, &client, &everyone).await?;
        tracing::warn!("sign-in refused: every password hashing slot busy");
        let wait_s = settings.password_hash_limit.queue_wait().as_secs().max(1);
        return Err(Refusal(ApiError::Busy, Some(wait_s)));
    };
    let Some(therapist) = therapist.filter(|_| matches) else {
        return Err(ApiError::BadCredentials.into());
    };
    // A success clears the pair and gives the client's attempt back (only failures use up the
    // client's budget, and one account's success does not reset the others').
    db::auth::clear_login_attempts(&state.db, &client, &account, cutoff).await?;
    db::auth::release_login_attempt(&state.db, &client, &everyone).await?;
    if let Some(old) = jar.get(SESSION_COOKIE) {
        db::auth::delete_auth_session(&state.db, &secret::hash(old.value())).await?;
    }
    let token = secret::generate("")?;
    db::auth::create_auth_session(&state.db, &secret::hash(&token), therapist.id, now).await?;
    let max_age =
        time::Duration::try_from(settings.session_absolute).unwrap_or(time::Duration::DAY);
    let cookie = Cookie::build((SESSION_COOKIE, token))
        .http_only(true)
        .same_site(SameSite::Strict)
        .secure(settings.cookie_secure)
        .path("/")
        .max_age(max_age)
        .build();
    Ok((
        jar.add(cookie),
        Json(TherapistOut {
            id: therapist.id,
            email: therapist.email,
            name: therapist.name,
        }),
    ))
}

/// A sign-in refusal: the error, with `Retry-After` (seconds) when waiting helps.
#[derive(Debug)]
pub struct Refusal(ApiError, Option<u64>);

impl From<ApiError> for Refusal {
    fn from(e: ApiError) -> Self {
        Self(e, None)
    }
}

impl From<sqlx::Error> for Refusal {
    fn from(e: sqlx::Error) -> Self {
        Self(e.into(), None)
    }
}

impl From<anyhow::Error> for Refusal {
    fn from(e: anyhow::Error) -> Self {
        Self(e.into(), None)
    }
}

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        match self.1 {
            Some(s) => ([(RETRY_AFTER, s.to_string())], self.0).into_response(),
            None => self.0.into_response(),
        }
    }
}

/// Sign out: ends the browser session and clears its cookie.
#[utoipa::path(post, path = "/auth/logout", tag = "auth",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 204, description = "Signed out"), (status = 401, body = ErrorBody)))]
pub async fn logout(
    State(state): State<AppState>,
    _caller: Caller,
    jar: CookieJar,
) -> Result<(CookieJar, StatusCode), ApiError> {
    if let Some(cookie) = jar.get(SESSION_COOKIE) {
        db::auth::delete_auth_session(&state.db, &secret::hash(cookie.value())).await?;
    }
    let removal = Cookie::build(SESSION_COOKIE).path("/").build();
    Ok((jar.remove(removal), StatusCode::NO_CONTENT))
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct CreateTokenRequest {
    /// What the token is for (e.g. "analysis script").
    pub name: String,
    /// Lifetime in days, 1–365 (default 90); the token stops authenticating then.
    #[schema(minimum = 1, maximum = 365)]
    pub expires_in_days: Option<i64>,
}

/// Default lifetime of a personal API token, days.
pub const TOKEN_DEFAULT_DAYS: i64 = 90;
/// Longest lifetime of a personal API token, days.
pub const TOKEN_MAX_DAYS: i64 = 365;

#[derive(Debug, Serialize, ToSchema)]
pub struct CreatedToken {
    pub id: i64,
    pub name: String,
    /// Shown once; send as `Authorization: Bearer <token>`. Only its hash is stored.
    pub token: String,
    pub created_at: String,
    pub expires_at: String,
}

/// A personal API token as its owner sees it listed (never the token itself).
#[derive(Debug, Serialize, ToSchema)]
pub struct TokenOut {
    pub id: i64,
    pub name: String,
    pub created_at: String,
    pub last_used_at: Option<String>,
    pub expires_at: Option<String>,
    pub revoked_at: Option<String>,
    /// Authenticates now: not revoked, not expired.
    pub active: bool,
}

/// Create a personal API token for scripts.
#[utoipa::path(post, path = "/auth/tokens", tag = "auth", request_body = CreateTokenRequest,
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = CreatedToken), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create_token(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateTokenRequest>,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let name = text_field("name", &req.name, 200)?;
    let days = req.expires_in_days.unwrap_or(TOKEN_DEFAULT_DAYS);
    if !(1..=TOKEN_MAX_DAYS).contains(&days) {
        return Err(ApiError::invalid(
            "expires_in_days",
            format!("must be in 1..={TOKEN_MAX_DAYS}, got {days}"),
        ));
    }
    let token = secret::generate(API_TOKEN_PREFIX)?;
    let now = db::now_ms();
    let expires_ms = now + days * 86_400_000;
    let id = db::auth::create_api_token(
        &state.db,
        caller.therapist_id,
        &name,
        &secret::hash(&token),
        now,
        expires_ms,
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(CreatedToken {
            id,
            name,
            token,
            created_at: rfc3339(now),
            expires_at: rfc3339(expires_ms),
        }),
    ))
}

/// The caller's personal API tokens, newest first (revoked and expired ones included).
#[utoipa::path(get, path = "/auth/tokens", tag = "auth",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<TokenOut>), (status = 401, body = ErrorBody)))]
pub async fn list_tokens(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<Vec<TokenOut>>, ApiError> {
    let now = db::now_ms();
    let tokens = db::auth::api_tokens_of(&state.db, caller.therapist_id).await?;
    Ok(Json(
        tokens
            .into_iter()
            .map(|t| TokenOut {
                id: t.id,
                name: t.name,
                created_at: rfc3339(t.created_ms),
                last_used_at: t.last_used_ms.map(rfc3339),
                expires_at: t.expires_ms.map(rfc3339),
                revoked_at: t.revoked_ms.map(rfc3339),
                active: t.revoked_ms.is_none() && t.expires_ms.is_none_or(|e| e > now),
            })
            .collect(),
    ))
}

/// Revoke one of the caller's personal API tokens (idempotent); it stops authenticating at
/// once.
#[utoipa::path(delete, path = "/auth/tokens/{id}", tag = "auth",
    params(("id" = i64, Path, description = "Token id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 204, description = "Revoked"), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn revoke_token(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<StatusCode, ApiError> {
    if db::auth::revoke_api_token(&state.db, caller.therapist_id, id, db::now_ms()).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound("token"))
    }
}
