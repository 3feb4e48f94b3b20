//! `GET /sessions/{id}/recording?format=csv|mcap`: blocks written through the db layer come
//! back sample for sample, as the `lar identify` CSV (checked by `lar_core`'s own parser) and
//! as MCAP (checked by reading it with the `mcap` crate).

#[path = "api/harness.rs"]
#[allow(dead_code)]
mod harness;

use harness::*;
use reqwest::{Method, StatusCode};
use server::db::recordings;
use server::recording::{Block, SampleType};

const RATE_HZ: f64 = 1000.0;
const CHANNELS: [&str; 6] = ["t_s", "x_m", "y_m", "fx_n", "fy_n", "slave_y_m"];

/// Sample `i` of channel `c`: distinct, irrational-looking values.
fn value(c: usize, i: u64) -> f64 {
    let t = i as f64 / RATE_HZ;
    match c {
        0 => t,
        _ => (c as f64) * 0.01 * (1.7 * t + c as f64).sin() + 1e-7 * i as f64,
    }
}

async fn peg_session(s: &TestServer, c: &reqwest::Client) -> i64 {
    let p = patient(s, c, "P").await;
    let mut body = session_body(p, "TIL");
    body["task"] = "peg_in_hole".into();
    let (status, b) = call(c, Method::POST, &s.url("/api/v1/sessions"), Some(body)).await;
    assert_eq!(status, StatusCode::CREATED, "{b}");
    b["id"].as_i64().expect("id")
}

/// 3.5 s in blocks of 1000, 1000, 1000 and 500 samples, f64 and one f32 block.
async fn write_blocks(s: &TestServer, sid: i64) -> u64 {
    let layout = serde_json::to_string(&CHANNELS).expect("json");
    assert!(
        recordings::ensure(&s.pool, sid, RATE_HZ, &layout, 0)
            .await
            .expect("ensure")
    );
    let sizes = [1000u64, 1000, 1000, 500];
    let mut first = 0u64;
    for (seq, &n) in sizes.iter().enumerate() {
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: first,
            columns: (0..CHANNELS.len())
                .map(|c| (first..first + n).map(|i| value(c, i)).collect())
                .collect(),
        };
        recordings::insert_block(
            &s.pool,
            sid,
            i64::try_from(seq).expect("fits"),
            i64::try_from(first).expect("fits"),
            i64::try_from(n).expect("fits"),
            &block.encode().expect("encode"),
            0,
        )
        .await
        .expect("insert");
        first += n;
    }
    first
}

#[tokio::test]
async fn csv_export_round_trips_through_the_identify_parser() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let sid = peg_session(&s, &c).await;
    let url = s.url(&format!("/api/v1/sessions/{sid}/recording?format=csv"));
    let (status, body) = call(&c, Method::GET, &url, None).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "no recording yet: {body}");

    let n = write_blocks(&s, sid).await;
    let resp = c.get(&url).send().await.expect("sent");
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(
        resp.headers()["content-type"]
            .to_str()
            .expect("ascii")
            .starts_with("text/csv")
    );
    let text = resp.text().await.expect("body");
    assert!(text.starts_with("t,x,y,fx,fy\n"), "{}", &text[..40]);
    let parsed = lar_core::cases::identify::parse_session_csv(&text).expect("parses");
    assert!((parsed.sample_rate_hz - RATE_HZ).abs() < 1e-6);
    let names: Vec<&str> = parsed.axes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["x", "y"]);
    for (a, (p, f)) in parsed.axes.iter().zip([(1, 3), (2, 4)]) {
        assert_eq!(a.position_m.len() as u64, n);
        for i in 0..n {
            let k = usize::try_from(i).expect("fits");
            assert_eq!(
                a.position_m[k],
                value(p, i),
                "{} position sample {i}",
                a.name
            );
            assert_eq!(a.force_n[k], value(f, i), "{} force sample {i}", a.name);
        }
    }
    // Default format is CSV.
    let (status, _) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/recording")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, body) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/recording?format=xml")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(field(&body), Some("format"));
}

#[tokio::test]
async fn mcap_export_has_one_channel_per_signal_and_every_sample() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let sid = peg_session(&s, &c).await;
    let n = write_blocks(&s, sid).await;
    let resp = c
        .get(s.url(&format!("/api/v1/sessions/{sid}/recording?format=mcap")))
        .send()
        .await
        .expect("sent");
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "application/x-mcap");
    let bytes = resp.bytes().await.expect("body");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary readable")
        .expect("has a summary");
    let mut topics: Vec<String> = summary
        .channels
        .values()
        .map(|ch| ch.topic.clone())
        .collect();
    topics.sort();
    let mut want: Vec<String> = CHANNELS.iter().map(|c| format!("/{c}")).collect();
    want.sort();
    assert_eq!(topics, want);
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "json");
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "jsonschema");
    }
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, n * CHANNELS.len() as u64);

    let mut seen = vec![0u64; CHANNELS.len()];
    let mut last_time = vec![None::<u64>; CHANNELS.len()];
    for message in mcap::MessageStream::new(&bytes).expect("stream") {
        let message = message.expect("message");
        let c = CHANNELS
            .iter()
            .position(|name| message.channel.topic == format!("/{name}"))
            .expect("known topic");
        let i = u64::from(message.sequence);
        let v: serde_json::Value = serde_json::from_slice(&message.data).expect("json message");
        assert_eq!(
            v["value"].as_f64(),
            Some(value(c, i)),
            "{} sample {i}",
            CHANNELS[c]
        );
        if let Some(prev) = last_time[c] {
            assert!(message.log_time > prev, "log time increases");
            assert_eq!(message.log_time - prev, 1_000_000, "1 kHz");
        }
        last_time[c] = Some(message.log_time);
        assert_eq!(i, seen[c], "samples in order");
        seen[c] += 1;
    }
    assert!(seen.iter().all(|&k| k == n), "{seen:?}");
}
