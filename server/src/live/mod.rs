//! Live view for dashboards (`GET /api/v1/live/ws`, cookie or bearer authenticated like the
//! REST API): decimated telemetry (≤ [`LiveSettings::max_rate_hz`] per signal), session state
//! changes, agent state, safety events and agent online/offline — each client sees only its
//! therapist's sessions and agents.
//!
//! **Slow-consumer policy.** Every client has a bounded queue of
//! [`LiveSettings::queue_capacity`] frames. When it is full, the oldest *telemetry* frame in
//! it is dropped (stale telemetry is worthless) and counted in
//! `tandem_live_dropped_frames_total`; events (state, safety, presence) are never dropped: a
//! client whose full queue holds only events is disconnected and counted in
//! `tandem_live_slow_disconnects_total` (it reconnects and reloads state over REST).
//!
//! Frames are serialised once and shared (`Arc<str>`) by every client they go to. The queue
//! locks are `std::sync::Mutex`es held for a push or pop only, never across `.await`.
//!
//! Owns: fan-out. Must not touch: storage (callers pass what happened), the agent protocol.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use lar_core::protocol::link::TelemetryFrame;
use serde::Serialize;
use tokio::sync::Notify;

use crate::AppState;
use crate::auth::Caller;
use crate::http::error::ApiError;
use crate::metrics::Metrics;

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
    SafetyEvent {
        agent_id: i64,
        session_id: Option<i64>,
        reason: &'a str,
        t_s: f64,
        detail: &'a str,
    },
    AgentPresence {
        agent_id: i64,
        online: bool,
    },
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
}

impl LiveHub {
    pub fn new(settings: LiveSettings, metrics: Arc<Metrics>) -> Self {
        Self {
            settings,
            metrics,
            clients: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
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
        let targets: Vec<Arc<ClientQueue>> = match self.clients.lock() {
            Ok(c) => c
                .values()
                .filter(|q| q.therapist_id == therapist_id)
                .cloned()
                .collect(),
            Err(_) => return,
        };
        if targets.is_empty() {
            return;
        }
        let Ok(text) = serde_json::to_string(event) else {
            return;
        };
        let frame = Arc::new(Frame {
            text: text.into(),
            droppable: matches!(event, LiveEvent::Telemetry { .. }),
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

    /// Publish the decimated samples of a stored batch.
    pub fn telemetry(&self, therapist_id: i64, frame: &TelemetryFrame) {
        if !self.has_clients(therapist_id) {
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

/// `GET /api/v1/live/ws`: the caller's live view.
pub async fn live_ws(
    State(state): State<AppState>,
    caller: Caller,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    Ok(ws
        .max_message_size(64 << 10)
        .on_upgrade(move |socket| serve_client(state, caller.therapist_id, socket)))
}

async fn serve_client(state: AppState, therapist_id: i64, socket: WebSocket) {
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
    let mut shutdown = state.agents.shutdown_signal();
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
