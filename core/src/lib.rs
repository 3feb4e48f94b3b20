//! `lar-core`: the learn-and-replay (LAR) telerehabilitation mathematics of R. Tao's thesis
//! (University of Alberta, 2014), shared by the Tandem server, the home agent and the `lar` CLI.
//!
//! Where to find things:
//! - [`model`]: the M/B/K triple every impedance is made of.
//! - [`kinematics`], [`dynamics`]: robot models (master Quanser 2-DOF, slave Motoman SIA5F).
//! - [`signal`]: Savitzky-Golay and Butterworth filters, derivatives.
//! - [`identify`]: the therapist's arm impedance from a recorded session.
//! - [`teleop`]: hybrid matrices and the desired impedance Z_d.
//! - [`reduce`]: Z_d → passive mass-spring-damper; passivity (Theorem 1).
//! - [`stability`]: Llewellyn and series-shunt absolute-stability criteria.
//! - [`sim`]: simulated therapists, patients and TIL sessions.
//! - [`poly`]: polynomials and rational transfer functions.
//! - [`control`]: DFR teleoperation and TDE impedance control laws.
//! - [`safety`]: limits, validation, watchdogs, e-stop (applied by the agent).
//! - [`protocol`]: wire formats between agents and the server.
//! - [`cases`]: the analysis cases (session CSV, desired-impedance and stability JSON) shared
//!   by the `lar` CLI and the server.
//!
//! This crate does no network or database I/O and has no async code. SI units throughout; the
//! unit is in the name (`_m`, `_n`, `_rad_s`, `_hz`) where it is not obvious.

pub mod cases;
pub mod control;
pub mod dynamics;
pub mod error;
pub mod identify;
pub mod kinematics;
pub mod model;
pub mod poly;
pub mod protocol;
pub mod reduce;
pub mod safety;
pub mod signal;
pub mod sim;
pub mod stability;
pub mod teleop;

pub use error::{LarError, Result};
pub use model::Msd;
