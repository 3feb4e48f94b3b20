//! `tandem demo`'s seeding goes through the REST handlers and leaves the clinic the demo
//! promises: three patients with home agents, one master agent, a running TOOL session on an
//! approved, passive prescription, a second running TOOL session (the thesis's reduction), a TIL
//! session ready to start and that patient's TOOL session after it.

use server::{AppState, Settings, db};

#[tokio::test]
async fn seed_creates_the_demo_clinic() {
    let dir = tempfile::tempdir().expect("temp dir");
    let url = format!("sqlite://{}", dir.path().join("demo.db").display());
    let pool = db::connect(&url).await.expect("database");
    let settings = Settings {
        cookie_secure: false,
        ..Settings::production()
    };
    server::auth::create_therapist(
        &pool,
        tools::demo::DEMO_EMAIL,
        "Demo Therapist",
        tools::demo::DEMO_PASSWORD.to_owned(),
        settings.password_hashing,
    )
    .await
    .expect("therapist");
    let state = AppState::new(pool.clone(), settings);
    let seeded = tools::demo::seed(&state).await.expect("seed");

    let roles: Vec<&str> = seeded.agents.iter().map(|a| a.role).collect();
    assert_eq!(roles, ["home", "home", "home", "master"]);
    assert!(seeded.agents.iter().all(|a| a.token.len() > 20));

    let therapist = db::auth::therapist_by_email(&pool, tools::demo::DEMO_EMAIL)
        .await
        .expect("query")
        .expect("therapist");
    let patients = db::patients::list_for_therapist(&pool, therapist.id)
        .await
        .expect("patients");
    assert_eq!(patients.len(), 3);

    let tool = db::sessions::get(&pool, seeded.tool_session_id)
        .await
        .expect("query")
        .expect("tool session");
    assert_eq!(
        (tool.kind.as_str(), tool.state.as_str()),
        ("TOOL", "running")
    );
    let til = db::sessions::get(&pool, seeded.til_session_id)
        .await
        .expect("query")
        .expect("til session");
    assert_eq!(
        (til.kind.as_str(), til.state.as_str()),
        ("TIL", "scheduled")
    );
    assert!(til.master_agent_id.is_some());
    let later = db::sessions::get(&pool, seeded.later_session_id)
        .await
        .expect("query")
        .expect("later session");
    assert_eq!(later.state, "scheduled");
    assert!(later.scheduled_start_ms > til.scheduled_start_ms);

    let rx = db::prescriptions::list_for_patient(&pool, tool.patient_id)
        .await
        .expect("prescriptions");
    assert_eq!(rx.len(), 1);
    assert_eq!(rx[0].status, "approved");
    assert_eq!(rx[0].passive, 1, "the reduced desired impedance is passive");
    assert_eq!(tool.prescription_id, Some(rx[0].id));
    assert!(rx[0].zeta_min >= server::http::prescriptions::ZETA_MIN - 1e-9);

    // A second patient replays the thesis's reduction (3.29) in a running TOOL session.
    let second = db::sessions::get(&pool, seeded.second_tool_session_id)
        .await
        .expect("query")
        .expect("second tool session");
    assert_eq!(
        (second.kind.as_str(), second.state.as_str()),
        ("TOOL", "running")
    );
    assert_ne!(second.patient_id, tool.patient_id);
    assert_ne!(second.patient_id, til.patient_id);
    let rx2 = db::prescriptions::list_for_patient(&pool, second.patient_id)
        .await
        .expect("prescriptions");
    assert_eq!(rx2.len(), 1);
    assert_eq!(rx2[0].status, "approved");
    assert_eq!(second.prescription_id, Some(rx2[0].id));
    // The TIL patient's TOOL session waits for the prescription the TIL will propose.
    assert_eq!(
        (later.kind.as_str(), later.patient_id),
        ("TOOL", til.patient_id)
    );
}
