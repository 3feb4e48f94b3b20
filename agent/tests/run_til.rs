//! TIL teleoperation through two agents (in-process pair, simulated clock): the slave tracks
//! the master, the master reflects the slave's force, runs are deterministic.

mod common;

use std::sync::atomic::AtomicBool;

use agent::rt::{LoopConfig, SimClock, run_loop};

fn run(p: &mut common::pair::Pair, cycles: u64) {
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
}

#[test]
fn til_2dof_peg_in_hole_runs_without_trips_and_reflects_force() {
    let mut p = common::pair::pair(2, 8.0, 3, 8016, |_| {}, |_| {});
    run(&mut p, 8000);
    assert!(
        !p.cycle.master.is_tripped() && !p.cycle.home.is_tripped(),
        "{:?} {:?}",
        p.cycle.master.trip_event(),
        p.cycle.home.trip_event()
    );
    // The therapist feels the patient's pushes through K_f = 0.3.
    let mut peak = [0.0f64; 2];
    while let Some(s) = p.master.1.samples.pop() {
        for i in 0..2 {
            peak[i] = peak[i].max(s.force_n[i].abs());
        }
    }
    println!(
        "2-DOF TIL: peak therapist force {peak:?} N; home {:?}",
        p.cycle.home.stats()
    );
    assert!(
        peak[0] > 1.0,
        "X insertion pushes reach the master: {peak:?}"
    );
    // Slave follows Q θ_m: the true positions agree within stiction/K_p bounds (a few mm).
    let (m, h) = (
        p.cycle.master.driver().true_position_m(),
        p.cycle.home.driver().true_position_m(),
    );
    println!("final master {m:?} slave {h:?} (relative to their task zeros)");
    // The therapist holds the master at its zero, so the slave, tracking Q θ_m, is held near
    // its own (pushes deflect it by mm, stiction leaves it within a fraction of a mm).
    assert!(h[0].hypot(h[1]) < 3e-3, "{h:?}");
}

#[test]
fn til_1dof_is_deterministic_under_a_seed() {
    let once = || {
        let mut p = common::pair::pair(1, 5.0, 21, 5016, |_| {}, |_| {});
        run(&mut p, 5000);
        let mut v = Vec::new();
        while let Some(s) = p.master.1.samples.pop() {
            v.push((s.position_m[0], s.force_n[0]));
        }
        (v, p.cycle.home.stats())
    };
    let (a, sa) = once();
    let (b, sb) = once();
    assert_eq!(sa.trips, 0);
    assert_eq!(a, b);
    assert_eq!(sa.driving_cycles, sb.driving_cycles);
}
