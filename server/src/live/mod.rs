//! Live view for dashboards (`GET /api/v1/live/ws`, cookie or bearer authenticated like the
//! REST API): decimated telemetry (≤ [`LiveSettings::max_rate_hz`] per signal), session state
//! changes, agent state, safety events, agent online/offline, agent link quality (RTT, loss) and
//! the live identification's running estimates of TIL sessions — each client sees only its
//! therapist's sessions and agents.
//!
//! **Slow-consumer policy.** Every client has a bounded queue of
//! [`LiveSettings::queue_capacity`] frames. When it is full, the oldest *telemetry*,
//! `agent_link` or running `identification` frame in it is dropped (stale figures are worthless) and counted in
//! `tandem_live_dropped_frames_total`; events (state, safety, presence) are never dropped: a
//! client whose full queue holds only events is disconnected and counted in
//! `tandem_live_slow_disconnects_total` (it reconnects and reloads state over REST).
//!
//! Frames are serialised once and shared (`Arc<str>`) by every client they go to. The queue
//! locks are `std::sync::Mutex`es held for a push or pop only, never across `.await`.
//!
//! **Initial snapshot.** Right after `hello` a client gets one `snapshot` frame with the
//! current state: its therapist's agents (online now, last reported state), running sessions
//! and unacknowledged safety events ([`snapshot`], read from the database and the hubs). The
//! client is registered *before* the snapshot is read, so nothing that happens meanwhile is
//! lost; such an event may appear both in the snapshot and in a following frame (clients
//! deduplicate safety events by `id`).
//!
//! Owns: fan-out, the snapshot, and the [`SessionFeed`] subscribed to the clinic's events.
//! Must not touch: writes to storage (callers pass what happened), the agent protocol or the
//! agent hub (presence comes through [`AgentPresence`]), HTTP types (the upgrade is
//! `crate::http::live`'s).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

pub mod foxglove;

use axum::extract::ws::{Message, WebSocket};
use futures_util::{SinkExt, StreamExt};
use lar_core::protocol::link::TelemetryFrame;
use serde::Serialize;
use tokio::sync::Notify;

use crate::clinic::estimates::{EstimateSink, LiveEstimate};
use crate::clinic::events::BoxFuture;
use crate::clinic::safety::SafetyEvent as SafetyEventOut;
use crate::clinic::{ClinicEvent, Session, SessionKind, SessionState, Subscriber};
use crate::db;
use crate::metrics::Metrics;

/// Whether an agent is connected and how its link measures (RTT ms, loss %; `None` until
/// measured): what the snapshot needs of the agent link, which implements it
/// (`crate::agents::AgentHub`) — the live view does not import the link.
pub trait AgentPresence: Send + Sync + std::fmt::Debug {
    fn is_online(&self, agent_id: i64) -> bool;
    fn link(&self, agent_id: i64) -> (Option<f64>, Option<f64>);
}

/// Where the hub also sends every frame it publishes, for the dashboards of the other replicas
/// of the clinic (`crate::cluster`, over NATS). Called on the publishing thread: it must not
/// block (queue and return).
pub trait LiveRelay: Send + Sync + std::fmt::Debug {
    fn relay(&self, therapist_id: i64, frame: &str, droppable: bool);
}

/// What a live connection needs: the database (snapshot), the hub, the agents' presence and
/// the server's shutdown signal.
#[derive(Clone, Debug)]
pub struct LiveContext {
    pub db: crate::db::Db,
    pub live: Arc<LiveHub>,
    pub presence: Arc<dyn AgentPresence>,
    pub shutdown: tokio::sync::watch::Receiver<bool>,
}

/// The live view's subscription to the clinic: a session's state change goes to its
/// therapist's dashboards as a `session_state` frame.
#[derive(Debug)]
pub struct SessionFeed {
    pub live: Arc<LiveHub>,
}

