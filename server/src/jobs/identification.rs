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
use lar_core::cases::desired_impedance::{
    DesiredImpedance, OneDofCase, ReducedMsd, TwoDofCase, one_dof, two_dof,
};
use lar_core::cases::stability::{StabilityCase, VerdictReport, analyze_case};
use lar_core::identify::{
    AxisIdentification, IdentifyConfig, SweepRow, pooled_estimate, prepare_axis, thesis_method,
};
use lar_core::teleop::Msd;
use serde::Serialize;

use crate::clinic::events::BoxFuture;
use crate::clinic::prescriptions::{AxisImpedance, ZETA_MIN, validate_axes};
use crate::clinic::{ClinicEvent, Outcome, SessionKind, Subscriber};
use crate::db;
use crate::db::Db;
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

/// The learn step's subscription to the clinic: a completed TIL session is queued for
/// identification when it stops. The stop itself has happened; a job that cannot be queued
/// now can be requested again with `POST /sessions/{id}/identify`.
#[derive(Debug)]
pub struct Trigger {
    pub db: Db,
}

impl Subscriber for Trigger {
    fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a> {
        Box::pin(async move {
            if let ClinicEvent::SessionStopped {
                session,
                outcome: Outcome::Completed,
            } = event
                && session.kind == SessionKind::Til
                && let Err(e) = request(&self.db, session.id).await
            {
                tracing::error!(session_id = session.id, error = %e, "cannot queue the identification job");
            }
        })
    }
}

/// Claim the job of `session_id` and start it if it was not pending or done. Returns whether
/// a run was started.
pub async fn request(db: &Db, session_id: i64) -> sqlx::Result<bool> {
    let claimed = db::identification_jobs::claim(db, session_id, db::now_ms()).await?;
    if claimed {
        spawn(db.clone(), session_id);
    }
    Ok(claimed)
}

/// Tries, [`LEASE_RETRY`] apart, to take a job's lease before leaving it to its holder.
const LEASE_TRIES: u32 = 20;
const LEASE_RETRY: std::time::Duration = std::time::Duration::from_millis(250);

/// Run the (already claimed, pending) job of `session_id` in the background, on one replica:
/// a replica that cannot take the job's lease leaves it to the one that holds it (which
/// finishes it, or dies and releases it; the job stays pending and the next replica to start
/// resumes it).
pub fn spawn(db: Db, session_id: i64) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        // The holder may be just finishing an earlier run of this job (a re-request right
        // after it failed): wait a little for its lease before leaving the job to it.
        let mut lease = None;
        for _ in 0..LEASE_TRIES {
            match db.try_lease(db::identification_lease(session_id)).await {
                Ok(Some(l)) => {
                    lease = Some(l);
                    break;
                }
                Ok(None) => tokio::time::sleep(LEASE_RETRY).await,
                Err(e) => {
                    tracing::warn!(session_id, error = %e, "cannot take the identification job's lease");
                    return;
                }
            }
        }
        let Some(lease) = lease else {
            tracing::info!(session_id, "identification job runs on another replica");
            return;
        };
        let result = run(&db, session_id).await;
        if let Err(e) = result {
            tracing::warn!(session_id, code = e.code, message = %e.message, "identification job failed");
            if let Err(db_err) = db::identification_jobs::fail(
                &db,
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
        lease.release().await;
    })
}

/// One axis's recorded signals.
#[derive(Debug, Clone)]
pub(crate) struct AxisData {
    pub name: String,
    pub position_m: Vec<f64>,
    pub force_n: Vec<f64>,
}

/// The `details` of a pooled identification row.
#[derive(Debug, Serialize)]
struct PooledDetails {
    window_ms: u32,
    n_positive: usize,
    n_total: usize,
    onsets_s: Vec<f64>,
    correction_delay_s: Option<f64>,
    correction_stiffness_n_m: Option<f64>,
    condition: Option<f64>,
}

