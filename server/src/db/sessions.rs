//! Therapy sessions and their state machine (scheduled → running → completed | aborted;
//! scheduled → cancelled | missed), and their timeline (`session_events`).
//! The schema enforces the transitions (trigger) and one running TIL per therapist (partial
//! unique index); the conditional updates here make a lost race an ordinary "not changed".

use super::{BeginWrite, Db, Pool, on_pool};

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct Session {
    pub id: i64,
    pub therapist_id: i64,
    pub patient_id: i64,
    pub task_id: i64,
    pub kind: String,
    pub state: String,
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

#[derive(Debug, Clone)]
pub struct NewSession<'a> {
    pub therapist_id: i64,
    pub patient_id: i64,
    pub task_id: i64,
    pub kind: &'a str,
    pub scheduled_start_ms: i64,
    pub scheduled_end_ms: i64,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
    /// An automatic TOOL session (the scheduler starts and completes it).
    pub auto_start: bool,
}

pub async fn create(db: &Db, s: &NewSession<'_>, now_ms: i64) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let id: i64 = on_pool!(turn.pool(), |db| {
        sqlx::query_scalar(
        "INSERT INTO sessions (therapist_id, patient_id, task_id, kind, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, auto_start, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10) RETURNING id",
    )
    .bind(s.therapist_id)
    .bind(s.patient_id)
    .bind(s.task_id)
    .bind(s.kind)
    .bind(s.scheduled_start_ms)
    .bind(s.scheduled_end_ms)
    .bind(s.home_agent_id)
    .bind(s.master_agent_id)
    .bind(i64::from(s.auto_start))
    .bind(now_ms)
    .fetch_one(db)
    .await
    })?;
    Ok(id)
}

pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<Session>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Session,
        r#"SELECT id AS "id!", therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE id = ?"#,
        id
    )
    .fetch_optional(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Session>(
        "SELECT id AS id, therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE id = $1",
    )
    .bind(id)
    .fetch_optional(db)
    .await,
    }
}

/// The ids of the running TIL sessions (after a restart: the live identification resumes them).
pub async fn running_til_ids(db: &Db) -> sqlx::Result<Vec<i64>> {
    on_pool!(db.read(), |db| sqlx::query_scalar::<_, i64>(
        "SELECT id FROM sessions WHERE kind = 'TIL' AND state = 'running' ORDER BY id",
    )
    .fetch_all(db)
    .await)
}

pub async fn list_for_therapist(db: &Db, therapist_id: i64) -> sqlx::Result<Vec<Session>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Session,
        r#"SELECT id AS "id!", therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE therapist_id = ? ORDER BY scheduled_start_ms, id"#,
        therapist_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Session>(
        "SELECT id AS id, therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE therapist_id = $1 ORDER BY scheduled_start_ms, id",
    )
    .bind(therapist_id)
    .fetch_all(db)
    .await,
    }
}

/// What [`start`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Started {
    Started,
    /// The session was not (or no longer) scheduled.
    NotScheduled,
    /// A TIL session, and the therapist already runs one.
    TilRunning,
    /// `agent_id`, one of the session's agents, is in running session `session_id`.
    AgentBusy {
        agent_id: i64,
        session_id: i64,
    },
}

/// scheduled → running, fixing the prescription a TOOL session replays, unless one of its
/// agents is already in a running session (an agent runs one session at a time: starting
/// another would end the first on the robot while it stayed `running` here). The guard is in
/// the same `UPDATE`, so two racing starts cannot both pass it. A unique violation if the
/// therapist already runs a TIL and the agents are free.
///
/// `sqlx::query` (checked at run time by the tests) rather than `query!`, to add the guard
/// without regenerating the offline data.
pub async fn start(
    db: &Db,
    id: i64,
    prescription_id: Option<i64>,
    now_ms: i64,
) -> sqlx::Result<Started> {
    let turn = db.writing().await;
    // A blocking session that ends between the `UPDATE` and the look-up leaves no reason:
    // try again (twice; a third miss is reported as not scheduled, the safe answer).
    for _ in 0..3 {
        // In a write transaction: on PostgreSQL (READ COMMITTED) two starts of different
        // sessions sharing an agent would otherwise both pass the guard; the transaction's
        // advisory lock orders them, as SQLite's single writer does.
        let done = on_pool!(turn.pool(), |db| {
            let mut tx = db.begin_write().await?;
            let n = sqlx::query(
                "UPDATE sessions SET state = 'running', started_ms = $1, prescription_id = $2 \
                 WHERE id = $3 AND state = 'scheduled' AND NOT EXISTS (SELECT 1 FROM sessions o \
                   WHERE o.state = 'running' AND o.id <> sessions.id \
                   AND (o.home_agent_id IN (sessions.home_agent_id, sessions.master_agent_id) \
                     OR o.master_agent_id IN (sessions.home_agent_id, sessions.master_agent_id)))",
            )
            .bind(now_ms)
            .bind(prescription_id)
            .bind(id)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            tx.commit().await?;
            Ok::<u64, sqlx::Error>(n)
        })?;
        if done == 1 {
            return Ok(Started::Started);
        }
        // Why not, most fundamental reason first.
        let Some(s) = get(db, id).await? else {
            return Ok(Started::NotScheduled);
        };
        if s.state != "scheduled" {
            return Ok(Started::NotScheduled);
        }
        let til_running = on_pool!(turn.pool(), |db| {
            sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM sessions WHERE therapist_id = $1 AND kind = 'TIL' AND state = 'running'",
        )
        .bind(s.therapist_id)
        .fetch_one(db)
        .await
        })?;
        if s.kind == "TIL" && til_running > 0 {
            return Ok(Started::TilRunning);
        }
        for agent_id in [s.home_agent_id, s.master_agent_id].into_iter().flatten() {
            let busy = on_pool!(turn.pool(), |db| sqlx::query_scalar::<_, i64>(
                "SELECT id FROM sessions WHERE state = 'running' AND id <> $1 \
                 AND (home_agent_id = $2 OR master_agent_id = $2) ORDER BY id LIMIT 1",
            )
            .bind(id)
            .bind(agent_id)
            .fetch_optional(db)
            .await)?;
            if let Some(session_id) = busy {
                return Ok(Started::AgentBusy {
                    agent_id,
                    session_id,
                });
            }
        }
        // The blocking session ended in between: one more try.
    }
    Ok(Started::NotScheduled)
}

