//! Patients' plans (`plans`, migration 0008) and the sessions made from them. Replacing a plan
//! is one transaction: the plan row, the cancellation of its future scheduled sessions and the
//! new sessions with their timeline entries — all or nothing.

use super::Db;
use sqlx::{Row, SqlitePool};

#[derive(Debug, Clone)]
pub struct StoredPlan {
    pub patient_id: i64,
    pub task_id: i64,
    pub sessions_per_week: i64,
    pub minutes_per_session: i64,
    /// JSON `[{"weekday","time"}]`.
    pub slots: String,
    pub valid_from: String,
    pub valid_until: String,
    pub updated_by: i64,
    pub updated_ms: i64,
}

pub async fn get(db: &SqlitePool, patient_id: i64) -> sqlx::Result<Option<StoredPlan>> {
    let row = sqlx::query(
        "SELECT patient_id, task_id, sessions_per_week, minutes_per_session, slots, valid_from, valid_until, updated_by, updated_ms FROM plans WHERE patient_id = ?",
    )
    .bind(patient_id)
    .fetch_optional(db)
    .await?;
    row.map(|r| {
        Ok(StoredPlan {
            patient_id: r.try_get("patient_id")?,
            task_id: r.try_get("task_id")?,
            sessions_per_week: r.try_get("sessions_per_week")?,
            minutes_per_session: r.try_get("minutes_per_session")?,
            slots: r.try_get("slots")?,
            valid_from: r.try_get("valid_from")?,
            valid_until: r.try_get("valid_until")?,
            updated_by: r.try_get("updated_by")?,
            updated_ms: r.try_get("updated_ms")?,
        })
    })
    .transpose()
}

/// What [`replace`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Replaced {
    pub cancelled: Vec<i64>,
    pub created: Vec<i64>,
}

/// Store `plan` for its patient, cancel the patient's scheduled plan sessions that have not
/// started (`now_ms`), and create one automatic TOOL session per `(start_ms, end_ms)` on
/// `home_agent_id` — with `created`/`cancelled` timeline entries by `therapist_id` — in one
/// transaction.
pub async fn replace(
    db: &Db,
    plan: &StoredPlan,
    therapist_id: i64,
    home_agent_id: i64,
    occurrences: &[(i64, i64)],
    now_ms: i64,
) -> sqlx::Result<Replaced> {
    let turn = db.writing().await;
    let db = turn.pool();
    let mut tx = db.begin().await?;
    sqlx::query(
        "INSERT INTO plans (patient_id, task_id, sessions_per_week, minutes_per_session, slots, valid_from, valid_until, updated_by, updated_ms) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) \
         ON CONFLICT (patient_id) DO UPDATE SET task_id = excluded.task_id, sessions_per_week = excluded.sessions_per_week, minutes_per_session = excluded.minutes_per_session, slots = excluded.slots, valid_from = excluded.valid_from, valid_until = excluded.valid_until, updated_by = excluded.updated_by, updated_ms = excluded.updated_ms",
    )
    .bind(plan.patient_id)
    .bind(plan.task_id)
    .bind(plan.sessions_per_week)
    .bind(plan.minutes_per_session)
    .bind(&plan.slots)
    .bind(&plan.valid_from)
    .bind(&plan.valid_until)
    .bind(plan.updated_by)
    .bind(plan.updated_ms)
    .execute(&mut *tx)
    .await?;
    let mut out = Replaced::default();
    let old: Vec<i64> = sqlx::query_scalar(
        "SELECT id FROM sessions WHERE patient_id = ? AND from_plan = 1 AND state = 'scheduled' AND scheduled_start_ms > ? ORDER BY id",
    )
    .bind(plan.patient_id)
    .bind(now_ms)
    .fetch_all(&mut *tx)
    .await?;
    let event = "INSERT INTO session_events (session_id, at_ms, event, actor, actor_id, detail) VALUES (?, ?, ?, 'therapist', ?, ?)";
    for id in old {
        sqlx::query(
            "UPDATE sessions SET state = 'cancelled', cancel_reason = 'replaced by a new plan', ended_ms = ? WHERE id = ? AND state = 'scheduled'",
        )
        .bind(now_ms)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        sqlx::query(event)
            .bind(id)
            .bind(now_ms)
            .bind("cancelled")
            .bind(therapist_id)
            .bind("replaced by a new plan")
            .execute(&mut *tx)
            .await?;
        out.cancelled.push(id);
    }
    for &(start_ms, end_ms) in occurrences {
        let id = sqlx::query(
            "INSERT INTO sessions (therapist_id, patient_id, task_id, kind, scheduled_start_ms, scheduled_end_ms, home_agent_id, auto_start, from_plan, created_ms) VALUES (?, ?, ?, 'TOOL', ?, ?, ?, 1, 1, ?)",
        )
        .bind(therapist_id)
        .bind(plan.patient_id)
        .bind(plan.task_id)
        .bind(start_ms)
        .bind(end_ms)
        .bind(home_agent_id)
        .bind(now_ms)
        .execute(&mut *tx)
        .await?
        .last_insert_rowid();
        sqlx::query(event)
            .bind(id)
            .bind(now_ms)
            .bind("created")
            .bind(therapist_id)
            .bind("from the patient's plan")
            .execute(&mut *tx)
            .await?;
        out.created.push(id);
    }
    tx.commit().await?;
    Ok(out)
}

/// The patient's TOOL sessions that ran (completed or aborted after starting) with a start in
/// `[from_ms, to_ms)`, and those scheduled from the plan in it.
pub async fn week_counts(
    db: &SqlitePool,
    patient_id: i64,
    from_ms: i64,
    to_ms: i64,
) -> sqlx::Result<(i64, i64)> {
    let done: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE patient_id = ?1 AND kind = 'TOOL' AND state IN ('completed', 'running') AND started_ms >= ?2 AND started_ms < ?3",
    )
    .bind(patient_id)
    .bind(from_ms)
    .bind(to_ms)
    .fetch_one(db)
    .await?;
    let planned: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE patient_id = ?1 AND from_plan = 1 AND scheduled_start_ms >= ?2 AND scheduled_start_ms < ?3 AND state <> 'cancelled'",
    )
    .bind(patient_id)
    .bind(from_ms)
    .bind(to_ms)
    .fetch_one(db)
    .await?;
    Ok((done, planned))
}

/// The earliest start of the patient's plan sessions (not cancelled).
pub async fn first_session_start(db: &SqlitePool, patient_id: i64) -> sqlx::Result<Option<i64>> {
    sqlx::query_scalar(
        "SELECT MIN(scheduled_start_ms) FROM sessions WHERE patient_id = ? AND from_plan = 1 AND state <> 'cancelled'",
    )
    .bind(patient_id)
    .fetch_one(db)
    .await
}