impl Subscriber for SessionFeed {
    fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a> {
        Box::pin(async move {
            let (session, detail) = match event {
                ClinicEvent::SessionStarted { session } => (session, None),
                ClinicEvent::SessionStopped { session, .. } => {
                    (session, session.abort_reason.as_deref())
                }
                ClinicEvent::SessionChanged { session } => (session, None),
                ClinicEvent::PrescriptionApproved { .. } => return,
            };
            self.live.publish(
                session.therapist_id,
                &LiveEvent::SessionState {
                    session_id: session.id,
                    state: session.state.as_str(),
                    detail,
                },
            );
        })
    }
}

impl EstimateSink for LiveHub {
    fn publish_estimate(&self, therapist_id: i64, estimate: &LiveEstimate) {
        self.publish(therapist_id, &LiveEvent::Identification(estimate));
    }
}

/// Most unacknowledged safety events in a snapshot (the newest; older ones via REST).
pub const SNAPSHOT_MAX_SAFETY_EVENTS: i64 = 200;

/// Live-view limits.
#[derive(Debug, Clone, Copy)]
pub struct LiveSettings {
    /// Frames queued per client before stale telemetry is dropped.
    pub queue_capacity: usize,
    /// Highest per-signal rate of the decimated telemetry, Hz.
    pub max_rate_hz: f64,
}

impl Default for LiveSettings {
    fn default() -> Self {
        Self {
            queue_capacity: 256,
            max_rate_hz: 100.0,
        }
    }
}

/// What a dashboard receives (websocket text, JSON, tagged by `"type"`).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LiveEvent<'a> {
    /// Sent first: the client's limits.
    Hello {
        therapist_id: i64,
        queue_capacity: usize,
        max_rate_hz: f64,
    },
    /// Every `decimation`-th sample of a stored batch (sample indices divisible by it).
    Telemetry {
        session_id: i64,
        /// Index of the first sample in `columns` (divisible by `decimation`).
        first_sample: u64,
        decimation: u64,
        rate_hz: f64,
        channels: &'a [String],
        /// Column-major, like the batch.
        columns: Vec<Vec<f64>>,
    },
    SessionState {
        session_id: i64,
        state: &'a str,
        detail: Option<&'a str>,
    },
    AgentState {
        agent_id: i64,
        session_id: Option<i64>,
        state: &'a str,
        detail: Option<&'a str>,
    },
    /// As stored: `id` is what `POST /api/v1/safety-events/{id}/ack` takes.
    SafetyEvent {
        id: i64,
        agent_id: i64,
        session_id: Option<i64>,
        patient_id: Option<i64>,
        reason: &'a str,
        t_s: f64,
        detail: &'a str,
        received_ms: i64,
    },
    /// A safety event was acknowledged (by this therapist, from any client).
    SafetyEventAck {
        id: i64,
        therapist_id: i64,
        acknowledged_ms: i64,
        note: Option<&'a str>,
    },
    AgentPresence {
        agent_id: i64,
        online: bool,
    },
    /// The server's measurement of a connected agent's link, once a second per agent
    /// (`crate::agents::LinkQuality`; each null until measured).
    AgentLink {
        agent_id: i64,
        rtt_ms: Option<f64>,
        loss_percent: Option<f64>,
    },
    /// A running estimate of a TIL session's therapist impedance
    /// (`crate::jobs::live_identification`), at most 2 Hz; the last has `final: true`.
    Identification(&'a LiveEstimate),
    /// Sent once, right after `hello`: the current state (module docs).
    Snapshot {
        agents: Vec<AgentSnapshot>,
        sessions: Vec<SessionSnapshot>,
        /// Unacknowledged, newest first, at most [`SNAPSHOT_MAX_SAFETY_EVENTS`]; the shape of
        /// `GET /api/v1/safety-events`.
        safety: Vec<SafetyEventOut>,
    },
}