/// running → completed (no reason) or aborted (with reason). `Ok(false)` if not running.
pub async fn stop(db: &Db, id: i64, abort_reason: Option<&str>, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let done = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "UPDATE sessions SET state = CASE WHEN ?1 IS NULL THEN 'completed' ELSE 'aborted' END, abort_reason = ?1, ended_ms = ?2 WHERE id = ?3 AND state = 'running'",
        abort_reason,
        now_ms,
        id
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "UPDATE sessions SET state = CASE WHEN $1 IS NULL THEN 'completed' ELSE 'aborted' END, abort_reason = $1, ended_ms = $2 WHERE id = $3 AND state = 'running'",
    )
    .bind(abort_reason)
    .bind(now_ms)
    .bind(id)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(done == 1)
}

#[derive(Debug, Clone, sqlx::FromRow)]
pub struct ScheduleEntry {
    pub session_id: i64,
    pub patient_id: i64,
    pub patient_name: String,
    pub task_code: String,
    pub kind: String,
    pub state: String,
    pub scheduled_start_ms: i64,
    pub scheduled_end_ms: i64,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
}

/// The therapist's sessions whose scheduled interval overlaps `[from_ms, to_ms)`, plus any
/// running ones.
pub async fn schedule(
    db: &Db,
    therapist_id: i64,
    from_ms: i64,
    to_ms: i64,
) -> sqlx::Result<Vec<ScheduleEntry>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        ScheduleEntry,
        r#"SELECT s.id AS "session_id!", s.patient_id AS "patient_id!", p.name AS "patient_name!",
                  t.code AS "task_code!", s.kind AS "kind!", s.state AS "state!",
                  s.scheduled_start_ms AS "scheduled_start_ms!", s.scheduled_end_ms AS "scheduled_end_ms!",
                  s.home_agent_id, s.master_agent_id
           FROM sessions s
           JOIN patients p ON p.id = s.patient_id
           JOIN tasks t ON t.id = s.task_id
           WHERE s.therapist_id = ?1
             AND ((s.scheduled_start_ms < ?3 AND s.scheduled_end_ms > ?2) OR s.state = 'running')
           ORDER BY s.scheduled_start_ms, s.id"#,
        therapist_id,
        from_ms,
        to_ms
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, ScheduleEntry>(
        "SELECT s.id AS session_id, s.patient_id AS patient_id, p.name AS patient_name,
                  t.code AS task_code, s.kind AS kind, s.state AS state,
                  s.scheduled_start_ms AS scheduled_start_ms, s.scheduled_end_ms AS scheduled_end_ms,
                  s.home_agent_id, s.master_agent_id
           FROM sessions s
           JOIN patients p ON p.id = s.patient_id
           JOIN tasks t ON t.id = s.task_id
           WHERE s.therapist_id = $1
             AND ((s.scheduled_start_ms < $3 AND s.scheduled_end_ms > $2) OR s.state = 'running')
           ORDER BY s.scheduled_start_ms, s.id",
    )
    .bind(therapist_id)
    .bind(from_ms)
    .bind(to_ms)
    .fetch_all(db)
    .await,
    }
}

/// The columns of [`Session`], for the runtime-checked queries below.
const SESSION_COLUMNS: &str = "id, therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms";

/// Scheduled automatic (TOOL) sessions whose start has come (`scheduled_start_ms <= now_ms`), oldest
/// first: the scheduler starts them, or marks them missed once their end has passed.
pub async fn due_tool_sessions(db: &Db, now_ms: i64) -> sqlx::Result<Vec<Session>> {
    let sql = format!(
        "SELECT {SESSION_COLUMNS} FROM sessions WHERE state = 'scheduled' AND auto_start = 1 AND scheduled_start_ms <= $1 ORDER BY scheduled_start_ms, id"
    );
    on_pool!(db.read(), |db| sqlx::query_as::<_, Session>(&sql)
        .bind(now_ms)
        .fetch_all(db)
        .await)
}

