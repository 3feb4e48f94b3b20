//! Patients: created by a therapist, who becomes their assigned therapist and the only one who
//! can see them. Every access is written to the audit log, granted or denied.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::{rfc3339, text_field};
use crate::AppState;
use crate::auth::Caller;
use crate::db;
use crate::db::audit::Outcome;

#[derive(Debug, Deserialize, ToSchema)]
pub struct NewPatient {
    pub name: String,
    /// ISO 8601 date, YYYY-MM-DD, not in the future and not before 1900.
    pub date_of_birth: String,
    #[serde(default)]
    pub notes: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct PatientOut {
    pub id: i64,
    pub therapist_id: i64,
    pub name: String,
    pub date_of_birth: String,
    pub notes: String,
    pub created_at: String,
}

impl From<db::patients::Patient> for PatientOut {
    fn from(p: db::patients::Patient) -> Self {
        Self {
            id: p.id,
            therapist_id: p.therapist_id,
            name: p.name,
            date_of_birth: p.date_of_birth,
            notes: p.notes,
            created_at: rfc3339(p.created_ms),
        }
    }
}

fn parse_date_of_birth(text: &str) -> Result<String, ApiError> {
    let format = time::macros::format_description!("[year]-[month]-[day]");
    let date = time::Date::parse(text.trim(), &format).map_err(|_| {
        ApiError::invalid(
            "date_of_birth",
            format!("expected YYYY-MM-DD, got {text:?}"),
        )
    })?;
    let today = time::OffsetDateTime::now_utc().date();
    if date > today {
        return Err(ApiError::invalid(
            "date_of_birth",
            "must not be in the future",
        ));
    }
    if date.year() < 1900 {
        return Err(ApiError::invalid(
            "date_of_birth",
            "must not be before 1900-01-01",
        ));
    }
    date.format(&format)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("date format: {e}")))
}

/// The patient `id` if it is the caller's, auditing the attempt either way. Another
/// therapist's patient and a missing one are both 404.
pub async fn own_patient(
    state: &AppState,
    caller: Caller,
    id: i64,
    action: &str,
    route: &str,
) -> Result<db::patients::Patient, ApiError> {
    let now = db::now_ms();
    let patient = db::patients::get(&state.db, id).await?;
    match patient {
        Some(p) if p.therapist_id == caller.therapist_id => {
            db::audit::record(
                &state.db,
                caller.therapist_id,
                Some(id),
                action,
                Outcome::Granted,
                route,
                now,
            )
            .await?;
            Ok(p)
        }
        _ => {
            db::audit::record(
                &state.db,
                caller.therapist_id,
                Some(id),
                action,
                Outcome::Denied,
                route,
                now,
            )
            .await?;
            Err(ApiError::NotFound("patient"))
        }
    }
}

/// The caller's patients.
#[utoipa::path(get, path = "/patients", tag = "patients",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<PatientOut>), (status = 401, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<Vec<PatientOut>>, ApiError> {
    let patients = db::patients::list_for_therapist(&state.db, caller.therapist_id).await?;
    db::audit::record(
        &state.db,
        caller.therapist_id,
        None,
        "patient.list",
        Outcome::Granted,
        "GET /api/v1/patients",
        db::now_ms(),
    )
    .await?;
    Ok(Json(patients.into_iter().map(PatientOut::from).collect()))
}

/// Register a patient; the caller becomes the assigned therapist.
#[utoipa::path(post, path = "/patients", tag = "patients", request_body = NewPatient,
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = PatientOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<NewPatient>,
) -> Result<(StatusCode, Json<PatientOut>), ApiError> {
    let name = text_field("name", &req.name, 200)?;
    let date_of_birth = parse_date_of_birth(&req.date_of_birth)?;
    if req.notes.chars().count() > 10_000 {
        return Err(ApiError::invalid(
            "notes",
            "must be at most 10000 characters",
        ));
    }
    let now = db::now_ms();
    let patient = db::patients::create(
        &state.db,
        caller.therapist_id,
        &name,
        &date_of_birth,
        req.notes.trim(),
        now,
    )
    .await?;
    db::audit::record(
        &state.db,
        caller.therapist_id,
        Some(patient.id),
        "patient.create",
        Outcome::Granted,
        "POST /api/v1/patients",
        now,
    )
    .await?;
    Ok((StatusCode::CREATED, Json(patient.into())))
}

/// One of the caller's patients.
#[utoipa::path(get, path = "/patients/{id}", tag = "patients",
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = PatientOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_one(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<PatientOut>, ApiError> {
    let patient = own_patient(
        &state,
        caller,
        id,
        "patient.read",
        "GET /api/v1/patients/{id}",
    )
    .await?;
    Ok(Json(patient.into()))
}
