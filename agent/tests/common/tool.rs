//! A TOOL replay on the sim driver, as `agent simulate --phase tool` builds it: one cycle
//! constructor and one simulated-clock run for the replay tests.

use std::sync::atomic::AtomicBool;

use agent::drivers::sim::{SimConfig, SimDriver};
use agent::rt::{LoopConfig, SimClock, run_loop};
use agent::session::{AgentConfig, AgentCycle, CycleStats, Mode, Prescription};
use lar_core::protocol::til::Role;
use lar_core::safety::TripEvent;

/// The home agent's TOOL cycle replaying `p` on the simulated robot `sim`; `configure`
/// adjusts the agent's configuration first.
pub fn tool_cycle(
    sim: SimConfig,
    p: Prescription,
    configure: impl Fn(&mut AgentConfig),
) -> AgentCycle<SimDriver> {
    let n = sim.n_dof;
    let driver = SimDriver::new(sim).expect("sim driver");
    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, n);
    cfg.prescription = Some(p);
    configure(&mut cfg);
    AgentCycle::new(cfg, driver, None, 16).expect("cycle").0
}

/// Run `cycle` for `seconds` on the simulated clock (asserting every period ran); its
/// figures and trip.
pub fn run_sim(mut cycle: AgentCycle<SimDriver>, seconds: f64) -> (CycleStats, Option<TripEvent>) {
    let cycles = (seconds * 1000.0) as u64;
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
    assert_eq!(report.cycles, cycles, "the whole session ran");
    (cycle.stats(), cycle.trip_event())
}
