//! Live identification during a TIL session (issue 14): while the therapist is still on the
//! master, the session's recording is read as it is committed and the pooled estimator
//! (`lar_core::identify`, the prescription's estimator) is run on the recording so far, at most
//! every [`EstimateSettings::interval_ms`] (≤ 2 Hz): M, B, K per axis with their 95 %
//! intervals and the usable perturbations go to the therapist's dashboards (through
//! [`EstimateSink`]) and into a bounded in-memory history (`GET
//! /sessions/{id}/identification/live`). When the session stops, the whole recording is read
//! (after a short grace for the master's last uploads) and the last, `final` estimate is the
//! offline identification of that recording — the same function `lar identify` and the
//! identification job run, on the same samples.
//!
//! Why re-estimate on the record so far rather than update recursively: the thesis's
//! zero-phase filters (Savitzky-Golay + Butterworth filtfilt) and the pooled estimator's delay
//! search and cluster bootstrap are defined on the whole record, so every running estimate is
//! exactly what the offline estimator would say at that moment, and the last one is the offline
//! result itself. The cost grows with the record (≈ 10 ms per minute of data on this machine),
//! so the interval is stretched to 4× the last estimate's computing time when that is longer:
//! re-estimation never takes more than a quarter of a core per session. Estimates run on the
//! blocking pool; the recording moves into the computation and back, never copied.
//!
//! Owns: the per-session trackers and their histories. Must not touch: the estimator, HTTP,
//! the live fan-out (only [`EstimateSink`]). A server restarted during a TIL session resumes
//! its live identification from the stored recording ([`resume`]).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::db::Db;
use lar_core::identify::{IdentifyConfig, Method, identify_axis};
use tokio::sync::Notify;

use super::identification::{AxisData, RecordingReader};
use crate::clinic::estimates::{AxisEstimate, EstimateSettings, EstimateSink, LiveEstimate};
use crate::clinic::events::BoxFuture;
use crate::clinic::{ClinicEvent, Session, SessionKind, Subscriber};
use crate::db;

/// Most estimates kept per session (one hour at 2 Hz); beyond it every other one is dropped,
/// so a longer session's history keeps its whole span at half the density.
pub const MAX_HISTORY: usize = 7200;
/// Most sessions whose history is kept; the oldest finished one is forgotten first.
pub const MAX_SESSIONS: usize = 64;
/// After the stop: the final estimate waits until a read finds no new block (every
/// [`MIN_GRACE_POLL`]), at most this long, for the master's last uploads.
pub const MAX_GRACE: Duration = Duration::from_secs(10);
const MIN_GRACE_POLL: Duration = Duration::from_millis(500);

#[derive(Debug, Default)]
struct Track {
    history: Vec<LiveEstimate>,
    stop: Arc<Notify>,
    finished: bool,
    /// Order of creation, for eviction.
    serial: u64,
}

/// The live identification of every running TIL session: subscribed to the clinic's events.
#[derive(Debug)]
pub struct LiveIdentifier {
    db: Db,
    sink: Arc<dyn EstimateSink>,
    settings: EstimateSettings,
    tracks: Mutex<HashMap<i64, Track>>,
    next_serial: Mutex<u64>,
}

impl LiveIdentifier {
    pub fn new(db: Db, sink: Arc<dyn EstimateSink>, settings: EstimateSettings) -> Self {
        Self {
            db,
            sink,
            settings,
            tracks: Mutex::new(HashMap::new()),
            next_serial: Mutex::new(0),
        }
    }

    pub fn settings(&self) -> EstimateSettings {
        self.settings
    }

    /// The session's estimates so far, oldest first (empty when it has none).
    pub fn history(&self, session_id: i64) -> Vec<LiveEstimate> {
        self.tracks
            .lock()
            .ok()
            .and_then(|t| t.get(&session_id).map(|t| t.history.clone()))
            .unwrap_or_default()
    }

