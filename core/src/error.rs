//! The one error type of `lar-core`'s public API.
//!
//! Every rejection of user input names the offending field (a JSON path such as
//! `therapist.m` or a CSV column such as `fy`) and the limit it broke, so the CLI, the server
//! and the agent can report it verbatim.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum LarError {
    /// A field is missing, non-finite, out of range or inconsistent with another.
    #[error("invalid `{field}`: {reason}")]
    Invalid { field: String, reason: String },
    /// The data are valid but do not allow the computation (e.g. fewer than two perturbations,
    /// bounds that exclude every passive solution).
    #[error("cannot compute `{field}`: {reason}")]
    Infeasible { field: String, reason: String },
    /// A numerical solver failed to converge.
    #[error("solver failed: {0}")]
    Solver(String),
}

impl LarError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub fn infeasible(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Infeasible {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The field this error is about, if any.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } | Self::Infeasible { field, .. } => Some(field),
            Self::Solver(_) => None,
        }
    }
}

/// Check that `value` is finite, naming `field` otherwise.
pub fn finite(field: &str, value: f64) -> Result<f64, LarError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(LarError::invalid(
            field,
            format!("must be finite, got {value}"),
        ))
    }
}

/// Check that `value` is finite and strictly positive.
pub fn positive(field: &str, value: f64) -> Result<f64, LarError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(LarError::invalid(
            field,
            format!("must be > 0, got {value}"),
        ))
    }
}

/// Check that `value` is finite and non-negative.
pub fn non_negative(field: &str, value: f64) -> Result<f64, LarError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(LarError::invalid(
            field,
            format!("must be >= 0, got {value}"),
        ))
    }
}

pub type Result<T, E = LarError> = std::result::Result<T, E>;
