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
    let stored: i64 = server::on_pool!(s.pool.read(), |db| {
        sqlx::query_scalar("SELECT COUNT(*) FROM auth_sessions WHERE token_hash = $1")
            .bind(value.as_bytes())
            .fetch_one(db)
            .await
    })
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
    server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE auth_sessions SET last_seen_ms = last_seen_ms - $1 - 1000"
    )
    .bind(idle_ms)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("age");
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::UNAUTHORIZED);

    // Absolute: in use a moment ago, but signed in longer ago than the absolute limit.
    let cookie = cookie_pair(&session_cookie(
        &raw_login(&s, "a@clinic.test", PASSWORD).await,
    ));
    server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE auth_sessions SET created_ms = created_ms - $1 - 1000"
    )
    .bind(absolute_ms)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("age");
    assert_eq!(with_cookie(&s, &cookie).await, StatusCode::UNAUTHORIZED);
    let left: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM auth_sessions"
    )
    .fetch_one(db)
    .await)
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

    let plain: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM api_tokens WHERE token_hash = $1 OR name = $2",
    )
    .bind(token.as_bytes())
    .bind(&token)
    .fetch_one(db)
    .await)
    .expect("query");
    assert_eq!(plain, 0);
    let hashed: i64 = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT COUNT(*) FROM api_tokens WHERE token_hash = $1"
    )
    .bind(server::auth::secret::hash(&token))
    .fetch_one(db)
    .await)
    .expect("query");
    assert_eq!(hashed, 1);
}

/// A client bound to `ip` on loopback (127.0.0.0/8 is all loopback on Linux): another client
/// address as far as the server can tell.
fn client_from(ip: [u8; 4]) -> reqwest::Client {
    reqwest::Client::builder()
        .local_address(std::net::IpAddr::from(ip))
        .build()
        .expect("client")
}

async fn login_from(
    client: &reqwest::Client,
    s: &TestServer,
    email: &str,
    password: &str,
) -> reqwest::Response {
    client
        .post(s.url("/api/v1/auth/login"))
        .json(&json!({"email": email, "password": password}))
        .send()
        .await
        .expect("sent")
}

/// Issue 12, finding 5: after 100 failures the account refused even the right password (a
/// lockout anyone could cause), a 429 proved the account existed, and concurrent attempts
/// overran the limit. Now each (client address, email) has `max_login_failures` attempts per
/// window, for known and unknown emails alike, counted atomically.
#[tokio::test]
async fn sign_in_attempts_are_limited_per_client_and_email_and_never_lock_others_out() {
    let s = TestServer::spawn().await;
    s.therapist("a@clinic.test").await;
    let limit = s.settings.max_login_failures;
    let attacker = client_from([127, 0, 0, 2]);
    for email in ["a@clinic.test", "nobody@clinic.test"] {
        for _ in 0..limit {
            let r = login_from(&attacker, &s, email, "not the password").await;
            assert_eq!(r.status(), StatusCode::UNAUTHORIZED, "{email}");
        }
        // Throttled: the same answer for a known and an unknown email, right password or not.
        let r = login_from(&attacker, &s, email, PASSWORD).await;
        assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS, "{email}");
        let retry: u64 = r
            .headers()
            .get("retry-after")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse().ok())
            .expect("Retry-After in seconds");
        assert!(retry >= 1 && retry <= s.settings.login_failure_window.as_secs());
        let body: serde_json::Value = r.json().await.expect("json");
        assert_eq!(body["error"]["code"], "too_many_attempts");
    }
    // The therapist, from their own address, is not locked out by the attacker.
    let own = client_from([127, 0, 0, 3]);
    assert_eq!(
        login_from(&own, &s, "a@clinic.test", PASSWORD)
            .await
            .status(),
        StatusCode::OK
    );
    // A success clears that client's attempts: failing again starts from zero.
    for _ in 0..limit - 1 {
        let r = login_from(&own, &s, "a@clinic.test", "typo").await;
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    }
    assert_eq!(
        login_from(&own, &s, "a@clinic.test", PASSWORD)
            .await
            .status(),
        StatusCode::OK
    );
    // Over all emails, the attacker's address has `max_client_login_failures` failures.
    let client_limit = s.settings.max_client_login_failures;
    let mut failed = 2 * limit;
    for i in 0.. {
        let r = login_from(&attacker, &s, &format!("guess{i}@clinic.test"), "x").await;
        if r.status() == StatusCode::TOO_MANY_REQUESTS {
            break;
        }
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        failed += 1;
        assert!(
            failed <= client_limit,
            "more than {client_limit} failures checked"
        );
    }
    assert_eq!(failed, client_limit);
    // Once the window is over, the attacker's address may try again.
    server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE login_throttle SET window_start_ms = window_start_ms - $1"
    )
    .bind(i64::try_from(s.settings.login_failure_window.as_millis()).expect("ms") + 1000)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("age");
    assert_eq!(
        login_from(&attacker, &s, "a@clinic.test", PASSWORD)
            .await
            .status(),
        StatusCode::OK
    );
}

