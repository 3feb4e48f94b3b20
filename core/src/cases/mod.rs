//! The analysis *cases* shared by the `lar` CLI and the server's `/api/v1/analysis/*` routes:
//! the input formats (the session CSV of `lar identify`, the JSON cases of
//! `lar desired-impedance` and `lar stability`), their parsing and validation, and the typed
//! results whose serialisation is the result JSON. One implementation, so the CLI and the server answer the same numbers for the same
//! input.
//!
//! Owns: [`identify`] (session CSV → per-axis identification report), [`desired_impedance`]
//! (case JSON → Z_d and its reduced MSD), [`stability`] (case JSON → absolute-stability report),
//! [`channels`] (the names of the recorded telemetry channels that map onto the session CSV).
//! Must not touch: the mathematics itself (it lives in [`crate::identify`], [`crate::teleop`],
//! [`crate::reduce`], [`crate::stability`]; this module only parses, validates and formats),
//! files, sockets or clocks (callers pass text and receive values).
//!
//! Errors: [`CaseError::Malformed`] when the text cannot be read as JSON/CSV at all (syntax,
//! ragged rows; a server answers 400), [`CaseError::Lar`] for well-formed input with a missing,
//! mistyped or out-of-range value (the field is named; a server answers 422).

pub mod channels;
pub mod desired_impedance;
pub mod identify;
pub mod stability;
#[cfg(feature = "openapi")]
pub mod stability_schema;

use crate::LarError;

/// Why a case was refused.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// Not readable as JSON / CSV (syntax error, truncated text, ragged CSV rows).
    #[error("malformed {format}: {message}")]
    Malformed {
        /// `"JSON"` or `"CSV"`.
        format: &'static str,
        message: String,
        /// Where, when known (e.g. `row 12`).
        field: Option<String>,
    },
    /// Well-formed, but a value is missing, of the wrong type, out of range or infeasible.
    #[error(transparent)]
    Lar(#[from] LarError),
}

impl CaseError {
    /// The offending field, if any.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Malformed { field, .. } => field.as_deref(),
            Self::Lar(e) => e.field(),
        }
    }
}

/// Parse JSON into `T`: syntax errors are [`CaseError::Malformed`]; data errors (missing field,
/// wrong type, unknown field) are [`LarError::Invalid`] naming the JSON path (e.g. `therapist.m`).
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, CaseError> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|err| {
        let mut field = err.path().to_string();
        let inner = err.into_inner();
        // serde names a missing field only in its message; make it part of the path.
        let message = inner.to_string();
        if let Some((name, _)) = message
            .strip_prefix("missing field `")
            .and_then(|rest| rest.split_once('`'))
        {
            field = if field == "." {
                name.to_owned()
            } else {
                format!("{field}.{name}")
            };
        }
        if inner.is_syntax() || inner.is_eof() {
            CaseError::Malformed {
                format: "JSON",
                message,
                field: None,
            }
        } else if field == "." || field.is_empty() {
            CaseError::Lar(LarError::invalid("case", message))
        } else {
            CaseError::Lar(LarError::invalid(field, message))
        }
    })?;
    de.end().map_err(|e| CaseError::Malformed {
        format: "JSON",
        message: e.to_string(),
        field: None,
    })?;
    Ok(value)
}

/// Parse any JSON value (syntax only): the edge of the cases that walk the JSON by hand.
pub(crate) fn parse_value(text: &str) -> Result<serde_json::Value, CaseError> {
    serde_json::from_str(text).map_err(|e| CaseError::Malformed {
        format: "JSON",
        message: e.to_string(),
        field: None,
    })
}
