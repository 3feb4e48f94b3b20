//! Rigid-body dynamics of the robots and their linearisation about an operating point:
//! - [`one_dof`]: chapter 3's 1-DOF master `Z_m = M_m s` and slave `Z_s = M_s s + B_s` (3.4),
//!   (3.5), Table 3.2.
//! - [`master`]: the Quanser 2-DOF master (4.13)–(4.16) with α1..α5 of section 4.5.1.2, and its
//!   linearisation (4.61)–(4.64).
//! - [`slave`]: the effective 2-DOF Motoman SIA5F slave (4.17), (4.65) and its linearisation
//!   (4.66) (diag[15.3, 9.5] read as damping, as (4.66) does).
//! - [`linear`]: the joint-space impedance `Z(s) = M s + B + K/s` both linearisations produce.
//!
//! Owns: equations of motion (inverse and forward dynamics for the simulator) and linear
//! impedances. Must not touch: kinematics (see [`crate::kinematics`]), control laws, hybrid
//! matrices (`teleop`), I/O.

pub mod linear;
pub mod master;
pub mod one_dof;
pub mod slave;

pub use linear::LinearImpedance;
pub use master::{MasterDynamics, THESIS_ALPHA, thesis_z_m_4_64};
pub use one_dof::OneDofJoint;
pub use slave::{SlaveDynamics, thesis_z_s_4_66};
