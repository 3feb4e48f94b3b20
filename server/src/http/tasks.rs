//! The seeded therapy tasks (read-only).

use axum::Json;
use axum::extract::State;
use serde::Serialize;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use crate::AppState;
use crate::auth::Caller;
use crate::db;

#[derive(Debug, Serialize, ToSchema)]
pub struct TaskOut {
    pub id: i64,
    /// "screwdriving" or "peg_in_hole".
    pub code: String,
    pub name: String,
    pub dof: i64,
    pub axes: Vec<String>,
    pub zero_master_joint_rad: Vec<f64>,
    pub zero_slave_joint_rad: Vec<f64>,
    pub max_joint_speed_rad_s: f64,
    pub max_joint_accel_rad_s2: f64,
    pub max_hand_force_n: f64,
    pub max_excursion_m: f64,
}

impl From<db::tasks::Task> for TaskOut {
    fn from(t: db::tasks::Task) -> Self {
        Self {
            axes: t.axis_names(),
            zero_master_joint_rad: serde_json::from_str(&t.zero_master_joint_rad)
                .unwrap_or_default(),
            zero_slave_joint_rad: serde_json::from_str(&t.zero_slave_joint_rad).unwrap_or_default(),
            id: t.id,
            code: t.code,
            name: t.name,
            dof: t.dof,
            max_joint_speed_rad_s: t.max_joint_speed_rad_s,
            max_joint_accel_rad_s2: t.max_joint_accel_rad_s2,
            max_hand_force_n: t.max_hand_force_n,
            max_excursion_m: t.max_excursion_m,
        }
    }
}

/// The therapy tasks with their zero positions and limits.
#[utoipa::path(get, path = "/tasks", tag = "tasks",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<TaskOut>), (status = 401, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    _caller: Caller,
) -> Result<Json<Vec<TaskOut>>, ApiError> {
    let tasks = db::tasks::all(&state.db).await?;
    Ok(Json(tasks.into_iter().map(TaskOut::from).collect()))
}
