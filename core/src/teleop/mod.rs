//! Teleoperator two-port models and the desired impedance Z_d the slave displayed to the patient
//! during the TIL phase.
//!
//! Owns: the 1-DOF hybrid matrix (3.6) and Z_d (3.23) as exact rational functions of `s`
//! ([`one_dof`]); the 2-DOF H-matrices (4.30)–(4.33) and Z_d (4.46) evaluated as complex 2×2
//! matrices at given frequencies ([`two_dof`]).
//! Must not: optimise or reduce Z_d (that is [`crate::reduce`]), compute Jacobians (the caller
//! passes them, e.g. from [`crate::kinematics`]), or do any I/O.
//!
//! Sign convention (read before changing anything): (3.23) and (4.46) are implemented **as
//! published**, `Z_d = (Z_th − h11) / (h12·h21 + h22·(Z_th − h11))`, because that form is the
//! one that reproduces the printed (3.25). Deriving Z_d afresh from (3.4) with the arm law
//! `F_th = −Z_th·Ẏ_m` of (4.21) gives `(Z_th + h11) / (h12·h21 − h22·(Z_th + h11))` instead
//! (the master's inertia adds to the therapist's rather than subtracting); the published form is
//! what this module computes.

pub mod one_dof;
pub mod two_dof;

pub use one_dof::{Msd, OneDofTeleoperator, desired_impedance_1dof, frequency_response_hz};
pub use two_dof::{Hybrid2, TwoDofTeleoperator, therapist_4_60};
