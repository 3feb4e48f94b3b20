//! The append-only audit log of access to patient data (UPDATE and DELETE are refused by
//! triggers in the schema).

use super::{Db, Pool, on_pool};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Granted,
    Denied,
}

impl Outcome {
    fn as_str(self) -> &'static str {
        match self {
            Self::Granted => "granted",
            Self::Denied => "denied",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct AuditRow {
    pub id: i64,
    pub at_ms: i64,
    pub therapist_id: i64,
    pub patient_id: Option<i64>,
    pub action: String,
    pub outcome: String,
    pub route: String,
}

pub async fn record(
    db: &Db,
    therapist_id: i64,
    patient_id: Option<i64>,
    action: &str,
    outcome: Outcome,
    route: &str,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    let outcome = outcome.as_str();
    match turn.pool() {
        Pool::Sqlite(db) => sqlx::query!(
            "INSERT INTO audit_log (at_ms, therapist_id, patient_id, action, outcome, route) VALUES (?, ?, ?, ?, ?, ?)",
            now_ms,
            therapist_id,
            patient_id,
            action,
            outcome,
            route
        )
        .execute(db)
        .await
        .map(drop),
        Pool::Postgres(db) => sqlx::query(
            "INSERT INTO audit_log (at_ms, therapist_id, patient_id, action, outcome, route) VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind(now_ms)
        .bind(therapist_id)
        .bind(patient_id)
        .bind(action)
        .bind(outcome)
        .bind(route)
        .execute(db)
        .await
        .map(drop),
    }
}

/// [`record`] with a detail (JSON text), e.g. an approval override's reason and trip. Runtime
/// query (the `detail` column is newer than the offline query data).
pub async fn record_with_detail(
    db: &Db,
    therapist_id: i64,
    patient_id: Option<i64>,
    action: &str,
    outcome: Outcome,
    route: &str,
    detail: &str,
    now_ms: i64,
) -> sqlx::Result<()> {
    let turn = db.writing().await;
    on_pool!(turn.pool(), |db| {
        sqlx::query(
        "INSERT INTO audit_log (at_ms, therapist_id, patient_id, action, outcome, route, detail) VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(now_ms)
    .bind(therapist_id)
    .bind(patient_id)
    .bind(action)
    .bind(outcome.as_str())
    .bind(route)
    .bind(detail)
    .execute(db)
    .await
    .map(drop)
    })
}

/// The details of the audit rows with `action` about `patient_id`, oldest first.
pub async fn details(db: &Db, patient_id: i64, action: &str) -> sqlx::Result<Vec<Option<String>>> {
    on_pool!(db.read(), |db| sqlx::query_scalar(
        "SELECT detail FROM audit_log WHERE patient_id = $1 AND action = $2 ORDER BY id",
    )
    .bind(patient_id)
    .bind(action)
    .fetch_all(db)
    .await)
}

/// Every audit row, oldest first (for administrators and tests).
pub async fn all(db: &Db) -> sqlx::Result<Vec<AuditRow>> {
    match db.read() {
        Pool::Sqlite(db) => sqlx::query_as!(
            AuditRow,
            "SELECT id, at_ms, therapist_id, patient_id, action, outcome, route FROM audit_log ORDER BY id"
        )
        .fetch_all(db)
        .await,
        Pool::Postgres(db) => sqlx::query_as::<_, AuditRow>(
            "SELECT id, at_ms, therapist_id, patient_id, action, outcome, route FROM audit_log ORDER BY id",
        )
        .fetch_all(db)
        .await,
    }
}
