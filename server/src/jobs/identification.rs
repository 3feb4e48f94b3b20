//! The learn step of learn-and-replay: a finished TIL session's recording → the therapist's
//! arm impedance per task axis (thesis 3.3, 4.3; pooled estimator for the prescription, the
//! thesis method's window sweep (Fig. 3.6) kept for the dashboard) → the desired impedance Z_d
//! ((3.23) / (4.46)) at the thesis operating point (Table 3.2; section 4.5.1) → a passive MSD
//! with ζ ≥ [`ZETA_MIN`] ((4.58)–(4.59)) → the absolute-stability verdict of the teleoperator's
//! gains (chapter 5, Llewellyn (5.5) with passive terminations) → a *proposed* prescription
//! awaiting the therapist's approval.
//!
//! One job per session (`identification_jobs`): requesting it again while pending or done does
//! nothing, so nothing is duplicated; a failed job may be requested again. Failures carry a
//! stable code: `no_recording`, `recording_layout`, `recording_gap`, `identification_failed`,
//! `derivation_failed`, `prescription_rejected`, `internal`.

use lar_core::LarError;
use lar_core::cases::channels;
use lar_core::cases::desired_impedance::{OneDofCase, TwoDofCase, one_dof, two_dof};
use lar_core::identify::{IdentifyConfig, pooled_estimate, prepare_axis, thesis_method};
use lar_core::teleop::Msd;
use serde_json::{Value, json};

use crate::AppState;
use crate::db;
use crate::http::prescriptions::{AxisImpedance, ZETA_MIN, validate_axes};
use crate::recording::Block;

/// Blocks read from the database per query while loading a recording.
const PAGE: i64 = 64;

/// Why a job failed: a stable code, a message for the therapist, the field if any.
#[derive(Debug, Clone, PartialEq)]
pub struct JobError {
    pub code: &'static str,
    pub message: String,
    pub field: Option<String>,
}

impl JobError {
    fn new(code: &'static str, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            field: None,
        }
    }

    fn lar(code: &'static str, e: &LarError) -> Self {
        Self {
            code,
            message: e.to_string(),
            field: e.field().map(str::to_owned),
        }
    }
}

impl From<sqlx::Error> for JobError {
    fn from(e: sqlx::Error) -> Self {
        tracing::error!(error = %e, "identification job: database");
        Self::new("internal", "internal error")
    }
}

/// Claim the job of `session_id` and start it if it was not pending or done. Returns whether
/// a run was started.
pub async fn request(state: &AppState, session_id: i64) -> sqlx::Result<bool> {
    let claimed = db::identification_jobs::claim(&state.db, session_id, db::now_ms()).await?;
    if claimed {
        spawn(state.clone(), session_id);
    }
    Ok(claimed)
}

/// Run the (already claimed, pending) job of `session_id` in the background.
pub fn spawn(state: AppState, session_id: i64) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        if let Err(e) = run(&state, session_id).await {
            tracing::warn!(session_id, code = e.code, message = %e.message, "identification job failed");
            if let Err(db_err) = db::identification_jobs::fail(
                &state.db,
                session_id,
                e.code,
                &e.message,
                e.field.as_deref(),
                db::now_ms(),
            )
            .await
            {
                tracing::error!(session_id, error = %db_err, "cannot record the job failure");
            }
        }
    })
}

/// One axis's recorded signals.
#[derive(Debug, Clone)]
struct AxisData {
    name: String,
    position_m: Vec<f64>,
    force_n: Vec<f64>,
}

/// What the blocking computation returns.
#[derive(Debug)]
struct Computed {
    rows: Vec<(db::identifications::Identification, bool, Value)>,
    reduced: Vec<AxisImpedance>,
    z_d: Value,
    stability: Value,
}

