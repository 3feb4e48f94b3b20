//! Sign-in, sign-out, session cookies and their expiry, API tokens, the sign-in limit.

use reqwest::header::{AUTHORIZATION, COOKIE, SET_COOKIE};
use reqwest::{Method, StatusCode};
use serde_json::json;

use crate::harness::*;

fn session_cookie(resp: &reqwest::Response) -> String {
    resp.headers()
        .get_all(SET_COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .find(|v| v.starts_with("tandem_session="))
        .expect("session cookie set")
        .to_owned()
}

async fn raw_login(s: &TestServer, email: &str, password: &str) -> reqwest::Response {
    plain_client()
        .post(s.url("/api/v1/auth/login"))
        .json(&json!({"email": email, "password": password}))
        .send()
        .await
        .expect("sent")
}

async fn with_cookie(s: &TestServer, cookie: &str) -> StatusCode {
    plain_client()
        .get(s.url("/api/v1/patients"))
        .header(COOKIE, cookie)
        .send()
        .await
        .expect("sent")
        .status()
}

fn cookie_pair(set_cookie: &str) -> String {
    set_cookie.split(';').next().expect("pair").to_owned()
}

#[tokio::test]
async fn login_sets_a_strict_http_only_cookie_and_logout_ends_the_session() {
    let s = TestServer::spawn().await;
    s.therapist("a@clinic.test").await;

    let bad = raw_login(&s, "a@clinic.test", "wrong password!").await;
    assert_eq!(bad.status(), StatusCode::UNAUTHORIZED);
    let body: serde_json::Value = bad.json().await.expect("json");
    assert_eq!(body["error"]["code"], "bad_credentials");
    let unknown = raw_login(&s, "nobody@clinic.test", PASSWORD).await;
    assert_eq!(unknown.status(), StatusCode::UNAUTHORIZED);

    let ok = raw_login(&s, "a@clinic.test", PASSWORD).await;
    assert_eq!(ok.status(), StatusCode::OK);
    let set = session_cookie(&ok);
    assert!(set.contains("HttpOnly"), "{set}");
    assert!(set.contains("SameSite=Strict"), "{set}");
    assert!(set.contains("Path=/"), "{set}");
    let body: serde_json::Value = ok.json().await.expect("json");
    assert_eq!(body["email"], "a@clinic.test");
    let cookie = cookie_pair(&set);
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::OK);

    // Signing in again issues a new session id and ends the one the request carried.
    let again = plain_client()
        .post(s.url("/api/v1/auth/login"))
        .header(COOKIE, &cookie)
        .json(&json!({"email": "a@clinic.test", "password": PASSWORD}))
        .send()
        .await
        .expect("sent");
    assert_eq!(again.status(), StatusCode::OK);
    let cookie2 = cookie_pair(&session_cookie(&again));
    assert_ne!(cookie, cookie2);
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::UNAUTHORIZED);
    assert_eq!(with_cookie(&s, &cookie2).await, StatusCode::OK);

    // Only hashes are stored.
    let value = cookie2.trim_start_matches("tandem_session=");
    let stored: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM auth_sessions WHERE token_hash = ? OR CAST(token_hash AS TEXT) = ?",
    )
    .bind(value.as_bytes())
    .bind(value)
    .fetch_one(&s.pool)
    .await
    .expect("query");
    assert_eq!(stored, 0);

    let out = plain_client()
        .post(s.url("/api/v1/auth/logout"))
        .header(COOKIE, &cookie2)
        .send()
        .await
        .expect("sent");
    assert_eq!(out.status(), StatusCode::NO_CONTENT);
    assert_eq!(with_cookie(&s, &cookie2).await, StatusCode::UNAUTHORIZED);
}

#[tokio::test]
async fn cookie_client_round_trip() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let (status, _) = call(&c, Method::GET, &s.url("/api/v1/patients"), None).await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(&c, Method::POST, &s.url("/api/v1/auth/logout"), None).await;
    assert_eq!(status, StatusCode::NO_CONTENT);
    let (status, body) = call(&c, Method::GET, &s.url("/api/v1/patients"), None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(body["error"]["code"], "unauthenticated");
}

