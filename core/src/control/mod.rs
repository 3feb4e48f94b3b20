//! Control laws as plain synchronous structs (copper-rs `cu_pid` style: `reset()`, explicit
//! `dt`, no I/O, no allocation in `step`):
//! - [`dfr`]: direct force reflection teleoperation, 1-DOF (3.4)–(3.5) and 2-DOF (4.25)–(4.26).
//! - [`tde`]: time-delay-estimation impedance control, 1-DOF (3.11)–(3.22) with the corrected
//!   delayed-estimate term of (3.22), and 2-DOF (4.39)–(4.43).
//! - [`handover`]: cosine blends between controller outputs when a phase starts or the
//!   prescription changes (no step in commanded torque).
//! - [`impedance`]: the desired impedance (M_d, B_d, K_d) and the target-model simulator used to
//!   validate TOOL (Figs. 3.8, 4.12).
//! - [`differentiator`]: backward-difference joint velocity/acceleration from encoder angles.
//!
//! Owns: the torque a controller asks for. Must not touch: limits, watchdogs and parameter
//! validation (see [`crate::safety`], which has the last word on what is applied), plants
//! (see [`crate::sim`]), I/O.

pub mod dfr;
pub mod differentiator;
pub mod handover;
pub mod impedance;
pub mod tde;

pub use dfr::{Dfr1, Dfr2, DfrGains1, DfrGains2};
pub use differentiator::{JointDifferentiator1, JointDifferentiator2};
pub use handover::{CosineBlend, TdeSwitch1, TdeSwitch2};
pub use impedance::{Impedance1, Impedance2, TargetModel1, TargetModel2};
pub use tde::{
    Estimation, TdeConfig1, TdeConfig2, TdeImpedance1, TdeImpedance2, TdeInput1, TdeInput2,
};