/// The `details` of a thesis-method identification row: with its Fig. 3.6 sweep table.
#[derive(Debug, Serialize)]
struct ThesisDetails {
    window_ms: u32,
    n_positive: usize,
    n_total: usize,
    onsets_s: Vec<f64>,
    selected_window_ms: u32,
    sweep: Vec<SweepRow>,
}

/// The `details` column of an identification row (JSON, by method).
#[derive(Debug, Serialize)]
#[serde(untagged)]
enum Details {
    Pooled(PooledDetails),
    Thesis(ThesisDetails),
}

/// The stability verdict filed with the derivation.
#[derive(Debug, Serialize)]
#[serde(untagged)]
enum StabilityVerdict {
    /// 1-DOF: Llewellyn (5.5) and the series-shunt criterion on the Table 3.2 DFR teleoperator
    /// with passive terminations.
    Assessed {
        network: &'static str,
        terminations: &'static str,
        llewellyn: Box<VerdictReport>,
        series_shunt: Box<VerdictReport>,
    },
    /// 2-DOF: no network model (`network` is JSON `null`).
    NotAssessed {
        network: Option<&'static str>,
        assessed: bool,
        reason: &'static str,
    },
}

/// The job's `derivation`: `{z_d, stability}`.
#[derive(Debug, Serialize)]
struct Derivation<'a> {
    z_d: &'a DesiredImpedance,
    stability: &'a StabilityVerdict,
}

/// What the blocking computation returns.
#[derive(Debug)]
struct Computed {
    rows: Vec<(db::identifications::Identification, bool, Details)>,
    reduced: Vec<AxisImpedance>,
    z_d: DesiredImpedance,
    stability: StabilityVerdict,
}

fn to_json<T: Serialize>(value: &T) -> Result<String, JobError> {
    serde_json::to_string(value).map_err(|e| {
        tracing::error!(error = %e, "identification job: serialising");
        JobError::new("internal", "internal error")
    })
}

async fn run(db: &Db, session_id: i64) -> Result<(), JobError> {
    let Some(session) = db::sessions::get(db, session_id).await? else {
        return Err(JobError::new("internal", "session vanished"));
    };
    let Some(task) = db::tasks::by_id(db, session.task_id).await? else {
        return Err(JobError::new("internal", "task vanished"));
    };
    let axes = task.axis_names();
    let (rate_hz, data) = load(db, session_id, &axes).await?;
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
        let id = db::identifications::upsert(db, row, now).await?;
        db::identification_jobs::set_details(db, id, *reliable, &to_json(details)?).await?;
    }
    let (passive, zeta_min) = validate_axes(&axes, &computed.reduced).map_err(|e| JobError {
        code: "prescription_rejected",
        message: format!("the reduced impedance is not prescribable: {e}"),
        field: None,
    })?;
    let impedance = to_json(&computed.reduced)?;
    let z_d = to_json(&computed.z_d)?;
    let derivation = to_json(&Derivation {
        z_d: &computed.z_d,
        stability: &computed.stability,
    })?;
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
    db::identification_jobs::finish_with_prescription(db, session_id, &new, &derivation, now)
        .await?;
    Ok(())
}

/// Read the whole recording, checking its layout and that the blocks are contiguous.
async fn load(db: &Db, session_id: i64, axes: &[String]) -> Result<(f64, Vec<AxisData>), JobError> {
    let Some(mut reader) = RecordingReader::open(db, session_id, axes).await? else {
        return Err(JobError::new(
            "no_recording",
            "the session has no recording",
        ));
    };
    reader.pull(db).await?;
    if reader.samples() == 0 {
        return Err(JobError::new(
            "no_recording",
            "the recording has no samples",
        ));
    }
    Ok((reader.rate_hz, reader.data))
}

/// A session's recording, read block by block in order, its layout and contiguity checked:
/// [`Self::pull`] appends what has been committed since the last call (the job reads the
/// recording once, the live identification as it grows).
#[derive(Debug)]
pub(crate) struct RecordingReader {
    session_id: i64,
    n_channels: usize,
    /// (position, force) column of each axis.
    cols: Vec<(usize, usize)>,
    pub rate_hz: f64,
    pub data: Vec<AxisData>,
    after_seq: i64,
    next_sample: Option<u64>,
}

