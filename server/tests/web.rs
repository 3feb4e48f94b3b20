//! The dashboard is served at `/` from a directory, the API keeps routing and its JSON 404,
//! and every response carries the security headers.

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use server::{AppState, Settings};
use tower::ServiceExt;

async fn state() -> (AppState, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("temp dir");
    let url = format!("sqlite://{}", dir.path().join("t.db").display());
    let pool = server::db::connect(&url).await.expect("database");
    (AppState::new(pool, Settings::production()), dir)
}

async fn get(app: &axum::Router, path: &str) -> (StatusCode, axum::http::HeaderMap, String) {
    let res = app
        .clone()
        .oneshot(Request::get(path).body(Body::empty()).expect("request"))
        .await
        .expect("response");
    let status = res.status();
    let headers = res.headers().clone();
    let body = axum::body::to_bytes(res.into_body(), 1 << 20)
        .await
        .expect("body");
    (status, headers, String::from_utf8_lossy(&body).into_owned())
}

#[tokio::test]
async fn root_serves_index_and_api_still_routes() {
    let (state, tmp) = state().await;
    let web = tmp.path().join("dist");
    std::fs::create_dir_all(web.join("assets")).expect("dist");
    std::fs::write(
        web.join("index.html"),
        "<!doctype html><title>Tandem</title>",
    )
    .expect("index");
    std::fs::write(web.join("assets/app.js"), "console.log(1)").expect("asset");
    let app = server::http::app_with_web(state, Some(&web));

    let (status, headers, body) = get(&app, "/").await;
    assert_eq!(status, StatusCode::OK);
    assert!(body.contains("<title>Tandem</title>"), "{body}");
    assert!(
        headers[header::CONTENT_TYPE]
            .to_str()
            .expect("ascii")
            .starts_with("text/html")
    );
    assert_eq!(headers[header::X_CONTENT_TYPE_OPTIONS], "nosniff");
    assert_eq!(headers[header::X_FRAME_OPTIONS], "DENY");
    assert_eq!(headers[header::CONTENT_SECURITY_POLICY], server::web::CSP);

    let (status, headers, _) = get(&app, "/assets/app.js").await;
    assert_eq!(status, StatusCode::OK);
    assert!(
        headers[header::CONTENT_TYPE]
            .to_str()
            .expect("ascii")
            .contains("javascript")
    );

    // An unknown page outside the API falls back to the shell.
    let (status, _, body) = get(&app, "/board").await;
    assert_eq!(status, StatusCode::OK);
    assert!(body.contains("<title>Tandem</title>"));

    // The API routes as before: health, authentication required, JSON 404 for unknown routes.
    let (status, _, _) = get(&app, "/healthz").await;
    assert_eq!(status, StatusCode::OK);
    let (status, headers, body) = get(&app, "/api/v1/patients").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(headers[header::X_FRAME_OPTIONS], "DENY");
    assert!(body.contains("\"error\""), "{body}");
    let (status, _, body) = get(&app, "/api/v1/no-such-route").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(body.contains("\"not_found\""), "{body}");
}

#[tokio::test]
async fn without_dashboard_every_unknown_path_is_the_json_404() {
    let (state, _tmp) = state().await;
    let app = server::http::app(state);
    let (status, headers, body) = get(&app, "/").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(body.contains("\"not_found\""), "{body}");
    assert_eq!(headers[header::X_CONTENT_TYPE_OPTIONS], "nosniff");
}
