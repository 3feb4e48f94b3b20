//! Control laws as plain synchronous structs (copper-rs `cu_pid` style: `reset()`, explicit
//! `dt`, no I/O, no allocation in `step`), each one generic body over the task's `N` axes
//! (`Dfr<N>`, `TdeImpedance<N>`, `Impedance<N>`…, with the kinematics of
//! [`crate::kinematics::TaskArm`]; `N = 1` screwdriving, `N = 2` peg-in-hole):
//! - [`dfr`]: direct force reflection teleoperation, 1-DOF (3.4)–(3.5) and 2-DOF (4.25)–(4.26).
//! - [`tde`]: time-delay-estimation impedance control, 1-DOF (3.11)–(3.22) with the corrected
//!   delayed-estimate term of (3.22), and 2-DOF (4.39)–(4.43).
//! - [`shaping`]: keeps the TOOL reference inside the joint envelope (soft acceleration clip,
//!   speed-aware bound), so the controller, not the supervisor, keeps the robot in its limits.
//! - [`prescription`]: the one prescription type (a diagonal desired impedance, one [`Msd`]
//!   per task axis) that the server validates before storing or approving and the agent again
//!   before replaying.
//!
//! [`Msd`]: crate::model::Msd
//! - [`handover`]: cosine blends between controller outputs when a phase starts or the
//!   prescription changes (no step in commanded torque).
//! - [`impedance`]: the desired impedance (M_d, B_d, K_d) and the target-model simulator used to
//!   validate TOOL (Figs. 3.8, 4.12).
//! - [`differentiator`]: backward-difference joint velocity/acceleration from encoder angles.
//! - [`tool`]: the TOOL law as the home agent builds it (M̄_s, error dynamics, envelope share,
//!   the home robot's limits), shared by the agent and the prescription preview.
//!
//! One TOOL cycle in the agent (1 kHz; see `core/tests/tool_replay.rs` for complete loops):
//! 1. read encoder angle(s) and the F/T force; `θ̇ = JointDifferentiator::step(dt, θ)`;
//! 2. `cmd = TdeImpedance::step(dt, TdeInput { θ, θ̇, f })` (or [`TdeSwitch::step`], or a
//!    [`CosineBlend`] from the previous phase's output at a phase start);
//! 3. `out = SafetySupervisor::step(&snapshot, cmd)` ([`crate::safety`]);
//! 4. `controller.set_applied_torque(out.torque_n_m)` — `τ̃_s` of (3.14) must be what the
//!    motor got; apply `out` (zero torque and brake when `out.tripped`).
//!
//! For TIL, the slave runs [`Dfr::slave_torque`] on the peer's
//! master angles and velocities, and the master runs `master_torque` on the slave's measured
//! force; the supervisor on each side gets `peer_last_heard_s`.
//!
//! Owns: the torque a controller asks for. Must not touch: limits, watchdogs and parameter
//! validation (see [`crate::safety`], which has the last word on what is applied), plants
//! (see [`crate::sim`]), I/O.

pub mod dfr;
pub mod differentiator;
pub mod handover;
pub mod impedance;
pub mod prescription;
pub mod shaping;
pub mod tde;
pub mod tool;

pub use dfr::{Dfr, DfrGains};
pub use differentiator::JointDifferentiator;
pub use handover::{CosineBlend, DEFAULT_BLEND_S as HANDOVER_S, TdeSwitch};
pub use impedance::{Impedance, TargetModel};
pub use prescription::{MAX_AXES, Prescription};
pub use shaping::{Envelope, ShapedReference};
pub use tde::{ErrorDynamics, Estimation, TdeConfig, TdeImpedance, TdeInput, tde_contraction};
