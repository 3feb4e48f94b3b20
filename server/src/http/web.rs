//! The therapist dashboard's static files (`web/dist`, built by `npm run build` in `web/`),
//! served from disk at `/` by `tower-http`'s `ServeDir`, and the security headers every
//! response carries. Served from disk rather than embedded so a dashboard rebuild needs no
//! server rebuild and a server build needs no Node toolchain. Owns no API route: anything
//! under `/api/` that no handler matched stays a JSON 404.

use std::path::{Path, PathBuf};

use axum::Router;
use axum::body::Body;
use axum::extract::Request;
use axum::http::{HeaderName, HeaderValue, header};
use axum::response::IntoResponse;
use tower::ServiceExt;
use tower_http::services::{ServeDir, ServeFile};
use tower_http::set_header::SetResponseHeaderLayer;

use super::error::ApiError;

/// Content-Security-Policy of every response: only this origin's scripts, styles, images and
/// connections (REST and the live websocket); never framed.
pub const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; \
                       img-src 'self' data:; connect-src 'self'; object-src 'none'; \
                       base-uri 'none'; form-action 'self'; frame-ancestors 'none'";

/// The default dashboard directory: `<workspace>/web/dist` ([`crate::config::default_web_dir`]).
pub fn default_dir() -> PathBuf {
    crate::config::default_web_dir()
}

/// Whether `dir` holds a built dashboard (an `index.html`).
pub fn is_built(dir: &Path) -> bool {
    dir.join("index.html").is_file()
}

/// Route every path not matched by the API to the dashboard in `dir` (`index.html` for
/// unknown paths outside `/api/`), keeping the API's JSON 404 under `/api/`.
pub fn with_dashboard<S: Clone + Send + Sync + 'static>(
    router: Router<S>,
    dir: &Path,
) -> Router<S> {
    let files = ServeDir::new(dir)
        .append_index_html_on_directories(true)
        .fallback(ServeFile::new(dir.join("index.html")));
    router.fallback(move |req: Request| {
        let files = files.clone();
        async move {
            if req.uri().path().starts_with("/api/") {
                return ApiError::NotFound("route").into_response();
            }
            match files.oneshot(req).await {
                Ok(res) => res.map(Body::new),
                Err(e) => match e {},
            }
        }
    })
}

/// The API's JSON 404 for every unmatched path (no dashboard configured).
pub fn without_dashboard<S: Clone + Send + Sync + 'static>(router: Router<S>) -> Router<S> {
    router.fallback(|| async { ApiError::NotFound("route") })
}

/// Add the security headers (CSP, `nosniff`, frame denial, no referrer) to every response.
pub fn security_headers<S: Clone + Send + Sync + 'static>(router: Router<S>) -> Router<S> {
    let set = |name: HeaderName, value: &'static str| {
        SetResponseHeaderLayer::overriding(name, HeaderValue::from_static(value))
    };
    router
        .layer(set(header::CONTENT_SECURITY_POLICY, CSP))
        .layer(set(header::X_CONTENT_TYPE_OPTIONS, "nosniff"))
        .layer(set(header::X_FRAME_OPTIONS, "DENY"))
        .layer(set(header::REFERRER_POLICY, "no-referrer"))
}
