//! The agent's own cycle allocates nothing on the hot path: a counting global allocator, armed
//! on the loop thread, sees zero allocations while a TIL pair (sim drivers, supervisor, DFR, the
//! authenticated link, telemetry) and a TOOL agent (TDE, a blended prescription change, a trip
//! and a reset) run.

mod common;
#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use std::sync::atomic::AtomicBool;

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::rt::{Cycle, CycleOutcome, LoopConfig, SimClock, Tick, TripReason, run_loop};
use agent::session::{AgentConfig, AgentCycle, AgentHandle, Mode, Prescription};
use lar_core::protocol::til::Role;

/// Arms the counter around the inner cycle's `step` only; the test's own actions (pressing the
/// e-stop, publishing a prescription) happen between loop runs, off the measured path.
struct Armed<C: Cycle>(C);

impl<C: Cycle> Cycle for Armed<C> {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        counting_alloc::set_armed(true);
        let out = self.0.step(tick);
        counting_alloc::set_armed(false);
        out
    }

    fn on_trip(&mut self, tick: &Tick, reason: TripReason) {
        self.0.on_trip(tick, reason);
    }
}

fn run(c: &mut dyn Cycle, clock: &SimClock, cycles: u64) {
    let cfg = LoopConfig {
        max_cycles: Some(cycles),
        ..LoopConfig::default()
    };
    run_loop(clock, c, &cfg, &AtomicBool::new(false)).expect("loop");
}

#[test]
fn agent_cycles_never_allocate() {
    let clock = SimClock::new();
    let mut pair = Armed(common::pair::pair(2, 5.0, 1, 64, |_| {}, |_| {}).cycle);
    run(&mut pair, &clock, 3000);
    assert!(pair.0.home.stats().peer_packets > 2900);
    assert!(!pair.0.home.is_tripped());
    assert_eq!(counting_alloc::allocations(), 0, "TIL pair");

    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    cfg.prescription = Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"));
    let sim = SimDriver::new(SimConfig::new(SimRole::Home, 1, 2, 5.0)).expect("sim");
    let (c, h, _rings): (_, AgentHandle, _) = AgentCycle::new(cfg, sim, None, 64).expect("cycle");
    let mut tool = Armed(c);
    run(&mut tool, &clock, 1000);
    h.set_prescription(Prescription::from_axes(&[[2.0, 120.0, 2000.0]]).expect("one axis"))
        .expect("valid");
    run(&mut tool, &clock, 1000);
    h.press_estop();
    run(&mut tool, &clock, 10);
    assert!(tool.0.is_tripped());
    h.reset();
    run(&mut tool, &clock, 1000);
    assert!(!tool.0.is_tripped());
    assert_eq!(counting_alloc::allocations(), 0, "TOOL agent");
}