    /// Register a tracker for `session_id`; `None` when one exists already.
    fn register(&self, session_id: i64) -> Option<Arc<Notify>> {
        let serial = self.next_serial.lock().map_or(0, |mut n| {
            *n += 1;
            *n
        });
        let mut tracks = self.tracks.lock().ok()?;
        if tracks.contains_key(&session_id) {
            return None;
        }
        if tracks.len() >= MAX_SESSIONS {
            let oldest = tracks
                .iter()
                .filter(|(_, t)| t.finished)
                .min_by_key(|(_, t)| t.serial)
                .map(|(id, _)| *id);
            if let Some(id) = oldest {
                tracks.remove(&id);
            }
        }
        let track = Track {
            serial,
            ..Track::default()
        };
        let stop = track.stop.clone();
        tracks.insert(session_id, track);
        Some(stop)
    }

    fn record(&self, therapist_id: i64, estimate: LiveEstimate) {
        self.sink.publish_estimate(therapist_id, &estimate);
        if let Ok(mut tracks) = self.tracks.lock()
            && let Some(t) = tracks.get_mut(&estimate.session_id)
        {
            if t.history.len() >= MAX_HISTORY {
                let mut keep = false;
                t.history.retain(|_| {
                    keep = !keep;
                    keep
                });
            }
            t.finished |= estimate.is_final;
            t.history.push(estimate);
        }
    }

    fn finish(&self, session_id: i64) {
        if let Ok(mut tracks) = self.tracks.lock()
            && let Some(t) = tracks.get_mut(&session_id)
        {
            t.finished = true;
        }
    }

    /// Follow `session` until it stops (module docs).
    async fn track(self: Arc<Self>, session: Session, stop: Arc<Notify>) {
        let sid = session.id;
        // One replica estimates a session (the lease holder); the others' dashboards get its
        // frames over the cluster.
        let lease = match self.db.try_lease(db::live_identification_lease(sid)).await {
            Ok(Some(lease)) => lease,
            Ok(None) => return self.finish(sid),
            Err(e) => {
                tracing::warn!(session_id = sid, error = %e, "live identification: no lease");
                return self.finish(sid);
            }
        };
        self.track_leased(session, stop).await;
        lease.release().await;
    }

    async fn track_leased(self: &Arc<Self>, session: Session, stop: Arc<Notify>) {
        let sid = session.id;
        let axes = match db::tasks::by_id(&self.db, session.task_id).await {
            Ok(Some(task)) => task.axis_names(),
            Ok(None) => return self.finish(sid),
            Err(e) => {
                tracing::warn!(session_id = sid, error = %e, "live identification: no task");
                return self.finish(sid);
            }
        };
        let mut reader: Option<RecordingReader> = None;
        let mut interval = Duration::from_millis(self.settings.interval_ms);
        let mut estimated_samples = 0;
        loop {
            let stopped = tokio::select! {
                () = tokio::time::sleep(interval) => false,
                () = stop.notified() => true,
            };
            if stopped {
                break;
            }
            // Stopped on another replica (whose stop event this one does not hear).
            if let Ok(Some(s)) = db::sessions::get(&self.db, sid).await
                && s.state != "running"
            {
                break;
            }
            if let Err(e) = self.read(&mut reader, sid, &axes).await {
                tracing::warn!(session_id = sid, code = e.code, message = %e.message, "live identification stopped");
                return self.finish(sid);
            }
            let Some(r) = reader.take() else { continue };
            if r.samples() == estimated_samples {
                reader = Some(r);
                continue;
            }
            estimated_samples = r.samples();
            let (r, estimate, took) = self.estimate(r, sid, false).await;
            reader = r;
            let Some(estimate) = estimate else {
                return self.finish(sid);
            };
            self.record(session.therapist_id, estimate);
            interval = interval
                .max(Duration::from_millis(self.settings.interval_ms))
                .max(4 * took);
        }
        // Stopped: wait for the master's last uploads, then the final estimate.
        let deadline = Instant::now() + MAX_GRACE;
        let mut last = reader.as_ref().map_or(0, RecordingReader::samples);
        while Instant::now() < deadline {
            tokio::time::sleep(MIN_GRACE_POLL).await;
            if self.read(&mut reader, sid, &axes).await.is_err() {
                return self.finish(sid);
            }
            let now = reader.as_ref().map_or(0, RecordingReader::samples);
            if now == last && now > 0 {
                break;
            }
            last = now;
        }
        let Some(r) = reader else {
            return self.finish(sid);
        };
        if let (_, Some(estimate), _) = self.estimate(r, sid, true).await {
            self.record(session.therapist_id, estimate);
        }
        self.finish(sid);
    }

