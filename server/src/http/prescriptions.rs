//! Versioned prescriptions: the reduced desired impedance a patient's robot renders in TOOL
//! sessions. A new one is filed as `proposed` with the next version number; approving it
//! supersedes the previously approved one for the same task.
//!
//! Validation is the home agent's own rule set ([`validate_axes`]: core's
//! `Prescription::validate` with `ImpedanceBounds::THESIS` — finite, 0 < m < 50, 0 ≤ b < 1000,
//! 0 ≤ k < 10000, passive by Theorem 1 (4.50)–(4.57), ζ = b/(2√(mk)) ≥ 0.6 per axis), on
//! filing and again on approval, so nothing is approved that the agent would refuse. A
//! submitted `z_d` is stored verbatim as provenance, not re-derived.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiJson, ApiJsonOrEmpty, ApiPath};
use super::patients::own_patient;
use super::rfc3339;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic;
pub use crate::clinic::prescriptions::{AxisImpedance, ZETA_MIN, rest_field, validate_axes};
use crate::db;

#[derive(Debug, Deserialize, ToSchema)]
pub struct NewPrescription {
    /// Task code.
    pub task: String,
    /// One entry per task axis, in the task's order.
    pub axes: Vec<AxisImpedance>,
    /// The desired impedance Z_d this was reduced from (as produced by `lar`), kept verbatim.
    #[schema(value_type = Option<Object>)]
    pub z_d: Option<serde_json::Value>,
    /// The caller's TIL session of this patient it was learned from.
    pub source_session_id: Option<i64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct PrescriptionOut {
    pub id: i64,
    pub patient_id: i64,
    pub task: String,
    pub version: i64,
    /// "proposed", "approved" or "superseded".
    pub status: String,
    pub axes: Vec<AxisImpedance>,
    #[schema(value_type = Option<Object>)]
    pub z_d: Option<serde_json::Value>,
    pub source_session_id: Option<i64>,
    pub passive: bool,
    pub zeta_min: f64,
    pub created_by: i64,
    pub created_at: String,
    pub approved_by: Option<i64>,
    pub approved_at: Option<String>,
    pub dispatched_to: Option<i64>,
    pub dispatched_at: Option<String>,
    pub superseded_by: Option<i64>,
}

async fn prescription_out(
    state: &AppState,
    p: db::prescriptions::Prescription,
) -> Result<PrescriptionOut, ApiError> {
    let task = db::tasks::by_id(&state.db, p.task_id)
        .await?
        .map(|t| t.code)
        .unwrap_or_default();
    let axes = serde_json::from_str(&p.impedance).map_err(|e| {
        ApiError::Internal(anyhow::anyhow!(
            "stored impedance of prescription {}: {e}",
            p.id
        ))
    })?;
    let z_d = p.z_d.as_deref().and_then(|z| serde_json::from_str(z).ok());
    Ok(PrescriptionOut {
        id: p.id,
        patient_id: p.patient_id,
        task,
        version: p.version,
        status: p.status,
        axes,
        z_d,
        source_session_id: p.source_session_id,
        passive: p.passive != 0,
        zeta_min: p.zeta_min,
        created_by: p.created_by,
        created_at: rfc3339(p.created_ms),
        approved_by: p.approved_by,
        approved_at: p.approved_ms.map(rfc3339),
        dispatched_to: p.dispatched_to,
        dispatched_at: p.dispatched_ms.map(rfc3339),
        superseded_by: p.superseded_by,
    })
}

/// The patient's prescriptions, every version.
#[utoipa::path(get, path = "/patients/{id}/prescriptions", tag = "prescriptions",
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<PrescriptionOut>), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
) -> Result<Json<Vec<PrescriptionOut>>, ApiError> {
    own_patient(
        &state,
        caller,
        id,
        "prescription.list",
        "GET /api/v1/patients/{id}/prescriptions",
    )
    .await?;
    let rows = db::prescriptions::list_for_patient(&state.db, id).await?;
    let mut out = Vec::with_capacity(rows.len());
    for p in rows {
        out.push(prescription_out(&state, p).await?);
    }
    Ok(Json(out))
}

