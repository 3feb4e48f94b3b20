//! The full learn step offline, without agents: a TIL session of a simulated therapist with a
//! known arm (`lar_core::sim::simulate_screwdriving`) is recorded as telemetry blocks, stopped,
//! identified in the background, turned into a proposed prescription, approved.

#[path = "api/harness.rs"]
#[allow(dead_code)]
mod harness;

use harness::*;
use lar_core::cases::channels;
use lar_core::sim::{AxisConfig, SessionConfig, simulate_screwdriving};
use lar_core::teleop::Msd;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use server::db::recordings;
use server::recording::{Block, SampleType};

/// Write a simulated session as one-second blocks in the master-side channel layout
/// (`t_s, <a>_m…, f<a>_n…`).
async fn record(s: &TestServer, sid: i64, sim: &lar_core::sim::SimulatedSession) {
    let axes: Vec<&str> = sim.axes.iter().map(|a| a.name.as_str()).collect();
    let layout = serde_json::to_string(&channels::master_til(&axes)).expect("json");
    assert!(
        recordings::ensure(&s.pool, sid, sim.sample_rate_hz, &layout, 0)
            .await
            .expect("recording")
    );
    let mut columns: Vec<&[f64]> = vec![&sim.t_s];
    columns.extend(sim.axes.iter().map(|a| a.position_m.as_slice()));
    columns.extend(sim.axes.iter().map(|a| a.force_n.as_slice()));
    let per_block = sim.sample_rate_hz as usize;
    for (seq, start) in (0..sim.t_s.len()).step_by(per_block).enumerate() {
        let end = (start + per_block).min(sim.t_s.len());
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: start as u64,
            columns: columns.iter().map(|c| c[start..end].to_vec()).collect(),
        };
        let bytes = block.encode().expect("encode");
        recordings::insert_block(
            &s.pool,
            sid,
            i64::try_from(seq).expect("fits"),
            i64::try_from(start).expect("fits"),
            i64::try_from(end - start).expect("fits"),
            &bytes,
            0,
        )
        .await
        .expect("block stored");
    }
}

