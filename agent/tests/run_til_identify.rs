//! A simulated TIL session through two agents (in-process pair on the simulated clock),
//! recorded on the master with the `--record` writer and identified with `lar_core::identify`:
//! the therapist's arm impedance comes back within 10 %.

mod common;

use std::sync::atomic::AtomicBool;

use agent::rt::{LoopConfig, SimClock, run_loop};
use agent::session::recorder::Recorder;
use lar_core::identify::{IdentifyConfig, Method, identify_axis};

#[test]
fn recorded_til_session_identifies_the_therapist_within_10_percent() {
    let seconds = 40.0;
    let cycles = (seconds * 1000.0) as u64;
    // Pushes of 3–10 N: 15 N pushes with 0.1 s rises make the stiction-heavy slave break away
    // faster than the Appendix E joint-6 acceleration limit (375 °/s²), and the supervisor trips.
    let mut p = common::pair::pair(
        1,
        seconds,
        7,
        cycles as usize + 16,
        |_| {},
        |h| {
            h.push_amplitude_n = (3.0, 10.0);
        },
    );
    let truth = p.cycle.master.driver().config().therapist[0];
    let dir = std::env::temp_dir().join(format!("tandem-agent-til-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("session.csv");
    let rec = Recorder::start(&path, 1, p.master.1.samples.clone()).expect("recorder");
    let cfg = LoopConfig {
        max_cycles: Some(cycles),
        ..LoopConfig::default()
    };
    run_loop(
        &SimClock::new(),
        &mut p.cycle,
        &cfg,
        &AtomicBool::new(false),
    )
    .expect("loop");
    let summary = rec.finish().expect("recording finished");
    assert_eq!(summary.dropped, 0);
    assert_eq!(summary.rows, cycles);
    assert!(
        !p.cycle.master.is_tripped() && !p.cycle.home.is_tripped(),
        "{:?} {:?} {:?}",
        p.cycle.master.trip_event(),
        p.cycle.home.trip_event(),
        p.cycle.home.stats()
    );
    let stats = p.cycle.home.link_stats().expect("link");
    assert!(stats.accepted > cycles - 10, "{stats:?}");

    let text = std::fs::read_to_string(&path).expect("csv");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,y,fy"));
    let (mut t, mut y, mut f) = (Vec::new(), Vec::new(), Vec::new());
    for l in lines {
        let v: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
        assert_eq!(v.len(), 3);
        t.push(v[0]);
        y.push(v[1]);
        f.push(v[2]);
    }
    assert_eq!(t.len() as u64, cycles);
    assert!((t[1] - t[0] - 1e-3).abs() < 1e-9);
    let peak = f.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        peak > 1.0,
        "the patient's pushes reach the therapist ({peak} N)"
    );
    let est = identify_axis(
        "y",
        &y,
        &f,
        1000.0,
        Method::Pooled,
        &IdentifyConfig::default(),
    )
    .expect("identifies");
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    println!(
        "identified M={:.3} B={:.2} K={:.1} (truth {:.2}, {:.2}, {:.1}); errors {:.1} %, {:.1} %, {:.1} %; {} perturbations",
        est.m,
        est.b,
        est.k,
        truth.m_kg,
        truth.b_n_s_m,
        truth.k_n_m,
        100.0 * rel(est.m, truth.m_kg),
        100.0 * rel(est.b, truth.b_n_s_m),
        100.0 * rel(est.k, truth.k_n_m),
        est.n_total
    );
    assert!(rel(est.m, truth.m_kg) < 0.10);
    assert!(rel(est.b, truth.b_n_s_m) < 0.10);
    assert!(rel(est.k, truth.k_n_m) < 0.10);
    let _ = std::fs::remove_dir_all(&dir);
}