    /// Open the recording once it exists, then read what was committed since.
    async fn read(
        &self,
        reader: &mut Option<RecordingReader>,
        sid: i64,
        axes: &[String],
    ) -> Result<(), super::identification::JobError> {
        if reader.is_none() {
            *reader = RecordingReader::open(&self.db, sid, axes).await?;
        }
        if let Some(r) = reader.as_mut() {
            r.pull(&self.db).await?;
        }
        Ok(())
    }

    /// The estimate on the recording so far, on the blocking pool; the reader comes back.
    async fn estimate(
        &self,
        mut reader: RecordingReader,
        sid: i64,
        is_final: bool,
    ) -> (Option<RecordingReader>, Option<LiveEstimate>, Duration) {
        let samples = reader.samples();
        let data = std::mem::take(&mut reader.data);
        let (rate_hz, half_width) = (reader.rate_hz, self.settings.half_width);
        let started = Instant::now();
        let joined = tokio::task::spawn_blocking(move || {
            let e = estimate(sid, rate_hz, &data, samples, is_final, half_width);
            (data, e)
        })
        .await;
        let took = started.elapsed();
        match joined {
            Ok((data, e)) => {
                reader.data = data;
                (Some(reader), Some(e), took)
            }
            Err(e) => {
                tracing::error!(session_id = sid, error = %e, "live identification panicked");
                (None, None, took)
            }
        }
    }
}

/// Resume the live identification of every TIL session still running when the server
/// (re)starts: each tracker reads the recording from its start, so the history is rebuilt from
/// the data, not lost with the process.
pub async fn resume(identifier: &Arc<LiveIdentifier>) {
    let ids = match db::sessions::running_til_ids(&identifier.db).await {
        Ok(ids) => ids,
        Err(e) => {
            tracing::warn!(error = %e, "cannot list running TIL sessions");
            return;
        }
    };
    for id in ids {
        let session = match db::sessions::get(&identifier.db, id).await {
            Ok(Some(row)) => match Session::try_from(row) {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(session_id = id, error = %e, "cannot resume its live identification");
                    continue;
                }
            },
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!(session_id = id, error = %e, "cannot resume its live identification");
                continue;
            }
        };
        if let Some(stop) = identifier.register(id) {
            tokio::spawn(identifier.clone().track(session, stop));
        }
    }
}

/// The pooled estimate of every axis on `data` (an axis not yet identifiable says why).
pub(crate) fn estimate(
    session_id: i64,
    rate_hz: f64,
    data: &[AxisData],
    samples: u64,
    is_final: bool,
    half_width: f64,
) -> LiveEstimate {
    let started = Instant::now();
    let cfg = IdentifyConfig::default();
    let axes = data
        .iter()
        .map(|a| {
            match identify_axis(
                &a.name,
                &a.position_m,
                &a.force_n,
                rate_hz,
                Method::Pooled,
                &cfg,
            ) {
                Ok(id) => AxisEstimate::identified(&a.name, &id),
                Err(e) => AxisEstimate::waiting(&a.name, e.to_string()),
            }
        })
        .collect();
    LiveEstimate::new(
        session_id,
        samples,
        rate_hz,
        is_final,
        half_width,
        axes,
        started.elapsed().as_secs_f64() * 1e3,
    )
}

impl Subscriber for Arc<LiveIdentifier> {
    fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a> {
        Box::pin(async move {
            match event {
                ClinicEvent::SessionStarted { session } if session.kind == SessionKind::Til => {
                    if let Some(stop) = self.register(session.id) {
                        tokio::spawn(self.clone().track(session.clone(), stop));
                    }
                }
                ClinicEvent::SessionStopped { session, .. } => {
                    let stop = self
                        .tracks
                        .lock()
                        .ok()
                        .and_then(|t| t.get(&session.id).map(|t| t.stop.clone()));
                    if let Some(stop) = stop {
                        stop.notify_one();
                    }
                }
                _ => {}
            }
        })
    }
}
