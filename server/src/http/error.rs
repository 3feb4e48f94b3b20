//! The one error type of the HTTP layer. Every failure leaves as
//! `{"error":{"code","message","field"}}` with its status; internal errors are logged with
//! their cause and answered with a fixed message, so no internal text reaches a client.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: the request cannot be parsed (bad JSON syntax, bad path or query).
    #[error("malformed request: {message}")]
    Malformed {
        message: String,
        field: Option<String>,
    },
    /// 401: no credentials, or wrong, expired or revoked ones.
    #[error("authentication required")]
    Unauthenticated,
    /// 401 at sign-in.
    #[error("wrong email or password")]
    BadCredentials,
    /// 404: does not exist, or belongs to another therapist (the two are not distinguished).
    #[error("{0} not found")]
    NotFound(&'static str),
    /// 409: the resource is not in a state that allows this.
    #[error("{0}")]
    Conflict(String),
    /// 409 with its own stable code (e.g. `already_acknowledged`), for conflicts a client
    /// handles specifically.
    #[error("{1}")]
    ConflictCode(&'static str, String),
    /// 409 with its own stable code and the request field it concerns (e.g. `preview_trips`
    /// on `override_reason`, `no_recording` on `source`).
    #[error("{message}")]
    ConflictField {
        code: &'static str,
        field: String,
        message: String,
    },
    /// 408: the request took longer than the configured timeout.
    #[error("request timed out")]
    Timeout,
    /// 413.
    #[error("request body too large")]
    PayloadTooLarge,
    /// 415.
    #[error("expected Content-Type: application/json")]
    UnsupportedMediaType,
    /// 405: the route exists, not with this method.
    #[error("method not allowed on this route")]
    MethodNotAllowed,
    /// 403: a state-changing request with the session cookie from another origin.
    #[error("cross-origin request refused: {0}")]
    CrossOrigin(String),
    /// 422: well-formed but a value is out of range or inconsistent.
    #[error("invalid `{field}`: {message}")]
    Invalid { field: String, message: String },
    /// 429: too many failed sign-ins for this account.
    #[error("too many failed sign-ins; try again later")]
    TooManyAttempts,
    /// 503: at capacity (e.g. every sign-in hashing slot busy); retry after `Retry-After`.
    #[error("server busy; try again shortly")]
    Busy,
    /// 500: logged, never shown.
    #[error(transparent)]
    Internal(#[from] anyhow::Error),
}

impl ApiError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn malformed(message: impl Into<String>) -> Self {
        Self::Malformed {
            message: message.into(),
            field: None,
        }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            Self::Malformed { .. } => StatusCode::BAD_REQUEST,
            Self::Unauthenticated | Self::BadCredentials => StatusCode::UNAUTHORIZED,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) | Self::ConflictCode(..) | Self::ConflictField { .. } => {
                StatusCode::CONFLICT
            }
            Self::Timeout => StatusCode::REQUEST_TIMEOUT,
            Self::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Self::CrossOrigin(_) => StatusCode::FORBIDDEN,
            Self::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            Self::TooManyAttempts => StatusCode::TOO_MANY_REQUESTS,
            Self::Busy => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn code(&self) -> &'static str {
        match self {
            Self::Malformed { .. } => "malformed",
            Self::Unauthenticated => "unauthenticated",
            Self::BadCredentials => "bad_credentials",
            Self::NotFound(_) => "not_found",
            Self::Conflict(_) => "conflict",
            Self::ConflictCode(code, _) => code,
            Self::ConflictField { code, .. } => code,
            Self::Timeout => "timeout",
            Self::PayloadTooLarge => "payload_too_large",
            Self::UnsupportedMediaType => "unsupported_media_type",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::CrossOrigin(_) => "cross_origin",
            Self::Invalid { .. } => "invalid",
            Self::TooManyAttempts => "too_many_attempts",
            Self::Busy => "busy",
            Self::Internal(_) => "internal",
        }
    }
}

impl From<crate::clinic::ClinicError> for ApiError {
    fn from(e: crate::clinic::ClinicError) -> Self {
        use crate::clinic::ClinicError as C;
        match e {
            C::NotFound(what) => Self::NotFound(what),
            C::Conflict(m) => Self::Conflict(m),
            C::Invalid { field, reason } => Self::invalid(field, reason),
            C::Db(e) => e.into(),
            e @ C::Corrupt { .. } => Self::Internal(anyhow::Error::new(e)),
        }
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        Self::Internal(anyhow::Error::new(e).context("database"))
    }
}

impl From<lar_core::LarError> for ApiError {
    fn from(e: lar_core::LarError) -> Self {
        match e.field() {
            Some(field) => Self::invalid(field, e.to_string()),
            None => Self::Internal(anyhow::Error::new(e)),
        }
    }
}

/// The error document.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code: malformed, unauthenticated, bad_credentials, not_found,
    /// conflict (or a specific conflict: already_acknowledged, no_recording,
    /// unusable_recording, preview_trips), timeout, payload_too_large,
    /// unsupported_media_type, invalid, too_many_attempts, busy, internal.
    pub code: String,
    pub message: String,
    /// The offending field (JSON path or parameter name), when there is one.
    pub field: Option<String>,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let (message, field) = match &self {
            Self::Internal(cause) => {
                tracing::error!(error = ?cause, "internal error");
                ("internal server error".to_owned(), None)
            }
            Self::Malformed { message, field } => {
                (format!("malformed request: {message}"), field.clone())
            }
            Self::Invalid { field, message } => (message.clone(), Some(field.clone())),
            Self::ConflictField { field, message, .. } => (message.clone(), Some(field.clone())),
            other => (other.to_string(), None),
        };
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code().to_owned(),
                message,
                field,
            },
        };
        (status, Json(body)).into_response()
    }
}
