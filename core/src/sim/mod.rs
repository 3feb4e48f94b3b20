//! Simulated people and sessions, deterministic under a seed: a therapist arm of known impedance
//! with an optional delayed voluntary correction, a patient pushing through the teleoperator,
//! sensor noise and quantisation. Shared by identification tests, the `lar simulate` command and
//! the agent's simulated drivers.
//!
//! Owns: the plant models ([`plant`]: master handle with the therapist's hand on it, slave joint
//! under PD control), the simulated people ([`people`]: therapist arm, screwdriving and
//! peg-in-hole patients), the sensors ([`sensors`]: F/T transducer, joint and axis encoders, torque saturation) and the session
//! generators ([`session`]) that wire them into the DFR loop of Fig. 3.3 / eq. (3.4)–(3.5).
//! [`replay`] replays a prescription on the simulated home robot under a recorded hand force
//! (the counterfactual preview before approval).
//! [`robots`] holds the full robot plants the agent's simulated drivers run (1-DOF and 2-DOF
//! master and slave with Stribeck/Karnopp joint friction, encoders, F/T sensor).
//! Every piece is a plain struct with an explicit `dt` and a `step`, so the agent can reuse them in
//! its own loop. Must not touch: identification (it only produces data), I/O other than
//! formatting a CSV string, wall-clock time or any global RNG (each stochastic piece owns a
//! ChaCha stream derived from the session seed).
//!
//! Sign conventions (the ones [`crate::identify`] relies on): positions are the handle's Cartesian
//! coordinate along the axis, relative to the therapist's zero position; the recorded force is the
//! force applied **by the therapist on the handle**. The therapist's arm obeys
//! `M ÿ + B ẏ + K y = −f + f_vol` (3.8 with the voluntary force `f_vol`), so the absorbed energy
//! is `∫ −f ẏ dt` (3.7).

pub mod people;
pub mod plant;
pub mod replay;
pub mod robots;
pub mod sensors;
pub mod session;

pub use people::{
    Msd, PatientAxis, PosturalSway, Push, PushSchedule, Therapist, VoluntaryCorrection,
};
pub use plant::{HandOnHandle, SlaveJoint, SlaveParams};
pub use sensors::{AxisEncoder, ForceSensor, JointEncoder, TorqueSaturation};
pub use session::{
    AxisConfig, AxisRecord, SensorConfig, SessionConfig, SimulatedSession, simulate_axes,
    simulate_peg_in_hole, simulate_screwdriving,
};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The RNG of one stochastic component: the session seed with a per-component stream, so adding
/// a component never changes the random numbers another one draws.
pub fn component_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}