async fn start(s: &TestServer, c: &reqwest::Client, sid: i64) {
    let (status, body) = call(
        c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
}

async fn complete(s: &TestServer, c: &reqwest::Client, sid: i64) {
    let (status, body) = call(
        c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
}

/// The pooled result of `axis`, checked within `tol` (relative) of the simulated arm.
fn check_arm(ident: &Value, axis: &str, truth: [f64; 3], tol: f64) -> Value {
    let found = ident["axes"]
        .as_array()
        .expect("axes")
        .iter()
        .find(|a| a["method"] == "pooled" && a["axis"] == axis)
        .expect("pooled result")
        .clone();
    for (key, truth) in ["m", "b", "k"].into_iter().zip(truth) {
        let got = found[key].as_f64().expect("number");
        let rel = (got / truth - 1.0).abs();
        println!(
            "{axis}.{key}: identified {got:.4}, simulated {truth}, error {:.2} %",
            100.0 * rel
        );
        assert!(rel < tol, "{axis}.{key}: {got} vs {truth}");
    }
    found
}

/// Poll the identification until the job leaves `pending` (bounded number of polls).
async fn finished_identification(s: &TestServer, c: &reqwest::Client, sid: i64) -> Value {
    let url = s.url(&format!("/api/v1/sessions/{sid}/identification"));
    for _ in 0..600 {
        let (status, body) = call(c, Method::GET, &url, None).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        if body["status"] != "pending" {
            return body;
        }
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
    panic!("identification job still pending after 600 polls");
}

#[tokio::test]
async fn til_session_is_identified_prescribed_and_approved() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    start(&s, &c, sid).await;

    // A therapist unlike Table 3.1's average, so nothing can come from defaults.
    let arm = lar_core::sim::Msd::arm(1.6, 48.0, 1250.0).expect("arm");
    let sim = simulate_screwdriving(
        &SessionConfig::new(60.0, 11),
        &AxisConfig::screwdriving(arm, None),
        (3.0, 15.0),
    )
    .expect("simulated");
    record(&s, sid, &sim).await;
    complete(&s, &c, sid).await;

    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "done", "{ident}");
    assert!(ident["error"].is_null());
    let pooled = check_arm(&ident, "y", [1.6, 48.0, 1250.0], 0.10);
    assert_eq!(pooled["reliable"], true, "{pooled}");
    let axes = ident["axes"].as_array().expect("axes");
    // The thesis method's sweep table (Fig. 3.6) is kept for the dashboard.
    let thesis = axes
        .iter()
        .find(|a| a["method"] == "thesis")
        .expect("thesis result");
    let sweep = thesis["details"]["sweep"].as_array().expect("sweep table");
    assert_eq!(sweep.len(), 91, "T_w = 100..1000 ms in 10 ms steps");
    assert!(sweep[0]["window_ms"] == 100 && sweep[0]["n_positive"].is_u64());

    // Z_d, the reduced MSD and the stability verdict are filed with the prescription.
    let derivation = &ident["derivation"];
    assert_eq!(derivation["z_d"]["dof"], 1);
    assert!(derivation["stability"]["llewellyn"]["stable"].is_boolean());
    // The typed result as the JSON the job filed.
    let expected = serde_json::to_value(
        lar_core::cases::desired_impedance::one_dof(
            &lar_core::cases::desired_impedance::OneDofCase::thesis_screwdriving(
                Msd {
                    m_kg: pooled["m"].as_f64().expect("m"),
                    b_n_s_m: pooled["b"].as_f64().expect("b"),
                    k_n_m: pooled["k"].as_f64().expect("k"),
                },
                0.6,
            ),
        )
        .expect("derivation"),
    )
    .expect("JSON");
    assert_eq!(derivation["z_d"]["desired"], expected["desired"]);

    let pid = ident["prescription_id"]
        .as_i64()
        .expect("prescription filed");
    let url = s.url(&format!("/api/v1/patients/{p}/prescriptions"));
    let (status, list) = call(&c, Method::GET, &url, None).await;
    assert_eq!(status, StatusCode::OK, "{list}");
    let list = list.as_array().expect("list").clone();
    assert_eq!(list.len(), 1);
    let rx = &list[0];
    assert_eq!(rx["id"], pid);
    assert_eq!(rx["status"], "proposed");
    assert_eq!(rx["source_session_id"], sid);
    assert_eq!(rx["passive"], true);
    let zeta = rx["zeta_min"].as_f64().expect("zeta");
    assert!(zeta >= 0.6 - 1e-9, "ζ = {zeta}");
    let ax = &rx["axes"][0];
    assert_eq!(ax["axis"], "y");
    assert_eq!(ax["m"], expected["desired"]["m"]);
    println!(
        "prescription: M {} B {} K {} ζ {zeta:.3}",
        ax["m"], ax["b"], ax["k"]
    );
    assert_eq!(rx["z_d"]["zd"], expected["zd"]);

    // Asking again changes nothing.
    let (status, again) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/identify")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{again}");
    assert_eq!(again["status"], "done");
    assert_eq!(again["prescription_id"], pid);
    let (_, list) = call(&c, Method::GET, &url, None).await;
    assert_eq!(list.as_array().map(Vec::len), Some(1));
    assert_eq!(
        call(
            &c,
            Method::GET,
            &s.url(&format!("/api/v1/sessions/{sid}/identification")),
            None
        )
        .await
        .1["axes"]
            .as_array()
            .map(Vec::len),
        ident["axes"].as_array().map(Vec::len)
    );

    let (status, approved) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/prescriptions/{pid}/approve")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{approved}");
    let (_, list) = call(&c, Method::GET, &url, None).await;
    assert_eq!(list[0]["status"], "approved");

    // Another therapist sees none of it.
    let other = s.signed_in("b@clinic.test").await;
    for (method, path) in [
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}/identification"),
        ),
        (Method::POST, format!("/api/v1/sessions/{sid}/identify")),
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}/recording?format=csv"),
        ),
        (
            Method::GET,
            format!("/api/v1/sessions/{sid}/recording?format=mcap"),
        ),
    ] {
        let (status, body) = call(&other, method, &s.url(&path), None).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
    }
}

#[tokio::test]
async fn a_session_without_recording_fails_with_a_stable_code_and_can_be_retried() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    let identify = s.url(&format!("/api/v1/sessions/{sid}/identify"));
    // Not completed yet.
    let (status, body) = call(&c, Method::POST, &identify, None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    let (status, _) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "failed", "{ident}");
    assert_eq!(ident["error"]["code"], "no_recording");
    assert!(ident["prescription_id"].is_null());

    // A recording without the hand-force channel: a named layout error on retry.
    assert!(
        recordings::ensure(&s.pool, sid, 1000.0, r#"["t_s","y_m"]"#, 0)
            .await
            .expect("recording")
    );
    let block = Block {
        sample_type: SampleType::F64,
        first_sample: 0,
        columns: vec![vec![0.0, 0.001], vec![0.0, 0.0]],
    };
    recordings::insert_block(&s.pool, sid, 0, 0, 2, &block.encode().expect("encode"), 0)
        .await
        .expect("block");
    let (status, body) = call(&c, Method::POST, &identify, None).await;
    assert_eq!(status, StatusCode::ACCEPTED, "{body}");
    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "failed", "{ident}");
    assert_eq!(ident["error"]["code"], "recording_layout");
    assert_eq!(ident["error"]["field"], "fy_n");
    let (_, list) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/prescriptions")),
        None,
    )
    .await;
    assert_eq!(list.as_array().map(Vec::len), Some(0));
}

