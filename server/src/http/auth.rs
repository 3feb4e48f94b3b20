//! Sign-in, sign-out and personal API tokens.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum_extra::extract::CookieJar;
use axum_extra::extract::cookie::{Cookie, SameSite};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::ApiJson;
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
/// session the request carried is ended). After 100 failed attempts within an hour the
/// account refuses sign-ins (429) until older failures age out.
#[utoipa::path(post, path = "/auth/login", tag = "auth", request_body = LoginRequest,
    responses(
        (status = 200, body = TherapistOut, description = "Signed in; `Set-Cookie: tandem_session`"),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 422, body = ErrorBody), (status = 429, body = ErrorBody)))]
pub async fn login(
    State(state): State<AppState>,
    jar: CookieJar,
    ApiJson(req): ApiJson<LoginRequest>,
) -> Result<(CookieJar, Json<TherapistOut>), ApiError> {
    let settings = &state.settings;
    let now = db::now_ms();
    let email = req.email.trim();
    let Some(therapist) = db::auth::therapist_by_email(&state.db, email).await? else {
        // Same cost as a real verification, so response time does not reveal accounts.
        password::hash(req.password, settings.password_hashing).await?;
        return Err(ApiError::BadCredentials);
    };
    let window_ms = duration_ms(settings.login_failure_window);
    let failures = db::auth::count_login_failures(&state.db, therapist.id, now - window_ms).await?;
    if failures >= settings.max_login_failures {
        tracing::warn!(
            therapist_id = therapist.id,
            "sign-in refused: too many failures"
        );
        return Err(ApiError::TooManyAttempts);
    }
    if !password::verify(req.password, therapist.password_hash.clone()).await? {
        db::auth::record_login_failure(&state.db, therapist.id, now, now - window_ms).await?;
        return Err(ApiError::BadCredentials);
    }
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
}

#[derive(Debug, Serialize, ToSchema)]
pub struct CreatedToken {
    pub id: i64,
    pub name: String,
    /// Shown once; send as `Authorization: Bearer <token>`. Only its hash is stored.
    pub token: String,
    pub created_at: String,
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
    let token = secret::generate(API_TOKEN_PREFIX)?;
    let now = db::now_ms();
    let id = db::auth::create_api_token(
        &state.db,
        caller.therapist_id,
        &name,
        &secret::hash(&token),
        now,
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(CreatedToken {
            id,
            name,
            token,
            created_at: rfc3339(now),
        }),
    ))
}
