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

/// Write `t, y, fy` of a simulated session as one-second blocks.
async fn record(s: &TestServer, sid: i64, t: &[f64], y: &[f64], fy: &[f64], rate_hz: f64) {
    let layout = serde_json::to_string(&channels::master_til(&["y"])).expect("json");
    assert!(
        recordings::ensure(&s.pool, sid, rate_hz, &layout, 0)
            .await
            .expect("recording")
    );
    let per_block = rate_hz as usize;
    for (seq, start) in (0..t.len()).step_by(per_block).enumerate() {
        let end = (start + per_block).min(t.len());
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: start as u64,
            columns: vec![
                t[start..end].to_vec(),
                y[start..end].to_vec(),
                fy[start..end].to_vec(),
            ],
        };
        let bytes = block.encode().expect("encode");
        let seq = i64::try_from(seq).expect("fits");
        recordings::insert_block(
            &s.pool,
            sid,
            seq,
            i64::try_from(start).expect("fits"),
            i64::try_from(end - start).expect("fits"),
            &bytes,
            0,
        )
        .await
        .expect("block stored");
    }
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
    let (status, body) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/start")),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");

    // A therapist unlike Table 3.1's average, so nothing can come from defaults.
    let arm = lar_core::sim::ArmImpedance::new(1.6, 48.0, 1250.0).expect("arm");
    let sim = simulate_screwdriving(
        &SessionConfig::new(60.0, 11),
        &AxisConfig::screwdriving(arm, None),
        (3.0, 15.0),
    )
    .expect("simulated");
    let y = sim.axis("y").expect("axis y");
    record(
        &s,
        sid,
        &sim.t_s,
        &y.position_m,
        &y.force_n,
        sim.sample_rate_hz,
    )
    .await;

    let (status, body) = call(
        &c,
        Method::POST,
        &s.url(&format!("/api/v1/sessions/{sid}/stop")),
        Some(json!({"outcome": "completed"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");

    let ident = finished_identification(&s, &c, sid).await;
    assert_eq!(ident["status"], "done", "{ident}");
    assert!(ident["error"].is_null());
    let axes = ident["axes"].as_array().expect("axes");
    let pooled = axes
        .iter()
        .find(|a| a["method"] == "pooled")
        .expect("pooled result");
    for (key, truth) in [("m", 1.6), ("b", 48.0), ("k", 1250.0)] {
        let got = pooled[key].as_f64().expect("number");
        let rel = (got / truth - 1.0).abs();
        println!(
            "{key}: identified {got:.4}, simulated {truth}, error {:.2} %",
            100.0 * rel
        );
        assert!(rel < 0.10, "{key}: {got} vs {truth}");
    }
    assert_eq!(pooled["reliable"], true, "{pooled}");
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
    let expected = lar_core::cases::desired_impedance::one_dof(
        &lar_core::cases::desired_impedance::OneDofCase::thesis_screwdriving(
            Msd {
                m: pooled["m"].as_f64().expect("m"),
                b: pooled["b"].as_f64().expect("b"),
                k: pooled["k"].as_f64().expect("k"),
            },
            0.6,
        ),
    )
    .expect("derivation");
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
