//! Fault tests through the running agent (sim driver, supervisor, TIL link) on the simulated
//! clock. Each asserts the safe state is reached within a stated bound, in 1 kHz cycles.

mod common;

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use agent::drivers::sim::{SimConfig, SimDriver, SimFault, SimFaultKind, SimRole};
use agent::rt::{Cycle, LoopConfig, SimClock, run_loop};
use agent::session::{
    AgentConfig, AgentCycle, AgentEvent, Mode, Prescription, collect_events, session_key_from_seed,
};
use lar_core::protocol::til::{Role, TilCodec, TilPacket};
use lar_core::safety::TripReason;

fn run(cycle: &mut dyn Cycle, clock: &SimClock, cycles: u64) {
    let cfg = LoopConfig {
        max_cycles: Some(cycles),
        ..LoopConfig::default()
    };
    run_loop(clock, cycle, &cfg, &AtomicBool::new(false)).expect("loop");
}

/// A TOOL home agent on the 1-DOF slave with `fault` from t = 2 s; returns the trip and the
/// cycle count from the fault's start to the trip, and whether the driver is in safe state.
fn tool_with_fault(kind: SimFaultKind) -> (TripReason, i64, u64) {
    let mut sim = SimConfig::new(SimRole::Home, 1, 4, 4.0);
    sim.faults.push(SimFault {
        kind,
        from: Duration::from_secs(2),
        until: Duration::from_secs(10),
    });
    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    cfg.prescription = Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"));
    let (mut c, _h, rings) =
        AgentCycle::new(cfg, SimDriver::new(sim).expect("sim"), None, 16).expect("cycle");
    run(&mut c, &SimClock::new(), 3000);
    let trip = c.trip_event().expect("tripped");
    // Tick k wakes at (k + 1) ms: the first tick that sees the fault is k = 1999.
    let first = c.stats().first_trip_cycle.expect("trip cycle") as i64;
    let events = collect_events(&rings.events);
    assert!(
        events
            .iter()
            .any(|e| matches!(e, AgentEvent::Trip { trip: t, .. } if t.reason == trip.reason)),
        "every trip is an event: {events:?}"
    );
    (trip.reason, first - 1999, c.driver().stats().safe_states)
}

#[test]
fn sensor_nan_trips_in_the_same_cycle() {
    let (reason, after, safe) = tool_with_fault(SimFaultKind::NanForce);
    println!("NaN force: {reason:?} after {after} cycles");
    assert_eq!(reason, TripReason::NonFinite);
    assert_eq!(after, 0, "bound: 0 cycles");
    assert!(safe >= 1);
    let (reason, after, _) = tool_with_fault(SimFaultKind::NanAngle);
    assert_eq!(reason, TripReason::NonFinite);
    assert_eq!(after, 0);
}

#[test]
fn stale_sensor_trips_within_6_cycles() {
    let (reason, after, safe) = tool_with_fault(SimFaultKind::Stale);
    println!("stale sensor: {reason:?} after {after} cycles");
    assert_eq!(reason, TripReason::SensorStale);
    assert!(
        (0..=6).contains(&after),
        "bound: 5 ms + 1 cycle, got {after}"
    );
    assert!(safe >= 1);
}

#[test]
fn force_over_the_limit_trips_within_3_cycles() {
    let (reason, after, safe) = tool_with_fault(SimFaultKind::ForceSpike { force_n: 30.0 });
    println!("30 N on the tool: {reason:?} after {after} cycles");
    assert_eq!(reason, TripReason::ForceLimit);
    assert!(
        (0..=2).contains(&after),
        "bound: persistence 3 samples, got {after}"
    );
    assert!(safe >= 1);
}

#[test]
fn silent_peer_puts_home_in_safe_state_within_52_cycles() {
    let mut p = common::pair::pair(1, 3.0, 9, 16, |_| {}, |_| {});
    p.cycle.master_silent_from = Some(Duration::from_millis(1500));
    run(&mut p.cycle, &SimClock::new(), 2000);
    let trip = p.cycle.home.trip_event().expect("home tripped");
    let first = p.cycle.home.stats().first_trip_cycle.expect("cycle") as i64;
    // The master's last packet is in tick 1498 (wake 1.499 s).
    let after = first - 1498;
    println!(
        "silent peer: {:?} after {after} cycles of silence",
        trip.reason
    );
    assert_eq!(trip.reason, TripReason::PeerSilent);
    assert!(
        (1..=52).contains(&after),
        "bound: 50 ms + 2 cycles, got {after}"
    );
    assert!(p.cycle.home.driver().stats().safe_states >= 1);
    let stats = p.cycle.home.link_stats().expect("link");
    assert!(
        stats.holds >= 1,
        "the link held the last value first: {stats:?}"
    );
}

