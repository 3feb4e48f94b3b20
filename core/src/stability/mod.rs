//! Stability analysis of teleoperators with passive, active and strictly passive terminations
//! (thesis chapter 5).
//!
//! Owns: n-port impedance networks and their builders ([`network`]), termination classes and
//! their series-shunt decomposition ([`termination`]), the augmentation of a network by its
//! terminations, Llewellyn's two-port and the three-port absolute-stability criteria on a
//! refined frequency sweep ([`criteria`], [`poles`]), the closed forms (5.16) and (5.20)
//! ([`closed_form`]), the classification of a termination from its transfer function or from
//! recorded force and velocity ([`classify`]), and closed-loop poles of a network with specific
//! terminations ([`closed_loop`]). [`analyze`] runs the whole check the `lar stability` CLI
//! reports.
//!
//! Must not touch: I/O, the teleoperation controllers (`teleop`), identification (`identify`).
//! It consumes only [`crate::poly`] rational functions and plain numbers.

pub mod analyze;
pub mod classify;
pub mod closed_form;
pub mod closed_loop;
pub mod criteria;
pub mod network;
pub mod poles;
pub mod termination;

pub use analyze::{Analysis, NetworkSpec, analyze};
pub use classify::{
    EnergyIndices, NyquistIndices, Side, classify_transfer_function, energy_indices,
    nyquist_indices,
};
pub use closed_form::{ClosedFormVerdict, bilateral_peb_5_16, trilateral_peb_5_20};
pub use closed_loop::{ClosedLoop, closed_loop_poles};
pub use criteria::{
    Branch, Criterion, FrequencyGrid, Symmetrization, Verdict, evaluate, symmetrization,
};
pub use network::{BilateralPebGains, MassDamper, Network, TrilateralPebGains};
pub use termination::{SeriesShunt, Termination};

#[cfg(test)]
mod tests;