async fn run(state: &AppState, session_id: i64) -> Result<(), JobError> {
    let Some(session) = db::sessions::get(&state.db, session_id).await? else {
        return Err(JobError::new("internal", "session vanished"));
    };
    let Some(task) = db::tasks::by_id(&state.db, session.task_id).await? else {
        return Err(JobError::new("internal", "task vanished"));
    };
    let axes = task.axis_names();
    let (rate_hz, data) = load(state, session_id, &axes).await?;
    let task_code = task.code.clone();
    let computed =
        tokio::task::spawn_blocking(move || compute(session_id, rate_hz, &data, &task_code))
            .await
            .map_err(|e| {
                tracing::error!(error = %e, "identification job panicked");
                JobError::new("internal", "internal error")
            })??;
    let now = db::now_ms();
    for (row, reliable, details) in &computed.rows {
        let id = db::identifications::upsert(&state.db, row, now).await?;
        db::identification_jobs::set_details(&state.db, id, *reliable, &details.to_string())
            .await?;
    }
    let (passive, zeta_min) = validate_axes(&axes, &computed.reduced).map_err(|e| JobError {
        code: "prescription_rejected",
        message: format!("the reduced impedance is not prescribable: {e}"),
        field: None,
    })?;
    let impedance = serde_json::to_string(&computed.reduced)
        .map_err(|_| JobError::new("internal", "internal error"))?;
    let z_d = computed.z_d.to_string();
    let derivation = json!({ "z_d": computed.z_d, "stability": computed.stability }).to_string();
    let new = db::prescriptions::NewPrescription {
        patient_id: session.patient_id,
        task_id: task.id,
        impedance: &impedance,
        z_d: Some(&z_d),
        source_session_id: Some(session_id),
        passive,
        zeta_min,
        created_by: session.therapist_id,
    };
    db::identification_jobs::finish_with_prescription(
        &state.db,
        session_id,
        &new,
        &derivation,
        now,
    )
    .await?;
    Ok(())
}

/// Read the whole recording, checking its layout and that the blocks are contiguous.
async fn load(
    state: &AppState,
    session_id: i64,
    axes: &[String],
) -> Result<(f64, Vec<AxisData>), JobError> {
    let Some(layout) = db::recording_export::layout(&state.db, session_id).await? else {
        return Err(JobError::new(
            "no_recording",
            "the session has no recording",
        ));
    };
    let names: Vec<String> = serde_json::from_str(&layout.channels).map_err(|_| {
        JobError::new(
            "recording_layout",
            "the channel list is not a JSON array of names",
        )
    })?;
    let axis_refs: Vec<&str> = axes.iter().map(String::as_str).collect();
    let cols = channels::axis_columns(&names, &axis_refs).map_err(|missing| JobError {
        code: "recording_layout",
        message: format!(
            "the recording has no channel `{missing}` (channels: {})",
            names.join(", ")
        ),
        field: Some(missing),
    })?;
    let mut data: Vec<AxisData> = axes
        .iter()
        .map(|a| AxisData {
            name: a.clone(),
            position_m: Vec::new(),
            force_n: Vec::new(),
        })
        .collect();
    let mut after = -1;
    let mut next_sample: Option<u64> = None;
    loop {
        let page = db::recording_export::blocks_after(&state.db, session_id, after, PAGE).await?;
        let Some(last) = page.last() else { break };
        after = last.seq;
        for row in &page {
            let block = Block::decode(&row.data).map_err(|e| {
                JobError::new("recording_layout", format!("block {}: {e}", row.seq))
            })?;
            if block.columns.len() != names.len() {
                return Err(JobError::new(
                    "recording_layout",
                    format!(
                        "block {} has {} channels, the recording {}",
                        row.seq,
                        block.columns.len(),
                        names.len()
                    ),
                ));
            }
            if let Some(expected) = next_sample
                && block.first_sample != expected
            {
                return Err(JobError::new(
                    "recording_gap",
                    format!(
                        "block {} starts at sample {}, expected {expected}",
                        row.seq, block.first_sample
                    ),
                ));
            }
            next_sample = Some(block.first_sample + block.n_samples() as u64);
            for (axis, &(p, f)) in data.iter_mut().zip(&cols) {
                axis.position_m.extend_from_slice(&block.columns[p]);
                axis.force_n.extend_from_slice(&block.columns[f]);
            }
        }
    }
    if next_sample.is_none() {
        return Err(JobError::new(
            "no_recording",
            "the recording has no samples",
        ));
    }
    Ok((layout.sample_rate_hz, data))
}