#[tokio::test]
async fn concurrent_attempts_are_counted_atomically() {
    let s = TestServer::spawn().await;
    s.therapist("a@clinic.test").await;
    let limit = s.settings.max_login_failures;
    let attacker = client_from([127, 0, 0, 4]);
    let tries = 5 * limit;
    let answers = futures_util::future::join_all(
        (0..tries).map(|_| login_from(&attacker, &s, "a@clinic.test", "not the password")),
    )
    .await;
    let unauthorized = answers
        .iter()
        .filter(|r| r.status() == StatusCode::UNAUTHORIZED)
        .count();
    let throttled = answers
        .iter()
        .filter(|r| r.status() == StatusCode::TOO_MANY_REQUESTS)
        .count();
    assert_eq!(
        (unauthorized, throttled),
        (
            usize::try_from(limit).expect("limit"),
            usize::try_from(tries - limit).expect("n")
        ),
        "exactly the limit is checked"
    );
}

/// The resident set of this process, kB (`/proc/self/status` `VmRSS`).
fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .expect("status")
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS")
}

/// Issue 12, finding 1: 64 concurrent sign-ins with unknown emails took the server from 14 MB
/// to 2.79 GB (a 19 MiB argon2id hash each, unbounded). Now at most the hash limit's slots
/// hash at once; the rest wait up to its queue wait and are answered 503 `busy`.
#[tokio::test]
async fn sixty_four_concurrent_unknown_email_sign_ins_are_bounded_in_memory() {
    use server::auth::password::HashLimit;
    let s = TestServer::spawn_with(Settings {
        cookie_secure: false,
        password_hash_limit: HashLimit::new(2, std::time::Duration::from_millis(300)),
        ..Settings::production()
    })
    .await;
    let before_kb = rss_kb();
    let client = plain_client();
    let answers = futures_util::future::join_all((0..64).map(|i| {
        let email = format!("unknown{i}@clinic.test");
        let client = &client;
        let s = &s;
        async move { login_from(client, s, &email, "guess").await.status() }
    }))
    .await;
    let grown_mb = rss_kb().saturating_sub(before_kb) / 1024;
    let checked = answers
        .iter()
        .filter(|s| **s == StatusCode::UNAUTHORIZED)
        .count();
    let busy = answers
        .iter()
        .filter(|s| **s == StatusCode::SERVICE_UNAVAILABLE)
        .count();
    println!("64 unknown-email sign-ins: {checked} checked, {busy} busy (503), RSS +{grown_mb} MB");
    assert_eq!(checked + busy, 64, "{answers:?}");
    assert!(checked >= 2, "the slots were used: {answers:?}");
    assert!(grown_mb < 200, "resident set grew {grown_mb} MB");
}