/// Largest `z_d` kept as provenance, bytes of JSON (a 2-DOF `lar desired-impedance` result with
/// its responses is about 3 kB).
pub const Z_D_MAX_BYTES: usize = 64 * 1024;

/// `z_d` is what `lar desired-impedance` prints: a JSON object whose `dof` is the task's, of at
/// most [`Z_D_MAX_BYTES`]. It is stored verbatim, not re-derived, so only its shape is checked.
fn check_z_d(z: &serde_json::Value, task_dof: i64) -> Result<(), ApiError> {
    let Some(object) = z.as_object() else {
        return Err(ApiError::invalid(
            "z_d",
            "must be the JSON object `lar desired-impedance` prints",
        ));
    };
    match object.get("dof").and_then(serde_json::Value::as_i64) {
        Some(dof) if dof == task_dof => {}
        _ => {
            return Err(ApiError::invalid(
                "z_d.dof",
                format!("must be {task_dof}, the task's degrees of freedom"),
            ));
        }
    }
    let bytes = z.to_string().len();
    if bytes > Z_D_MAX_BYTES {
        return Err(ApiError::invalid(
            "z_d",
            format!("must be at most {Z_D_MAX_BYTES} bytes of JSON, got {bytes}"),
        ));
    }
    Ok(())
}

/// File a proposed prescription (the patient's next version).
#[utoipa::path(post, path = "/patients/{id}/prescriptions", tag = "prescriptions",
    request_body = NewPrescription,
    params(("id" = i64, Path, description = "Patient id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = PrescriptionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 422, body = ErrorBody, description = "Not finite, not passive, or ζ below 0.6")))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJson(req): ApiJson<NewPrescription>,
) -> Result<(StatusCode, Json<PrescriptionOut>), ApiError> {
    let patient = own_patient(
        &state,
        caller,
        id,
        "prescription.create",
        "POST /api/v1/patients/{id}/prescriptions",
    )
    .await?;
    let Some(task) = db::tasks::by_code(&state.db, req.task.trim()).await? else {
        return Err(ApiError::invalid(
            "task",
            "unknown task; see GET /api/v1/tasks",
        ));
    };
    let (passive, zeta_min) = validate_axes(&task.axis_names(), &req.axes)?;
    if let Some(z) = &req.z_d {
        check_z_d(z, task.dof)?;
    }
    if let Some(sid) = req.source_session_id {
        let ok = db::sessions::get(&state.db, sid).await?.is_some_and(|s| {
            s.therapist_id == caller.therapist_id
                && s.patient_id == patient.id
                && s.kind == clinic::SessionKind::Til.as_str()
        });
        if !ok {
            return Err(ApiError::invalid(
                "source_session_id",
                "not a TIL session of this patient",
            ));
        }
    }
    let impedance = serde_json::to_string(&req.axes).map_err(anyhow::Error::new)?;
    let z_d = req
        .z_d
        .as_ref()
        .map(serde_json::to_string)
        .transpose()
        .map_err(anyhow::Error::new)?;
    let new = db::prescriptions::NewPrescription {
        patient_id: patient.id,
        task_id: task.id,
        impedance: &impedance,
        z_d: z_d.as_deref(),
        source_session_id: req.source_session_id,
        passive,
        zeta_min,
        created_by: caller.therapist_id,
    };
    let pid = db::prescriptions::create(&state.db, &new, db::now_ms()).await?;
    let p = db::prescriptions::get(&state.db, pid)
        .await?
        .ok_or(ApiError::NotFound("prescription"))?;
    Ok((
        StatusCode::CREATED,
        Json(prescription_out(&state, p).await?),
    ))
}

/// Prescription `id` if it belongs to one of the caller's patients (the access audit-logged as
/// for the patient); another therapist's prescription is 404, as a missing one.
pub async fn own_prescription(
    state: &AppState,
    caller: Caller,
    id: i64,
    action: &str,
    route: &str,
) -> Result<db::prescriptions::Prescription, ApiError> {
    let Some(p) = db::prescriptions::get(&state.db, id).await? else {
        return Err(ApiError::NotFound("prescription"));
    };
    own_patient(state, caller, p.patient_id, action, route)
        .await
        .map_err(|e| match e {
            ApiError::NotFound(_) => ApiError::NotFound("prescription"),
            other => other,
        })?;
    Ok(p)
}

/// The approval's optional body.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ApproveRequest {
    /// Why the prescription is approved although its preview trips (required then; at most
    /// [`OVERRIDE_REASON_MAX_CHARS`] characters). Audit-logged as
    /// `prescription.approve.override` with the trip.
    pub override_reason: Option<String>,
}