#[test]
fn estop_latches_until_reset_on_both_sides() {
    let clock = SimClock::new();
    let mut p = common::pair::pair(1, 10.0, 10, 16, |_| {}, |_| {});
    run(&mut p.cycle, &clock, 1000);
    assert!(!p.cycle.master.is_tripped() && !p.cycle.home.is_tripped());
    p.master.0.press_estop();
    run(&mut p.cycle, &clock, 1);
    let m = p.cycle.master.trip_event().expect("master tripped");
    assert_eq!(m.reason, TripReason::EStopLocal, "bound: 0 cycles");
    // Home steps after the master in the same period and sees its SAFE_STATE flag at once.
    let h = p.cycle.home.trip_event().expect("home tripped");
    assert_eq!(h.reason, TripReason::EStopRemote, "bound: 0 cycles");
    // Latched: a second later both are still in the safe state.
    run(&mut p.cycle, &clock, 1000);
    assert!(p.cycle.master.is_tripped() && p.cycle.home.is_tripped());
    // Home's reset is refused while the master's e-stop is still pressed (its packets still
    // carry SAFE_STATE).
    p.home.0.reset();
    run(&mut p.cycle, &clock, 10);
    assert!(p.cycle.home.is_tripped());
    let ev = collect_events(&p.home.1.events);
    assert!(
        ev.iter().any(|e| matches!(
            e,
            AgentEvent::ResetRefused {
                reason: TripReason::EStopRemote,
                ..
            }
        )),
        "{ev:?}"
    );
    // Master released and reset: it drives again; home stays latched until its own reset.
    p.master.0.reset();
    run(&mut p.cycle, &clock, 100);
    assert!(!p.cycle.master.is_tripped());
    assert!(p.cycle.home.is_tripped(), "the remote trip latches");
    p.home.0.reset();
    run(&mut p.cycle, &clock, 1000);
    assert!(
        !p.cycle.master.is_tripped() && !p.cycle.home.is_tripped(),
        "{:?} {:?} {:?}",
        p.cycle.master.trip_event(),
        p.cycle.home.trip_event(),
        collect_events(&p.master.1.events)
    );
    let ev = collect_events(&p.home.1.events);
    assert!(ev.iter().any(|e| matches!(e, AgentEvent::Reset { .. })));
    assert!(ev.iter().any(|e| matches!(e, AgentEvent::Driving { .. })));
}

#[test]
fn both_sides_tripped_for_their_own_reasons_can_both_be_reset() {
    let clock = SimClock::new();
    let mut p = common::pair::pair(1, 10.0, 11, 16, |_| {}, |_| {});
    run(&mut p.cycle, &clock, 1000);
    assert!(!p.cycle.master.is_tripped() && !p.cycle.home.is_tripped());
    // Both e-stops in the same period: each side trips for its own reason and flags SAFE_STATE.
    p.master.0.press_estop();
    p.home.0.press_estop();
    run(&mut p.cycle, &clock, 1);
    assert_eq!(
        p.cycle.master.trip_event().map(|e| e.reason),
        Some(TripReason::EStopLocal)
    );
    assert_eq!(
        p.cycle.home.trip_event().map(|e| e.reason),
        Some(TripReason::EStopLocal)
    );
    run(&mut p.cycle, &clock, 500);
    // The master's first reset is refused (the home still flags SAFE_STATE) but clears its own
    // cause; the home's reset is then accepted, and the master's second one.
    p.master.0.reset();
    run(&mut p.cycle, &clock, 10);
    assert!(p.cycle.master.is_tripped());
    p.home.0.reset();
    run(&mut p.cycle, &clock, 10);
    assert!(
        !p.cycle.home.is_tripped(),
        "{:?}",
        collect_events(&p.home.1.events)
    );
    p.master.0.reset();
    run(&mut p.cycle, &clock, 1000);
    assert!(
        !p.cycle.master.is_tripped() && !p.cycle.home.is_tripped(),
        "{:?} {:?}",
        p.cycle.master.trip_event(),
        p.cycle.home.trip_event()
    );
    let ev = collect_events(&p.master.1.events);
    assert!(
        ev.iter().any(|e| matches!(e, AgentEvent::Driving { .. })),
        "{ev:?}"
    );
}

