//! Clinical notes (append-only): a therapist adds a note to one of their patients or to one of
//! that patient's sessions; the patient's timeline lists both. Every read and write is audited
//! like other patient data (through `own_patient` / `own_session`).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use super::patients::own_patient;
use super::sessions::own_session;
use super::{rfc3339, text_field};
use crate::AppState;
use crate::auth::Caller;
use crate::db;

/// Longest note, characters.
pub const NOTE_MAX_CHARS: usize = 4000;

#[derive(Debug, Deserialize, ToSchema)]
pub struct NewNote {
    /// 1–4000 characters (trimmed).
    pub text: String,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct NoteOut {
    pub id: i64,
    pub patient_id: i64,
    /// The session it is about, or null for a note on the patient.
    pub session_id: Option<i64>,
    pub author_id: i64,
    pub author: String,
    pub text: String,
    pub created_at: String,
}

impl From<db::notes::Note> for NoteOut {
    fn from(n: db::notes::Note) -> Self {
        Self {
            id: n.id,
            patient_id: n.patient_id,
            session_id: n.session_id,
            author_id: n.therapist_id,
            author: n.author,
            text: n.text,
            created_at: rfc3339(n.created_ms),
        }
    }
}

async fn add(
    state: &AppState,
    caller: Caller,
    patient_id: i64,
    session_id: Option<i64>,
    text: &str,
) -> Result<(StatusCode, Json<NoteOut>), ApiError> {
    let text = text_field("text", text, NOTE_MAX_CHARS)?;
    let id = db::notes::insert(
        &state.db,
        patient_id,
        session_id,
        caller.therapist_id,
        &text,
        db::now_ms(),
    )
    .await?;
    let note = db::notes::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::Internal(anyhow::anyhow!("note {id} vanished")))?;
    Ok((StatusCode::CREATED, Json(note.into())))
}

/// Add a note to one of the caller's patients.
#[utoipa::path(post, path = "/patients/{id}/notes", tag = "notes", request_body = NewNote,
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = NoteOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn add_to_patient(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<NewNote>,
) -> Result<(StatusCode, Json<NoteOut>), ApiError> {
    let p = own_patient(
        &state,
        caller,
        id,
        "note.create",
        "POST /api/v1/patients/{id}/notes",
    )
    .await?;
    add(&state, caller, p.id, None, &req.text).await
}

/// The patient's timeline of notes (on the patient and on its sessions), oldest first.
#[utoipa::path(get, path = "/patients/{id}/notes", tag = "notes",
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<NoteOut>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn of_patient(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<NoteOut>>, ApiError> {
    let p = own_patient(
        &state,
        caller,
        id,
        "note.list",
        "GET /api/v1/patients/{id}/notes",
    )
    .await?;
    let notes = db::notes::of_patient(&state.db, p.id).await?;
    Ok(Json(notes.into_iter().map(NoteOut::from).collect()))
}

/// Add a note to one of the caller's sessions (it also shows in the patient's timeline).
#[utoipa::path(post, path = "/sessions/{id}/notes", tag = "notes", request_body = NewNote,
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = NoteOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
pub async fn add_to_session(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<NewNote>,
) -> Result<(StatusCode, Json<NoteOut>), ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "note.create",
        "POST /api/v1/sessions/{id}/notes",
    )
    .await?;
    add(&state, caller, s.patient_id, Some(s.id), &req.text).await
}

/// The session's notes, oldest first.
#[utoipa::path(get, path = "/sessions/{id}/notes", tag = "notes",
    params(("id" = i64, Path, description = "Session id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<NoteOut>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn of_session(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<NoteOut>>, ApiError> {
    let s = own_session(
        &state,
        caller,
        id,
        "note.list",
        "GET /api/v1/sessions/{id}/notes",
    )
    .await?;
    let notes = db::notes::of_session(&state.db, s.id).await?;
    Ok(Json(notes.into_iter().map(NoteOut::from).collect()))
}
