//! Practice the patient starts at home (issue 13, item 2): a home agent asks to start or stop
//! a TOOL session (`practice_request` on the agent link, from the agent's stdin). The server
//! decides within the plan's dose: a plan in force today, the week's sessions not yet done, an
//! approved prescription of the plan's task, the robot free. An accepted start is a TOOL
//! session of the plan's length from now, made automatic once it runs (so the scheduler
//! completes it at its end, and never races the patient's start); the patient may stop it
//! earlier. A refusal carries the reason the agent prints.
//!
//! Owns: those rules. Must not touch: the link's wire (`crate::agents`), HTTP.

use crate::db::Db;
use time::OffsetDateTime;

use super::events::EventBus;
use super::model::{Actor, Outcome, Session, SessionKind};
use super::{ClinicError, plans, sessions};
use crate::db;

/// Why a request is refused (told to the agent), or a fault of the server.
#[derive(Debug)]
pub enum Refusal {
    Refused(String),
    Failed(ClinicError),
}

impl From<ClinicError> for Refusal {
    fn from(e: ClinicError) -> Self {
        match e {
            ClinicError::Conflict(why) => Self::Refused(why),
            other => Self::Failed(other),
        }
    }
}

impl From<sqlx::Error> for Refusal {
    fn from(e: sqlx::Error) -> Self {
        Self::Failed(e.into())
    }
}

fn refuse<T>(why: impl Into<String>) -> Result<T, Refusal> {
    Err(Refusal::Refused(why.into()))
}

fn today(now_ms: i64) -> String {
    OffsetDateTime::from_unix_timestamp_nanos(i128::from(now_ms) * 1_000_000)
        .map(|t| t.date().to_string())
        .unwrap_or_default()
}

/// The patient at `agent` starts practice now: the started session.
pub async fn start(
    db: &Db,
    bus: &EventBus,
    agent: &db::agents::Agent,
    now_ms: i64,
) -> Result<Session, Refusal> {
    let (true, Some(patient_id)) = (agent.role == "home", agent.patient_id) else {
        return refuse("only a patient's home agent can start practice");
    };
    let Some(plan) = db::plans::get(db, patient_id).await? else {
        return refuse("no plan: the therapist has not prescribed home practice yet");
    };
    let day = today(now_ms);
    if day < plan.valid_from || day > plan.valid_until {
        return refuse(format!(
            "the plan is not in force today ({day}): it runs from {} to {}",
            plan.valid_from, plan.valid_until
        ));
    }
    let (from, to) = plans::week_of(now_ms);
    let (done, _) = db::plans::week_counts(db, patient_id, from, to).await?;
    if done >= plan.sessions_per_week {
        return refuse(format!(
            "this week's dose is done ({done} of {} sessions)",
            plan.sessions_per_week
        ));
    }
    if !db::link::running_sessions_of_agent(db, agent.id)
        .await?
        .is_empty()
    {
        return refuse("a session is already running on this robot");
    }
    if db::prescriptions::approved_for(db, patient_id, plan.task_id)
        .await?
        .is_none()
    {
        return refuse("no approved prescription for the plan's task");
    }
    let new = db::sessions::NewSession {
        therapist_id: agent.therapist_id,
        patient_id,
        task_id: plan.task_id,
        kind: SessionKind::Tool.as_str(),
        scheduled_start_ms: now_ms,
        scheduled_end_ms: now_ms + plan.minutes_per_session * 60_000,
        home_agent_id: Some(agent.id),
        master_agent_id: None,
        // Made automatic once it runs (below): the scheduler must not start it meanwhile,
        // only complete it at its end.
        auto_start: false,
    };
    let id = db::sessions::create(db, &new, now_ms).await?;
    let actor = Actor::Agent(agent.id);
    sessions::record(
        db,
        id,
        "created",
        actor,
        Some("practice started by the patient"),
    )
    .await?;
    let Some(s) = sessions::get(db, id).await? else {
        return Err(Refusal::Failed(ClinicError::NotFound("session")));
    };
    match sessions::start(db, bus, &s, actor).await {
        Ok(started) => {
            db::sessions::make_automatic(db, id).await?;
            Ok(started)
        }
        Err(ClinicError::Conflict(why)) => {
            // The attempt stays on record, called off with the reason.
            match sessions::cancel(db, bus, &s, &why, actor).await {
                Ok(_) | Err(ClinicError::Conflict(_)) => refuse(why),
                Err(e) => Err(Refusal::Failed(e)),
            }
        }
        Err(e) => Err(Refusal::Failed(e)),
    }
}

/// The patient at `agent` stops the running practice: the stopped session.
pub async fn stop(db: &Db, bus: &EventBus, agent: &db::agents::Agent) -> Result<Session, Refusal> {
    let running = db::link::running_sessions_of_agent(db, agent.id).await?;
    let Some(row) = running.into_iter().find(|s| s.kind == "TOOL") else {
        return refuse("no practice session is running on this robot");
    };
    let s = Session::try_from(row)?;
    Ok(sessions::stop(
        db,
        bus,
        &s,
        Outcome::Completed,
        None,
        Actor::Agent(agent.id),
    )
    .await?)
}
