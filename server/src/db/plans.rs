//! Patients' plans (`plans`, migration 0008) and the sessions made from them. Replacing a plan
//! is one transaction: the plan row, the cancellation of its future scheduled sessions and the
//! new sessions with their timeline entries — all or nothing.

use super::{BeginWrite, Db, on_pool};

#[derive(Debug, Clone, sqlx::FromRow)]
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

pub async fn get(db: &Db, patient_id: i64) -> sqlx::Result<Option<StoredPlan>> {
    on_pool!(db.read(), |db| {
        sqlx::query_as::<_, StoredPlan>(
        "SELECT patient_id, task_id, sessions_per_week, minutes_per_session, slots, valid_from, valid_until, updated_by, updated_ms FROM plans WHERE patient_id = $1",
    )
    .bind(patient_id)
    .fetch_optional(db)
    .await
    })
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
    on_pool!(turn.pool(), |db| {
        let mut tx = db.begin_write().await?;
        sqlx::query(
            "INSERT INTO plans (patient_id, task_id, sessions_per_week, minutes_per_session, slots, valid_from, valid_until, updated_by, updated_ms) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) \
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
            "SELECT id FROM sessions WHERE patient_id = $1 AND from_plan = 1 AND state = 'scheduled' AND scheduled_start_ms > $2 ORDER BY id",
        )
        .bind(plan.patient_id)
        .bind(now_ms)
        .fetch_all(&mut *tx)
        .await?;
        let event = "INSERT INTO session_events (session_id, at_ms, event, actor, actor_id, detail) VALUES ($1, $2, $3, 'therapist', $4, $5)";
        for id in old {
            sqlx::query(
                "UPDATE sessions SET state = 'cancelled', cancel_reason = 'replaced by a new plan', ended_ms = $1 WHERE id = $2 AND state = 'scheduled'",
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
            let id = sqlx::query_scalar::<_, i64>(
                "INSERT INTO sessions (therapist_id, patient_id, task_id, kind, scheduled_start_ms, scheduled_end_ms, home_agent_id, auto_start, from_plan, created_ms) VALUES ($1, $2, $3, 'TOOL', $4, $5, $6, 1, 1, $7) RETURNING id",
            )
            .bind(therapist_id)
            .bind(plan.patient_id)
            .bind(plan.task_id)
            .bind(start_ms)
            .bind(end_ms)
            .bind(home_agent_id)
            .bind(now_ms)
            .fetch_one(&mut *tx)
            .await?;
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
    })
}

/// The patient's TOOL sessions that ran (completed or aborted after starting) with a start in
/// `[from_ms, to_ms)`, and those scheduled from the plan in it.
pub async fn week_counts(
    db: &Db,
    patient_id: i64,
    from_ms: i64,
    to_ms: i64,
) -> sqlx::Result<(i64, i64)> {
    let done: i64 = on_pool!(db.read(), |db| {
        sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE patient_id = $1 AND kind = 'TOOL' AND state IN ('completed', 'running') AND started_ms >= $2 AND started_ms < $3",
    )
    .bind(patient_id)
    .bind(from_ms)
    .bind(to_ms)
    .fetch_one(db)
    .await
    })?;
    let planned: i64 = on_pool!(db.read(), |db| {
        sqlx::query_scalar(
        "SELECT COUNT(*) FROM sessions WHERE patient_id = $1 AND from_plan = 1 AND scheduled_start_ms >= $2 AND scheduled_start_ms < $3 AND state <> 'cancelled'",
    )
    .bind(patient_id)
    .bind(from_ms)
    .bind(to_ms)
    .fetch_one(db)
    .await
    })?;
    Ok((done, planned))
}

/// The earliest start of the patient's plan sessions (not cancelled).
pub async fn first_session_start(db: &Db, patient_id: i64) -> sqlx::Result<Option<i64>> {
    on_pool!(db.read(), |db| {
        sqlx::query_scalar(
        "SELECT MIN(scheduled_start_ms) FROM sessions WHERE patient_id = $1 AND from_plan = 1 AND state <> 'cancelled'",
    )
    .bind(patient_id)
    .fetch_one(db)
    .await
    })
}
