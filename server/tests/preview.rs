//! `POST /prescriptions/{id}/preview` and the approval rule on a stored recording: a 60 s TIL
//! recording whose patient side pushes 10 N twice (`slave_fy_n`). The thesis impedance
//! replays it without a trip; a soft passive one (1, 30, 200) would carry the tool 50 mm and
//! trips the ±40 mm workspace. Approving the soft one is refused (409 `preview_trips`) until
//! the therapist gives an override reason, which is audit-logged with the trip; a prescription
//! with nothing to preview on is approved as before.

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;
use server::recording::{Block, SampleType};

mod common;
use common::*;

/// Two 10 N pushes (cosine edges of 0.3 s) at 10–12 s and 30–32 s, N.
fn push_force(t: f64) -> f64 {
    let edge = |u: f64| 0.5 * (1.0 - (std::f64::consts::PI * u.clamp(0.0, 1.0)).cos());
    let one = |on: f64| {
        let s = t - on;
        if s <= 0.0 {
            0.0
        } else if s < 0.3 {
            10.0 * edge(s / 0.3)
        } else if s < 1.7 {
            10.0
        } else {
            10.0 * (1.0 - edge((s - 1.7) / 0.3))
        }
    };
    one(10.0) + one(30.0)
}

/// Store a recording of `seconds` at 1 kHz for session `sid` with `channels`, each channel's
/// value from `value(channel name, t)`, in 1 s blocks.
async fn store_recording(
    pool: &server::db::Db,
    sid: i64,
    channels: &[String],
    seconds: u64,
    value: impl Fn(&str, f64) -> f64,
) {
    let names = serde_json::to_string(channels).expect("json");
    assert!(
        server::db::recordings::ensure(pool, sid, 1000.0, &names, 0)
            .await
            .expect("recording")
    );
    for b in 0..seconds {
        let first = b * 1000;
        let columns = channels
            .iter()
            .map(|c| {
                (first..first + 1000)
                    .map(|i| value(c, i as f64 * 1e-3))
                    .collect()
            })
            .collect();
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: first,
            columns,
        };
        let data = block.encode().expect("encodes");
        server::db::recordings::insert_block(
            pool,
            sid,
            i64::try_from(b).expect("seq"),
            i64::try_from(first).expect("first"),
            1000,
            &data,
            0,
        )
        .await
        .expect("block");
    }
}

