//! `GET /patients/{id}/progress` (issue 13, item 3): how a patient is doing from one week to
//! the next — per TIL session the identified M, B, K with their 95 % intervals; per TOOL
//! session the minutes practised, pushes, tracking error (rms, max), peak hand force and
//! safety events (figures from its recording, `crate::clinic::progress`); per week the
//! sessions done against those prescribed. JSON for the dashboard's plots, or `?format=csv`
//! (one row per TIL axis or TOOL session) to download.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::patients::own_patient;
use super::rfc3339;
use crate::AppState;
use crate::auth::Caller;
use crate::clinic::progress::{Columns, PracticeFigures, PracticeScan};
use crate::clinic::{self, SessionKind, SessionState, plans};
use crate::db;
use crate::recording::Block;

/// Most TOOL sessions whose recordings one request scans (the newest).
pub const MAX_TOOL_SESSIONS: usize = 200;
/// Most weeks of adherence (the newest).
pub const MAX_WEEKS: usize = 52;

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct ProgressQuery {
    /// "json" (default) or "csv".
    pub format: Option<String>,
}

/// A confidence interval.
#[derive(Debug, Serialize, ToSchema)]
pub struct Ci {
    pub lo: f64,
    pub hi: f64,
}

/// One axis of a TIL session's identified arm impedance (the pooled estimate).
#[derive(Debug, Serialize, ToSchema)]
pub struct TilAxis {
    pub axis: String,
    pub m: f64,
    pub b: f64,
    pub k: f64,
    pub m_ci: Option<Ci>,
    pub b_ci: Option<Ci>,
    pub k_ci: Option<Ci>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct TilPoint {
    pub session_id: i64,
    pub started_at: String,
    pub axes: Vec<TilAxis>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ToolPoint {
    pub session_id: i64,
    pub started_at: String,
    pub state: SessionState,
    /// From start to end (or to now while running).
    pub minutes: f64,
    /// Recording figures; null without a recording of the reference channels.
    pub pushes: Option<u64>,
    pub tracking_rms_m: Option<f64>,
    pub tracking_max_m: Option<f64>,
    pub peak_force_n: Option<f64>,
    pub safety_events: i64,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct WeekPoint {
    /// Monday 00:00 UTC.
    pub week_start: String,
    /// Plan sessions of the week (not cancelled).
    pub prescribed: i64,
    /// TOOL sessions that ran.
    pub done: i64,
    /// done / prescribed; null when nothing was prescribed.
    pub adherence: Option<f64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ProgressOut {
    pub patient_id: i64,
    pub til: Vec<TilPoint>,
    pub tool: Vec<ToolPoint>,
    pub weeks: Vec<WeekPoint>,
}

fn ci(lo: Option<f64>, hi: Option<f64>) -> Option<Ci> {
    Some(Ci { lo: lo?, hi: hi? })
}

/// The figures of TOOL session `id` from its recording (on the blocking pool), if it has the
/// channels.
async fn figures(
    state: &AppState,
    id: i64,
    axes: Vec<String>,
) -> Result<Option<PracticeFigures>, ApiError> {
    let Some(layout) = db::recording_export::layout(&state.db, id).await? else {
        return Ok(None);
    };
    let names: Vec<String> = serde_json::from_str(&layout.channels)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("recording {id}: channel list: {e}")))?;
    let Ok(columns) = Columns::find(&names, &axes) else {
        return Ok(None);
    };
    let handover = (lar_core::control::HANDOVER_S * layout.sample_rate_hz).round() as u64;
    let db = state.db.clone();
    let handle = tokio::runtime::Handle::current();
    let f = tokio::task::spawn_blocking(move || {
        let mut scan = PracticeScan::new(columns, handover);
        let mut after = -1;
        loop {
            let page = handle.block_on(db::recording_export::blocks_after(&db, id, after, 64))?;
            let Some(last) = page.last() else {
                break;
            };
            after = last.seq;
            for row in &page {
                let block = Block::decode(&row.data)
                    .map_err(|e| anyhow::anyhow!("block {} of session {id}: {e}", row.seq))?;
                scan.push_block(&block);
            }
        }
        anyhow::Ok(scan.finish())
    })
    .await
    .map_err(|e| ApiError::Internal(anyhow::anyhow!("progress task: {e}")))??;
    Ok(Some(f))
}

pub(crate) async fn progress(
    state: &AppState,
    patient_id: i64,
    therapist_id: i64,
) -> Result<ProgressOut, ApiError> {
    let mut sessions: Vec<_> = clinic::sessions::list_for_therapist(&state.db, therapist_id)
        .await?
        .into_iter()
        .filter(|s| s.patient_id == patient_id && s.started_ms.is_some())
        .collect();
    sessions.sort_by_key(|s| s.started_ms);
    let safety = db::safety::list(
        &state.db,
        therapist_id,
        db::safety::Filter {
            patient_id: Some(patient_id),
            limit: 1000,
            ..Default::default()
        },
    )
    .await?;
    let now = db::now_ms();
    let mut til = Vec::new();
    let mut tool = Vec::new();
    let tool_total = sessions
        .iter()
        .filter(|s| s.kind == SessionKind::Tool)
        .count();
    let mut tool_seen = 0;
    for s in &sessions {
        let started = s.started_ms.unwrap_or(s.scheduled_start_ms);
        match s.kind {
            SessionKind::Til => {
                let axes: Vec<TilAxis> = db::identifications::for_session(&state.db, s.id)
                    .await?
                    .into_iter()
                    .filter(|i| i.method == "pooled")
                    .map(|i| TilAxis {
                        m_ci: ci(i.m_ci_lo, i.m_ci_hi),
                        b_ci: ci(i.b_ci_lo, i.b_ci_hi),
                        k_ci: ci(i.k_ci_lo, i.k_ci_hi),
                        axis: i.axis,
                        m: i.m,
                        b: i.b,
                        k: i.k,
                    })
                    .collect();
                if !axes.is_empty() {
                    til.push(TilPoint {
                        session_id: s.id,
                        started_at: rfc3339(started),
                        axes,
                    });
                }
            }
            SessionKind::Tool => {
                tool_seen += 1;
                let axes = db::tasks::by_id(&state.db, s.task_id)
                    .await?
                    .map(|t| t.axis_names())
                    .unwrap_or_default();
                let f = if tool_total - tool_seen < MAX_TOOL_SESSIONS {
                    figures(state, s.id, axes).await?
                } else {
                    None
                };
                let end = s.ended_ms.unwrap_or(now);
                tool.push(ToolPoint {
                    session_id: s.id,
                    started_at: rfc3339(started),
                    state: s.state,
                    minutes: ((end - started).max(0) as f64) / 60_000.0,
                    pushes: f.map(|f| f.pushes),
                    tracking_rms_m: f.map(|f| f.tracking_rms_m),
                    tracking_max_m: f.map(|f| f.tracking_max_m),
                    peak_force_n: f.map(|f| f.peak_force_n),
                    safety_events: safety.iter().filter(|e| e.session_id == Some(s.id)).count()
                        as i64,
                });
            }
        }
    }
    // Weeks from the first session or plan session to this week.
    let plan_first = db::plans::first_session_start(&state.db, patient_id).await?;
    let first = sessions
        .first()
        .and_then(|s| s.started_ms)
        .into_iter()
        .chain(plan_first)
        .min();
    let mut weeks = Vec::new();
    if let Some(first) = first {
        let (this_week, _) = plans::week_of(now);
        let (mut w, _) = plans::week_of(first.min(now));
        w = w.max(this_week - (MAX_WEEKS as i64 - 1) * 7 * 86_400_000);
        while w <= this_week {
            let (done, prescribed) =
                db::plans::week_counts(&state.db, patient_id, w, w + 7 * 86_400_000).await?;
            weeks.push(WeekPoint {
                week_start: rfc3339(w),
                prescribed,
                done,
                adherence: (prescribed > 0).then(|| done as f64 / prescribed as f64),
            });
            w += 7 * 86_400_000;
        }
    }
    Ok(ProgressOut {
        patient_id,
        til,
        tool,
        weeks,
    })
}

fn num(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

fn csv(p: &ProgressOut) -> String {
    let mut out = String::from(
        "kind,session_id,started_at,axis,m_kg,b_n_s_m,k_n_m,m_ci_lo,m_ci_hi,b_ci_lo,b_ci_hi,k_ci_lo,k_ci_hi,state,minutes,pushes,tracking_rms_m,tracking_max_m,peak_force_n,safety_events\n",
    );
    for t in &p.til {
        for a in &t.axes {
            let lo = |c: &Option<Ci>| num(c.as_ref().map(|c| c.lo));
            let hi = |c: &Option<Ci>| num(c.as_ref().map(|c| c.hi));
            out.push_str(&format!(
                "TIL,{},{},{},{},{},{},{},{},{},{},{},{},,,,,,,\n",
                t.session_id,
                t.started_at,
                a.axis,
                a.m,
                a.b,
                a.k,
                lo(&a.m_ci),
                hi(&a.m_ci),
                lo(&a.b_ci),
                hi(&a.b_ci),
                lo(&a.k_ci),
                hi(&a.k_ci)
            ));
        }
    }
    for t in &p.tool {
        out.push_str(&format!(
            "TOOL,{},{},,,,,,,,,,,{},{:.3},{},{},{},{},{}\n",
            t.session_id,
            t.started_at,
            t.state.as_str(),
            t.minutes,
            t.pushes.map(|n| n.to_string()).unwrap_or_default(),
            num(t.tracking_rms_m),
            num(t.tracking_max_m),
            num(t.peak_force_n),
            t.safety_events
        ));
    }
    out
}

/// How the patient is doing across sessions (JSON, or `?format=csv`).
#[utoipa::path(get, path = "/patients/{id}/progress", tag = "patients",
    params(("id" = i64, Path, description = "Patient id"), ProgressQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, description = "JSON, or CSV with ?format=csv",
            content((ProgressOut = "application/json"), (String = "text/csv"))),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)))]
pub async fn get_progress(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<ProgressQuery>,
) -> Result<Response, ApiError> {
    let as_csv = match q.format.as_deref() {
        None | Some("json") => false,
        Some("csv") => true,
        Some(other) => {
            return Err(ApiError::invalid(
                "format",
                format!("\"json\" or \"csv\", got {other:?}"),
            ));
        }
    };
    own_patient(
        &state,
        caller,
        id,
        "progress.read",
        "GET /api/v1/patients/{id}/progress",
    )
    .await?;
    let p = progress(&state, id, caller.therapist_id).await?;
    if as_csv {
        let mut r = csv(&p).into_response();
        r.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/csv; charset=utf-8"),
        );
        r.headers_mut().insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_str(&format!(
                "attachment; filename=\"patient-{id}-progress.csv\""
            ))
            .unwrap_or(HeaderValue::from_static("attachment")),
        );
        return Ok(r);
    }
    Ok(Json(p).into_response())
}