/// One agent of the therapist in the snapshot.
#[derive(Debug, Clone, Serialize)]
pub struct AgentSnapshot {
    pub agent_id: i64,
    pub name: String,
    /// "home" or "master".
    pub role: String,
    pub patient_id: Option<i64>,
    /// Connected to the server now.
    pub online: bool,
    /// When the server last heard from it (connect or disconnect), ms since the epoch.
    pub last_seen_ms: Option<i64>,
    /// The agent's last reported `state_change` since the server started (`running`,
    /// `safe_stop`, `stopped`, …), with its session and detail; null if none was reported.
    pub state: Option<String>,
    pub state_session_id: Option<i64>,
    pub state_detail: Option<String>,
    /// The server's measurement of its link (as in `agent_link`); null while offline or not
    /// yet measured.
    pub rtt_ms: Option<f64>,
    pub loss_percent: Option<f64>,
}

/// One running session of the therapist in the snapshot.
#[derive(Debug, Clone, Serialize)]
pub struct SessionSnapshot {
    pub session_id: i64,
    pub patient_id: i64,
    pub kind: SessionKind,
    /// Always running.
    pub state: SessionState,
    pub started_ms: Option<i64>,
    pub home_agent_id: Option<i64>,
    pub master_agent_id: Option<i64>,
}

/// An agent's last reported state.
#[derive(Debug, Clone)]
struct LastAgentState {
    session_id: Option<i64>,
    state: String,
    detail: Option<String>,
}

#[derive(Debug)]
struct Frame {
    text: Arc<str>,
    droppable: bool,
}

#[derive(Debug)]
struct ClientQueue {
    therapist_id: i64,
    frames: Mutex<VecDeque<Arc<Frame>>>,
    notify: Notify,
    closed: AtomicBool,
}

/// The fan-out hub.
#[derive(Debug)]
pub struct LiveHub {
    settings: LiveSettings,
    metrics: Arc<Metrics>,
    clients: Mutex<HashMap<u64, Arc<ClientQueue>>>,
    next_id: AtomicU64,
    /// Last `agent_state` per agent (in memory; for the snapshot).
    agent_states: Mutex<HashMap<i64, LastAgentState>>,
    /// The other replicas' dashboards, when there are replicas ([`LiveRelay`]).
    relay: std::sync::OnceLock<Arc<dyn LiveRelay>>,
}

impl LiveHub {
    pub fn new(settings: LiveSettings, metrics: Arc<Metrics>) -> Self {
        Self {
            settings,
            metrics,
            clients: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            agent_states: Mutex::new(HashMap::new()),
            relay: std::sync::OnceLock::new(),
        }
    }

    /// Also send every published frame to `relay` (set once, at start).
    pub fn set_relay(&self, relay: Arc<dyn LiveRelay>) {
        let _ = self.relay.set(relay);
    }

    /// A frame another replica published (already serialised): to this replica's clients of
    /// `therapist_id` only, never relayed again. An `agent_state` frame also updates the
    /// snapshot's last state of its agent.
    pub fn publish_relayed(&self, therapist_id: i64, text: &str, droppable: bool) {
        #[derive(serde::Deserialize)]
        struct AgentStateFrame {
            #[serde(rename = "type")]
            kind: String,
            agent_id: Option<i64>,
            session_id: Option<i64>,
            state: Option<String>,
            detail: Option<String>,
        }
        if text.contains("\"agent_state\"")
            && let Ok(f) = serde_json::from_str::<AgentStateFrame>(text)
            && f.kind == "agent_state"
            && let (Some(agent_id), Some(state)) = (f.agent_id, f.state)
            && let Ok(mut states) = self.agent_states.lock()
        {
            states.insert(
                agent_id,
                LastAgentState {
                    session_id: f.session_id,
                    state,
                    detail: f.detail,
                },
            );
        }
        let frame = Arc::new(Frame {
            text: text.into(),
            droppable,
        });
        for q in self.targets(therapist_id) {
            self.push(&q, frame.clone());
        }
    }

    fn targets(&self, therapist_id: i64) -> Vec<Arc<ClientQueue>> {
        match self.clients.lock() {
            Ok(c) => c
                .values()
                .filter(|q| q.therapist_id == therapist_id)
                .cloned()
                .collect(),
            Err(_) => Vec::new(),
        }
    }

    pub fn settings(&self) -> LiveSettings {
        self.settings
    }