/// Longest override reason, characters.
pub const OVERRIDE_REASON_MAX_CHARS: usize = 2000;

/// proposed → approved by the caller (the patient's therapist), superseding the previously
/// approved prescription for the same task. First the counterfactual preview runs on the
/// default recording (`POST /prescriptions/{id}/preview` without a body): if it trips, the
/// approval is refused (409 `preview_trips`, field `override_reason`) unless the body carries
/// a non-empty `override_reason`, which is audit-logged with the trip. Without a usable
/// recording the approval proceeds without a preview.
#[utoipa::path(post, path = "/prescriptions/{id}/approve", tag = "prescriptions",
    request_body(content = ApproveRequest, description = "Optional; `override_reason` when the preview trips"),
    params(("id" = i64, Path, description = "Prescription id")),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = PrescriptionOut), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "Not proposed, or its preview trips (code preview_trips) and no override_reason"),
        (status = 422, body = ErrorBody, description = "Outside the agent's rule set (bounds, passivity, ζ), or override_reason too long")))]
pub async fn approve(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiJsonOrEmpty(req): ApiJsonOrEmpty<ApproveRequest>,
) -> Result<Json<PrescriptionOut>, ApiError> {
    let reason = req
        .override_reason
        .as_deref()
        .map(str::trim)
        .filter(|r| !r.is_empty());
    if let Some(r) = reason
        && r.chars().count() > OVERRIDE_REASON_MAX_CHARS
    {
        return Err(ApiError::invalid(
            "override_reason",
            format!("must be at most {OVERRIDE_REASON_MAX_CHARS} characters"),
        ));
    }
    let p = own_prescription(
        &state,
        caller,
        id,
        "prescription.approve",
        "POST /api/v1/prescriptions/{id}/approve",
    )
    .await?;
    // Not proposed is the answer before any preview.
    clinic::prescriptions::PrescriptionStatus::parse(&p.status)?.approve()?;
    if let Some((source, report)) = super::preview::approval_preview(&state, &p).await?
        && let Some(trip) = &report.trip
    {
        let what = format!(
            "its preview on {} session {} trips: {} at {:.3} s ({})",
            if source.kind == super::preview::SourceKind::Til {
                "TIL"
            } else {
                "TOOL"
            },
            source.session_id,
            trip.reason.as_str(),
            trip.time_s,
            trip.detail
        );
        let Some(reason) = reason else {
            return Err(ApiError::ConflictField {
                code: "preview_trips",
                field: "override_reason".to_owned(),
                message: format!(
                    "prescription {id} is not approved: {what}; approve with an override_reason to override"
                ),
            });
        };
        let detail = serde_json::json!({
            "prescription_id": id,
            "reason": reason,
            "trip": trip,
            "source": source,
        });
        db::audit::record_with_detail(
            &state.db,
            caller.therapist_id,
            Some(p.patient_id),
            "prescription.approve.override",
            db::audit::Outcome::Granted,
            "POST /api/v1/prescriptions/{id}/approve",
            &detail.to_string(),
            db::now_ms(),
        )
        .await?;
        tracing::warn!(prescription = id, %what, "approval overrides a tripping preview");
    }
    let p =
        clinic::prescriptions::approve(&state.db, &state.events, &p, caller.therapist_id).await?;
    Ok(Json(prescription_out(&state, p).await?))
}
