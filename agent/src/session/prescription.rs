//! Prescriptions the agent accepts and validates again before any use: `--impedance M,B,K`
//! (1-DOF, or `Mx,Bx,Kx,My,By,Ky` for a diagonal 2-DOF) or a JSON file — the output of
//! `lar desired-impedance` (`{"desired": {"m","b","k"}}` or `{"desired": {"x": {…}, "y": {…}}}`)
//! or a bare `{"m","b","k"}`.
//!
//! The type and its rule set are core's ([`lar_core::control::Prescription`],
//! [`lar_core::safety::validate`] with [`lar_core::safety::ImpedanceBounds::THESIS`]): the
//! server runs the same check before it stores or approves one. Validation runs off the 1 kHz
//! loop (it may allocate its error message).

pub use lar_core::control::Prescription;