    fn register(&self, therapist_id: i64) -> (u64, Arc<ClientQueue>) {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let q = Arc::new(ClientQueue {
            therapist_id,
            frames: Mutex::new(VecDeque::with_capacity(self.settings.queue_capacity)),
            notify: Notify::new(),
            closed: AtomicBool::new(false),
        });
        if let Ok(mut clients) = self.clients.lock() {
            clients.insert(id, q.clone());
        }
        self.metrics.link.live_clients.inc();
        (id, q)
    }

    fn unregister(&self, id: u64) {
        let removed = self.clients.lock().ok().and_then(|mut c| c.remove(&id));
        if let Some(q) = removed {
            let n = q.frames.lock().map_or(0, |f| f.len());
            self.metrics.link.live_queued.dec_by(n as i64);
            self.metrics.link.live_clients.dec();
        }
    }

    /// Queue `event` for every client of `therapist_id`.
    pub fn publish(&self, therapist_id: i64, event: &LiveEvent<'_>) {
        if let LiveEvent::AgentState {
            agent_id,
            session_id,
            state,
            detail,
        } = event
            && let Ok(mut states) = self.agent_states.lock()
        {
            states.insert(
                *agent_id,
                LastAgentState {
                    session_id: *session_id,
                    state: (*state).to_owned(),
                    detail: detail.map(str::to_owned),
                },
            );
        }
        let targets = self.targets(therapist_id);
        let relay = self.relay.get();
        if targets.is_empty() && relay.is_none() {
            return;
        }
        let Ok(text) = serde_json::to_string(event) else {
            return;
        };
        // Stale telemetry and link figures are superseded by the next ones.
        // A running estimate is superseded by the next; the final one is kept.
        let droppable = match event {
            LiveEvent::Telemetry { .. } | LiveEvent::AgentLink { .. } => true,
            LiveEvent::Identification(e) => !e.is_final,
            _ => false,
        };
        if let Some(relay) = relay {
            relay.relay(therapist_id, &text, droppable);
        }
        let frame = Arc::new(Frame {
            text: text.into(),
            droppable,
        });
        for q in targets {
            self.push(&q, frame.clone());
        }
    }

    fn push(&self, q: &ClientQueue, frame: Arc<Frame>) {
        if q.closed.load(Ordering::Relaxed) {
            return;
        }
        let Ok(mut frames) = q.frames.lock() else {
            return;
        };
        if frames.len() >= self.settings.queue_capacity {
            if let Some(i) = frames.iter().position(|f| f.droppable) {
                frames.remove(i);
                self.metrics.link.live_dropped.inc();
                self.metrics.link.live_queued.dec();
            } else if frame.droppable {
                self.metrics.link.live_dropped.inc();
                return;
            } else {
                q.closed.store(true, Ordering::Relaxed);
                self.metrics.link.live_slow_disconnects.inc();
                drop(frames);
                q.notify.notify_one();
                return;
            }
        }
        frames.push_back(frame);
        self.metrics.link.live_queued.inc();
        drop(frames);
        q.notify.notify_one();
    }

    fn has_clients(&self, therapist_id: i64) -> bool {
        self.clients
            .lock()
            .is_ok_and(|c| c.values().any(|q| q.therapist_id == therapist_id))
    }

    /// Publish a stored safety event to its therapist's clients.
    pub fn safety_event(&self, e: &db::safety::SafetyEvent) {
        self.publish(
            e.therapist_id,
            &LiveEvent::SafetyEvent {
                id: e.id,
                agent_id: e.agent_id,
                session_id: e.session_id,
                patient_id: e.patient_id,
                reason: &e.reason,
                t_s: e.t_s,
                detail: &e.detail,
                received_ms: e.received_ms,
            },
        );
    }

    fn last_agent_state(&self, agent_id: i64) -> Option<LastAgentState> {
        self.agent_states
            .lock()
            .ok()
            .and_then(|s| s.get(&agent_id).cloned())
    }