impl RecordingReader {
    /// `None` while the session has no recording; an error when its layout lacks an axis.
    pub async fn open(db: &Db, session_id: i64, axes: &[String]) -> Result<Option<Self>, JobError> {
        let Some(layout) = db::recording_export::layout(db, session_id).await? else {
            return Ok(None);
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
        Ok(Some(Self {
            session_id,
            n_channels: names.len(),
            cols,
            rate_hz: layout.sample_rate_hz,
            data: axes
                .iter()
                .map(|a| AxisData {
                    name: a.clone(),
                    position_m: Vec::new(),
                    force_n: Vec::new(),
                })
                .collect(),
            after_seq: -1,
            next_sample: None,
        }))
    }

    /// Samples read so far.
    pub fn samples(&self) -> u64 {
        self.data.first().map_or(0, |a| a.position_m.len() as u64)
    }

    /// Append every block committed after the last one read; returns how many were read.
    pub async fn pull(&mut self, db: &Db) -> Result<usize, JobError> {
        let mut read = 0;
        loop {
            let page =
                db::recording_export::blocks_after(db, self.session_id, self.after_seq, PAGE)
                    .await?;
            let Some(last) = page.last() else {
                return Ok(read);
            };
            self.after_seq = last.seq;
            read += page.len();
            for row in &page {
                let block = Block::decode(&row.data).map_err(|e| {
                    JobError::new("recording_layout", format!("block {}: {e}", row.seq))
                })?;
                if block.columns.len() != self.n_channels {
                    return Err(JobError::new(
                        "recording_layout",
                        format!(
                            "block {} has {} channels, the recording {}",
                            row.seq,
                            block.columns.len(),
                            self.n_channels
                        ),
                    ));
                }
                if let Some(expected) = self.next_sample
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
                self.next_sample = Some(block.first_sample + block.n_samples() as u64);
                for (axis, &(p, f)) in self.data.iter_mut().zip(&self.cols) {
                    axis.position_m.extend_from_slice(&block.columns[p]);
                    axis.force_n.extend_from_slice(&block.columns[f]);
                }
            }
        }
    }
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
        let row = |method: &str, r: &AxisIdentification| {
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
        let details = Details::Pooled(PooledDetails {
            window_ms: r.window_ms,
            n_positive: r.n_positive,
            n_total: r.n_total,
            onsets_s: r.onsets_s.clone(),
            correction_delay_s: pooled.correction_delay_s,
            correction_stiffness_n_m: pooled.correction_stiffness_n_m,
            condition: finite_or_none(pooled.condition),
        });
        rows.push((row("pooled", r), r.reliable, details));
        // The thesis method, for its Fig. 3.6 sweep table; it may find no admissible window.
        match thesis_method(&axis.name, &kin, &onsets, &cfg) {
            Ok(t) => {
                let filed = row("thesis", &t.result);
                let details = Details::Thesis(ThesisDetails {
                    window_ms: t.result.window_ms,
                    n_positive: t.result.n_positive,
                    n_total: t.result.n_total,
                    selected_window_ms: t.sweep.table[t.selected].window_ms,
                    onsets_s: t.result.onsets_s,
                    sweep: t.sweep.table,
                });
                rows.push((filed, t.result.reliable, details));
            }
            Err(e) => {
                tracing::info!(session_id, axis = %axis.name, error = %e, "thesis method found no window")
            }
        }
        arms.push(Msd::new(r.m, r.b, r.k));
    }
    let derivation_err = |e: LarError| JobError::lar("derivation_failed", &e);
    let (z_d, reduced, stability) = match (task_code, arms.as_slice()) {
        (_, [arm]) => {
            let z = one_dof(&OneDofCase::thesis_screwdriving(*arm, ZETA_MIN))
                .map_err(derivation_err)?;
            let reduced = vec![axis_from(&data[0].name, &z.desired)?];
            let verdict =
                analyze_case(&StabilityCase::dfr_1dof_passive()).map_err(derivation_err)?;
            let stability = StabilityVerdict::Assessed {
                network: "dfr-1dof (Table 3.2)",
                terminations: "passive",
                llewellyn: Box::new(verdict.llewellyn),
                series_shunt: Box::new(verdict.series_shunt),
            };
            (DesiredImpedance::OneDof(z), reduced, stability)
        }
        (_, [x, y]) => {
            let z = two_dof(&TwoDofCase::thesis_peg_in_hole(*x, *y, ZETA_MIN))
                .map_err(derivation_err)?;
            let reduced = vec![
                axis_from(&data[0].name, &z.desired.x)?,
                axis_from(&data[1].name, &z.desired.y)?,
            ];
            let stability = StabilityVerdict::NotAssessed {
                network: None,
                assessed: false,
                reason: "no 2-DOF teleoperator network model for chapter 5's criteria",
            };
            (DesiredImpedance::TwoDof(z), reduced, stability)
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

/// The reduced MSD of one axis as a prescription axis (a non-finite value is a failed
/// derivation).
fn axis_from(axis: &str, desired: &ReducedMsd) -> Result<AxisImpedance, JobError> {
    let z = desired.msd();
    if let Some((name, _)) = [("m", z.m_kg), ("b", z.b_n_s_m), ("k", z.k_n_m)]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
    {
        return Err(JobError::new(
            "derivation_failed",
            format!("reduction gave no `{name}`"),
        ));
    }
    Ok(AxisImpedance::new(axis, z))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(text: &str) -> Vec<String> {
        let v: serde_json::Value = serde_json::from_str(text).expect("JSON");
        v.as_object().expect("object").keys().cloned().collect()
    }

    #[test]
    fn the_filed_json_keeps_its_keys_and_order() {
        let verdict = analyze_case(&StabilityCase::dfr_1dof_passive()).expect("analyses");
        let assessed = StabilityVerdict::Assessed {
            network: "dfr-1dof (Table 3.2)",
            terminations: "passive",
            llewellyn: Box::new(verdict.llewellyn.clone()),
            series_shunt: Box::new(verdict.series_shunt.clone()),
        };
        let text = to_json(&assessed).expect("JSON");
        assert_eq!(
            keys(&text),
            ["network", "terminations", "llewellyn", "series_shunt"]
        );
        let llewellyn = serde_json::to_string(&verdict.llewellyn).expect("JSON");
        assert!(text.contains(&format!(r#""llewellyn":{llewellyn}"#)));
        let not = StabilityVerdict::NotAssessed {
            network: None,
            assessed: false,
            reason: "why",
        };
        assert_eq!(
            to_json(&not).expect("JSON"),
            r#"{"network":null,"assessed":false,"reason":"why"}"#
        );
        let pooled = Details::Pooled(PooledDetails {
            window_ms: 300,
            n_positive: 2,
            n_total: 3,
            onsets_s: vec![1.5],
            correction_delay_s: None,
            correction_stiffness_n_m: Some(10.0),
            condition: None,
        });
        assert_eq!(
            to_json(&pooled).expect("JSON"),
            r#"{"window_ms":300,"n_positive":2,"n_total":3,"onsets_s":[1.5],"correction_delay_s":null,"correction_stiffness_n_m":10.0,"condition":null}"#
        );
        let thesis = Details::Thesis(ThesisDetails {
            window_ms: 300,
            n_positive: 2,
            n_total: 3,
            onsets_s: vec![],
            selected_window_ms: 300,
            sweep: vec![],
        });
        assert_eq!(
            to_json(&thesis).expect("JSON"),
            r#"{"window_ms":300,"n_positive":2,"n_total":3,"onsets_s":[],"selected_window_ms":300,"sweep":[]}"#
        );
    }
}