async fn file(t: &Therapist, s: &Server, [m, b, k]: [f64; 3], source: Option<i64>) -> i64 {
    let (st, p) = call(
        &t.client,
        Method::POST,
        &s.url(&format!("/api/v1/patients/{}/prescriptions", t.patient_id)),
        Some(
            json!({"task": "screwdriving", "axes": [{"axis": "y", "m": m, "b": b, "k": k}],
                    "source_session_id": source}),
        ),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{p}");
    p["id"].as_i64().expect("id")
}

async fn post(t: &Therapist, s: &Server, path: &str, body: Option<Value>) -> (StatusCode, Value) {
    call(&t.client, Method::POST, &s.url(path), body).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn preview_predicts_the_trip_and_approval_needs_an_override() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "preview@clinic.test").await;

    let til = session(&t, &s, "TIL", None).await;
    let channels = lar_core::cases::channels::master_upload(&["y"]);
    store_recording(&c.pool, til, &channels, 60, |name, t| match name {
        "t_s" => t,
        "slave_fy_n" => push_force(t),
        // The therapist's own force and the positions are not what the preview replays.
        "fy_n" => -0.5 * push_force(t),
        _ => 0.0,
    })
    .await;
    let thesis = file(&t, &s, [3.89, 160.14, 3467.36], Some(til)).await;
    let soft = file(&t, &s, [1.0, 30.0, 200.0], Some(til)).await;

    // The thesis impedance: no trip, about 2.9 mm at 10 N.
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{thesis}/preview"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["trips"], false, "{v}");
    assert_eq!(v["source"]["kind"], "til");
    assert_eq!(v["source"]["session_id"], til);
    assert_eq!(v["source"]["channels"], json!(["slave_fy_n"]));
    assert_eq!(v["source"]["samples"], 60_000);
    let r = &v["candidates"][0]["report"];
    assert!(r["trip"].is_null(), "{}", r["trip"]);
    let d = r["peaks"]["displacement_m"]["value"]
        .as_f64()
        .expect("peak");
    assert!((2.3e-3..3.3e-3).contains(&d), "displacement {d}");
    assert_eq!(r["peaks"]["displacement_m"]["limit"], 0.04);
    assert!(r["peaks"]["hand_force_n"]["share"].as_f64().expect("share") < 0.6);
    assert!(r["tracking_error_m"]["max"].as_f64().expect("max") < 0.3e-3);
    let n = r["trace"]["t_s"].as_array().expect("t").len();
    assert!((1000..=2000).contains(&n), "{n} points");
    assert_eq!(
        r["trace"]["axes"][0]["position_m"]
            .as_array()
            .expect("y")
            .len(),
        n
    );
    println!(
        "60 s TIL recording: preview in {:.1} ms (server, one candidate)",
        v["compute_ms"].as_f64().expect("ms")
    );

    // Side by side with the soft one: the soft one leaves the workspace during the first push.
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{thesis}/preview"),
        Some(json!({"compare_with": soft})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["candidates"].as_array().expect("two").len(), 2);
    assert_eq!(v["candidates"][1]["prescription_id"], soft);
    let trip = &v["candidates"][1]["report"]["trip"];
    assert_eq!(trip["reason"], "workspace", "{trip}");
    let at = trip["time_s"].as_f64().expect("time");
    assert!((10.0..12.0).contains(&at), "trip at {at}");
    println!(
        "thesis vs soft on the same recording: {:.1} ms, soft trips {trip}",
        v["compute_ms"].as_f64().expect("ms")
    );

    // Bad requests name the field.
    for (body, field, status) in [
        (
            json!({"source": "bogus"}),
            "source",
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            json!({"compare_with": 999_999}),
            "compare_with",
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            json!({"max_points": 1}),
            "max_points",
            StatusCode::UNPROCESSABLE_ENTITY,
        ),
        (
            json!({"source": "last_tool"}),
            "source",
            StatusCode::CONFLICT,
        ),
    ] {
        let (st, v) = post(
            &t,
            &s,
            &format!("/api/v1/prescriptions/{soft}/preview"),
            Some(body.clone()),
        )
        .await;
        assert_eq!(st, status, "{body}: {v}");
        assert_eq!(v["error"]["field"], field, "{body}: {v}");
    }
    let (_, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{soft}/preview"),
        Some(json!({"source": "last_tool"})),
    )
    .await;
    assert_eq!(v["error"]["code"], "no_recording", "{v}");

    // Approval: the thesis one is approved; the soft one is refused without an override.
    let approve = format!("/api/v1/prescriptions/{soft}/approve");
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{thesis}/approve"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    for body in [
        None,
        Some(json!({})),
        Some(json!({"override_reason": "   "})),
    ] {
        let (st, v) = post(&t, &s, &approve, body.clone()).await;
        assert_eq!(st, StatusCode::CONFLICT, "{body:?}: {v}");
        assert_eq!(v["error"]["code"], "preview_trips", "{v}");
        assert_eq!(v["error"]["field"], "override_reason", "{v}");
        let m = v["error"]["message"].as_str().expect("message");
        assert!(
            m.contains("workspace") && m.contains(&format!("TIL session {til}")),
            "{m}"
        );
    }
    let status: String = server::on_pool!(c.pool.read(), |db| sqlx::query_scalar(
        "SELECT status FROM prescriptions WHERE id = $1"
    )
    .bind(soft)
    .fetch_one(db)
    .await)
    .expect("status");
    assert_eq!(status, "proposed", "refused approvals change nothing");
    let reason = "patient holds the tool lightly; supervised first session";
    let (st, v) = post(&t, &s, &approve, Some(json!({"override_reason": reason}))).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["status"], "approved");
    let details =
        server::db::audit::details(&c.pool, t.patient_id, "prescription.approve.override")
            .await
            .expect("audit");
    assert_eq!(details.len(), 1, "{details:?}");
    let d: Value = serde_json::from_str(details[0].as_deref().expect("detail")).expect("json");
    assert_eq!(d["reason"], reason);
    assert_eq!(d["prescription_id"], soft);
    assert_eq!(d["trip"]["reason"], "workspace");
    assert_eq!(d["source"]["session_id"], til);

    // A last TOOL session's home upload (`fy_n`) is a source too.
    let tool = session(&t, &s, "TOOL", None).await;
    let home = lar_core::cases::channels::home_upload(&["y"]);
    store_recording(&c.pool, tool, &home, 12, |name, t| match name {
        "t_s" => t,
        "fy_n" => push_force(t),
        _ => 0.0,
    })
    .await;
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{thesis}/preview"),
        Some(json!({"source": "last_tool"})),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["source"]["kind"], "last_tool");
    assert_eq!(v["source"]["session_id"], tool);
    assert_eq!(v["source"]["channels"], json!(["fy_n"]));
    assert_eq!(v["candidates"][0]["report"]["trip"], Value::Null);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_recording_the_approval_proceeds_as_before() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "norec@clinic.test").await;
    // A TIL session whose recording row has no blocks and no patient channel.
    let til = session(&t, &s, "TIL", None).await;
    store_til_identification(&c.pool, til).await;
    let soft = file(&t, &s, [1.0, 30.0, 200.0], Some(til)).await;
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{soft}/preview"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "no_recording");
    assert_eq!(v["error"]["field"], "source");
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{soft}/approve"),
        None,
    )
    .await;
    assert_eq!(
        st,
        StatusCode::OK,
        "nothing to preview on: approved as before: {v}"
    );
    // Approving twice is still "not proposed", before any preview.
    let (st, v) = post(
        &t,
        &s,
        &format!("/api/v1/prescriptions/{soft}/approve"),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["error"]["code"], "conflict");
}
