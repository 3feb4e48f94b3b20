//! The scheduler: automatic TOOL sessions (`auto_start`) run without the therapist. Every
//! [`crate::config::Settings::scheduler_interval`] it
//! - starts each scheduled automatic session whose start has come, when its home agent is
//!   online (the start itself is the clinic's: approved prescription, agent not busy, …; a
//!   refusal is retried on the next tick);
//! - marks one missed when its end passes before it could start, with the last reason it
//!   could not (home agent offline, no approved prescription, …);
//! - completes each running automatic session whose end has passed.
//!
//! Each step goes through [`crate::clinic::sessions`] with [`Actor::Scheduler`]: it is in the
//! session's timeline, on the board (the clinic's events) and in the audit log
//! (`session.auto_start`, `session.auto_stop`, `session.missed`, on the session's patient).
//! A failing tick is logged and the next one tries again; nothing here holds a lock across
//! `.await`. Manual sessions (the default) are never touched.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use crate::db::Db;

use crate::clinic::{self, Actor, ClinicError, EventBus, Outcome, Presence, Session};
use crate::db;

/// What the scheduler works with.
#[derive(Debug, Clone)]
pub struct Scheduler {
    pub db: Db,
    pub events: Arc<EventBus>,
    pub presence: Arc<dyn Presence>,
}

/// What one tick did (for tests and the log).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TickReport {
    pub started: Vec<i64>,
    pub completed: Vec<i64>,
    pub missed: Vec<i64>,
}

impl Scheduler {
    /// Tick every `every` until the task is aborted, on one replica: only the holder of the
    /// scheduler's lease ([`db::SCHEDULER_LEASE`]) ticks; the others try to take it on every
    /// tick, so one takes over within a tick of the holder's death.
    pub async fn run(self, every: Duration) {
        let mut tick = tokio::time::interval(every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // Why each pending session could not start yet (for its `missed` detail).
        let mut waiting: HashMap<i64, String> = HashMap::new();
        let mut lease: Option<db::Lease> = None;
        loop {
            tick.tick().await;
            if let Some(l) = lease.as_mut()
                && !l.is_held().await
            {
                tracing::warn!("scheduler lease lost");
                lease = None;
            }
            if lease.is_none() {
                match self.db.try_lease(db::SCHEDULER_LEASE).await {
                    Ok(Some(l)) => lease = Some(l),
                    Ok(None) => continue, // another replica schedules
                    Err(e) => {
                        tracing::warn!(error = %e, "cannot take the scheduler lease");
                        continue;
                    }
                }
            }
            if let Err(e) = self.tick(db::now_ms(), &mut waiting).await {
                tracing::warn!(error = %e, "scheduler tick failed; retrying on the next");
            }
        }
    }

    /// One pass at `now_ms`. `waiting` keeps, per session not yet started, why not.
    pub async fn tick(
        &self,
        now_ms: i64,
        waiting: &mut HashMap<i64, String>,
    ) -> Result<TickReport, ClinicError> {
        let mut report = TickReport::default();
        for row in db::sessions::overdue_tool_sessions(&self.db, now_ms).await? {
            let s = Session::try_from(row)?;
            match clinic::sessions::stop(
                &self.db,
                &self.events,
                &s,
                Outcome::Completed,
                None,
                Actor::Scheduler,
            )
            .await
            {
                Ok(_) => {
                    self.audit(&s, "session.auto_stop").await;
                    tracing::info!(
                        session_id = s.id,
                        "scheduler completed the session at its end"
                    );
                    report.completed.push(s.id);
                }
                // Stopped meanwhile (by the therapist, an abort): nothing to do.
                Err(ClinicError::Conflict(_)) => {}
                Err(e) => return Err(e),
            }
        }
        for row in db::sessions::due_tool_sessions(&self.db, now_ms).await? {
            let s = Session::try_from(row)?;
            if now_ms >= s.scheduled_end_ms {
                let why = waiting.remove(&s.id).unwrap_or_else(|| {
                    "its time passed before the scheduler could start it".to_owned()
                });
                match clinic::sessions::miss(&self.db, &self.events, &s, &why).await {
                    Ok(_) => {
                        self.audit(&s, "session.missed").await;
                        tracing::info!(session_id = s.id, reason = %why, "session missed");
                        report.missed.push(s.id);
                    }
                    Err(ClinicError::Conflict(_)) => {}
                    Err(e) => return Err(e),
                }
                continue;
            }
            let online = s.home_agent_id.is_some_and(|a| self.presence.is_online(a));
            if !online {
                waiting.insert(s.id, "the home agent was offline".to_owned());
                continue;
            }
            match clinic::sessions::start(&self.db, &self.events, &s, Actor::Scheduler).await {
                Ok(_) => {
                    waiting.remove(&s.id);
                    self.audit(&s, "session.auto_start").await;
                    tracing::info!(session_id = s.id, "scheduler started the session");
                    report.started.push(s.id);
                }
                Err(ClinicError::Conflict(why)) => {
                    tracing::debug!(session_id = s.id, reason = %why, "scheduled session cannot start yet");
                    waiting.insert(s.id, why);
                }
                Err(e) => return Err(e),
            }
        }
        Ok(report)
    }

    async fn audit(&self, s: &Session, action: &str) {
        if let Err(e) = db::audit::record(
            &self.db,
            s.therapist_id,
            Some(s.patient_id),
            action,
            db::audit::Outcome::Granted,
            "scheduler",
            db::now_ms(),
        )
        .await
        {
            tracing::warn!(session_id = s.id, error = %e, "audit of a scheduler step failed");
        }
    }
}
