//! A running TIL session streams its forces to the live view: real `agent run --server`
//! processes (master and home, simulated robots, direct UDP link) against the real server; a
//! dashboard connected to `/api/v1/live/ws` receives decimated telemetry frames (≤ 100 Hz) of
//! that session with the hand forces and positions of both sides, and a dashboard that
//! connects while the session runs gets it in its initial snapshot.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace).

use std::time::{Duration, Instant};

use serde_json::json;
use server::live::LiveSettings;

mod common;
use common::procs::*;
use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_til_session_streams_both_sides_forces_to_the_live_view() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "til-live@clinic.test").await;
    let (master_id, master_token) = register(&t.client, &s, "master", None).await;
    let (mut board, snap) = live_view(&s, &t.cookie).await;
    assert_eq!(snap["sessions"], json!([]));

    // Seed 5, a direct UDP link each; stall-tolerant as `AgentArgs::new` says.
    let agent = |role| AgentArgs::new(role).seed(5).til_bind(Some(free_udp()));
    let mut home = AgentProc::start(
        &s.ws_url(),
        &t.home_token,
        &c.spool_dir.join("home"),
        &agent("home"),
    );
    let mut master = AgentProc::start(
        &s.ws_url(),
        &master_token,
        &c.spool_dir.join("master"),
        &agent("master"),
    );
    home.wait("home link", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    master.wait("master link", WAIT, |v| {
        v["event"] == "server_link" && v["connected"] == true
    });
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;
    master.session_event("session_start", sid, WAIT);
    home.session_event("session_start", sid, WAIT);

    // Telemetry frames of the session: ≤ 100 Hz, the force and position channels of both
    // sides, consecutive decimated sample indices.
    let mut samples = 0usize;
    let mut frames = 0usize;
    let mut channels = Vec::new();
    let mut next_first: Option<u64> = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while samples < 300 {
        assert!(
            Instant::now() < deadline,
            "only {samples} live samples of TIL session {sid} in 30 s"
        );
        let v = next_json(&mut board).await;
        if v["type"] != "telemetry" {
            continue;
        }
        assert_eq!(v["session_id"], json!(sid), "{v}");
        let rate = v["rate_hz"].as_f64().expect("rate");
        assert!(rate <= 100.0, "{rate} Hz");
        let decimation = v["decimation"].as_u64().expect("decimation");
        assert_eq!(decimation, 10, "1 kHz → 100 Hz");
        let first = v["first_sample"].as_u64().expect("first");
        assert_eq!(first % decimation, 0);
        channels = v["channels"]
            .as_array()
            .expect("channels")
            .iter()
            .map(|c| c.as_str().expect("name").to_owned())
            .collect();
        let columns = v["columns"].as_array().expect("columns");
        assert_eq!(columns.len(), channels.len());
        let n = columns[0].as_array().expect("column").len();
        assert!(
            columns
                .iter()
                .all(|c| c.as_array().map(Vec::len) == Some(n))
        );
        if let Some(expected) = next_first {
            // Frames follow each other (batches of 100 samples → 10 decimated samples).
            assert!(first >= expected, "{first} after {expected}");
        }
        next_first = Some(first + decimation * n as u64);
        // Forces are finite numbers (the therapist's hand and the patient's).
        for name in ["fy_n", "slave_fy_n"] {
            let k = channels.iter().position(|c| c == name).expect(name);
            assert!(
                columns[k]
                    .as_array()
                    .expect("col")
                    .iter()
                    .all(|x| x.as_f64().is_some_and(f64::is_finite)),
                "{name}: {v}"
            );
        }
        samples += n;
        frames += 1;
    }
    println!("live TIL: {frames} frames, {samples} samples, channels {channels:?}");
    for name in ["t_s", "y_m", "fy_n", "slave_y_m", "slave_fy_n"] {
        assert!(channels.iter().any(|c| c == name), "{name} in {channels:?}");
    }

    // A dashboard opened now sees the running session, both agents online, in its snapshot.
    let (_late, snap) = live_view(&s, &t.cookie).await;
    let sessions = snap["sessions"].as_array().expect("sessions");
    assert_eq!(sessions.len(), 1, "{snap}");
    assert_eq!(sessions[0]["session_id"], json!(sid));
    assert_eq!(sessions[0]["state"], "running");
    assert_eq!(sessions[0]["kind"], "TIL");
    let agents = snap["agents"].as_array().expect("agents");
    for id in [t.home_id, master_id] {
        let a = agents
            .iter()
            .find(|a| a["agent_id"] == json!(id))
            .unwrap_or_else(|| panic!("agent {id} in {snap}"));
        assert_eq!(a["online"], true, "{a}");
        assert_eq!(a["state"], "running", "{a}");
        assert_eq!(a["state_session_id"], json!(sid), "{a}");
    }

    stop_session(&t.client, &s, sid).await;
    master.wait("master session_end", WAIT, |v| v["event"] == "session_end");
    home.wait("home session_end", WAIT, |v| v["event"] == "session_end");
    master.command("stop");
    home.command("stop");
    master.wait("master summary", WAIT, |v| v["event"] == "summary");
    home.wait("home summary", WAIT, |v| v["event"] == "summary");
}
