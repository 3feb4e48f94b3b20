//! Sessions as the clinic sees them: [`SessionKind`] (TIL, TOOL), the state machine
//! [`SessionState`] (scheduled → running → completed | aborted; scheduled → cancelled | missed)
//! with its transitions, [`Actor`] (who made a step: a therapist, the scheduler, an agent), and
//! [`Session`], a stored row read into these types (an unknown string is
//! [`ClinicError::Corrupt`], not a silent default).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::ClinicError;
use crate::db;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize, ToSchema)]
pub enum SessionKind {
    /// Therapist in the loop.
    #[serde(rename = "TIL")]
    Til,
    /// Therapist out of the loop (replay).
    #[serde(rename = "TOOL")]
    Tool,
}

impl SessionKind {
    /// The stored and wire spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Til => "TIL",
            Self::Tool => "TOOL",
        }
    }

    pub fn parse(text: &str) -> Result<Self, ClinicError> {
        match text {
            "TIL" => Ok(Self::Til),
            "TOOL" => Ok(Self::Tool),
            other => Err(ClinicError::Corrupt {
                what: "session kind",
                detail: format!("{other:?}"),
            }),
        }
    }
}

impl std::fmt::Display for SessionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::fmt::Display for SessionState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How a running session ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Completed,
    Aborted,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionState {
    Scheduled,
    Running,
    Completed,
    Aborted,
    /// Its end passed before it could start (its agent offline, no approved prescription).
    Missed,
    /// Called off before it started, with a reason.
    Cancelled,
}

impl SessionState {
    /// The stored and wire spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Scheduled => "scheduled",
            Self::Running => "running",
            Self::Completed => "completed",
            Self::Aborted => "aborted",
            Self::Missed => "missed",
            Self::Cancelled => "cancelled",
        }
    }

    pub fn parse(text: &str) -> Result<Self, ClinicError> {
        match text {
            "scheduled" => Ok(Self::Scheduled),
            "running" => Ok(Self::Running),
            "completed" => Ok(Self::Completed),
            "aborted" => Ok(Self::Aborted),
            "missed" => Ok(Self::Missed),
            "cancelled" => Ok(Self::Cancelled),
            other => Err(ClinicError::Corrupt {
                what: "session state",
                detail: format!("{other:?}"),
            }),
        }
    }

    /// scheduled → running; anything else is a conflict naming the state.
    pub fn start(self) -> Result<Self, ClinicError> {
        match self {
            Self::Scheduled => Ok(Self::Running),
            other => Err(ClinicError::Conflict(format!(
                "session is {}, not scheduled",
                other.as_str()
            ))),
        }
    }

    /// running → completed | aborted.
    pub fn stop(self, outcome: Outcome) -> Result<Self, ClinicError> {
        match (self, outcome) {
            (Self::Running, Outcome::Completed) => Ok(Self::Completed),
            (Self::Running, Outcome::Aborted) => Ok(Self::Aborted),
            (other, _) => Err(ClinicError::Conflict(format!(
                "session is {}, not running",
                other.as_str()
            ))),
        }
    }

    /// scheduled → cancelled (also the check before a reschedule: only a scheduled session
    /// changes its plan).
    pub fn cancel(self) -> Result<Self, ClinicError> {
        match self {
            Self::Scheduled => Ok(Self::Cancelled),
            other => Err(ClinicError::Conflict(format!(
                "session is {}, not scheduled",
                other.as_str()
            ))),
        }
    }

    /// scheduled → missed.
    pub fn miss(self) -> Result<Self, ClinicError> {
        self.cancel().map(|_| Self::Missed)
    }

    pub fn is_ended(self) -> bool {
        matches!(
            self,
            Self::Completed | Self::Aborted | Self::Missed | Self::Cancelled
        )
    }
}

/// Who made a step of a session's life (its timeline's `actor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actor {
    Therapist(i64),
    /// The server's scheduler (automatic start, stop, missed).
    Scheduler,
    Agent(i64),
}

impl Actor {
    /// The stored `(actor, actor_id)`.
    pub fn stored(self) -> (&'static str, Option<i64>) {
        match self {
            Self::Therapist(id) => ("therapist", Some(id)),
            Self::Scheduler => ("scheduler", None),
            Self::Agent(id) => ("agent", Some(id)),
        }
    }
}

/// A session read from storage into the model's types.
#[derive(Debug, Clone)]
pub struct Session {
    pub id: i64,
    pub therapist_id: i64,
    pub patient_id: i64,
    pub task_id: i64,
    pub kind: SessionKind,
    pub state: SessionState,
    pub scheduled_start_ms: i64,
    pub scheduled_end_ms: i64,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
    pub prescription_id: Option<i64>,
    pub started_ms: Option<i64>,
    pub ended_ms: Option<i64>,
    pub abort_reason: Option<String>,
    pub created_ms: i64,
}

impl Session {
    /// The session's agents: home, then master.
    pub fn agents(&self) -> impl Iterator<Item = i64> + use<> {
        self.home_agent_id.into_iter().chain(self.master_agent_id)
    }
}

impl TryFrom<db::sessions::Session> for Session {
    type Error = ClinicError;

    fn try_from(s: db::sessions::Session) -> Result<Self, ClinicError> {
        Ok(Self {
            id: s.id,
            therapist_id: s.therapist_id,
            patient_id: s.patient_id,
            task_id: s.task_id,
            kind: SessionKind::parse(&s.kind)?,
            state: SessionState::parse(&s.state)?,
            scheduled_start_ms: s.scheduled_start_ms,
            scheduled_end_ms: s.scheduled_end_ms,
            home_agent_id: s.home_agent_id,
            master_agent_id: s.master_agent_id,
            prescription_id: s.prescription_id,
            started_ms: s.started_ms,
            ended_ms: s.ended_ms,
            abort_reason: s.abort_reason,
            created_ms: s.created_ms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_machine_allows_only_its_edges() {
        use SessionState::*;
        assert_eq!(Scheduled.start().ok(), Some(Running));
        assert_eq!(Running.stop(Outcome::Completed).ok(), Some(Completed));
        assert_eq!(Running.stop(Outcome::Aborted).ok(), Some(Aborted));
        assert_eq!(Scheduled.cancel().ok(), Some(Cancelled));
        assert_eq!(Scheduled.miss().ok(), Some(Missed));
        for s in [Running, Completed, Aborted, Missed, Cancelled] {
            assert!(s.cancel().is_err() && s.miss().is_err(), "{s:?} cancelled");
        }
        for s in [Running, Completed, Aborted, Missed, Cancelled] {
            let Err(ClinicError::Conflict(m)) = s.start() else {
                panic!("{s:?} started")
            };
            assert!(m.contains("not scheduled"), "{m}");
        }
        for s in [Scheduled, Completed, Aborted, Missed, Cancelled] {
            assert!(s.stop(Outcome::Completed).is_err(), "{s:?} stopped");
        }
    }

    #[test]
    fn stored_spellings_round_trip_and_unknown_ones_are_corrupt() {
        for s in [
            SessionState::Scheduled,
            SessionState::Running,
            SessionState::Completed,
            SessionState::Aborted,
            SessionState::Missed,
            SessionState::Cancelled,
        ] {
            assert_eq!(SessionState::parse(s.as_str()).ok(), Some(s));
        }
        for k in [SessionKind::Til, SessionKind::Tool] {
            assert_eq!(SessionKind::parse(k.as_str()).ok(), Some(k));
        }
        assert!(matches!(
            SessionState::parse("paused"),
            Err(ClinicError::Corrupt { .. })
        ));
    }
}