/// Issue 12, finding 6: personal API tokens could not be listed, expired or revoked.
#[tokio::test]
async fn api_tokens_expire_and_are_listed_and_revoked_and_a_password_change_revokes_all() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let make = |name: &'static str, days: Option<i64>| {
        let (c, s) = (&c, &s);
        async move {
            let mut body = json!({"name": name});
            if let Some(d) = days {
                body["expires_in_days"] = json!(d);
            }
            let (status, body) =
                call(c, Method::POST, &s.url("/api/v1/auth/tokens"), Some(body)).await;
            assert_eq!(status, StatusCode::CREATED, "{body}");
            (
                body["id"].as_i64().expect("id"),
                body["token"].as_str().expect("token").to_owned(),
            )
        }
    };
    let works = |token: String| {
        let s = &s;
        async move {
            plain_client()
                .get(s.url("/api/v1/patients"))
                .header(AUTHORIZATION, format!("Bearer {token}"))
                .send()
                .await
                .expect("sent")
                .status()
        }
    };
    for days in [0, 366, -1] {
        let (status, err) = call(
            &c,
            Method::POST,
            &s.url("/api/v1/auth/tokens"),
            Some(json!({"name": "x", "expires_in_days": days})),
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{days}: {err}");
        assert_eq!(err["error"]["field"], "expires_in_days");
    }
    let (nightly, nightly_token) = make("nightly export", None).await;
    let (old, old_token) = make("old script", Some(1)).await;
    let (spare, spare_token) = make("spare", Some(365)).await;
    assert_eq!(works(nightly_token.clone()).await, StatusCode::OK);
    // Revoked: at once, idempotent; listed as such.
    for _ in 0..2 {
        let (status, _) = call(
            &c,
            Method::DELETE,
            &s.url(&format!("/api/v1/auth/tokens/{nightly}")),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::NO_CONTENT);
    }
    assert_eq!(works(nightly_token).await, StatusCode::UNAUTHORIZED);
    // Expired: a day later (moved back in the database).
    server::on_pool!(s.pool.write_pool(), |db| sqlx::query(
        "UPDATE api_tokens SET expires_ms = $1 WHERE id = $2"
    )
    .bind(server::db::now_ms() - 1)
    .bind(old)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))
    .expect("age");
    assert_eq!(works(old_token).await, StatusCode::UNAUTHORIZED);
    let (status, list) = call(&c, Method::GET, &s.url("/api/v1/auth/tokens"), None).await;
    assert_eq!(status, StatusCode::OK, "{list}");
    let listed: Vec<(i64, bool, bool)> = list
        .as_array()
        .expect("array")
        .iter()
        .map(|t| {
            (
                t["id"].as_i64().expect("id"),
                t["active"] == true,
                t["revoked_at"].is_string(),
            )
        })
        .collect();
    assert_eq!(
        listed,
        [
            (spare, true, false),
            (old, false, false),
            (nightly, false, true)
        ]
    );
    assert!(
        !list.to_string().contains("tdm_pat_"),
        "never the token itself: {list}"
    );
    // A password change (by the administrator) ends the browser session and revokes the rest.
    let (id, revoked) = server::auth::set_password(
        &s.pool,
        "a@clinic.test",
        "another long password".to_owned(),
        HashParams::insecure_fast_for_tests(),
    )
    .await
    .expect("set");
    assert!(id > 0);
    assert_eq!(
        revoked, 2,
        "the spare and the expired one were not yet revoked"
    );
    assert_eq!(works(spare_token).await, StatusCode::UNAUTHORIZED);
    let (status, _) = call(&c, Method::GET, &s.url("/api/v1/patients"), None).await;
    assert_eq!(
        status,
        StatusCode::UNAUTHORIZED,
        "the browser session ended too"
    );
    assert_eq!(
        raw_login(&s, "a@clinic.test", "another long password")
            .await
            .status(),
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
    let phc: String = server::on_pool!(s.pool.read(), |db| sqlx::query_scalar(
        "SELECT password_hash FROM therapists"
    )
    .fetch_one(db)
    .await)
    .expect("hash");
    assert!(phc.starts_with("$argon2id$v=19$m=19456,t=2,p=1$"), "{phc}");
    assert_eq!(
        raw_login(&s, "strong@clinic.test", PASSWORD).await.status(),
        StatusCode::OK
    );
}

use server::Settings;
use server::auth::password::HashParams;
