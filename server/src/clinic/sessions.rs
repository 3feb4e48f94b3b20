//! Starting and stopping a session: the state machine's transitions checked against the
//! stored session, committed through `crate::db::sessions` (whose conditional updates make a
//! lost race an ordinary "not changed", and whose schema trigger refuses illegal transitions),
//! then told to the subscribers ([`ClinicEvent`]). Who may do it is the caller's business
//! (`crate::http::sessions` checks ownership and audits the access).

use crate::db::Db;

use super::ClinicError;
use super::events::{ClinicEvent, EventBus};
use super::model::{Actor, Outcome, Session, SessionKind};
use crate::db;

/// Session `id`, in the model's types.
pub async fn get(db: &Db, id: i64) -> Result<Option<Session>, ClinicError> {
    db::sessions::get(db, id)
        .await?
        .map(Session::try_from)
        .transpose()
}

/// The therapist's sessions.
pub async fn list_for_therapist(db: &Db, therapist_id: i64) -> Result<Vec<Session>, ClinicError> {
    db::sessions::list_for_therapist(db, therapist_id)
        .await?
        .into_iter()
        .map(Session::try_from)
        .collect()
}

/// scheduled → running, for a session with its robots (a home agent; a TIL also a master).
/// A TOOL session fixes the patient's approved prescription for its task
/// (a conflict if there is none); a TIL session is refused while its therapist runs another,
/// and either while one of its agents is in another running session.
pub async fn start(
    db: &Db,
    bus: &EventBus,
    s: &Session,
    actor: Actor,
) -> Result<Session, ClinicError> {
    s.state.start()?;
    // A running session drives robots: it needs them.
    if s.home_agent_id.is_none() {
        return Err(ClinicError::Conflict(
            "the session has no home agent: it cannot start (create it with the patient's home_agent_id)"
                .to_owned(),
        ));
    }
    if s.kind == SessionKind::Til && s.master_agent_id.is_none() {
        return Err(ClinicError::Conflict(
            "a TIL session needs a master agent (the therapist's robot): it cannot start without one"
                .to_owned(),
        ));
    }
    let prescription_id = match s.kind {
        SessionKind::Tool => Some(
            db::prescriptions::approved_for(db, s.patient_id, s.task_id)
                .await?
                .ok_or_else(|| {
                    ClinicError::Conflict(
                        "no approved prescription for this patient and task".to_owned(),
                    )
                })?,
        ),
        SessionKind::Til => None,
    };
    if let (Some(prescription_id), Some(home)) = (prescription_id, s.home_agent_id) {
        refuse_if_refused(db, prescription_id, home).await?;
    }
    let conflict = |m: &str| Err(ClinicError::Conflict(m.to_owned()));
    match db::sessions::start(db, s.id, prescription_id, db::now_ms()).await {
        Ok(db::sessions::Started::Started) => {}
        Ok(db::sessions::Started::NotScheduled) => {
            return conflict("session is no longer scheduled");
        }
        Ok(db::sessions::Started::AgentBusy {
            agent_id,
            session_id,
        }) => {
            return Err(ClinicError::Conflict(format!(
                "agent {agent_id} is in running session {session_id}; stop that session first"
            )));
        }
        Ok(db::sessions::Started::TilRunning) => {
            return conflict("you already have a running TIL session");
        }
        Err(e) if db::is_unique_violation(&e) => {
            return conflict("you already have a running TIL session");
        }
        Err(e) if db::is_trigger_abort(&e, "illegal session state transition") => {
            return conflict("illegal session state transition");
        }
        Err(e) => return Err(e.into()),
    }
    let started = get(db, s.id)
        .await?
        .ok_or(ClinicError::NotFound("session"))?;
    record(db, s.id, "started", actor, None).await?;
    bus.publish(ClinicEvent::SessionStarted {
        session: started.clone(),
    })
    .await;
    Ok(started)
}

/// A conflict when `agent_id`'s latest answer to `prescription_id` is a refusal: the home
/// agent would not replay it, so the session must not show as running.
async fn refuse_if_refused(
    db: &Db,
    prescription_id: i64,
    agent_id: i64,
) -> Result<(), ClinicError> {
    let latest = db::link::validations_of(db, prescription_id)
        .await?
        .into_iter()
        .rfind(|v| v.agent_id == agent_id);
    match latest {
        Some(v) if v.accepted == 0 => Err(ClinicError::Conflict(refusal_reason(
            prescription_id,
            v.field.as_deref(),
            v.reason.as_deref(),
        ))),
        _ => Ok(()),
    }
}

/// How a home agent's refusal of a prescription reads as a session's stop reason or conflict.
pub fn refusal_reason(prescription_id: i64, field: Option<&str>, reason: Option<&str>) -> String {
    format!(
        "the home agent refused prescription {prescription_id}: {}{}",
        field.map(|f| format!("{f}: ")).unwrap_or_default(),
        reason.unwrap_or("no reason given")
    )
}