    /// Publish the decimated samples of a stored batch.
    pub fn telemetry(&self, therapist_id: i64, frame: &TelemetryFrame) {
        if !self.has_clients(therapist_id) && self.relay.get().is_none() {
            return;
        }
        let decimation = (frame.sample_rate_hz / self.settings.max_rate_hz)
            .ceil()
            .max(1.0) as u64;
        let n = frame.n_samples() as u64;
        let offset = (decimation - frame.first_sample % decimation) % decimation;
        if offset >= n {
            return;
        }
        let columns = frame
            .columns
            .iter()
            .map(|c| {
                c.iter()
                    .skip(offset as usize)
                    .step_by(decimation as usize)
                    .copied()
                    .collect()
            })
            .collect();
        self.publish(
            therapist_id,
            &LiveEvent::Telemetry {
                session_id: frame.session_id,
                first_sample: frame.first_sample + offset,
                decimation,
                rate_hz: frame.sample_rate_hz / decimation as f64,
                channels: &frame.channels,
                columns,
            },
        );
    }
}

/// The current state of `therapist_id`'s agents, running sessions and unacknowledged safety
/// events (the `snapshot` frame).
pub async fn snapshot(state: &LiveContext, therapist_id: i64) -> sqlx::Result<LiveEvent<'static>> {
    let agents = db::agents::list_for_therapist(&state.db, therapist_id)
        .await?
        .into_iter()
        .map(|a| {
            let last = state.live.last_agent_state(a.id);
            let (rtt_ms, loss_percent) = state.presence.link(a.id);
            AgentSnapshot {
                rtt_ms,
                loss_percent,
                agent_id: a.id,
                online: state.presence.is_online(a.id),
                name: a.name,
                role: a.role,
                patient_id: a.patient_id,
                last_seen_ms: a.last_seen_ms,
                state: last.as_ref().map(|l| l.state.clone()),
                state_session_id: last.as_ref().and_then(|l| l.session_id),
                state_detail: last.and_then(|l| l.detail),
            }
        })
        .collect();
    let sessions = db::sessions::list_for_therapist(&state.db, therapist_id)
        .await?
        .into_iter()
        .filter_map(|s| match Session::try_from(s) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::error!(error = %e, "snapshot skips a session it cannot read");
                None
            }
        })
        .filter(|s| s.state == SessionState::Running)
        .map(|s| SessionSnapshot {
            session_id: s.id,
            patient_id: s.patient_id,
            kind: s.kind,
            state: s.state,
            started_ms: s.started_ms,
            home_agent_id: s.home_agent_id,
            master_agent_id: s.master_agent_id,
        })
        .collect();
    let safety = db::safety::list(
        &state.db,
        therapist_id,
        db::safety::Filter {
            unacknowledged_only: true,
            limit: SNAPSHOT_MAX_SAFETY_EVENTS,
            ..db::safety::Filter::default()
        },
    )
    .await?
    .into_iter()
    .map(SafetyEventOut::from)
    .collect();
    Ok(LiveEvent::Snapshot {
        agents,
        sessions,
        safety,
    })
}

