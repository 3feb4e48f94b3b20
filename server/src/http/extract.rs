//! Extractors whose rejections are [`ApiError`]s: JSON bodies (syntax → 400, wrong types or
//! missing fields → 422 naming the field), path and query parameters (→ 400).

use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::StatusCode;
use axum::http::header::CONTENT_TYPE;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;
use crate::AppState;
use crate::auth::Caller;

/// A JSON request body.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let is_json = is_json_body(&req);
        if !is_json {
            return Err(ApiError::UnsupportedMediaType);
        }
        let bytes = read_body(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// A JSON request body that may be left out: an empty body (any or no `Content-Type`) is
/// `T::default()`; a non-empty one must be JSON, as for [`ApiJson`].
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJsonOrEmpty<T>(pub T);

impl<S, T> FromRequest<S> for ApiJsonOrEmpty<T>
where
    T: DeserializeOwned + Default,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let is_json = is_json_body(&req);
        let bytes = read_body(req, state).await?;
        if bytes.iter().all(u8::is_ascii_whitespace) {
            return Ok(Self(T::default()));
        }
        if !is_json {
            return Err(ApiError::UnsupportedMediaType);
        }
        parse_json(&bytes).map(ApiJsonOrEmpty)
    }
}

/// Whether the request says its body is JSON (`application/json` or `application/*+json`).
fn is_json_body(req: &Request) -> bool {
    req.headers()
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|mime| {
            let mime = mime.trim();
            mime.eq_ignore_ascii_case("application/json")
                || (mime.starts_with("application/") && mime.ends_with("+json"))
        })
}

/// The whole body: 413 over the body limit, 400 when it cannot be read.
async fn read_body<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, state).await.map_err(|rejection| {
        if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge
        } else {
            ApiError::malformed("unreadable body")
        }
    })
}

/// Deserialize `bytes`, classifying failures as 400 (syntax) or 422 (data, with the field).
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|err| {
        let path = err.path().to_string();
        let inner = err.into_inner();
        match inner.classify() {
            serde_json::error::Category::Data => {
                let message = inner.to_string();
                let field = data_error_field(&path, &message);
                ApiError::invalid(field, strip_position(&message))
            }
            _ => ApiError::Malformed {
                message: strip_position(&inner.to_string()),
                field: None,
            },
        }
    })?;
    de.end()
        .map_err(|_| ApiError::malformed("trailing characters after the JSON value"))?;
    Ok(value)
}

/// For "missing field `x`" the path points at the parent object; name the field itself.
fn data_error_field(path: &str, message: &str) -> String {
    let missing = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.split('`').next());
    match (path, missing) {
        (".", Some(name)) => name.to_owned(),
        (parent, Some(name)) => format!("{parent}.{name}"),
        (".", None) => "body".to_owned(),
        (path, None) => path.to_owned(),
    }
}

fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) => message[..i].to_owned(),
        None => message.to_owned(),
    }
}

/// A path parameter.
#[derive(Debug, Clone, Copy)]
pub struct ApiPath<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiPath<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        axum::extract::Path::<T>::from_request_parts(parts, state)
            .await
            .map(|p| ApiPath(p.0))
            .map_err(|e: PathRejection| ApiError::Malformed {
                message: e.body_text(),
                field: Some("id".to_owned()),
            })
    }
}

/// Query parameters.
#[derive(Debug, Clone, Copy)]
pub struct ApiQuery<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiQuery<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        axum::extract::Query::<T>::from_request_parts(parts, state)
            .await
            .map(|q| ApiQuery(q.0))
            .map_err(|e: QueryRejection| ApiError::malformed(e.body_text()))
    }
}

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        crate::auth::authenticate(
            &state.db,
            &parts.headers,
            state.settings.session_idle,
            state.settings.session_absolute,
        )
        .await?
        .ok_or(ApiError::Unauthenticated)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Inner {
        m: f64,
    }

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Outer {
        name: String,
        axes: Vec<Inner>,
    }

    fn field_of(body: &str) -> (StatusCode, Option<String>) {
        match parse_json::<Outer>(body.as_bytes()) {
            Ok(_) => (StatusCode::OK, None),
            Err(ApiError::Invalid { field, .. }) => (StatusCode::UNPROCESSABLE_ENTITY, Some(field)),
            Err(e) => (e.status(), None),
        }
    }

    #[test]
    fn json_failures_are_classified_and_name_the_field() {
        assert_eq!(
            field_of(r#"{"name":"a","axes":[{"m":1}]}"#).0,
            StatusCode::OK
        );
        assert_eq!(field_of(r#"{"name":"a","#).0, StatusCode::BAD_REQUEST);
        assert_eq!(
            field_of(r#"{"name":"a","axes":[]} x"#).0,
            StatusCode::BAD_REQUEST
        );
        assert_eq!(field_of(r#"{"axes":[]}"#).1.as_deref(), Some("name"));
        assert_eq!(
            field_of(r#"{"name":1,"axes":[]}"#).1.as_deref(),
            Some("name")
        );
        assert_eq!(
            field_of(r#"{"name":"a","axes":[{"m":"x"}]}"#).1.as_deref(),
            Some("axes[0].m")
        );
        assert_eq!(
            field_of(r#"{"name":"a","axes":[{}]}"#).1.as_deref(),
            Some("axes[0].m")
        );
    }
}