#[tokio::test]
async fn peg_in_hole_session_is_identified_per_axis_and_prescribed() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let mut body = session_body(p, "TIL");
    body["task"] = "peg_in_hole".into();
    body["home_agent_id"] = agent(&s, &c, "home", Some(p)).await.into();
    body["master_agent_id"] = agent(&s, &c, "master", None).await.into();
    let (status, created) = call(&c, Method::POST, &s.url("/api/v1/sessions"), Some(body)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let sid = created["id"].as_i64().expect("id");
    start(&s, &c, sid).await;
    // The 2-DOF arm of (4.60), as `lar simulate --dof 2`.
    let x = lar_core::sim::Msd::arm(3.379, 25.15, 980.552).expect("arm");
    let y = lar_core::sim::Msd::arm(0.518, 12.96, 112.617).expect("arm");
    let sim = lar_core::sim::simulate_peg_in_hole(
        &SessionConfig::new(60.0, 4),
        &AxisConfig::peg_in_hole_x(x, None),
        &AxisConfig::peg_in_hole_y(y, None),
        (5.0, 15.0),
    )
    .expect("simulated");
    record(&s, sid, &sim).await;
    complete(&s, &c, sid).await;
    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "done", "{ident}");
    // The bound of `lar_core::identify`'s own 2-DOF test: the light Y arm, excited only by
    // short alignment wiggles, is the hardest axis.
    check_arm(&ident, "x", [3.379, 25.15, 980.552], 0.15);
    check_arm(&ident, "y", [0.518, 12.96, 112.617], 0.15);
    assert_eq!(ident["derivation"]["z_d"]["dof"], 2);
    assert_eq!(ident["derivation"]["stability"]["assessed"], false);
    let (_, list) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/patients/{p}/prescriptions")),
        None,
    )
    .await;
    let rx = &list[0];
    assert_eq!(rx["task"], "peg_in_hole");
    assert_eq!(rx["passive"], true);
    assert!(rx["zeta_min"].as_f64().expect("zeta") >= 0.6 - 1e-9);
    let names: Vec<&str> = rx["axes"]
        .as_array()
        .expect("axes")
        .iter()
        .filter_map(|a| a["axis"].as_str())
        .collect();
    assert_eq!(names, ["x", "y"]);
    println!("2-DOF prescription: {}", rx["axes"]);
}

#[tokio::test]
async fn a_job_pending_at_shutdown_runs_when_the_server_starts_again() {
    let s = TestServer::spawn().await;
    let c = s.signed_in("a@clinic.test").await;
    let p = patient(&s, &c, "P").await;
    let sid = session(&s, &c, p, "TIL").await;
    start(&s, &c, sid).await;
    let sim = simulate_screwdriving(
        &SessionConfig::new(40.0, 21),
        &AxisConfig::screwdriving(lar_core::sim::Msd::table_3_1_average(), None),
        (3.0, 15.0),
    )
    .expect("simulated");
    record(&s, sid, &sim).await;
    // As if the server died right after the session stopped and the job was queued: the
    // state changes are written, the job is pending, nothing runs it.
    assert!(
        server::db::sessions::stop(&s.pool, sid, None, 1)
            .await
            .expect("stopped")
    );
    assert!(
        server::db::identification_jobs::claim(&s.pool, sid, 1)
            .await
            .expect("claimed")
    );
    let (_, pending) = call(
        &c,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/identification")),
        None,
    )
    .await;
    assert_eq!(pending["status"], "pending");
    // A second server on the same database picks it up at start.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let state = server::AppState::new(s.pool.clone(), s.settings.clone());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(async move {
        server::run(listener, state, async {
            let _ = stopped.await;
        })
        .await
        .expect("second server runs");
    });
    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "done", "{ident}");
    check_arm(&ident, "y", [1.92, 55.54, 1454.52], 0.10);
    let _ = stop.send(());
}
