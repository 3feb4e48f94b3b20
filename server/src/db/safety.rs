//! Safety events as the dashboard sees them: the stored events (written by the agent link,
//! `db::link::insert_safety_event`) with their patient and acknowledgement, and the
//! acknowledgements themselves (`safety_event_acks`, append-only, one per event).
//!
//! An event's patient is its session's patient, else its agent's (a home agent serves one
//! patient); an event of a master agent outside any session has none. An event belongs to the
//! therapist of its patient, or — when it has no patient — to the therapist of its agent.
//! Owns: these queries. Must not touch: how events are received (`crate::agents`).

use super::{Db, Pool};

/// One event with its patient and acknowledgement (if any).
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct SafetyEvent {
    pub id: i64,
    pub agent_id: i64,
    pub session_id: Option<i64>,
    pub patient_id: Option<i64>,
    /// The owning therapist (see the module docs).
    pub therapist_id: i64,
    pub reason: String,
    pub t_s: f64,
    pub detail: String,
    pub received_ms: i64,
    pub ack_therapist_id: Option<i64>,
    pub acknowledged_ms: Option<i64>,
    pub note: Option<String>,
}

/// What to list.
#[derive(Debug, Clone, Copy, Default)]
pub struct Filter {
    pub session_id: Option<i64>,
    pub patient_id: Option<i64>,
    pub unacknowledged_only: bool,
    pub limit: i64,
}

/// The events of `therapist_id` matching `f`, newest first.
pub async fn list(db: &Db, therapist_id: i64, f: Filter) -> sqlx::Result<Vec<SafetyEvent>> {
    let unacked = i64::from(f.unacknowledged_only);
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_as!(
                SafetyEvent,
                r#"SELECT e.id AS "id!", e.agent_id, e.session_id,
                  COALESCE(s.patient_id, a.patient_id) AS "patient_id?: i64",
                  COALESCE(p.therapist_id, a.therapist_id) AS "therapist_id!: i64",
                  e.reason, e.t_s, e.detail, e.received_ms,
                  k.therapist_id AS "ack_therapist_id?", k.acknowledged_ms AS "acknowledged_ms?",
                  k.note AS "note?"
           FROM safety_events e
           JOIN agents a ON a.id = e.agent_id
           LEFT JOIN sessions s ON s.id = e.session_id
           LEFT JOIN patients p ON p.id = COALESCE(s.patient_id, a.patient_id)
           LEFT JOIN safety_event_acks k ON k.event_id = e.id
           WHERE COALESCE(p.therapist_id, a.therapist_id) = ?1
             AND (?2 IS NULL OR e.session_id = ?2)
             AND (?3 IS NULL OR COALESCE(s.patient_id, a.patient_id) = ?3)
             AND (?4 = 0 OR k.event_id IS NULL)
           ORDER BY e.received_ms DESC, e.id DESC
           LIMIT ?5"#,
                therapist_id,
                f.session_id,
                f.patient_id,
                unacked,
                f.limit
            )
            .fetch_all(db)
            .await
        }
        Pool::Postgres(db) => {
            sqlx::query_as::<_, SafetyEvent>(
                "SELECT e.id AS id, e.agent_id, e.session_id,
                  COALESCE(s.patient_id, a.patient_id) AS patient_id,
                  COALESCE(p.therapist_id, a.therapist_id) AS therapist_id,
                  e.reason, e.t_s, e.detail, e.received_ms,
                  k.therapist_id AS ack_therapist_id, k.acknowledged_ms AS acknowledged_ms,
                  k.note AS note
           FROM safety_events e
           JOIN agents a ON a.id = e.agent_id
           LEFT JOIN sessions s ON s.id = e.session_id
           LEFT JOIN patients p ON p.id = COALESCE(s.patient_id, a.patient_id)
           LEFT JOIN safety_event_acks k ON k.event_id = e.id
           WHERE COALESCE(p.therapist_id, a.therapist_id) = $1
             AND ($2 IS NULL OR e.session_id = $2)
             AND ($3 IS NULL OR COALESCE(s.patient_id, a.patient_id) = $3)
             AND ($4 = 0 OR k.event_id IS NULL)
           ORDER BY e.received_ms DESC, e.id DESC
           LIMIT $5",
            )
            .bind(therapist_id)
            .bind(f.session_id)
            .bind(f.patient_id)
            .bind(unacked)
            .bind(f.limit)
            .fetch_all(db)
            .await
        }
    }
}

