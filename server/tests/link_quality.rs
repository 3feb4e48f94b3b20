//! The server measures each connected agent's link (websocket ping round trips, unanswered
//! share) and shows it to the therapist's live view, its snapshot and `GET /api/v1/agents`.

mod common;

use common::{Server, Therapist, WAIT, clinic, therapist};
use common::{connected, control_link, live_view, next_of};
use serde_json::Value;
use server::live::LiveSettings;

fn finite_rtt(v: &Value) -> Option<f64> {
    v["rtt_ms"].as_f64().filter(|r| r.is_finite() && *r >= 0.0)
}

/// The therapist's home agent as `GET /api/v1/agents` lists it.
async fn listed_home_agent(t: &Therapist, s: &Server) -> Value {
    let list: Value = t
        .client
        .get(s.url("/api/v1/agents"))
        .send()
        .await
        .expect("list")
        .json()
        .await
        .expect("json");
    list.as_array()
        .and_then(|a| a.iter().find(|x| x["id"] == t.home_id))
        .cloned()
        .expect("home agent listed")
}

#[tokio::test]
async fn a_connected_agents_rtt_and_loss_reach_the_live_view_and_the_rest_api() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let (mut live, snap) = live_view(&s, &t.cookie).await;
    let before = snap["agents"]
        .as_array()
        .and_then(|a| a.iter().find(|x| x["agent_id"] == t.home_id))
        .cloned()
        .expect("home agent in the snapshot");
    assert_eq!(before["online"], false);
    assert!(
        before["rtt_ms"].is_null() && before["loss_percent"].is_null(),
        "{before}"
    );

    let mut h = control_link(&c, &s, &t.home_token, "home");
    assert_eq!(connected(&mut h).await, t.home_id);
    // Frames come once a second; loss is judged once a ping is two intervals old.
    let frame = tokio::time::timeout(WAIT, async {
        loop {
            let v = next_of(&mut live, "agent_link").await;
            assert_eq!(v["agent_id"], t.home_id, "{v}");
            if finite_rtt(&v).is_some() && !v["loss_percent"].is_null() {
                return v;
            }
        }
    })
    .await
    .expect("a measured agent_link frame in time");
    let rtt = finite_rtt(&frame).expect("rtt");
    assert_eq!(
        frame["loss_percent"].as_f64(),
        Some(0.0),
        "loopback: {frame}"
    );
    println!("loopback link: rtt_ms {rtt:.3}, loss_percent 0");

    // A new dashboard gets the figures in its snapshot.
    let (_live2, snap) = live_view(&s, &t.cookie).await;
    let a = snap["agents"]
        .as_array()
        .and_then(|a| a.iter().find(|x| x["agent_id"] == t.home_id))
        .cloned()
        .expect("home agent in the snapshot");
    assert_eq!(a["online"], true, "{a}");
    assert!(finite_rtt(&a).is_some(), "{a}");
    assert_eq!(a["loss_percent"].as_f64(), Some(0.0), "{a}");

    // And so does the REST list.
    let a = listed_home_agent(&t, &s).await;
    assert_eq!(a["online"], true, "{a}");
    assert!(finite_rtt(&a).is_some(), "{a}");
    assert_eq!(a["loss_percent"].as_f64(), Some(0.0), "{a}");

    // Disconnected: offline, figures null again.
    h.shutdown().await;
    let v = next_of(&mut live, "agent_presence").await;
    assert_eq!(v["online"], false, "{v}");
    let a = listed_home_agent(&t, &s).await;
    assert_eq!(a["online"], false, "{a}");
    assert!(a["rtt_ms"].is_null() && a["loss_percent"].is_null(), "{a}");
}