#[test]
fn bad_prescriptions_are_rejected_before_use_naming_the_field() {
    let build = |p: Prescription, n: usize| {
        let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, n);
        cfg.prescription = Some(p);
        let sim = SimDriver::new(SimConfig::new(SimRole::Home, n, 1, 2.0)).expect("sim");
        AgentCycle::new(cfg, sim, None, 16).map(|_| ())
    };
    let low_zeta = Prescription::from_axes(&[[3.89, 50.0, 3467.36]]).expect("one axis");
    let e = build(low_zeta, 1).expect_err("ζ = 0.22 < 0.6");
    assert_eq!(e.field(), Some("impedance.damping_n_s_m"));
    let negative_k = Prescription::from_axes(&[[3.89, 160.14, -100.0]]).expect("one axis");
    let e = build(negative_k, 1).expect_err("non-passive");
    assert_eq!(e.field(), Some("impedance.stiffness_n_m"));
    let z = Prescription::from_axes(&[[9.77, 180.56, 2316.2], [1.23, -60.82, 360.2]])
        .expect("two axes");
    let e = build(z, 2).expect_err("Theorem 1 fails");
    assert!(
        e.field()
            .is_some_and(|f| f.starts_with("impedance.damping")),
        "{e}"
    );

    // At run time: a rejected update never reaches the loop; the running impedance stays.
    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    cfg.prescription = Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"));
    let sim = SimDriver::new(SimConfig::new(SimRole::Home, 1, 1, 3.0)).expect("sim");
    let (mut c, h, rings) = AgentCycle::new(cfg, sim, None, 16).expect("cycle");
    let clock = SimClock::new();
    run(&mut c, &clock, 500);
    let e = h.set_prescription(low_zeta).expect_err("rejected");
    assert_eq!(e.field(), Some("impedance.damping_n_s_m"));
    run(&mut c, &clock, 500);
    let ev = collect_events(&rings.events);
    assert!(
        !ev.iter()
            .any(|e| matches!(e, AgentEvent::PrescriptionApplied { .. }))
    );
    assert!(!c.is_tripped());
    // A valid one blends in.
    let soft = Prescription::from_axes(&[[2.0, 120.0, 2000.0]]).expect("one axis");
    h.set_prescription(soft).expect("valid");
    run(&mut c, &clock, 1000);
    let ev = collect_events(&rings.events);
    assert!(
        ev.iter()
            .any(|e| matches!(e, AgentEvent::PrescriptionApplied { .. }))
    );
    assert!(!c.is_tripped());
}

#[test]
fn malformed_and_unauthenticated_packets_are_dropped_and_counted_by_the_running_agent() {
    let clock = SimClock::new();
    let mut p = common::pair::pair(1, 3.0, 12, 16, |_| {}, |_| {});
    run(&mut p.cycle, &clock, 500);
    let home_addr = p
        .cycle
        .home
        .link()
        .expect("link")
        .local_addr()
        .expect("addr");
    let intruder = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    // Garbage, a packet under another key, a packet of another session.
    intruder
        .send_to(b"not a til packet", home_addr)
        .expect("send");
    let mut buf = [0u8; lar_core::protocol::til::PACKET_LEN];
    let pkt = TilPacket {
        sequence: 1_000_000,
        timestamp_ns: 1,
        n_dof: 1,
        ..TilPacket::default()
    };
    let wrong_key = TilCodec::new(Role::Master, 42, &session_key_from_seed(999)).expect("codec");
    let n = wrong_key.seal(&pkt, &mut buf).expect("seal");
    intruder.send_to(&buf[..n], home_addr).expect("send");
    let wrong_session = TilCodec::new(Role::Master, 43, &session_key_from_seed(12)).expect("codec");
    let n = wrong_session.seal(&pkt, &mut buf).expect("seal");
    intruder.send_to(&buf[..n], home_addr).expect("send");
    // Authentic bytes from a foreign address (a replayed capture).
    let right = TilCodec::new(Role::Master, 42, &session_key_from_seed(12)).expect("codec");
    let n = right.seal(&pkt, &mut buf).expect("seal");
    intruder.send_to(&buf[..n], home_addr).expect("send");
    common::eventually("the intruder's datagrams", || {
        run(&mut p.cycle, &clock, 1);
        let s = p.cycle.home.link_stats().expect("stats");
        (s.malformed >= 1 && s.bad_mac >= 1 && s.wrong_session >= 1 && s.wrong_source >= 1)
            .then_some(())
    });
    run(&mut p.cycle, &clock, 500);
    let s = p.cycle.home.link_stats().expect("stats");
    println!("home link: {s:?}");
    assert_eq!(
        (s.malformed, s.bad_mac, s.wrong_session, s.wrong_source),
        (1, 1, 1, 1)
    );
    assert!(!p.cycle.home.is_tripped() && !p.cycle.master.is_tripped());
}
