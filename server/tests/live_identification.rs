//! Live identification during TIL (issue 14 item 1): a TIL session whose master-side recording
//! (a simulated therapist with a known arm and a delayed voluntary correction,
//! `lar_core::sim`) is committed block by block while the session runs. The therapist's
//! dashboard receives running `identification` frames with M, B, K, their 95 % intervals and
//! the usable perturbations, over more and more data; after the stop the `final` estimate is
//! exactly the offline identification of the recording — of the exported CSV as `lar identify`
//! reads it, and the identification job's pooled result — and it says the session had enough
//! data. The REST history holds the same estimates; a server restarted during the session
//! resumes the estimate from the stored recording.

use lar_core::cases::channels;
use lar_core::cases::identify::{identify_session, parse_session_csv};
use lar_core::identify::{IdentifyConfig, Method as IdMethod};
use lar_core::sim::{AxisConfig, Msd, SessionConfig, VoluntaryCorrection, simulate_screwdriving};
use reqwest::Method;
use serde_json::Value;
use server::db::recordings;
use server::live::LiveSettings;
use server::recording::{Block, SampleType};

mod common;
use common::*;

/// Commit `sim` as one-second blocks in the master-side layout, one every `pause`.
async fn record_live(
    pool: &server::db::Db,
    sid: i64,
    sim: &lar_core::sim::SimulatedSession,
    pause: std::time::Duration,
) {
    let layout = serde_json::to_string(&channels::master_til(&["y"])).expect("json");
    recordings::ensure(pool, sid, sim.sample_rate_hz, &layout, 0)
        .await
        .expect("recording");
    let a = &sim.axes[0];
    let columns: [&[f64]; 3] = [&sim.t_s, &a.position_m, &a.force_n];
    let per_block = sim.sample_rate_hz as usize;
    for (seq, start) in (0..sim.t_s.len()).step_by(per_block).enumerate() {
        let end = (start + per_block).min(sim.t_s.len());
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: start as u64,
            columns: columns.iter().map(|c| c[start..end].to_vec()).collect(),
        };
        recordings::insert_block(
            pool,
            sid,
            i64::try_from(seq).expect("fits"),
            i64::try_from(start).expect("fits"),
            i64::try_from(end - start).expect("fits"),
            &block.encode().expect("encode"),
            0,
        )
        .await
        .expect("block stored");
        tokio::time::sleep(pause).await;
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("a number, got {v}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_til_session_is_identified_live_and_ends_on_the_offline_identification() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "live-id@clinic.test").await;
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let (mut board, _) = live_view(&s, &t.cookie).await;
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;

    let arm = Msd::table_3_1_average();
    let voluntary = Some(VoluntaryCorrection {
        stiffness_n_m: 0.25 * arm.k_n_m,
        delay_s: 0.18,
    });
    let sim = simulate_screwdriving(
        &SessionConfig::new(60.0, 3),
        &AxisConfig::screwdriving(arm, voluntary),
        (3.0, 15.0),
    )
    .expect("simulates");
    // 60 s of recording committed over about 9 s.
    let writer = {
        let (pool, sim) = (c.pool.clone(), sim.clone());
        tokio::spawn(async move {
            record_live(&pool, sid, &sim, std::time::Duration::from_millis(150)).await;
        })
    };

    let mut running: Vec<Value> = Vec::new();
    let mut stopped = false;
    let last = loop {
        let f = next_of(&mut board, "identification").await;
        assert_eq!(f["session_id"], sid, "{f}");
        if f["final"] == true {
            break f;
        }
        assert!(!stopped || f["final"] == false);
        running.push(f);
        if writer.is_finished() && !stopped {
            stop_session(&t.client, &s, sid).await;
            stopped = true;
        }
    };
    writer.await.expect("writer");

    // Running estimates over more and more data, ≤ 60 s of it, each naming its axis.
    assert!(running.len() >= 5, "{} running estimates", running.len());
    let data_s: Vec<f64> = running.iter().map(|f| num(&f["data_s"])).collect();
    assert!(data_s.windows(2).all(|w| w[0] < w[1]), "{data_s:?}");
    assert!(data_s.iter().all(|&d| d <= 60.0), "{data_s:?}");
    // Early on the session has not enough data; the first identified estimate is wider than
    // the final one, which has enough (every interval within ±10 %).
    assert_eq!(running[0]["enough"], false, "{}", running[0]);
    let first = running
        .iter()
        .find(|f| f["axes"][0]["m"].is_number())
        .expect("an identified running estimate");
    let width = |f: &Value| num(&f["axes"][0]["relative_half_width"]["m"]);
    assert!(width(first) > width(&last), "{first} vs {last}");
    assert_eq!(last["enough"], true, "{last}");
    assert_eq!(last["half_width"], 0.1);
    let fy = &last["axes"][0];
    assert_eq!(fy["axis"], "y");
    assert!(
        fy["usable_perturbations"].as_u64().expect("count") >= 15,
        "{fy}"
    );
    assert_eq!(last["samples"], 60_000);

    // The final estimate is the offline identification: of the recorded samples, of the
    // exported CSV (what `lar identify` reads) and the identification job's pooled row.
    let cfg = IdentifyConfig::default();
    let csv = recording_csv(&t.client, &s, sid).await;
    let offline = identify_session(
        &parse_session_csv(&csv).expect("csv"),
        IdMethod::Pooled,
        &cfg,
    )
    .expect("identifies");
    let y = &offline["y"];
    for (key, v) in [("m", y.m), ("b", y.b), ("k", y.k)] {
        assert_eq!(num(&fy[key]), v, "{key}: live {} vs offline {v}", fy[key]);
    }
    assert_eq!(num(&fy["ci95"]["m"][0]), y.ci95.m[0]);
    assert_eq!(fy["usable_perturbations"], y.n_positive);
    let direct = lar_core::identify::identify_axis(
        "y",
        &sim.axes[0].position_m,
        &sim.axes[0].force_n,
        1000.0,
        IdMethod::Pooled,
        &cfg,
    )
    .expect("identifies");
    assert_eq!(num(&fy["k"]), direct.k);
    // The onsets the live view marks: the latest of the offline identification's, in seconds
    // of data.
    assert_eq!(fy["onsets"], direct.onsets_s.len());
    let recent: Vec<f64> = fy["recent_onsets_s"]
        .as_array()
        .expect("recent_onsets_s")
        .iter()
        .map(num)
        .collect();
    let keep = direct
        .onsets_s
        .len()
        .min(server::clinic::estimates::RECENT_ONSETS);
    assert!(keep > 0, "{fy}");
    assert_eq!(recent, direct.onsets_s[direct.onsets_s.len() - keep..]);
    let job = {
        let url = s.url(&format!("/api/v1/sessions/{sid}/identification"));
        let mut body = Value::Null;
        for _ in 0..300 {
            body = call(&t.client, Method::GET, &url, None).await.1;
            if body["status"] == "done" {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        body
    };
    let pooled = job["axes"]
        .as_array()
        .and_then(|a| a.iter().find(|r| r["method"] == "pooled"))
        .unwrap_or_else(|| panic!("a pooled row: {job}"));
    assert_eq!(num(&pooled["m"]), num(&fy["m"]));

    // The REST history: the same estimates, the final last.
    let (st, hist) = call(
        &t.client,
        Method::GET,
        &s.url(&format!("/api/v1/sessions/{sid}/identification/live")),
        None,
    )
    .await;
    assert_eq!(st, reqwest::StatusCode::OK, "{hist}");
    let est = hist["estimates"].as_array().expect("estimates");
    assert_eq!(est.len(), running.len() + 1);
    assert_eq!(est.last().map(|e| &e["final"]), Some(&Value::Bool(true)));
    assert_eq!(hist["interval_ms"], 500);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_server_resumes_the_live_identification_of_a_running_til_session() {
    let c = clinic().await;
    let mut s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "live-id-restart@clinic.test").await;
    let (master_id, _) = register(&t.client, &s, "master", None).await;
    let sid = session(&t, &s, "TIL", Some(master_id)).await;
    start(&t, &s, sid).await;
    let arm = Msd::table_3_1_average();
    let sim = simulate_screwdriving(
        &SessionConfig::new(30.0, 4),
        &AxisConfig::screwdriving(arm, None),
        (3.0, 15.0),
    )
    .expect("simulates");
    record_live(&c.pool, sid, &sim, std::time::Duration::ZERO).await;
    s.stop();

    // A new server on the same database: the running session is estimated from its recording
    // without any new sample, and its stop still gives the final estimate.
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let owner = {
        let client = reqwest::Client::builder()
            .cookie_store(true)
            .build()
            .expect("client");
        let (st, _) = call(
            &client,
            Method::POST,
            &s.url("/api/v1/auth/login"),
            Some(serde_json::json!({"email": "live-id-restart@clinic.test", "password": PASSWORD})),
        )
        .await;
        assert_eq!(st, reqwest::StatusCode::OK);
        client
    };
    let url = s.url(&format!("/api/v1/sessions/{sid}/identification/live"));
    let mut hist = Value::Null;
    for _ in 0..100 {
        hist = call(&owner, Method::GET, &url, None).await.1;
        if hist["estimates"].as_array().is_some_and(|e| !e.is_empty()) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let first = &hist["estimates"][0];
    assert_eq!(first["samples"], 30_000, "{hist}");
    assert_eq!(first["final"], false);
    stop_session(&owner, &s, sid).await;
    let mut last = Value::Null;
    for _ in 0..200 {
        hist = call(&owner, Method::GET, &url, None).await.1;
        last = hist["estimates"]
            .as_array()
            .and_then(|e| e.last())
            .cloned()
            .unwrap_or(Value::Null);
        if last["final"] == true {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    assert_eq!(last["final"], true, "{hist}");
    let offline = lar_core::identify::identify_axis(
        "y",
        &sim.axes[0].position_m,
        &sim.axes[0].force_n,
        1000.0,
        IdMethod::Pooled,
        &IdentifyConfig::default(),
    )
    .expect("identifies");
    assert_eq!(num(&last["axes"][0]["b"]), offline.b);
}