fn finite_or_none(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// The heavy part, on the blocking pool.
fn compute(
    session_id: i64,
    rate_hz: f64,
    data: &[AxisData],
    task_code: &str,
) -> Result<Computed, JobError> {
    let cfg = IdentifyConfig::default();
    let mut rows = Vec::new();
    let mut arms = Vec::new();
    for axis in data {
        let (kin, onsets) =
            prepare_axis(&axis.name, &axis.position_m, &axis.force_n, rate_hz, &cfg)
                .map_err(|e| JobError::lar("identification_failed", &e))?;
        let pooled = pooled_estimate(&axis.name, &kin, &onsets, &cfg.pooled)
            .map_err(|e| JobError::lar("identification_failed", &e))?;
        let r = &pooled.result;
        let row = |method: &str, r: &lar_core::identify::AxisIdentification| {
            let first = r.onsets_s.first().copied().unwrap_or(0.0);
            let last = r.onsets_s.last().copied().unwrap_or(0.0);
            db::identifications::Identification {
                id: 0,
                session_id,
                axis: axis.name.clone(),
                method: method.to_owned(),
                m: r.m,
                b: r.b,
                k: r.k,
                m_ci_lo: finite_or_none(r.ci95.m[0]),
                m_ci_hi: finite_or_none(r.ci95.m[1]),
                b_ci_lo: finite_or_none(r.ci95.b[0]),
                b_ci_hi: finite_or_none(r.ci95.b[1]),
                k_ci_lo: finite_or_none(r.ci95.k[0]),
                k_ci_hi: finite_or_none(r.ci95.k[1]),
                ci_level: Some(0.95),
                window_start_s: first,
                window_end_s: last + f64::from(r.window_ms.max(1)) / 1000.0,
                vaf_percent: r.vaf,
                created_ms: 0,
            }
        };
        let details = json!({
            "window_ms": r.window_ms,
            "n_positive": r.n_positive,
            "n_total": r.n_total,
            "onsets_s": r.onsets_s,
            "correction_delay_s": pooled.correction_delay_s,
            "correction_stiffness_n_m": pooled.correction_stiffness_n_m,
            "condition": finite_or_none(pooled.condition),
        });
        rows.push((row("pooled", r), r.reliable, details));
        // The thesis method, for its Fig. 3.6 sweep table; it may find no admissible window.
        match thesis_method(&axis.name, &kin, &onsets, &cfg) {
            Ok(t) => {
                let details = json!({
                    "window_ms": t.result.window_ms,
                    "n_positive": t.result.n_positive,
                    "n_total": t.result.n_total,
                    "onsets_s": t.result.onsets_s,
                    "selected_window_ms": t.sweep.table[t.selected].window_ms,
                    "sweep": t.sweep.table,
                });
                rows.push((row("thesis", &t.result), t.result.reliable, details));
            }
            Err(e) => {
                tracing::info!(session_id, axis = %axis.name, error = %e, "thesis method found no window")
            }
        }
        arms.push(Msd {
            m: r.m,
            b: r.b,
            k: r.k,
        });
    }
    let derivation_err = |e: LarError| JobError::lar("derivation_failed", &e);
    let (z_d, reduced, stability) = match (task_code, arms.as_slice()) {
        (_, [arm]) => {
            let z = one_dof(&OneDofCase::thesis_screwdriving(*arm, ZETA_MIN))
                .map_err(derivation_err)?;
            let reduced = vec![axis_from(&data[0].name, &z["desired"])?];
            let verdict = lar_core::cases::stability::evaluate_value(&json!({
                "network": {"kind": "dfr-1dof"},
                "terminations": [{"kind": "passive"}, {"kind": "passive"}],
            }))
            .map_err(derivation_err)?;
            let stability = json!({
                "network": "dfr-1dof (Table 3.2)",
                "terminations": "passive",
                "llewellyn": verdict["llewellyn"],
                "series_shunt": verdict["series_shunt"],
            });
            (z, reduced, stability)
        }
        (_, [x, y]) => {
            let z = two_dof(&TwoDofCase::thesis_peg_in_hole(*x, *y, ZETA_MIN))
                .map_err(derivation_err)?;
            let reduced = vec![
                axis_from(&data[0].name, &z["desired"]["x"])?,
                axis_from(&data[1].name, &z["desired"]["y"])?,
            ];
            let stability = json!({
                "network": null,
                "assessed": false,
                "reason": "no 2-DOF teleoperator network model for chapter 5's criteria",
            });
            (z, reduced, stability)
        }
        _ => return Err(JobError::new("internal", "task with no axes")),
    };
    Ok(Computed {
        rows,
        reduced,
        z_d,
        stability,
    })
}

fn axis_from(axis: &str, desired: &Value) -> Result<AxisImpedance, JobError> {
    let get = |k: &str| {
        desired[k]
            .as_f64()
            .ok_or_else(|| JobError::new("derivation_failed", format!("reduction gave no `{k}`")))
    };
    Ok(AxisImpedance {
        axis: axis.to_owned(),
        m: get("m")?,
        b: get("b")?,
        k: get("k")?,
    })
}
