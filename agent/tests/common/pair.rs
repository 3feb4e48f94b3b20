//! An in-process TIL pair on the simulated clock: master (therapist) and home (patient) agents
//! with sim drivers, linked over loopback UDP.
#![allow(dead_code)]

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::session::{
    AgentConfig, AgentCycle, AgentHandle, AgentRings, Mode, PairCycle, loopback_til_pair,
    session_key_from_seed,
};
use agent::teleop_link::LossPolicy;
use lar_core::protocol::til::Role;

pub struct Pair {
    pub cycle: PairCycle<SimDriver, SimDriver>,
    pub master: (AgentHandle, AgentRings),
    pub home: (AgentHandle, AgentRings),
}

/// `edit_master`/`edit_home` adjust the simulated people before the drivers are built.
pub fn pair(
    n_dof: usize,
    seconds: f64,
    seed: u64,
    master_capacity: usize,
    edit_master: impl FnOnce(&mut SimConfig),
    edit_home: impl FnOnce(&mut SimConfig),
) -> Pair {
    let mut mc = SimConfig::new(SimRole::Master, n_dof, seed, seconds);
    edit_master(&mut mc);
    let mut hc = SimConfig::new(SimRole::Home, n_dof, seed, seconds);
    edit_home(&mut hc);
    let key = session_key_from_seed(seed);
    let (ml, hl) = loopback_til_pair(n_dof, 42, &key, LossPolicy::default()).expect("bind");
    let (m, mh, mr) = AgentCycle::new(
        AgentConfig::new(Role::Master, Mode::Til, n_dof),
        SimDriver::new(mc).expect("master sim"),
        Some(ml),
        master_capacity,
    )
    .expect("master cycle");
    let (h, hh, hr) = AgentCycle::new(
        AgentConfig::new(Role::Home, Mode::Til, n_dof),
        SimDriver::new(hc).expect("home sim"),
        Some(hl),
        16,
    )
    .expect("home cycle");
    Pair {
        cycle: PairCycle {
            master: m,
            home: h,
            master_silent_from: None,
        },
        master: (mh, mr),
        home: (hh, hr),
    }
}
