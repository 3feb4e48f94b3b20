//! Simulated people and sessions, deterministic under a seed: a therapist arm of known impedance with an optional delayed voluntary correction, a patient pushing through the teleoperator, sensor noise and quantisation. Shared by identification tests and the agent.
pub mod robots;
