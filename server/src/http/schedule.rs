//! The caller's schedule: which patient, task and agents each session occupies, and what is
//! running now.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::extract::ApiQuery;
use super::{parse_rfc3339, rfc3339};
use crate::AppState;
use crate::auth::Caller;
use crate::db;

/// Longest window one request may ask for.
pub const MAX_WINDOW_MS: i64 = 31 * 24 * 3600 * 1000;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ScheduleQuery {
    /// RFC 3339 start of the window (inclusive). Required (a missing one is 422 naming it).
    #[param(required = true, format = DateTime)]
    pub from: Option<String>,
    /// RFC 3339 end of the window (exclusive), at most 31 days after `from`. Required.
    #[param(required = true, format = DateTime)]
    pub to: Option<String>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ScheduleEntry {
    pub session_id: i64,
    pub patient_id: i64,
    pub patient_name: String,
    pub task: String,
    pub kind: String,
    pub state: String,
    pub scheduled_start: String,
    pub scheduled_end: String,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
}

/// Sessions overlapping `[from, to)`, and every running one.
#[utoipa::path(get, path = "/schedule", tag = "sessions", params(ScheduleQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<ScheduleEntry>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn get_schedule(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(q): ApiQuery<ScheduleQuery>,
) -> Result<Json<Vec<ScheduleEntry>>, ApiError> {
    let from = q
        .from
        .ok_or_else(|| ApiError::invalid("from", "required"))?;
    let to = q.to.ok_or_else(|| ApiError::invalid("to", "required"))?;
    let from_ms = parse_rfc3339("from", &from)?;
    let to_ms = parse_rfc3339("to", &to)?;
    if to_ms <= from_ms {
        return Err(ApiError::invalid("to", "must be after from"));
    }
    if to_ms - from_ms > MAX_WINDOW_MS {
        return Err(ApiError::invalid("to", "the window is at most 31 days"));
    }
    let rows = db::sessions::schedule(&state.db, caller.therapist_id, from_ms, to_ms).await?;
    db::audit::record(
        &state.db,
        caller.therapist_id,
        None,
        "schedule.read",
        db::audit::Outcome::Granted,
        "GET /api/v1/schedule",
        db::now_ms(),
    )
    .await?;
    Ok(Json(
        rows.into_iter()
            .map(|r| ScheduleEntry {
                session_id: r.session_id,
                patient_id: r.patient_id,
                patient_name: r.patient_name,
                task: r.task_code,
                kind: r.kind,
                state: r.state,
                scheduled_start: rfc3339(r.scheduled_start_ms),
                scheduled_end: rfc3339(r.scheduled_end_ms),
                home_agent_id: r.home_agent_id,
                master_agent_id: r.master_agent_id,
            })
            .collect(),
    ))
}
