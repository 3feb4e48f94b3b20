//! A patient's plan, the prescribed dose of home practice (issue 13, item 1):
//! `GET /patients/{id}/plan` and `PUT /patients/{id}/plan`. Putting a plan replaces the
//! patient's future plan sessions with automatic TOOL sessions at its weekly slots (run by the
//! scheduler), in one transaction; the answer counts what was cancelled and made. The rules
//! are the clinic's (`crate::clinic::plans`).

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use time::Date;
use time::macros::format_description;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::patients::own_patient;
use super::rfc3339;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::plans::{self, Plan, Slot};
use crate::db;

/// One weekly slot.
#[derive(Debug, Clone, Deserialize, Serialize, ToSchema)]
pub struct SlotJson {
    /// ISO weekday: 1 = Monday … 7 = Sunday.
    #[schema(minimum = 1, maximum = 7)]
    pub weekday: i64,
    /// Start time of day, "HH:MM" UTC.
    pub time: String,
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct PlanIn {
    /// Task code ("screwdriving", "peg_in_hole").
    pub task: String,
    /// 5 … 120.
    #[schema(minimum = 5, maximum = 120)]
    pub minutes_per_session: i64,
    /// The weekly slots (1 … 28; their count is the sessions per week).
    pub slots: Vec<SlotJson>,
    /// First day, YYYY-MM-DD (UTC).
    pub valid_from: String,
    /// Last day, YYYY-MM-DD, at most 183 days after `valid_from`.
    pub valid_until: String,
}

/// This week's practice against the plan.
#[derive(Debug, Serialize, ToSchema)]
pub struct Adherence {
    /// Monday 00:00 UTC of this week.
    pub week_start: String,
    /// Plan sessions this week (not cancelled).
    pub prescribed: i64,
    /// TOOL sessions of the patient that ran this week (completed or running).
    pub done: i64,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct PlanOut {
    pub patient_id: i64,
    pub task: String,
    pub sessions_per_week: i64,
    pub minutes_per_session: i64,
    pub slots: Vec<SlotJson>,
    pub valid_from: String,
    pub valid_until: String,
    pub updated_at: String,
    pub this_week: Adherence,
    /// Set by PUT: the future plan sessions cancelled and the ones made.
    pub cancelled_sessions: Option<Vec<i64>>,
    pub created_sessions: Option<Vec<i64>>,
}

fn parse_day(field: &str, text: &str) -> Result<Date, ApiError> {
    Date::parse(text.trim(), format_description!("[year]-[month]-[day]"))
        .map_err(|_| ApiError::invalid(field, format!("expected YYYY-MM-DD, got {text:?}")))
}

async fn plan_out(state: &AppState, p: db::plans::StoredPlan) -> Result<PlanOut, ApiError> {
    let task = db::tasks::by_id(&state.db, p.task_id)
        .await?
        .map(|t| t.code)
        .unwrap_or_default();
    let slots: Vec<SlotJson> = serde_json::from_str(&p.slots)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("plan {}: slots: {e}", p.patient_id)))?;
    let (from, to) = plans::week_of(db::now_ms());
    let (done, prescribed) = db::plans::week_counts(&state.db, p.patient_id, from, to).await?;
    Ok(PlanOut {
        patient_id: p.patient_id,
        task,
        sessions_per_week: p.sessions_per_week,
        minutes_per_session: p.minutes_per_session,
        slots,
        valid_from: p.valid_from,
        valid_until: p.valid_until,
        updated_at: rfc3339(p.updated_ms),
        this_week: Adherence {
            week_start: rfc3339(from),
            prescribed,
            done,
        },
        cancelled_sessions: None,
        created_sessions: None,
    })
}

/// The patient's plan and this week's adherence.
#[utoipa::path(get, path = "/patients/{id}/plan", tag = "patients",
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = PlanOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody, description = "Not the caller's patient, or no plan yet")))]
pub async fn get_plan(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<PlanOut>, ApiError> {
    own_patient(
        &state,
        caller,
        id,
        "plan.read",
        "GET /api/v1/patients/{id}/plan",
    )
    .await?;
    let Some(p) = db::plans::get(&state.db, id).await? else {
        return Err(ApiError::NotFound("plan"));
    };
    Ok(Json(plan_out(&state, p).await?))
}

/// Set the patient's plan: its future plan sessions are replaced by automatic TOOL sessions at
/// the new slots (on the patient's home agent), in one transaction.
#[utoipa::path(put, path = "/patients/{id}/plan", tag = "patients", request_body = PlanIn,
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = PlanOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "The patient has no home agent"),
        (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn put_plan(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<PlanIn>,
) -> Result<Json<PlanOut>, ApiError> {
    let valid_from = parse_day("valid_from", &req.valid_from)?;
    let valid_until = parse_day("valid_until", &req.valid_until)?;
    if req.slots.len() > plans::MAX_SLOTS {
        return Err(ApiError::invalid(
            "slots",
            format!("1 to {} weekly slots", plans::MAX_SLOTS),
        ));
    }
    let slots = req
        .slots
        .iter()
        .enumerate()
        .map(|(i, s)| Slot::parse(i, s.weekday, &s.time))
        .collect::<Result<Vec<_>, _>>()?;
    let plan = Plan {
        minutes_per_session: req.minutes_per_session,
        slots,
        valid_from,
        valid_until,
    };
    plan.validate()?;
    let Some(task) = db::tasks::by_code(&state.db, req.task.trim()).await? else {
        return Err(ApiError::invalid(
            "task",
            "unknown task; see GET /api/v1/tasks",
        ));
    };
    let patient = own_patient(
        &state,
        caller,
        id,
        "plan.write",
        "PUT /api/v1/patients/{id}/plan",
    )
    .await?;
    let home = db::agents::list_for_therapist(&state.db, caller.therapist_id)
        .await?
        .into_iter()
        .find(|a| a.role == "home" && a.patient_id == Some(patient.id));
    let Some(home) = home else {
        return Err(ApiError::Conflict(
            "the patient has no home agent: register one (POST /agents) before planning home practice"
                .to_owned(),
        ));
    };
    let now = db::now_ms();
    let slots_json: Vec<SlotJson> = plan
        .slots
        .iter()
        .map(|s| SlotJson {
            weekday: i64::from(s.weekday),
            time: s.time_text(),
        })
        .collect();
    let stored = db::plans::StoredPlan {
        patient_id: patient.id,
        task_id: task.id,
        sessions_per_week: i64::try_from(plan.sessions_per_week()).unwrap_or(i64::MAX),
        minutes_per_session: plan.minutes_per_session,
        slots: serde_json::to_string(&slots_json)
            .map_err(|e| ApiError::Internal(anyhow::anyhow!("plan slots: {e}")))?,
        valid_from: valid_from.to_string(),
        valid_until: valid_until.to_string(),
        updated_by: caller.therapist_id,
        updated_ms: now,
    };
    let occurrences = plans::occurrences(&plan, now);
    let done = db::plans::replace(
        &state.db,
        &stored,
        caller.therapist_id,
        home.id,
        &occurrences,
        now,
    )
    .await?;
    let mut out = plan_out(&state, stored).await?;
    out.cancelled_sessions = Some(done.cancelled);
    out.created_sessions = Some(done.created);
    Ok(Json(out))
}
