//! Queries of the agent link (`crate::agents`): safety events, the agent's validation of
//! dispatched prescriptions, presence, and what to (re)send an agent when it connects.

use super::{Db, Pool, on_pool};

use super::prescriptions::Prescription;
use super::sessions::Session;

/// Record that the agent was heard from now.
pub async fn touch_agent(db: &Db, agent_id: i64, now_ms: i64) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "UPDATE agents SET last_seen_ms = ? WHERE id = ?",
            now_ms,
            agent_id
        )
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query("UPDATE agents SET last_seen_ms = $1 WHERE id = $2")
            .bind(now_ms)
            .bind(agent_id)
            .execute(db)
            .await
            .map(|r| r.rows_affected()),
    }?;
    Ok(())
}

/// A stored safety event.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct SafetyEventRow {
    pub id: i64,
    pub agent_id: i64,
    pub session_id: Option<i64>,
    pub reason: String,
    pub t_s: f64,
    pub detail: String,
    pub received_ms: i64,
}

pub async fn insert_safety_event(
    db: &Db,
    agent_id: i64,
    session_id: Option<i64>,
    reason: &str,
    t_s: f64,
    detail: &str,
    now_ms: i64,
) -> sqlx::Result<i64> {
    let turn = db.writing().await;
    let id: i64 = on_pool!(turn.pool(), |db| {
        sqlx::query_scalar(
        "INSERT INTO safety_events (agent_id, session_id, reason, t_s, detail, received_ms) VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
    )
    .bind(agent_id)
    .bind(session_id)
    .bind(reason)
    .bind(t_s)
    .bind(detail)
    .bind(now_ms)
    .fetch_one(db)
    .await
    })?;
    Ok(id)
}

/// The safety events reported by `agent_id`, oldest first.
pub async fn safety_events_of_agent(db: &Db, agent_id: i64) -> sqlx::Result<Vec<SafetyEventRow>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        SafetyEventRow,
        r#"SELECT id AS "id!", agent_id, session_id, reason, t_s, detail, received_ms FROM safety_events WHERE agent_id = ? ORDER BY id"#,
        agent_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, SafetyEventRow>(
        "SELECT id AS id, agent_id, session_id, reason, t_s, detail, received_ms FROM safety_events WHERE agent_id = $1 ORDER BY id",
    )
    .bind(agent_id)
    .fetch_all(db)
    .await,
    }
}

/// A stored validation result.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct ValidationRow {
    pub prescription_id: i64,
    pub agent_id: i64,
    pub version: i64,
    pub accepted: i64,
    pub field: Option<String>,
    pub reason: Option<String>,
    pub received_ms: i64,
}

pub async fn insert_validation(db: &Db, v: &ValidationRow) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "INSERT INTO prescription_validations (prescription_id, agent_id, version, accepted, field, reason, received_ms) VALUES (?, ?, ?, ?, ?, ?, ?)",
        v.prescription_id,
        v.agent_id,
        v.version,
        v.accepted,
        v.field,
        v.reason,
        v.received_ms
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "INSERT INTO prescription_validations (prescription_id, agent_id, version, accepted, field, reason, received_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(v.prescription_id)
    .bind(v.agent_id)
    .bind(v.version)
    .bind(v.accepted)
    .bind(&v.field)
    .bind(&v.reason)
    .bind(v.received_ms)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(())
}

pub async fn validations_of(db: &Db, prescription_id: i64) -> sqlx::Result<Vec<ValidationRow>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        ValidationRow,
        "SELECT prescription_id, agent_id, version, accepted, field, reason, received_ms FROM prescription_validations WHERE prescription_id = ? ORDER BY id",
        prescription_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, ValidationRow>(
        "SELECT prescription_id, agent_id, version, accepted, field, reason, received_ms FROM prescription_validations WHERE prescription_id = $1 ORDER BY id",
    )
    .bind(prescription_id)
    .fetch_all(db)
    .await,
    }
}

