//! A safety event as the therapist sees it (REST list and the live view's snapshot and frames):
//! one shape, read from storage ([`crate::db::safety`]).

use serde::Serialize;
use utoipa::ToSchema;

use crate::db;

/// Who acknowledged an event, when, and why.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = AckOut)]
pub struct Acknowledgement {
    pub therapist_id: i64,
    /// Milliseconds since the Unix epoch.
    pub acknowledged_ms: i64,
    pub note: Option<String>,
}

/// A safety event reported by an agent (a trip of its supervisor or an e-stop).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = SafetyEventOut)]
pub struct SafetyEvent {
    pub id: i64,
    pub agent_id: i64,
    pub session_id: Option<i64>,
    /// The session's patient, else the home agent's; none for a master agent outside a session.
    pub patient_id: Option<i64>,
    /// `lar_core::safety::TripReason` code, e.g. "force_limit", "e_stop_remote".
    pub reason: String,
    /// Agent loop time of the trip, s (-1 if the agent sent none).
    pub t_s: f64,
    pub detail: String,
    /// When the server received it, ms since the Unix epoch.
    pub received_ms: i64,
    /// Null until acknowledged.
    pub acknowledged: Option<Acknowledgement>,
}

impl From<db::safety::SafetyEvent> for SafetyEvent {
    fn from(e: db::safety::SafetyEvent) -> Self {
        let acknowledged = match (e.ack_therapist_id, e.acknowledged_ms) {
            (Some(therapist_id), Some(acknowledged_ms)) => Some(Acknowledgement {
                therapist_id,
                acknowledged_ms,
                note: e.note,
            }),
            _ => None,
        };
        Self {
            id: e.id,
            agent_id: e.agent_id,
            session_id: e.session_id,
            patient_id: e.patient_id,
            reason: e.reason,
            t_s: e.t_s,
            detail: e.detail,
            received_ms: e.received_ms,
            acknowledged,
        }
    }
}
