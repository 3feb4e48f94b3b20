//! The safety layer the agent applies below every controller — the agent's last word on what
//! reaches the motors. Plain structs, explicit time input, no I/O, no allocation per cycle.
//!
//! - [`trip`]: [`TripReason`] (stable snake_case codes) and [`TripEvent`].
//! - [`limits`]: hand-force, joint velocity/acceleration/range, workspace and torque limits
//!   (Appendix E defaults).
//! - [`validate`]: checks on a prescription before any impedance is used: finite, within
//!   bounds (4.59), passive by Theorem 1 (4.50)–(4.57), ζ ≥ 0.6 (4.49); TDE/DFR configuration.
//! - [`watchdog`]: silent teleoperation peer, stale sensors, missed deadlines.
//! - [`supervisor`]: [`SafetySupervisor`], which takes a sensor snapshot and the commanded torque
//!   each cycle and returns the torque to apply or the safe state (zero torque + brake), latched
//!   until an explicit reset.
//!
//! Owns: deciding whether a command may be applied. Must not touch: control laws (see
//! [`crate::control`]), plants, I/O, logging (the agent logs [`TripEvent`]s off the loop).

pub mod limits;
pub mod supervisor;
pub mod trip;
pub mod validate;
pub mod watchdog;

pub use limits::{JointLimit, SafetyLimits};
pub use supervisor::{Command, SafetySupervisor, SensorSnapshot, SupervisorConfig};
pub use trip::{TripEvent, TripReason};
pub use validate::{ImpedanceBounds, passivity_theorem1, validate_impedance};
pub use watchdog::{Watchdog, WatchdogConfig};
