//! 2-DOF service mode end to end: a real `agent run --server … --dof 2` process (home, sim
//! driver: the (4.65) slave with stiction and the simulated peg-in-hole patient) against the
//! real server in-process, an approved 2-DOF peg-in-hole prescription, a TOOL session with
//! telemetry on both axes, and the recording exported as CSV with both axes.
//!
//! Like `agent_processes.rs`, this needs `target/debug/agent` (`cargo build -p agent` first).

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::procs::*;
use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_dof_peg_in_hole_tool_session_uploads_and_exports_both_axes() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "peg@clinic.test").await;
    // The NOTES.md 2-DOF reduction (`lar desired-impedance` on examples/desired_impedance_2dof.json).
    let axes = json!([
        {"axis": "x", "m": 10.349, "b": 225.8, "k": 3419.48},
        {"axis": "y", "m": 2.9836, "b": 49.054, "k": 386.09}
    ]);
    let pid = prescribe_axes(&t.client, &s, t.patient_id, "peg_in_hole", axes).await;

    let spool = c.spool_dir.join("home2");
    // This test is about the 2-DOF data path, not timing: on the shared 2-core VM (load 10+
    // while others build) a debug loop misses most periods, so the deadline watchdog only
    // catches a loop that stopped (1 s) here. The plant follows the real clock whatever the
    // loop does. No TIL peer: the agent's default peer timeout.
    let args = AgentArgs::new("home")
        .dof(2)
        .watchdog(1000, 100_000)
        .peer_timeout_ms(None);
    let mut home = AgentProc::start(&s.ws_url(), &t.home_token, &spool, &args);
    let ready = home.wait("ready", WAIT, |v| v["event"] == "ready");
    assert_eq!(ready["dof"], 2, "{ready}");
    let channels: Vec<&str> = ready["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for ch in ["target_x_m", "target_y_m"] {
        assert!(channels.contains(&ch), "{ch} in {channels:?}");
    }
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });

    let (st, body) = create_task_session(
        &t.client,
        &s,
        t.patient_id,
        "peg_in_hole",
        "TOOL",
        t.home_id,
        None,
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let sid = body["id"].as_i64().expect("id");
    start(&t, &s, sid).await;
    let started = home.session_event("session_start", sid, WAIT);
    assert_eq!(started["mode"], "tool", "{started}");
    // Y wiggles from ~2 s, the X insertion push by ~5 s (PushSchedule::peg_in_hole).
    tokio::time::sleep(Duration::from_secs(8)).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.wait("session_end", WAIT, |v| v["event"] == "session_end");
    println!("2-DOF TOOL session end: {end}");
    let cycles = end["cycles"].as_u64().expect("cycles");
    assert!(cycles > 1000, "{end}");
    if end["tripped"] == false {
        let rms = end["tracking_error_mm"]["rms"].as_f64().expect("rms");
        let max = end["tracking_error_mm"]["max"].as_f64().expect("max");
        assert!(rms < 0.2, "rms {rms} mm: {end}");
        if end["loop"]["period_error_us"]["max_us"].as_f64() < Some(10_000.0) {
            assert!(max < 0.5, "max {max} mm: {end}");
        }
    } else {
        // Only a loop stall (this VM preempts for tens of ms) may explain a trip.
        let reason = end["trip"]["reason"].as_str().expect("reason");
        assert!(
            end["loop"]["skipped"].as_u64() > Some(0) && STALL_TRIPS.contains(&reason),
            "{end}"
        );
    }
    home.command("stop");
    let summary = home.wait("summary", WAIT, |v| v["event"] == "summary");
    assert_eq!(summary["spooled_batches"], 0, "{summary}");

    // The recording: both axes, every sample of the session.
    let text = recording_csv(&t.client, &s, sid).await;
    assert!(
        text.starts_with("t,x,y,fx,fy\n"),
        "{}",
        &text[..text.len().min(80)]
    );
    let rec = lar_core::cases::identify::parse_session_csv(&text).expect("parses");
    let names: Vec<&str> = rec.axes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["x", "y"]);
    // Every sample of the session is stored, or was in a batch that reached the server after
    // the stop and was refused (kept in `spool/rejected/`).
    let n = rec.axes[0].position_m.len();
    assert_eq!(n as u64 + rejected_samples(&spool), cycles, "{n} samples");
    let peak = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let mut moved = 0;
    for a in &rec.axes {
        let (p, f) = (peak(&a.position_m), peak(&a.force_n));
        println!(
            "axis {}: {n} samples, |p| ≤ {:.3} mm, |f| ≤ {f:.2} N",
            a.name,
            p * 1e3
        );
        // Pushed on both axes (Y wiggles 1.5–4 N, X push 3–10 N) and, while driving, yielding
        // by millimetres (a tripped robot is braked: it holds against the push).
        assert!(f > 1.0, "axis {} force {f} N", a.name);
        if p > 1e-3 {
            moved += 1;
        }
    }
    // A trip (explained above by a loop stall) brakes the robot, possibly before the pushes.
    assert!(
        moved == 2 || end["tripped"] == true,
        "{moved} axes moved by > 1 mm: {end}"
    );
}