#[tokio::test]
async fn sessions_expire_when_idle_and_absolutely() {
    let s = TestServer::spawn().await;
    s.therapist("a@clinic.test").await;
    let idle_ms = i64::try_from(s.settings.session_idle.as_millis()).expect("fits");
    let absolute_ms = i64::try_from(s.settings.session_absolute.as_millis()).expect("fits");

    // Idle: last use longer ago than the idle limit.
    let cookie = cookie_pair(&session_cookie(
        &raw_login(&s, "a@clinic.test", PASSWORD).await,
    ));
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::OK);
    sqlx::query("UPDATE auth_sessions SET last_seen_ms = last_seen_ms - ? - 1000")
        .bind(idle_ms)
        .execute(&s.pool)
        .await
        .expect("age");
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::UNAUTHORIZED);

    // Absolute: in use a moment ago, but signed in longer ago than the absolute limit.
    let cookie = cookie_pair(&session_cookie(
        &raw_login(&s, "a@clinic.test", PASSWORD).await,
    ));
    sqlx::query("UPDATE auth_sessions SET created_ms = created_ms - ? - 1000")
        .bind(absolute_ms)
        .execute(&s.pool)
        .await
        .expect("age");
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::UNAUTHORIZED);
    let left: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM auth_sessions")
        .fetch_one(&s.pool)
        .await
        .expect("count");
    assert_eq!(left, 0, "expired sessions are deleted on use");
}

#[tokio::test]
async fn api_tokens_authenticate_scripts_and_are_stored_hashed() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let (status, body) = call(
        &c,
        Method::POST,
        &s.url("/api/v1/auth/tokens"),
        Some(json!({"name": "nightly export"})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    let token = body["token"].as_str().expect("token").to_owned();
    assert!(token.starts_with("tdm_pat_"));

    let script = plain_client();
    let resp = script
        .get(s.url("/api/v1/patients"))
        .header(AUTHORIZATION, format!("Bearer {token}"))
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::OK);
    let resp = script
        .get(s.url("/api/v1/patients"))
        .header(AUTHORIZATION, format!("Bearer {token}x"))
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);

    let plain: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM api_tokens WHERE CAST(token_hash AS TEXT) = ? OR name = ?",
    )
    .bind(&token)
    .bind(&token)
    .fetch_one(&s.pool)
    .await
    .expect("query");
    assert_eq!(plain, 0);
    let hashed: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM api_tokens WHERE token_hash = ?")
        .bind(server::auth::secret::hash(&token))
        .fetch_one(&s.pool)
        .await
        .expect("query");
    assert_eq!(hashed, 1);
}

#[tokio::test]
async fn a_hundred_failed_sign_ins_lock_the_account_for_the_hour() {
    let s = TestServer::spawn().await;
    s.therapist("a@clinic.test").await;
    s.therapist("b@clinic.test").await;
    for _ in 0..100 {
        assert_eq!(
            raw_login(&s, "a@clinic.test", "not the password")
                .await
                .status(),
            StatusCode::UNAUTHORIZED
        );
    }
    let locked = raw_login(&s, "a@clinic.test", PASSWORD).await;
    assert_eq!(locked.status(), StatusCode::TOO_MANY_REQUESTS);
    let body: serde_json::Value = locked.json().await.expect("json");
    assert_eq!(body["error"]["code"], "too_many_attempts");
    // Persisted, per account.
    let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM login_failures")
        .fetch_one(&s.pool)
        .await
        .expect("count");
    assert_eq!(n, 100);
    assert_eq!(
        raw_login(&s, "b@clinic.test", PASSWORD).await.status(),
        StatusCode::OK
    );
    // Failures older than the window no longer count.
    sqlx::query("UPDATE login_failures SET at_ms = at_ms - 3600 * 1000 - 1000")
        .execute(&s.pool)
        .await
        .expect("age");
    assert_eq!(
        raw_login(&s, "a@clinic.test", PASSWORD).await.status(),
        StatusCode::OK
    );
}

#[tokio::test]
async fn production_settings_hash_at_required_strength() {
    let s = TestServer::spawn_with(Settings {
        cookie_secure: false,
        ..Settings::production()
    })
    .await;
    s.therapist("strong@clinic.test").await;
    let phc: String = sqlx::query_scalar("SELECT password_hash FROM therapists")
        .fetch_one(&s.pool)
        .await
        .expect("hash");
    assert!(phc.starts_with("$argon2id$v=19$m=19456,t=2,p=1$"), "{phc}");
    assert_eq!(
        raw_login(&s, "strong@clinic.test", PASSWORD).await.status(),
        StatusCode::OK
    );
}

use server::Settings;
