//! Devices: a therapist registers the master agent of their own robot and a home agent per
//! patient. The agent's token is returned once; only its hash is stored.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::ApiJson;
use super::patients::own_patient;
use super::{rfc3339, text_field};
use crate::AppState;
use crate::auth::{AGENT_TOKEN_PREFIX, Caller, secret};
use crate::db;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum AgentRole {
    /// The patient's robot at home.
    Home,
    /// The therapist's robot.
    Master,
}

impl AgentRole {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Home => "home",
            Self::Master => "master",
        }
    }
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct NewAgent {
    pub name: String,
    pub role: AgentRole,
    /// Required for a home agent (one of the caller's patients), absent for a master agent.
    pub patient_id: Option<i64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct AgentOut {
    pub id: i64,
    pub name: String,
    /// "home" or "master".
    pub role: String,
    pub patient_id: Option<i64>,
    pub created_at: String,
    pub last_seen_at: Option<String>,
    /// Connected to the server now.
    pub online: bool,
    /// Smoothed round-trip time of the server's websocket pings to it, ms; null while offline
    /// or not yet measured.
    pub rtt_ms: Option<f64>,
    /// Share of those pings unanswered over the last 30 s, percent; null likewise.
    pub loss_percent: Option<f64>,
}

impl AgentOut {
    /// `a` with its link state from the hub.
    fn with_link(a: db::agents::Agent, hub: &crate::agents::AgentHub) -> Self {
        let link = hub.link(a.id);
        let q = link.unwrap_or_default();
        Self {
            online: link.is_some(),
            rtt_ms: q.rtt_ms,
            loss_percent: q.loss_percent,
            ..Self::from(a)
        }
    }
}

impl From<db::agents::Agent> for AgentOut {
    /// Offline, nothing measured (a freshly registered agent).
    fn from(a: db::agents::Agent) -> Self {
        Self {
            online: false,
            rtt_ms: None,
            loss_percent: None,
            id: a.id,
            name: a.name,
            role: a.role,
            patient_id: a.patient_id,
            created_at: rfc3339(a.created_ms),
            last_seen_at: a.last_seen_ms.map(rfc3339),
        }
    }
}

#[derive(Debug, Serialize, ToSchema)]
pub struct RegisteredAgent {
    pub agent: AgentOut,
    /// Shown once; the agent presents it to the server. Only its hash is stored.
    pub token: String,
}

/// The caller's agents.
#[utoipa::path(get, path = "/agents", tag = "agents",
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, body = Vec<AgentOut>), (status = 401, body = ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<Vec<AgentOut>>, ApiError> {
    let agents = db::agents::list_for_therapist(&state.db, caller.therapist_id).await?;
    Ok(Json(
        agents
            .into_iter()
            .map(|a| AgentOut::with_link(a, &state.agents))
            .collect(),
    ))
}

/// Register a device and receive its token (once).
#[utoipa::path(post, path = "/agents", tag = "agents", request_body = NewAgent,
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 201, body = RegisteredAgent), (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody), (status = 404, body = ErrorBody, description = "Patient not the caller's"),
        (status = 422, body = ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<NewAgent>,
) -> Result<(StatusCode, Json<RegisteredAgent>), ApiError> {
    let name = text_field("name", &req.name, 200)?;
    let patient_id = match (req.role, req.patient_id) {
        (AgentRole::Home, None) => {
            return Err(ApiError::invalid("patient_id", "required for a home agent"));
        }
        (AgentRole::Master, Some(_)) => {
            return Err(ApiError::invalid(
                "patient_id",
                "a master agent belongs to no patient",
            ));
        }
        (AgentRole::Home, Some(id)) => {
            own_patient(&state, caller, id, "agent.register", "POST /api/v1/agents").await?;
            Some(id)
        }
        (AgentRole::Master, None) => None,
    };
    let token = secret::generate(AGENT_TOKEN_PREFIX)?;
    let agent = db::agents::create(
        &state.db,
        caller.therapist_id,
        patient_id,
        &name,
        req.role.as_str(),
        &secret::hash(&token),
        db::now_ms(),
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(RegisteredAgent {
            agent: agent.into(),
            token,
        }),
    ))
}
