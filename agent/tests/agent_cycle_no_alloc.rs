//! The agent's own cycle allocates nothing on the hot path: a counting global allocator, armed
//! on the loop thread, sees zero allocations while a TIL pair (sim drivers, supervisor, DFR, the
//! authenticated link, telemetry) and a TOOL agent (TDE, a blended prescription change, a trip
//! and a reset) run.
// A `GlobalAlloc` impl needs `unsafe`; it only forwards to `System` and bumps a counter.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::rt::{Cycle, CycleOutcome, LoopConfig, SimClock, Tick, TripReason, run_loop};
use agent::session::{AgentConfig, AgentCycle, AgentHandle, Mode, Prescription};
use lar_core::control::Impedance1;
use lar_core::protocol::til::Role;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if ARMED.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

// SAFETY: every method forwards unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Arms the counter around the inner cycle's `step` only; the test's own actions (pressing the
/// e-stop, publishing a prescription) happen between loop runs, off the measured path.
struct Armed<C: Cycle>(C);

impl<C: Cycle> Cycle for Armed<C> {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        ARMED.with(|a| a.set(true));
        let out = self.0.step(tick);
        ARMED.with(|a| a.set(false));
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
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 0, "TIL pair");

    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    cfg.prescription = Some(Prescription::One(Impedance1::THESIS));
    let sim = SimDriver::new(SimConfig::new(SimRole::Home, 1, 2, 5.0)).expect("sim");
    let (c, h, _rings): (_, AgentHandle, _) = AgentCycle::new(cfg, sim, None, 64).expect("cycle");
    let mut tool = Armed(c);
    run(&mut tool, &clock, 1000);
    h.set_prescription(Prescription::One(Impedance1 {
        mass_kg: 2.0,
        damping_n_s_m: 120.0,
        stiffness_n_m: 2000.0,
    }))
    .expect("valid");
    run(&mut tool, &clock, 1000);
    h.press_estop();
    run(&mut tool, &clock, 10);
    assert!(tool.0.is_tripped());
    h.reset();
    run(&mut tool, &clock, 1000);
    assert!(!tool.0.is_tripped());
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 0, "TOOL agent");
}