/// Running automatic sessions whose scheduled end has passed: the scheduler completes them.
pub async fn overdue_tool_sessions(db: &Db, now_ms: i64) -> sqlx::Result<Vec<Session>> {
    let sql = format!(
        "SELECT {SESSION_COLUMNS} FROM sessions WHERE state = 'running' AND auto_start = 1 AND scheduled_end_ms <= $1 ORDER BY scheduled_end_ms, id"
    );
    on_pool!(db.read(), |db| sqlx::query_as::<_, Session>(&sql)
        .bind(now_ms)
        .fetch_all(db)
        .await)
}

/// scheduled → cancelled with `reason`. `Ok(false)` if not scheduled.
pub async fn cancel(db: &Db, id: i64, reason: &str, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let done = on_pool!(turn.pool(), |db| {
        sqlx::query(
        "UPDATE sessions SET state = 'cancelled', cancel_reason = $1, ended_ms = $2 WHERE id = $3 AND state = 'scheduled'",
    )
    .bind(reason)
    .bind(now_ms)
    .bind(id)
    .execute(db)
    .await.map(|r| r.rows_affected())
    })?;
    Ok(done == 1)
}

/// scheduled → missed (its end passed unstarted). `Ok(false)` if not scheduled.
pub async fn mark_missed(db: &Db, id: i64, now_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let done = on_pool!(turn.pool(), |db| {
        sqlx::query(
        "UPDATE sessions SET state = 'missed', ended_ms = $1 WHERE id = $2 AND state = 'scheduled'",
    )
    .bind(now_ms)
    .bind(id)
    .execute(db)
    .await.map(|r| r.rows_affected())
    })?;
    Ok(done == 1)
}

/// A scheduled session's new interval. `Ok(false)` if not scheduled.
pub async fn reschedule(db: &Db, id: i64, start_ms: i64, end_ms: i64) -> sqlx::Result<bool> {
    let turn = db.writing().await;
    let done = on_pool!(turn.pool(), |db| {
        sqlx::query(
        "UPDATE sessions SET scheduled_start_ms = $1, scheduled_end_ms = $2 WHERE id = $3 AND state = 'scheduled'",
    )
    .bind(start_ms)
    .bind(end_ms)
    .bind(id)
    .execute(db)
    .await.map(|r| r.rows_affected())
    })?;
    Ok(done == 1)
}

/// A cancelled session's reason.
pub async fn cancel_reason(db: &Db, id: i64) -> sqlx::Result<Option<String>> {
    let reason: Option<Option<String>> = on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT cancel_reason FROM sessions WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(db)
    .await)?;
    Ok(reason.flatten())
}

/// One step of a session's timeline (`session_events`).
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct SessionEvent {
    pub id: i64,
    pub session_id: i64,
    pub at_ms: i64,
    pub event: String,
    pub actor: String,
    pub actor_id: Option<i64>,
    pub detail: Option<String>,
}

/// Append a step to session `session_id`'s timeline.
pub async fn add_event(
    db: &Db,
    session_id: i64,
    at_ms: i64,
    event: &str,
    actor: &str,
    actor_id: Option<i64>,
    detail: Option<&str>,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| {
        sqlx::query(
        "INSERT INTO session_events (session_id, at_ms, event, actor, actor_id, detail) VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(session_id)
    .bind(at_ms)
    .bind(event)
    .bind(actor)
    .bind(actor_id)
    .bind(detail)
    .execute(db)
    .await.map(|r| r.rows_affected())
    })?;
    Ok(())
}

/// Session `session_id`'s timeline, oldest first.
pub async fn events(db: &Db, session_id: i64) -> sqlx::Result<Vec<SessionEvent>> {
    on_pool!(db.read(), |db| {
        sqlx::query_as::<_, SessionEvent>(
        "SELECT id, session_id, at_ms, event, actor, actor_id, detail FROM session_events WHERE session_id = $1 ORDER BY at_ms, id",
    )
    .bind(session_id)
    .fetch_all(db)
    .await
    })
}

/// Whether session `id` is automatic.
pub async fn auto_start(db: &Db, id: i64) -> sqlx::Result<bool> {
    let flag: Option<i64> = on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT auto_start FROM sessions WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(db)
    .await)?;
    Ok(flag == Some(1))
}

/// Make running TOOL session `id` automatic: the scheduler completes it at its end.
pub async fn make_automatic(db: &Db, id: i64) -> sqlx::Result<()> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| sqlx::query(
        "UPDATE sessions SET auto_start = 1 WHERE id = $1 AND kind = 'TOOL' AND state = 'running'",
    )
    .bind(id)
    .execute(db)
    .await
    .map(|r| r.rows_affected()))?;
    Ok(())
}