/// Note that the prescription was sent to `agent_id`.
pub async fn mark_dispatched(
    db: &Db,
    prescription_id: i64,
    agent_id: i64,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "UPDATE prescriptions SET dispatched_to = ?, dispatched_ms = ? WHERE id = ?",
            agent_id,
            now_ms,
            prescription_id
        )
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
            "UPDATE prescriptions SET dispatched_to = $1, dispatched_ms = $2 WHERE id = $3",
        )
        .bind(agent_id)
        .bind(now_ms)
        .bind(prescription_id)
        .execute(db)
        .await
        .map(|r| r.rows_affected()),
    }?;
    Ok(())
}

/// Running sessions in which `agent_id` is the home or the master agent.
pub async fn running_sessions_of_agent(db: &Db, agent_id: i64) -> sqlx::Result<Vec<Session>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Session,
        r#"SELECT id AS "id!", therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE state = 'running' AND (home_agent_id = ?1 OR master_agent_id = ?1) ORDER BY id"#,
        agent_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Session>(
        "SELECT id AS id, therapist_id, patient_id, task_id, kind, state, scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms, ended_ms, abort_reason, created_ms FROM sessions WHERE state = 'running' AND (home_agent_id = $1 OR master_agent_id = $1) ORDER BY id",
    )
    .bind(agent_id)
    .fetch_all(db)
    .await,
    }
}

/// Home agents of a patient.
pub async fn home_agents_of_patient(db: &Db, patient_id: i64) -> sqlx::Result<Vec<i64>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_scalar!(
            r#"SELECT id AS "id!" FROM agents WHERE role = 'home' AND patient_id = ? ORDER BY id"#,
            patient_id
        )
        .fetch_all(db)
        .await,
        Pool::Postgres(db) => {
            sqlx::query_scalar(
                "SELECT id AS id FROM agents WHERE role = 'home' AND patient_id = $1 ORDER BY id",
            )
            .bind(patient_id)
            .fetch_all(db)
            .await
        }
    }
}

/// Approved prescriptions of the home agent's patient that this agent has not answered yet.
pub async fn undelivered_prescriptions(db: &Db, agent_id: i64) -> sqlx::Result<Vec<Prescription>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
        Prescription,
        r#"SELECT p.id AS "id!", p.patient_id, p.task_id, p.version, p.status, p.impedance, p.z_d, p.source_session_id, p.passive, p.zeta_min, p.created_by, p.created_ms, p.approved_by, p.approved_ms, p.dispatched_to, p.dispatched_ms, p.superseded_by
           FROM prescriptions p JOIN agents a ON a.patient_id = p.patient_id AND a.role = 'home'
           WHERE a.id = ?1 AND p.status = 'approved'
             AND NOT EXISTS (SELECT 1 FROM prescription_validations v WHERE v.prescription_id = p.id AND v.agent_id = ?1)
           ORDER BY p.id"#,
        agent_id
    )
    .fetch_all(db)
    .await,
        Pool::Postgres(db) => sqlx::query_as::<_, Prescription>(
        "SELECT p.id AS id, p.patient_id, p.task_id, p.version, p.status, p.impedance, p.z_d, p.source_session_id, p.passive, p.zeta_min, p.created_by, p.created_ms, p.approved_by, p.approved_ms, p.dispatched_to, p.dispatched_ms, p.superseded_by
           FROM prescriptions p JOIN agents a ON a.patient_id = p.patient_id AND a.role = 'home'
           WHERE a.id = $1 AND p.status = 'approved'
             AND NOT EXISTS (SELECT 1 FROM prescription_validations v WHERE v.prescription_id = p.id AND v.agent_id = $1)
           ORDER BY p.id",
    )
    .bind(agent_id)
    .fetch_all(db)
    .await,
    }
}

/// The ids of `therapist_id`'s running sessions.
pub async fn running_sessions_of_therapist(db: &Db, therapist_id: i64) -> sqlx::Result<Vec<i64>> {
    on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT id FROM sessions WHERE therapist_id = $1 AND state = 'running' ORDER BY id",
    )
    .bind(therapist_id)
    .fetch_all(db)
    .await)
}
