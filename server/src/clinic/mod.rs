//! The clinic: the domain model of sessions and safety events ([`model`], [`safety`]: state
//! machines as enums, not strings), the operations that change a session ([`sessions`]:
//! start, stop) and the domain events they emit ([`events`]), to which the agent dispatcher
//! (`crate::agents`), the live view (`crate::live`) and the identification job
//! (`crate::jobs`) subscribe. `crate::http` and `crate::jobs` are adapters over this layer.
//!
//! Owns: what a session may become and what happened to it. Must not own: SQL (`crate::db`),
//! HTTP types (`crate::http`), the agent protocol or the live fan-out — and must not import
//! them: the subscribers import the clinic, never the other way round (`tests/layering.rs`).

pub mod estimates;
pub mod events;
pub mod model;
pub mod plans;
pub mod practice;
pub mod prescriptions;
pub mod progress;
pub mod safety;
pub mod sessions;

pub use events::{ClinicEvent, EventBus, Subscriber};
pub use model::{Actor, Outcome, Session, SessionKind, SessionState};

/// Whether an agent is connected now: what the scheduler asks before it starts a session
/// (implemented by the agent hub, `crate::agents::AgentHub`).
pub trait Presence: Send + Sync + std::fmt::Debug {
    fn is_online(&self, agent_id: i64) -> bool;
}

/// What a clinic operation can refuse, or fail with.
#[derive(Debug, thiserror::Error)]
pub enum ClinicError {
    /// Does not exist, or belongs to another therapist (not distinguished).
    #[error("{0} not found")]
    NotFound(&'static str),
    /// Not in a state that allows this (the state machine, one running TIL, a busy agent).
    #[error("{0}")]
    Conflict(String),
    /// A value out of range or inconsistent: the field and why.
    #[error("invalid `{field}`: {reason}")]
    Invalid { field: String, reason: String },
    /// A stored row the model cannot read (e.g. an unknown state string).
    #[error("corrupt {what}: {detail}")]
    Corrupt { what: &'static str, detail: String },
    #[error(transparent)]
    Db(#[from] sqlx::Error),
}
