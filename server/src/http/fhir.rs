//! `GET /patients/{id}/fhir`: the patient's record as an HL7 FHIR R4 `Bundle` (type
//! `collection`) for the hospital's systems (issue 15, item 3):
//! - `Patient` — pseudonymous by default (`patient-<id>`, no name, no birth date);
//!   `?identified=true` adds name and birth date (audit-logged as `patient.fhir.identified`);
//! - `Practitioner` — the therapist;
//! - `Device` per agent and per robot (the robot's `parent` is its agent);
//! - `Encounter` per session (class `VR`, virtual; period; status);
//! - `Procedure` per TOOL session (the replayed prescription, minutes, tracking error, peak
//!   force, pushes);
//! - `Observation` per TIL identification axis, three `component`s in UCUM (`kg`, `N.s/m`,
//!   `N/m`: the thesis's impedances are Cartesian) with their 95 % intervals (as each
//!   component's `referenceRange`, `text` says so);
//! - a local `CodeSystem` for arm impedance and TOOL replay (no LOINC or SNOMED code exists),
//!   which the codes use.
//!
//! References are relative (`Patient/patient-1`) and resolve inside the bundle (each entry's
//! `fullUrl` is `<base>/<type>/<id>`). Checked with the Python `fhir.resources` (R4) in
//! `server/tests/fhir_export.rs`.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use serde_json::{Value, json};

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::patients::own_patient;
use super::progress::progress;
use super::rfc3339;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::{self, SessionKind, SessionState};
use crate::db;

/// The local code system's canonical URL.
pub const CODE_SYSTEM: &str = "urn:tandem:fhir:CodeSystem:lar";
/// The base of the bundle's `fullUrl`s.
const BASE: &str = "urn:tandem:fhir";
const UCUM: &str = "http://unitsofmeasure.org";

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct FhirQuery {
    /// true: name and birth date in `Patient` (audit-logged); default false (pseudonymous).
    pub identified: Option<bool>,
}

fn code(c: &str, display: &str) -> Value {
    json!({"coding": [{"system": CODE_SYSTEM, "code": c, "display": display}], "text": display})
}

fn entry(resource: Value) -> Value {
    let ty = resource["resourceType"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    let id = resource["id"].as_str().unwrap_or_default().to_owned();
    json!({"fullUrl": format!("{BASE}/{ty}/{id}"), "resource": resource})
}

fn encounter_status(s: SessionState) -> &'static str {
    match s {
        SessionState::Scheduled => "planned",
        SessionState::Running => "in-progress",
        SessionState::Completed | SessionState::Aborted => "finished",
        SessionState::Missed | SessionState::Cancelled => "cancelled",
    }
}

fn code_system() -> Value {
    json!({
        "resourceType": "CodeSystem",
        "id": "lar",
        "url": CODE_SYSTEM,
        "name": "TandemLearnAndReplay",
        "title": "Tandem learn-and-replay telerehabilitation",
        "status": "active",
        "content": "complete",
        "description": "Codes for the arm impedance identified in therapist-in-the-loop sessions and for the impedance replay a home robot performs (no LOINC or SNOMED CT code exists for either).",
        "concept": [
            {"code": "arm-impedance", "display": "Arm impedance (mass-spring-damper) identified in a TIL session"},
            {"code": "arm-mass", "display": "Arm end-point mass"},
            {"code": "arm-damping", "display": "Arm end-point damping"},
            {"code": "arm-stiffness", "display": "Arm end-point stiffness"},
            {"code": "tool-replay", "display": "Home practice: the learned impedance replayed by the home robot (TOOL)"},
            {"code": "rehab-robot", "display": "Rehabilitation robot"},
            {"code": "robot-agent", "display": "Robot agent (the controller beside a robot)"}
        ]
    })
}