/// The TOOL sessions running on `agent_id` with `prescription_id` are aborted with the agent's
/// refusal as their reason (the dispatcher then tells the agent to stop). Returns them.
pub async fn abort_refused(
    db: &Db,
    bus: &EventBus,
    agent_id: i64,
    prescription_id: i64,
    reason: &str,
) -> Result<Vec<Session>, ClinicError> {
    let mut aborted = Vec::new();
    for row in db::link::running_sessions_of_agent(db, agent_id).await? {
        let s = Session::try_from(row)?;
        if s.kind != SessionKind::Tool
            || s.home_agent_id != Some(agent_id)
            || s.prescription_id != Some(prescription_id)
        {
            continue;
        }
        match stop(
            db,
            bus,
            &s,
            Outcome::Aborted,
            Some(reason),
            Actor::Agent(agent_id),
        )
        .await
        {
            Ok(stopped) => aborted.push(stopped),
            // Stopped meanwhile by someone else: nothing left to do.
            Err(ClinicError::Conflict(_)) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(aborted)
}

/// An aborted session has a reason, a completed one none.
pub fn check_stop_reason(outcome: Outcome, reason: Option<&str>) -> Result<(), ClinicError> {
    let invalid = |why: &str| {
        Err(ClinicError::Invalid {
            field: "reason".to_owned(),
            reason: why.to_owned(),
        })
    };
    match (outcome, reason) {
        (Outcome::Completed, Some(_)) => invalid("only an aborted session has a reason"),
        (Outcome::Aborted, None) => invalid("required when aborting"),
        _ => Ok(()),
    }
}

/// running → completed, or running → aborted with `reason`.
pub async fn stop(
    db: &Db,
    bus: &EventBus,
    s: &Session,
    outcome: Outcome,
    reason: Option<&str>,
    actor: Actor,
) -> Result<Session, ClinicError> {
    check_stop_reason(outcome, reason)?;
    s.state.stop(outcome)?;
    match db::sessions::stop(db, s.id, reason, db::now_ms()).await {
        Ok(true) => {}
        Ok(false) => {
            return Err(ClinicError::Conflict(
                "session is no longer running".to_owned(),
            ));
        }
        Err(e) if db::is_trigger_abort(&e, "illegal session state transition") => {
            return Err(ClinicError::Conflict(
                "illegal session state transition".to_owned(),
            ));
        }
        Err(e) => return Err(e.into()),
    }
    let stopped = get(db, s.id)
        .await?
        .ok_or(ClinicError::NotFound("session"))?;
    let event = match outcome {
        Outcome::Completed => "completed",
        Outcome::Aborted => "aborted",
    };
    record(db, s.id, event, actor, reason).await?;
    bus.publish(ClinicEvent::SessionStopped {
        session: stopped.clone(),
        outcome,
    })
    .await;
    Ok(stopped)
}

/// Append a step to the session's timeline.
pub async fn record(
    db: &Db,
    session_id: i64,
    event: &str,
    actor: Actor,
    detail: Option<&str>,
) -> Result<(), ClinicError> {
    let (who, id) = actor.stored();
    let detail: Option<String> = detail.map(|d| d.chars().take(2000).collect());
    db::sessions::add_event(
        db,
        session_id,
        db::now_ms(),
        event,
        who,
        id,
        detail.as_deref(),
    )
    .await?;
    Ok(())
}

/// The stored session after a change, told to the dashboards.
async fn changed(db: &Db, bus: &EventBus, id: i64) -> Result<Session, ClinicError> {
    let s = get(db, id).await?.ok_or(ClinicError::NotFound("session"))?;
    bus.publish(ClinicEvent::SessionChanged { session: s.clone() })
        .await;
    Ok(s)
}

/// scheduled → cancelled with `reason` (no robot is involved).
pub async fn cancel(
    db: &Db,
    bus: &EventBus,
    s: &Session,
    reason: &str,
    actor: Actor,
) -> Result<Session, ClinicError> {
    s.state.cancel()?;
    if !db::sessions::cancel(db, s.id, reason, db::now_ms()).await? {
        return Err(ClinicError::Conflict(
            "session is no longer scheduled".to_owned(),
        ));
    }
    record(db, s.id, "cancelled", actor, Some(reason)).await?;
    changed(db, bus, s.id).await
}

/// scheduled → missed: its end passed and it never started (`why`: what kept it).
pub async fn miss(db: &Db, bus: &EventBus, s: &Session, why: &str) -> Result<Session, ClinicError> {
    s.state.miss()?;
    if !db::sessions::mark_missed(db, s.id, db::now_ms()).await? {
        return Err(ClinicError::Conflict(
            "session is no longer scheduled".to_owned(),
        ));
    }
    record(db, s.id, "missed", Actor::Scheduler, Some(why)).await?;
    changed(db, bus, s.id).await
}

/// Longest schedulable session.
pub const MAX_SESSION_MS: i64 = 12 * 3600 * 1000;

/// A session's scheduled interval: `end_ms` after `start_ms`, at most [`MAX_SESSION_MS`] later.
/// Errors name `scheduled_end`.
pub fn check_interval(start_ms: i64, end_ms: i64) -> Result<(), ClinicError> {
    let invalid = |why: &str| {
        Err(ClinicError::Invalid {
            field: "scheduled_end".to_owned(),
            reason: why.to_owned(),
        })
    };
    if end_ms <= start_ms {
        return invalid("must be after scheduled_start");
    }
    if end_ms - start_ms > MAX_SESSION_MS {
        return invalid("a session lasts at most 12 h");
    }
    Ok(())
}

/// A scheduled session's new interval ([`check_interval`]).
pub async fn reschedule(
    db: &Db,
    bus: &EventBus,
    s: &Session,
    start_ms: i64,
    end_ms: i64,
    actor: Actor,
) -> Result<Session, ClinicError> {
    check_interval(start_ms, end_ms)?;
    s.state.cancel()?;
    if !db::sessions::reschedule(db, s.id, start_ms, end_ms).await? {
        return Err(ClinicError::Conflict(
            "session is no longer scheduled".to_owned(),
        ));
    }
    let detail = format!(
        "from {}–{} to {start_ms}–{end_ms} (ms since the epoch)",
        s.scheduled_start_ms, s.scheduled_end_ms
    );
    record(db, s.id, "rescheduled", actor, Some(&detail)).await?;
    changed(db, bus, s.id).await
}