/// One event, whoever it belongs to (callers check [`SafetyEvent::therapist_id`]).
pub async fn get(db: &Db, id: i64) -> sqlx::Result<Option<SafetyEvent>> {
    match db.read() {
        Pool::Sqlite(db) => {
            sqlx::query_as!(
                SafetyEvent,
                r#"SELECT e.id AS "id!", e.agent_id, e.session_id,
                  COALESCE(s.patient_id, a.patient_id) AS "patient_id?: i64",
                  COALESCE(p.therapist_id, a.therapist_id) AS "therapist_id!: i64",
                  e.reason, e.t_s, e.detail, e.received_ms,
                  k.therapist_id AS "ack_therapist_id?", k.acknowledged_ms AS "acknowledged_ms?",
                  k.note AS "note?"
           FROM safety_events e
           JOIN agents a ON a.id = e.agent_id
           LEFT JOIN sessions s ON s.id = e.session_id
           LEFT JOIN patients p ON p.id = COALESCE(s.patient_id, a.patient_id)
           LEFT JOIN safety_event_acks k ON k.event_id = e.id
           WHERE e.id = ?1"#,
                id
            )
            .fetch_optional(db)
            .await
        }
        Pool::Postgres(db) => {
            sqlx::query_as::<_, SafetyEvent>(
                "SELECT e.id AS id, e.agent_id, e.session_id,
                  COALESCE(s.patient_id, a.patient_id) AS patient_id,
                  COALESCE(p.therapist_id, a.therapist_id) AS therapist_id,
                  e.reason, e.t_s, e.detail, e.received_ms,
                  k.therapist_id AS ack_therapist_id, k.acknowledged_ms AS acknowledged_ms,
                  k.note AS note
           FROM safety_events e
           JOIN agents a ON a.id = e.agent_id
           LEFT JOIN sessions s ON s.id = e.session_id
           LEFT JOIN patients p ON p.id = COALESCE(s.patient_id, a.patient_id)
           LEFT JOIN safety_event_acks k ON k.event_id = e.id
           WHERE e.id = $1",
            )
            .bind(id)
            .fetch_optional(db)
            .await
        }
    }
}

/// Outcome of [`acknowledge`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AckOutcome {
    Acknowledged,
    AlreadyAcknowledged,
}

/// Store the acknowledgement of event `id` (the caller checked it is `therapist_id`'s). The
/// primary key makes a second acknowledgement — also a concurrent one — `AlreadyAcknowledged`.
pub async fn acknowledge(
    db: &Db,
    id: i64,
    therapist_id: i64,
    note: Option<&str>,
    now_ms: i64,
) -> sqlx::Result<AckOutcome> {
    let turn = db.writing().await;
    let done = match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
        "INSERT INTO safety_event_acks (event_id, therapist_id, acknowledged_ms, note) VALUES (?, ?, ?, ?) ON CONFLICT (event_id) DO NOTHING",
        id,
        therapist_id,
        now_ms,
        note
    )
    .execute(db)
    .await.map(|r| r.rows_affected()),
        Pool::Postgres(db) => sqlx::query(
        "INSERT INTO safety_event_acks (event_id, therapist_id, acknowledged_ms, note) VALUES ($1, $2, $3, $4) ON CONFLICT (event_id) DO NOTHING",
    )
    .bind(id)
    .bind(therapist_id)
    .bind(now_ms)
    .bind(note)
    .execute(db)
    .await.map(|r| r.rows_affected()),
    }?;
    Ok(if done == 1 {
        AckOutcome::Acknowledged
    } else {
        AckOutcome::AlreadyAcknowledged
    })
}
