//! `GET /sessions/{id}/validation` on a TOOL recording made by the real agent path: an approved
//! prescription dispatched to a real `agent run --server` home process (simulated robot), a
//! TOOL session started and stopped through the REST API, the telemetry uploaded over the
//! agent link. The server's target-model series must track the slave within the agent's own
//! 0.2 mm, reproduce the agent's own target channel, and have consistent lengths.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace).

use std::time::Duration;

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::live::LiveSettings;

mod common;
use common::procs::*;
use common::*;

async fn validation(t: &Therapist, s: &Server, sid: i64, query: &str) -> (StatusCode, Value) {
    call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/validation{query}")),
        None,
    )
    .await
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tool_validation_series_tracks_the_target_model_like_the_agent() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "validation@clinic.test").await;

    // Not a TOOL session, or never run: 409.
    let til = session(&t, &s, "TIL", None).await;
    let (st, v) = validation(&t, &s, til, "").await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");

    let pid = prescribe(&t.client, &s, t.patient_id, [3.89, 160.14, 3467.36]).await;
    let sid = session(&t, &s, "TOOL", None).await;
    let (st, v) = validation(&t, &s, sid, "").await;
    assert_eq!(st, StatusCode::CONFLICT, "never run: {v}");
    for bad in ["?max_points=1", "?max_points=100001"] {
        let (st, v) = validation(&t, &s, sid, bad).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {v}");
        assert_eq!(v["error"]["field"], "max_points");
    }

    // A TOOL replay without a TIL peer: the agent's default peer timeout.
    let args = AgentArgs::new("home").peer_timeout_ms(None);
    let mut home = AgentProc::start(&s.ws_url(), &t.home_token, &c.spool_dir.join("home"), &args);
    home.wait("prescription", WAIT, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    start(&t, &s, sid).await;
    home.session_event("session_start", sid, WAIT);
    tokio::time::sleep(Duration::from_secs(4)).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.wait("session_end", WAIT, |v| v["event"] == "session_end");
    println!("TOOL session end: {end}");
    home.command("stop");
    let summary = home.wait("summary", WAIT, |v| v["event"] == "summary");
    assert_eq!(summary["spooled_batches"], 0, "{summary}");
    // After a trip the agent holds the robot and its model pauses (the loop may go on until
    // its watchdog ends it, after a VM stall): compare only the samples it drove, from cycle 0
    // (TOOL drives at once) to the first trip. This shared VM stalls now and then.
    let cutoff_index = if end["tripped"] == true {
        end["driving_cycles"].as_u64().expect("driving cycles")
    } else {
        u64::MAX
    };
    let max_points = 500;
    let (st, v) = validation(&t, &s, sid, &format!("?max_points={max_points}")).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["session_id"], json!(sid));
    assert_eq!(v["dof"], 1);
    assert_eq!(v["prescription_id"], json!(pid));
    assert_eq!(
        v["impedance"],
        json!([{"axis": "y", "m": 3.89, "b": 160.14, "k": 3467.36}])
    );
    let t_s = f64s(&v["t_s"]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 1);
    let y = &axes[0];
    assert_eq!(y["axis"], "y");
    let actual = f64s(&y["actual_m"]);
    let model = f64s(&y["model_m"]);
    assert_eq!(actual.len(), t_s.len());
    assert_eq!(model.len(), t_s.len());
    assert!(
        t_s.len() <= max_points && t_s.len() > max_points / 2,
        "{} points",
        t_s.len()
    );
    let target = stored_channel(&c.pool, sid, "target_y_m").await;
    let position = stored_channel(&c.pool, sid, "y_m").await;
    let n_stored = target.len();
    assert!(n_stored > 1000, "{n_stored} samples stored");
    // The decimated series are the stored samples at their indices.
    let stride = ((t_s[1] - t_s[0]) * 1000.0).round();
    assert!(
        (t_s.len() as f64 - n_stored as f64 / stride).abs() <= 1.0,
        "{} points, stride {stride}, {n_stored} samples",
        t_s.len()
    );
    let mut worst_model_vs_agent = 0.0_f64;
    let mut worst_driven_error_m = 0.0_f64;
    for (k, t) in t_s.iter().enumerate() {
        let index = (t * 1000.0).round() as u64;
        let stored = position[&index];
        assert!(
            (actual[k] - stored).abs() <= 1e-12 * stored.abs().max(1e-3),
            "actual at {index}: {} vs stored {stored}",
            actual[k]
        );
        if index + 1 < cutoff_index {
            worst_model_vs_agent = worst_model_vs_agent.max((model[k] - target[&index]).abs());
            if index >= 500 {
                // After the handover ramp, as the agent's own figure.
                worst_driven_error_m = worst_driven_error_m.max((actual[k] - model[k]).abs());
            }
        }
    }
    let rms_mm = y["error_m"]["rms"].as_f64().expect("rms") * 1e3;
    let max_mm = y["error_m"]["max"].as_f64().expect("max") * 1e3;
    let agent_max_mm = end["tracking_error_mm"]["max"].as_f64().expect("agent max");
    let agent_rms_mm = end["tracking_error_mm"]["rms"].as_f64().expect("agent rms");
    println!(
        "validation: {} points of {n_stored} samples; error rms {rms_mm:.4} mm, max {max_mm:.4} \
         mm (agent: rms {agent_rms_mm:.4}, max {agent_max_mm:.4}); |model − agent target| ≤ \
         {:.3e} m; driven part: |actual − model| ≤ {:.4} mm",
        t_s.len(),
        worst_model_vs_agent,
        worst_driven_error_m * 1e3
    );
    // The server's model is the agent's: same filter, same model, same samples.
    assert!(
        worst_model_vs_agent < 1e-9,
        "server model differs from the agent's target by {worst_model_vs_agent} m"
    );
    assert!(
        worst_driven_error_m * 1e3 <= 0.2,
        "while driven: |actual − model| up to {} mm",
        worst_driven_error_m * 1e3
    );
    if cutoff_index == u64::MAX {
        assert!(rms_mm <= 0.2, "rms {rms_mm} mm");
        assert!(max_mm <= 0.2, "max {max_mm} mm");
        // The server sees the stored samples (a batch reaching it after the stop is refused),
        // a subset of what the agent's figure covers.
        assert!(
            max_mm <= agent_max_mm + 0.005,
            "server max {max_mm} mm vs agent {agent_max_mm} mm"
        );
    } else {
        println!(
            "tripped after {cutoff_index} driven cycles (VM stall): the full-recording figures \
             include the held robot and are not compared"
        );
    }
}