/// Serve one dashboard's upgraded websocket (authenticated by `crate::http::live`) until it
/// closes, it is too slow, or the server shuts down.
pub async fn serve_client(state: LiveContext, therapist_id: i64, socket: WebSocket) {
    let hub = state.live.clone();
    let (id, q) = hub.register(therapist_id);
    let (mut sink, mut stream) = socket.split();
    let hello = LiveEvent::Hello {
        therapist_id,
        queue_capacity: hub.settings.queue_capacity,
        max_rate_hz: hub.settings.max_rate_hz,
    };
    let mut ok = match serde_json::to_string(&hello) {
        Ok(t) => sink.send(Message::Text(t.into())).await.is_ok(),
        Err(_) => false,
    };
    if ok {
        ok = match snapshot(&state, therapist_id).await {
            Ok(snap) => match serde_json::to_string(&snap) {
                Ok(t) => sink.send(Message::Text(t.into())).await.is_ok(),
                Err(_) => false,
            },
            Err(e) => {
                tracing::error!(therapist_id, error = %e, "live snapshot failed");
                let _ = sink
                    .send(Message::Close(Some(axum::extract::ws::CloseFrame {
                        code: 1011,
                        reason: "snapshot failed".into(),
                    })))
                    .await;
                false
            }
        };
    }
    let mut shutdown = state.shutdown.clone();
    while ok {
        if q.closed.load(Ordering::Relaxed) {
            let _ = sink
                .send(Message::Close(Some(axum::extract::ws::CloseFrame {
                    code: 1013,
                    reason: "too slow: event queue full".into(),
                })))
                .await;
            break;
        }
        let next = q.frames.lock().ok().and_then(|mut f| f.pop_front());
        if let Some(frame) = next {
            hub.metrics.link.live_queued.dec();
            ok = sink
                .send(Message::Text(frame.text.as_ref().into()))
                .await
                .is_ok();
            continue;
        }
        tokio::select! {
            () = q.notify.notified() => {}
            incoming = stream.next() => match incoming {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
            _ = shutdown.changed() => break,
        }
    }
    hub.unregister(id);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(q: &ClientQueue) -> Vec<String> {
        let frames = q.frames.lock().expect("queue");
        frames
            .iter()
            .map(|f| {
                let v: serde_json::Value = serde_json::from_str(&f.text).expect("json");
                v["type"].as_str().expect("type").to_owned()
            })
            .collect()
    }

    /// Issue 12, finding 8: state, safety and e-stop frames are never dropped by a client's
    /// bounded queue, only telemetry and link figures (oldest first); a queue full of events
    /// disconnects the client instead of losing one.
    #[test]
    fn a_full_queue_drops_the_oldest_telemetry_and_never_an_event() {
        let metrics = Arc::new(Metrics::new());
        let hub = LiveHub::new(
            LiveSettings {
                queue_capacity: 3,
                max_rate_hz: 100.0,
            },
            metrics.clone(),
        );
        let (_, q) = hub.register(7);
        let channels = vec!["t_s".to_owned()];
        let telemetry = |i: u64| LiveEvent::Telemetry {
            session_id: 1,
            first_sample: i,
            decimation: 1,
            rate_hz: 1000.0,
            channels: &channels,
            columns: vec![vec![i as f64]],
        };
        hub.publish(7, &telemetry(0));
        hub.publish(7, &telemetry(1));
        hub.publish(
            7,
            &LiveEvent::SessionState {
                session_id: 1,
                state: "running",
                detail: None,
            },
        );
        // Full: each event pushes out the oldest telemetry frame.
        hub.publish(
            7,
            &LiveEvent::SafetyEvent {
                id: 1,
                agent_id: 2,
                session_id: Some(1),
                patient_id: Some(3),
                reason: "e_stop_remote",
                t_s: 1.0,
                detail: "",
                received_ms: 0,
            },
        );
        hub.publish(
            7,
            &LiveEvent::AgentState {
                agent_id: 2,
                session_id: Some(1),
                state: "safe_stop",
                detail: None,
            },
        );
        assert_eq!(kinds(&q), ["session_state", "safety_event", "agent_state"]);
        // Only events queued: new telemetry is the one dropped.
        hub.publish(7, &telemetry(2));
        assert_eq!(kinds(&q), ["session_state", "safety_event", "agent_state"]);
        assert_eq!(metrics.link.live_dropped.get(), 3);
        assert!(!q.closed.load(Ordering::Relaxed));
        // One more event has nothing to displace: the client is disconnected, nothing dropped.
        hub.publish(
            7,
            &LiveEvent::AgentPresence {
                agent_id: 2,
                online: false,
            },
        );
        assert!(q.closed.load(Ordering::Relaxed));
        assert_eq!(kinds(&q), ["session_state", "safety_event", "agent_state"]);
        assert_eq!(metrics.link.live_slow_disconnects.get(), 1);
        // Another therapist's client hears none of it.
        let (_, other) = hub.register(8);
        hub.publish(7, &telemetry(3));
        assert!(kinds(&other).is_empty());
    }
}
