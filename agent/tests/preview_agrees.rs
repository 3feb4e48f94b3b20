//! The prescription preview (`lar_core::sim::replay`) is the agent's own TOOL replay: the
//! agent's real `TaskCycle` (law, handover, supervisor) on its sim driver, driven by the same
//! recorded hand force (`SimConfig::recorded_force`), gives the same trajectory sample for
//! sample and the same trip, for a prescription that replays cleanly and one that trips, in
//! 1-DOF and 2-DOF.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::rt::{LoopConfig, SimClock, run_loop};
use agent::session::{AgentConfig, AgentCycle, Mode, Prescription};
use lar_core::protocol::til::Role;
use lar_core::safety::TripEvent;
use lar_core::sim::replay::{RecordedForce, ReplayConfig, ReplayReport, replay};

const SEED: u64 = 4;

/// Two cosine-edged pushes of `amplitude_n` per axis (2–4 s and 6–8 s), 9 s at 1 kHz.
fn pushes(n_axes: usize, amplitude_n: f64) -> RecordedForce {
    let edge = |u: f64| 0.5 * (1.0 - (std::f64::consts::PI * u.clamp(0.0, 1.0)).cos());
    let push = |t: f64, on: f64| {
        let s = t - on;
        if s <= 0.0 {
            0.0
        } else if s < 0.3 {
            amplitude_n * edge(s / 0.3)
        } else if s < 1.7 {
            amplitude_n
        } else {
            amplitude_n * (1.0 - edge((s - 1.7) / 0.3))
        }
    };
    let axis: Vec<f64> = (0..9000)
        .map(|i| {
            let t = f64::from(i) * 1e-3;
            push(t, 2.0) + push(t, 6.0)
        })
        .collect();
    RecordedForce::new(1000.0, vec![axis; n_axes]).expect("valid record")
}

struct AgentRun {
    t_s: Vec<f64>,
    position_m: Vec<[f64; 2]>,
    target_m: Vec<[f64; 2]>,
    force_n: Vec<[f64; 2]>,
    trip: Option<TripEvent>,
}

/// The agent's TOOL cycle on its sim driver driven by `record`, on the simulated clock.
fn agent_run(p: Prescription, record: &RecordedForce) -> AgentRun {
    let n = p.n_dof();
    let cycles = (record.duration_s() * 1000.0).round() as u64;
    let mut sim = SimConfig::new(SimRole::Home, n, SEED, record.duration_s());
    sim.recorded_force = Some(Arc::new(record.clone()));
    sim.patient_damping_n_s_m = 0.0;
    let driver = SimDriver::new(sim).expect("sim driver");
    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, n);
    cfg.prescription = Some(p);
    let capacity = usize::try_from(cycles).expect("fits") + 16;
    let (mut cycle, _handle, rings) = AgentCycle::new(cfg, driver, None, capacity).expect("cycle");
    let loop_cfg = LoopConfig {
        max_cycles: Some(cycles),
        ..LoopConfig::default()
    };
    let report = run_loop(
        &SimClock::new(),
        &mut cycle,
        &loop_cfg,
        &AtomicBool::new(false),
    )
    .expect("loop");
    assert_eq!(report.cycles, cycles);
    let mut out = AgentRun {
        t_s: Vec::new(),
        position_m: Vec::new(),
        target_m: Vec::new(),
        force_n: Vec::new(),
        trip: cycle.trip_event(),
    };
    while let Some(s) = rings.samples.pop() {
        out.t_s.push(s.t_s);
        out.position_m.push(s.position_m);
        out.target_m.push(s.target_m);
        out.force_n.push(s.force_n);
    }
    assert_eq!(out.t_s.len() as u64, cycles, "every sample kept");
    out
}

fn core_run(p: Prescription, record: &RecordedForce) -> ReplayReport {
    let cfg = ReplayConfig {
        seed: SEED,
        max_points: 1_000_000,
        ..ReplayConfig::default()
    };
    replay(&p, record, &cfg).expect("replays")
}

/// The two runs agree sample for sample (to 1e-12) and on the trip.
fn assert_agree(name: &str, p: Prescription, record: &RecordedForce) -> ReplayReport {
    let a = agent_run(p, record);
    let c = core_run(p, record);
    assert_eq!(c.trace.stride, 1);
    assert_eq!(
        c.trace.t_s.len(),
        a.t_s.len(),
        "{name}: same number of periods"
    );
    let mut worst = 0.0f64;
    for k in 0..a.t_s.len() {
        assert!(
            (a.t_s[k] - c.trace.t_s[k]).abs() < 1e-12,
            "{name}: time at {k}"
        );
        for (ax, trace) in c.trace.axes.iter().enumerate() {
            for (x, y) in [
                (a.position_m[k][ax], trace.position_m[k]),
                (a.target_m[k][ax], trace.reference_m[k]),
                (a.force_n[k][ax], trace.force_n[k]),
            ] {
                worst = worst.max((x - y).abs());
            }
        }
    }
    println!(
        "{name}: {} periods, largest difference {worst:e}, trip agent {:?} / preview {:?}",
        a.t_s.len(),
        a.trip.map(|t| (t.reason, t.time_s)),
        c.trip.as_ref().map(|t| (t.reason, t.time_s))
    );
    assert!(worst <= 1e-12, "{name}: the trajectories differ by {worst}");
    match (&a.trip, &c.trip) {
        (None, None) => {}
        (Some(x), Some(y)) => {
            assert_eq!(x.reason, y.reason, "{name}");
            assert!((x.time_s - y.time_s).abs() < 1e-9, "{name}: {x:?} vs {y:?}");
        }
        (x, y) => panic!("{name}: agent trip {x:?}, preview trip {y:?}"),
    }
    c
}

#[test]
fn the_preview_is_the_agents_replay_1dof() {
    let ok = assert_agree(
        "thesis (3.89, 160.14, 3467.36), 10 N",
        Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("one axis"),
        &pushes(1, 10.0),
    );
    assert!(ok.trip.is_none());
    let trips = assert_agree(
        "soft (1, 30, 200), 10 N",
        Prescription::from_axes(&[[1.0, 30.0, 200.0]]).expect("one axis"),
        &pushes(1, 10.0),
    );
    assert!(trips.trip.is_some(), "the soft prescription trips");
}

#[test]
fn the_preview_is_the_agents_replay_2dof() {
    let p =
        Prescription::from_axes(&[[10.35, 226.0, 3419.0], [2.98, 49.05, 386.0]]).expect("two axes");
    let r = assert_agree("NOTES 2-DOF, 5 N", p, &pushes(2, 5.0));
    assert!(r.trip.is_none(), "{:?}", r.trip);
}