/// The patient's record as a FHIR R4 collection `Bundle`.
#[utoipa::path(get, path = "/patients/{id}/fhir", tag = "patients",
    params(("id" = i64, Path, description = "Patient id"), FhirQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, description = "A FHIR R4 Bundle (type collection)", body = Object, content_type = "application/fhir+json"),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn export(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<FhirQuery>,
) -> Result<axum::response::Response, ApiError> {
    let identified = q.identified.unwrap_or(false);
    let action = if identified {
        "patient.fhir.identified"
    } else {
        "patient.fhir"
    };
    let patient = own_patient(&state, caller, id, action, "GET /api/v1/patients/{id}/fhir").await?;
    let therapist = db::auth::therapist_by_id(&state.db, patient.therapist_id).await?;
    let p_ref = format!("Patient/patient-{id}");
    let pr_ref = format!("Practitioner/therapist-{}", patient.therapist_id);
    let mut entries = vec![entry(code_system())];
    let mut pat = json!({
        "resourceType": "Patient",
        "id": format!("patient-{id}"),
        "identifier": [{"system": "urn:tandem:patient", "value": format!("patient-{id}")}],
        "active": true,
        "generalPractitioner": [{"reference": pr_ref}]
    });
    if identified {
        pat["name"] = json!([{"text": patient.name}]);
        pat["birthDate"] = json!(patient.date_of_birth);
    }
    entries.push(entry(pat));
    entries.push(entry(json!({
        "resourceType": "Practitioner",
        "id": format!("therapist-{}", patient.therapist_id),
        "active": true,
        "name": [{"text": therapist.map(|t| t.name).unwrap_or_default()}]
    })));
    // Devices: the patient's home agents and the therapist's masters that served its sessions.
    let sessions: Vec<clinic::Session> =
        clinic::sessions::list_for_therapist(&state.db, patient.therapist_id)
            .await?
            .into_iter()
            .filter(|s| s.patient_id == id)
            .collect();
    let agents = db::agents::list_for_therapist(&state.db, patient.therapist_id).await?;
    let used: std::collections::BTreeSet<i64> = sessions.iter().flat_map(|s| s.agents()).collect();
    for a in agents
        .iter()
        .filter(|a| a.patient_id == Some(id) || used.contains(&a.id))
    {
        let (robot, side) = if a.role == "home" {
            ("Motoman SIA5F (home robot, patient side)", "home")
        } else {
            ("Quanser haptic master (therapist side)", "master")
        };
        let mut agent_dev = json!({
            "resourceType": "Device",
            "id": format!("agent-{}", a.id),
            "status": "active",
            "deviceName": [{"name": a.name, "type": "user-friendly-name"}],
            "type": code("robot-agent", &format!("Robot agent ({side})")),
        });
        if a.role == "home" {
            agent_dev["patient"] = json!({"reference": p_ref});
        }
        entries.push(entry(agent_dev));
        entries.push(entry(json!({
            "resourceType": "Device",
            "id": format!("robot-{}", a.id),
            "status": "active",
            "deviceName": [{"name": robot, "type": "model-name"}],
            "type": code("rehab-robot", "Rehabilitation robot"),
            "parent": {"reference": format!("Device/agent-{}", a.id)}
        })));
    }
    // Encounters, one per session.
    for s in &sessions {
        let mut enc = json!({
            "resourceType": "Encounter",
            "id": format!("session-{}", s.id),
            "status": encounter_status(s.state),
            "class": {"system": "http://terminology.hl7.org/CodeSystem/v3-ActCode", "code": "VR", "display": "virtual"},
            "type": [{"text": match s.kind { SessionKind::Til => "TIL: therapist in the loop (teleoperation)", SessionKind::Tool => "TOOL: home practice, therapist out of the loop" }}],
            "subject": {"reference": p_ref},
            "participant": [{"individual": {"reference": pr_ref}}],
            "period": {"start": rfc3339(s.started_ms.unwrap_or(s.scheduled_start_ms))}
        });
        if let Some(end) = s
            .ended_ms
            .or((!s.state.is_ended() && s.started_ms.is_none()).then_some(s.scheduled_end_ms))
        {
            enc["period"]["end"] = json!(rfc3339(end));
        }
        if let Some(why) = &s.abort_reason {
            enc["reasonCode"] = json!([{"text": format!("aborted: {why}")}]);
        }
        entries.push(entry(enc));
    }
    let prog = progress(&state, id, patient.therapist_id).await?;
    for t in &prog.tool {
        let Some(s) = sessions.iter().find(|s| s.id == t.session_id) else {
            continue;
        };
        let status = match s.state {
            SessionState::Running => "in-progress",
            SessionState::Aborted => "stopped",
            _ => "completed",
        };
        let mut notes = vec![format!("{:.1} minutes", t.minutes)];
        if let Some(pid) = s.prescription_id
            && let Some(p) = db::prescriptions::get(&state.db, pid).await?
        {
            notes.push(format!(
                "replayed prescription {pid} (version {}): {}",
                p.version, p.impedance
            ));
        }
        if let (Some(rms), Some(max)) = (t.tracking_rms_m, t.tracking_max_m) {
            notes.push(format!(
                "tracking error rms {:.3} mm, max {:.3} mm",
                rms * 1e3,
                max * 1e3
            ));
        }
        if let Some(f) = t.peak_force_n {
            notes.push(format!("peak hand force {f:.1} N"));
        }
        if let Some(n) = t.pushes {
            notes.push(format!("{n} pushes"));
        }
        notes.push(format!("{} safety events", t.safety_events));
        let mut proc = json!({
            "resourceType": "Procedure",
            "id": format!("tool-{}", s.id),
            "status": status,
            "code": code("tool-replay", "Home practice: impedance replay (TOOL)"),
            "subject": {"reference": p_ref},
            "encounter": {"reference": format!("Encounter/session-{}", s.id)},
            "performedPeriod": {"start": t.started_at},
            "note": notes.into_iter().map(|n| json!({"text": n})).collect::<Vec<_>>()
        });
        if let Some(end) = s.ended_ms {
            proc["performedPeriod"]["end"] = json!(rfc3339(end));
        }
        if let Some(home) = s.home_agent_id {
            proc["focalDevice"] =
                json!([{"manipulated": {"reference": format!("Device/robot-{home}")}}]);
        }
        entries.push(entry(proc));
    }
    for t in &prog.til {
        for a in &t.axes {
            let comp = |c: &str,
                        display: &str,
                        v: f64,
                        unit: &str,
                        ci: &Option<super::progress::Ci>| {
                let q = |x: f64| json!({"value": x, "unit": unit, "system": UCUM, "code": unit});
                let mut out = json!({"code": code(c, display), "valueQuantity": q(v)});
                if let Some(ci) = ci {
                    out["referenceRange"] = json!([{"low": q(ci.lo), "high": q(ci.hi), "text": "95 % confidence interval of the estimate"}]);
                }
                out
            };
            entries.push(entry(json!({
                "resourceType": "Observation",
                "id": format!("identification-{}-{}", t.session_id, a.axis),
                "status": "final",
                "code": code("arm-impedance", &format!("Arm impedance, {} axis", a.axis)),
                "subject": {"reference": p_ref},
                "encounter": {"reference": format!("Encounter/session-{}", t.session_id)},
                "effectiveDateTime": t.started_at,
                "performer": [{"reference": pr_ref}],
                "method": {"text": "pooled least squares over the session's force perturbations"},
                "component": [
                    comp("arm-mass", "Arm end-point mass", a.m, "kg", &a.m_ci),
                    comp("arm-damping", "Arm end-point damping", a.b, "N.s/m", &a.b_ci),
                    comp("arm-stiffness", "Arm end-point stiffness", a.k, "N/m", &a.k_ci),
                ]
            })));
        }
    }
    let bundle = json!({
        "resourceType": "Bundle",
        "id": format!("patient-{id}-record"),
        "type": "collection",
        "timestamp": rfc3339(db::now_ms()),
        "entry": entries
    });
    let mut r = axum::response::IntoResponse::into_response(Json(bundle));
    r.headers_mut().insert(
        axum::http::header::CONTENT_TYPE,
        axum::http::HeaderValue::from_static("application/fhir+json"),
    );
    Ok(r)
}
