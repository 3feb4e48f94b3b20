//! The agent's error: one enum for what can fail off the hot path — this run's configuration,
//! files and sockets, threads — with core's validation errors (a field and its limit) passed
//! through unchanged as [`AgentError::Invalid`]. The 1 kHz cycle itself never returns one: a
//! fault there is a trip (`lar_core::safety::TripReason`).

use lar_core::LarError;

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A value outside core's rules (prescription bounds, passivity, ζ, controller gains).
    #[error(transparent)]
    Invalid(#[from] LarError),
    /// A setting of this run that does not fit: a flag, a combination, a role or a mode.
    #[error("{field}: {reason}")]
    Config { field: String, reason: String },
    /// A file, socket or device that could not be used: the setting that names it, the
    /// path or address where there is one, and the OS error.
    #[error("{field}{}: {source}", if target.is_empty() { String::new() } else { format!(" ({target})") })]
    Io {
        field: String,
        target: String,
        #[source]
        source: std::io::Error,
    },
    /// A named thread (the loop, a writer, a link) that could not be started.
    #[error("cannot spawn the {name} thread: {source}")]
    Spawn {
        name: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A thread that panicked (its work is lost; the robot is in its safe state).
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
}

pub type Result<T, E = AgentError> = std::result::Result<T, E>;

impl AgentError {
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub fn io(field: impl Into<String>, source: std::io::Error) -> Self {
        Self::io_at(field, "", source)
    }

    /// An I/O error on `target` (a path, an address) named by the setting `field`.
    pub fn io_at(
        field: impl Into<String>,
        target: impl std::fmt::Display,
        source: std::io::Error,
    ) -> Self {
        Self::Io {
            field: field.into(),
            target: target.to_string(),
            source,
        }
    }

    pub fn spawn(name: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        move |source| Self::Spawn { name, source }
    }

    /// The setting this error names, where it names one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid(LarError::Invalid { field, .. } | LarError::Infeasible { field, .. })
            | Self::Config { field, .. }
            | Self::Io { field, .. } => Some(field),
            _ => None,
        }
    }
}
