//! One agent connection (authenticated before the upgrade by `crate::http::agent_link`): wait for
//! `hello`, send `welcome`, resynchronise (running sessions, undelivered prescriptions), then
//! read messages until the socket closes, the agent is silent for `missed_heartbeats`
//! intervals, or the server shuts down.
//!
//! Telemetry batches are handled one at a time in arrival order on the reading task: decode,
//! check the session is this agent's, hand the block to the group-commit writer
//! ([`super::ingest`], one transaction for the batches of many connections), and only after
//! that commit ack. While a batch is being committed the task reads nothing more, which is the
//! back-pressure: the agent's in-flight window (and TCP) bound what is buffered.
//!
//! Link quality: every [`LinkSettings::ping_interval`](super::LinkSettings) the task queues a
//! websocket ping carrying a sequence number and, on the same tick, publishes what the
//! [`LinkProbe`] measured (`agent_link` live frame, the hub's copy for snapshots and REST).
//! Pongs are not liveness: an agent that only answers pings (its websocket library does that
//! by itself) but sends no heartbeat is still dropped after `missed_heartbeats` intervals.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket};
use futures_util::stream::SplitSink;
use futures_util::{SinkExt, StreamExt};
use lar_core::cases::channels;
use lar_core::protocol::link::{
    AgentMessage, FRAME_MAGIC, FieldError, LINK_VERSION, PracticeAction, ServerMessage,
    TelemetryFrame,
};
use tokio::sync::mpsc;

use super::{LinkContext, LinkQuality, Outbound, assignment, dispatch_message};
use crate::clinic::SessionKind;
use crate::db;
use crate::db::recordings::{BatchOutcome, NewBatch, Stored};
use crate::live::LiveEvent;
use crate::recording::{Block, SampleType};

type Sink = SplitSink<WebSocket, Message>;

async fn writer(mut sink: Sink, mut rx: mpsc::Receiver<Outbound>) {
    while let Some(out) = rx.recv().await {
        match out {
            Outbound::Msg(msg) => {
                let Ok(text) = serde_json::to_string(&msg) else {
                    continue;
                };
                if sink.send(Message::Text(text.into())).await.is_err() {
                    return;
                }
            }
            Outbound::Ping(payload) => {
                if sink
                    .send(Message::Ping(payload.to_vec().into()))
                    .await
                    .is_err()
                {
                    return;
                }
            }
            Outbound::Close(code, reason) => {
                let _ = sink
                    .send(Message::Close(Some(CloseFrame {
                        code,
                        reason: reason.into(),
                    })))
                    .await;
                return;
            }
        }
    }
    let _ = sink.close().await;
}

/// Round-trip time and loss of the server's pings on one connection. Hand-written: a few
/// lines of bookkeeping over a window of at most `window / interval` pings.
#[derive(Debug)]
pub struct LinkProbe {
    window: Duration,
    /// A ping unanswered for this long counts as lost (until its pong arrives after all).
    grace: Duration,
    next_seq: u64,
    /// Pings sent within the window, oldest first: sequence number, when, answered.
    sent: VecDeque<(u64, Instant, bool)>,
    srtt_ms: Option<f64>,
}

impl LinkProbe {
    /// Loss over the last `window`; a ping counts as lost once unanswered for two `interval`s.
    pub fn new(interval: Duration, window: Duration) -> Self {
        Self {
            window,
            grace: interval * 2,
            next_seq: 0,
            sent: VecDeque::new(),
            srtt_ms: None,
        }
    }

    /// Record a ping sent at `now`; its payload.
    pub fn ping(&mut self, now: Instant) -> [u8; 8] {
        let seq = self.next_seq;
        self.next_seq += 1;
        while self
            .sent
            .front()
            .is_some_and(|&(_, t, _)| now.saturating_duration_since(t) > self.window)
        {
            self.sent.pop_front();
        }
        self.sent.push_back((seq, now, false));
        seq.to_be_bytes()
    }

    /// A pong with `payload` arrived at `now`. Pongs that answer no ping of the window (the
    /// agent's own, duplicates, older ones) are ignored.
    pub fn pong(&mut self, payload: &[u8], now: Instant) {
        let Ok(bytes) = <[u8; 8]>::try_from(payload) else {
            return;
        };
        let seq = u64::from_be_bytes(bytes);
        let Some(entry) = self.sent.iter_mut().find(|e| e.0 == seq && !e.2) else {
            return;
        };
        entry.2 = true;
        let sample_ms = now.saturating_duration_since(entry.1).as_secs_f64() * 1e3;
        // Smoothed like TCP's SRTT (RFC 6298, gain 1/8).
        self.srtt_ms = Some(match self.srtt_ms {
            Some(s) => s + (sample_ms - s) / 8.0,
            None => sample_ms,
        });
    }

    /// Undo the last [`LinkProbe::ping`] (it could not be queued).
    pub fn forget_last(&mut self) {
        self.sent.pop_back();
    }

    /// The figures at `now`: loss is null until a ping is old enough to judge.
    pub fn quality(&self, now: Instant) -> LinkQuality {
        let (judged, lost) = self
            .sent
            .iter()
            .filter(|&&(_, t, _)| {
                let age = now.saturating_duration_since(t);
                age >= self.grace && age <= self.window
            })
            .fold((0u32, 0u32), |(n, l), &(_, _, answered)| {
                (n + 1, l + u32::from(!answered))
            });
        LinkQuality {
            rtt_ms: self.srtt_ms,
            loss_percent: (judged > 0).then(|| 100.0 * f64::from(lost) / f64::from(judged)),
        }
    }
}

/// What the connection knows about a session it received telemetry for (the parts that do not
/// change once the session started; its state and stored blocks are checked per batch, in the
/// ingest transaction).
#[derive(Debug, Clone)]
enum SessionAccess {
    /// This agent's role owns the session's stream (TIL: the master, TOOL: the home agent);
    /// `channels` is the layout the session's task fixes for it.
    Owner {
        therapist_id: i64,
        channels: Vec<String>,
    },
    /// A started session of this agent whose stream is the other agent's.
    NotOwner {
        owner: &'static str,
    },
    Denied,
}

/// The TIL endpoint a home agent announces is handed to its master, which sends datagrams to
/// it: it must be an `IP:port` literal (no name to resolve) of a unicast address a peer can
/// reach — not unspecified, multicast, broadcast or link-local (169.254.0.0/16 holds cloud
/// metadata services; fe80::/10) — with a port other than 0.
fn check_til_endpoint(endpoint: Option<String>) -> Result<Option<String>, String> {
    let Some(text) = endpoint else {
        return Ok(None);
    };
    let refuse = |why: &str| Err(format!("til_endpoint {text:?}: {why}"));
    let Ok(addr) = text.parse::<std::net::SocketAddr>() else {
        return refuse("must be an IP:port literal, e.g. 192.168.1.20:40000");
    };
    let ip = addr.ip().to_canonical();
    let link_local = match ip {
        std::net::IpAddr::V4(v4) => v4.is_link_local() || v4.is_broadcast(),
        std::net::IpAddr::V6(v6) => v6.is_unicast_link_local(),
    };
    if ip.is_unspecified() || ip.is_multicast() || link_local {
        return refuse(
            "not a unicast address a peer can reach (unspecified, multicast, broadcast or link-local)",
        );
    }
    if addr.port() == 0 {
        return refuse("port 0");
    }
    Ok(Some(addr.to_string()))
}

/// A `safety_event` read loosely: any reason text (see `on_text`).
#[derive(Debug, serde::Deserialize)]
struct ForeignSafetyEvent {
    #[serde(rename = "type")]
    kind: String,
    session_id: Option<i64>,
    reason: String,
    t_s: Option<f64>,
    detail: Option<String>,
}

/// Longest agent-supplied detail relayed to dashboards, characters (longer is cut, marked `…`).
const MAX_DETAIL_CHARS: usize = 1000;

/// `text` cut to at most `max` characters (at a character boundary), `…` appended when cut.
fn clip(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_owned(),
    }
}

/// The sample rate every agent declares (its 1 kHz loop), and the tolerance around it.
const SAMPLE_RATE_HZ: f64 = 1000.0;
const SAMPLE_RATE_TOLERANCE: f64 = 0.01;

struct Connection {
    state: LinkContext,
    agent: db::agents::Agent,
    tx: mpsc::Sender<Outbound>,
    sessions: HashMap<i64, SessionAccess>,
    /// The link quality last published.
    link: LinkQuality,
}

/// Serve one authenticated agent's upgraded websocket until it closes (the upgrade and the
/// token check are the HTTP layer's, `crate::http::agent_link`).
pub async fn serve(state: LinkContext, agent: db::agents::Agent, socket: WebSocket) {
    let settings = state.agents.settings();
    let (sink, mut stream) = socket.split();
    let (tx, rx) = mpsc::channel(settings.outbound_queue);
    let writer = tokio::spawn(writer(sink, rx));
    let mut shutdown = state.agents.shutdown_signal();

    // hello
    let hello = tokio::time::timeout(settings.hello_timeout, stream.next()).await;
    let til_endpoint = match hello {
        Ok(Some(Ok(Message::Text(text)))) => match serde_json::from_str::<AgentMessage>(&text) {
            Ok(AgentMessage::Hello {
                protocol_version,
                til_endpoint,
                ..
            }) if protocol_version == LINK_VERSION => match check_til_endpoint(til_endpoint) {
                Ok(endpoint) => endpoint,
                Err(why) => {
                    refuse(&tx, "invalid_til_endpoint", &why).await;
                    let _ = writer.await;
                    return;
                }
            },
            Ok(AgentMessage::Hello { .. }) => {
                refuse(&tx, "unsupported_version", "protocol version not spoken").await;
                let _ = writer.await;
                return;
            }
            _ => {
                refuse(&tx, "expected_hello", "the first message must be hello").await;
                let _ = writer.await;
                return;
            }
        },
        _ => {
            let _ = tx.send(Outbound::Close(1008, "no hello")).await;
            let _ = writer.await;
            return;
        }
    };
    let conn_id = state
        .agents
        .register(agent.id, tx.clone(), til_endpoint.clone());
    tracing::info!(agent_id = agent.id, "agent connected");
    let mut conn = Connection {
        state: state.clone(),
        agent,
        tx,
        sessions: HashMap::new(),
        link: LinkQuality::default(),
    };
    let welcome = ServerMessage::Welcome {
        protocol_version: LINK_VERSION,
        agent_id: conn.agent.id,
        server_version: env!("CARGO_PKG_VERSION").to_owned(),
        heartbeat_interval_ms: u64::try_from(settings.heartbeat_interval.as_millis())
            .unwrap_or(u64::MAX),
        missed_heartbeats: settings.missed_heartbeats,
        max_message_bytes: settings.max_message_bytes as u64,
    };
    let mut alive = conn.send(welcome).await;
    if alive && let Err(e) = conn.resync().await {
        tracing::warn!(agent_id = conn.agent.id, error = %e, "resynchronising agent failed");
    }
    conn.presence(true).await;

    let mut heartbeat = tokio::time::interval(settings.heartbeat_interval);
    let mut ping = tokio::time::interval(settings.ping_interval);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut probe = LinkProbe::new(settings.ping_interval, settings.link_window);
    let silence_limit = settings.heartbeat_interval * settings.missed_heartbeats;
    let mut last_rx = Instant::now();
    while alive {
        tokio::select! {
            incoming = stream.next() => {
                let now = Instant::now();
                if let Some(Ok(Message::Pong(payload))) = &incoming {
                    probe.pong(payload, now);
                    continue;
                }
                last_rx = now;
                alive = match incoming {
                    Some(Ok(Message::Text(text))) => conn.on_text(&text).await,
                    Some(Ok(Message::Binary(bytes))) => conn.on_batch(&bytes).await,
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => true,
                    Some(Ok(Message::Close(_))) | None => false,
                    Some(Err(e)) => {
                        tracing::info!(agent_id = conn.agent.id, error = %e, "agent socket error");
                        false
                    }
                };
            }
            _ = heartbeat.tick() => {
                if last_rx.elapsed() > silence_limit {
                    tracing::warn!(agent_id = conn.agent.id, "agent missed heartbeats; marking offline");
                    let _ = conn.tx.try_send(Outbound::Close(4001, "missed heartbeats"));
                    alive = false;
                } else {
                    alive = conn.send(ServerMessage::Heartbeat { t_ms: db::now_ms() }).await;
                }
            }
            _ = ping.tick() => {
                let now = Instant::now();
                conn.link(conn_id, probe.quality(now));
                // A full queue skips this ping (not counted as sent, so not as lost).
                let payload = probe.ping(now);
                if conn.tx.try_send(Outbound::Ping(payload)).is_err() {
                    probe.forget_last();
                }
            }
            _ = shutdown.changed() => {
                let _ = conn.tx.try_send(Outbound::Close(1012, "server restarting"));
                alive = false;
            }
        }
    }
    let agent_id = conn.agent.id;
    if state.agents.unregister(agent_id, conn_id) {
        conn.presence(false).await;
    }
    drop(conn);
    let _ = writer.await;
    tracing::info!(agent_id, "agent disconnected");
}

async fn refuse(tx: &mpsc::Sender<Outbound>, code: &str, message: &str) {
    let _ = tx
        .send(Outbound::Msg(ServerMessage::Error {
            code: code.to_owned(),
            message: message.to_owned(),
        }))
        .await;
    let _ = tx.send(Outbound::Close(1008, "protocol error")).await;
}

impl Connection {
    async fn send(&self, msg: ServerMessage) -> bool {
        self.tx.send(Outbound::Msg(msg)).await.is_ok()
    }

    async fn presence(&self, online: bool) {
        if let Err(e) = db::link::touch_agent(&self.state.db, self.agent.id, db::now_ms()).await {
            tracing::warn!(agent_id = self.agent.id, error = %e, "cannot record last_seen");
        }
        // In the timeline of every session it is running.
        let event = if online {
            "agent_connected"
        } else {
            "agent_disconnected"
        };
        match db::link::running_sessions_of_agent(&self.state.db, self.agent.id).await {
            Ok(running) => {
                for s in running {
                    let actor = crate::clinic::Actor::Agent(self.agent.id);
                    if let Err(e) =
                        crate::clinic::sessions::record(&self.state.db, s.id, event, actor, None)
                            .await
                    {
                        tracing::warn!(session_id = s.id, error = ?e, "cannot record the agent's presence in the timeline");
                    }
                }
            }
            Err(e) => {
                tracing::warn!(agent_id = self.agent.id, error = %e, "cannot list the agent's sessions")
            }
        }
        self.state.live.publish(
            self.agent.therapist_id,
            &LiveEvent::AgentPresence {
                agent_id: self.agent.id,
                online,
            },
        );
    }

    /// Keep `link` in the hub and publish it to the therapist's dashboards (`agent_link`)
    /// when it differs from what was published last.
    fn link(&mut self, conn_id: u64, link: LinkQuality) {
        if link == self.link {
            return;
        }
        self.link = link;
        self.state.agents.set_link(self.agent.id, conn_id, link);
        self.state.live.publish(
            self.agent.therapist_id,
            &LiveEvent::AgentLink {
                agent_id: self.agent.id,
                rtt_ms: link.rtt_ms,
                loss_percent: link.loss_percent,
            },
        );
    }

    /// Re-send what a (re)connecting agent must know: the approved prescriptions it has not
    /// answered, then its running sessions. Prescriptions go first so that a running TOOL
    /// session's assignment finds its prescription already validated by the agent.
    async fn resync(&self) -> anyhow::Result<()> {
        for p in db::link::undelivered_prescriptions(&self.state.db, self.agent.id).await? {
            self.send(dispatch_message(&self.state, &p).await?).await;
            db::link::mark_dispatched(&self.state.db, p.id, self.agent.id, db::now_ms()).await?;
        }
        for s in db::link::running_sessions_of_agent(&self.state.db, self.agent.id).await? {
            let s = crate::clinic::Session::try_from(s)?;
            self.send(assignment(&self.state, &s, self.agent.id).await?)
                .await;
            self.send(ServerMessage::Start { session_id: s.id }).await;
        }
        Ok(())
    }

    async fn protocol_error(&self, code: &str, message: String) -> bool {
        tracing::warn!(agent_id = self.agent.id, code, %message, "agent protocol error");
        refuse(&self.tx, code, &message).await;
        false
    }

    async fn on_text(&mut self, text: &str) -> bool {
        let msg = match serde_json::from_str::<AgentMessage>(text) {
            Ok(m) => m,
            Err(e) => {
                // A safety event is never lost: one with a trip reason this server does not
                // know (a newer agent) is stored as `unknown`, the agent's reason in its detail.
                if let Ok(ev) = serde_json::from_str::<ForeignSafetyEvent>(text)
                    && ev.kind == "safety_event"
                {
                    let detail = format!(
                        "trip reason {:?} unknown to this server: {}",
                        clip(&ev.reason, 64),
                        ev.detail.unwrap_or_default()
                    );
                    let t_s = ev.t_s.unwrap_or(-1.0);
                    return match self.on_safety(ev.session_id, "unknown", t_s, detail).await {
                        Ok(()) => true,
                        Err(e) => {
                            tracing::error!(agent_id = self.agent.id, error = ?e, "agent message failed");
                            false
                        }
                    };
                }
                return self.protocol_error("malformed", e.to_string()).await;
            }
        };
        let result = match msg {
            AgentMessage::Hello { .. } => {
                return self
                    .protocol_error("unexpected_hello", "hello was already received".into())
                    .await;
            }
            AgentMessage::Heartbeat { .. } => Ok(()),
            AgentMessage::PrescriptionValidation {
                prescription_id,
                version,
                accepted,
                error,
            } => {
                self.on_validation(prescription_id, version, accepted, error)
                    .await
            }
            AgentMessage::SafetyEvent {
                session_id,
                reason,
                t_s,
                detail,
            } => {
                self.on_safety(session_id, reason.as_str(), t_s, detail)
                    .await
            }
            AgentMessage::PracticeRequest { action } => self.on_practice(action).await,
            AgentMessage::StateChange {
                session_id,
                state,
                detail,
            } => {
                let code = serde_json::to_value(state)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_owned))
                    .unwrap_or_default();
                // Relayed to every dashboard of the therapist: at most MAX_DETAIL_CHARS.
                let detail = detail.map(|d| clip(&d, MAX_DETAIL_CHARS));
                self.state.live.publish(
                    self.agent.therapist_id,
                    &LiveEvent::AgentState {
                        agent_id: self.agent.id,
                        session_id,
                        state: &code,
                        detail: detail.as_deref(),
                    },
                );
                Ok(())
            }
        };
        match result {
            Ok(()) => true,
            Err(e) => {
                tracing::error!(agent_id = self.agent.id, error = ?e, "agent message failed");
                false
            }
        }
    }

    /// The patient's practice request: decided by the clinic, answered on this connection
    /// (an accepted start reaches the agent as `session_assigned` + `start` through the
    /// dispatcher first).
    async fn on_practice(&self, action: PracticeAction) -> anyhow::Result<()> {
        use crate::clinic::practice::{self, Refusal};
        let Some(bus) = self.state.events.upgrade() else {
            anyhow::bail!("the clinic's event bus is gone (shutting down)");
        };
        let result = match action {
            PracticeAction::Start => {
                practice::start(&self.state.db, &bus, &self.agent, db::now_ms()).await
            }
            PracticeAction::Stop => practice::stop(&self.state.db, &bus, &self.agent).await,
        };
        let answer = match result {
            Ok(s) => ServerMessage::PracticeAnswer {
                action,
                accepted: true,
                session_id: Some(s.id),
                reason: None,
            },
            Err(Refusal::Refused(why)) => {
                tracing::info!(agent_id = self.agent.id, ?action, reason = %why, "practice request refused");
                ServerMessage::PracticeAnswer {
                    action,
                    accepted: false,
                    session_id: None,
                    reason: Some(why),
                }
            }
            Err(Refusal::Failed(e)) => return Err(anyhow::anyhow!("practice request: {e:?}")),
        };
        self.tx
            .send(Outbound::Msg(answer))
            .await
            .map_err(|_| anyhow::anyhow!("connection closed"))
    }

    async fn on_validation(
        &self,
        prescription_id: i64,
        version: i64,
        accepted: bool,
        error: Option<FieldError>,
    ) -> anyhow::Result<()> {
        // Only prescriptions of this home agent's patient.
        let ok = db::prescriptions::get(&self.state.db, prescription_id)
            .await?
            .is_some_and(|p| Some(p.patient_id) == self.agent.patient_id);
        if !ok {
            tracing::warn!(
                agent_id = self.agent.id,
                prescription_id,
                "validation for a prescription not of this agent's patient ignored"
            );
            return Ok(());
        }
        let (field, reason) = match (accepted, error) {
            (true, _) => (None, None),
            (false, Some(e)) => (Some(e.field), Some(e.reason)),
            (false, None) => (None, Some("refused without a reason".to_owned())),
        };
        let refusal = (!accepted).then(|| {
            crate::clinic::sessions::refusal_reason(
                prescription_id,
                field.as_deref(),
                reason.as_deref(),
            )
        });
        db::link::insert_validation(
            &self.state.db,
            &db::link::ValidationRow {
                prescription_id,
                agent_id: self.agent.id,
                version,
                accepted: i64::from(accepted),
                field,
                reason,
                received_ms: db::now_ms(),
            },
        )
        .await?;
        // A TOOL session running on a prescription its agent refused replays nothing: it
        // must not show as running.
        if let (Some(why), Some(bus)) = (refusal, self.state.events.upgrade()) {
            let aborted = crate::clinic::sessions::abort_refused(
                &self.state.db,
                &bus,
                self.agent.id,
                prescription_id,
                &why,
            )
            .await?;
            for s in aborted {
                tracing::warn!(session_id = s.id, reason = %why, "TOOL session aborted");
            }
        }
        Ok(())
    }

    async fn on_safety(
        &mut self,
        session_id: Option<i64>,
        reason: &str,
        t_s: f64,
        detail: String,
    ) -> anyhow::Result<()> {
        // A session id that is not this agent's is stored as none (the event is still kept).
        let session_id = match session_id {
            Some(id) => match self.access(id).await? {
                SessionAccess::Owner { .. } | SessionAccess::NotOwner { .. } => Some(id),
                SessionAccess::Denied => None,
            },
            None => None,
        };
        let detail: String = detail.chars().take(2000).collect();
        let t_s = if t_s.is_finite() { t_s } else { -1.0 };
        let id = db::link::insert_safety_event(
            &self.state.db,
            self.agent.id,
            session_id,
            reason,
            t_s,
            &detail,
            db::now_ms(),
        )
        .await?;
        tracing::warn!(agent_id = self.agent.id, ?session_id, reason, %detail, "safety event");
        // As stored (with its id and patient), so a dashboard can acknowledge it.
        if let Some(e) = db::safety::get(&self.state.db, id).await? {
            self.state.live.safety_event(&e);
        }
        Ok(())
    }

    async fn access(&mut self, session_id: i64) -> anyhow::Result<SessionAccess> {
        if let Some(a) = self.sessions.get(&session_id) {
            return Ok(a.clone());
        }
        let me = Some(self.agent.id);
        let a = match crate::clinic::sessions::get(&self.state.db, session_id).await? {
            Some(s)
                if s.started_ms.is_some() && (s.home_agent_id == me || s.master_agent_id == me) =>
            {
                let (owner, owner_id) = match s.kind {
                    SessionKind::Til => ("master", s.master_agent_id),
                    SessionKind::Tool => ("home", s.home_agent_id),
                };
                if owner_id == me {
                    let axes = db::tasks::by_id(&self.state.db, s.task_id)
                        .await?
                        .map(|t| t.axis_names())
                        .unwrap_or_default();
                    let axes: Vec<&str> = axes.iter().map(String::as_str).collect();
                    SessionAccess::Owner {
                        therapist_id: s.therapist_id,
                        channels: match s.kind {
                            SessionKind::Til => channels::master_upload(&axes),
                            SessionKind::Tool => channels::home_upload(&axes),
                        },
                    }
                } else {
                    SessionAccess::NotOwner { owner }
                }
            }
            _ => SessionAccess::Denied,
        };
        self.sessions.insert(session_id, a.clone());
        Ok(a)
    }

    async fn reject(&self, session_id: i64, seq: u64, field: &str, reason: String) -> bool {
        self.state.metrics.link.batch("rejected");
        tracing::warn!(agent_id = self.agent.id, session_id, seq, field, %reason, "telemetry batch rejected");
        self.send(ServerMessage::TelemetryReject {
            session_id,
            seq,
            error: FieldError {
                field: field.to_owned(),
                reason,
            },
        })
        .await
    }

    async fn on_batch(&mut self, bytes: &[u8]) -> bool {
        let mut frame = match TelemetryFrame::decode(bytes) {
            Ok(f) => f,
            Err(e) => {
                // Name the batch if its header is readable, so the agent can drop it.
                if bytes.len() >= 24 && &bytes[..4] == FRAME_MAGIC {
                    let mut sid = [0u8; 8];
                    sid.copy_from_slice(&bytes[8..16]);
                    let mut seq = [0u8; 8];
                    seq.copy_from_slice(&bytes[16..24]);
                    if let Ok(session_id) = i64::try_from(u64::from_le_bytes(sid)) {
                        return self
                            .reject(
                                session_id,
                                u64::from_le_bytes(seq),
                                e.field,
                                e.problem.to_string(),
                            )
                            .await;
                    }
                }
                self.state.metrics.link.batch("rejected");
                return self.protocol_error("malformed_frame", e.to_string()).await;
            }
        };
        let (therapist_id, expected) = match self.access(frame.session_id).await {
            Ok(SessionAccess::Owner {
                therapist_id,
                channels,
            }) => (therapist_id, channels),
            Ok(SessionAccess::NotOwner { owner }) => {
                return self
                    .reject(
                        frame.session_id,
                        frame.seq,
                        "session_id",
                        format!("this session's telemetry is uploaded by its {owner} agent only"),
                    )
                    .await;
            }
            Ok(SessionAccess::Denied) => {
                return self
                    .reject(
                        frame.session_id,
                        frame.seq,
                        "session_id",
                        "not a started session of this agent".into(),
                    )
                    .await;
            }
            Err(e) => {
                tracing::error!(error = ?e, "session lookup failed");
                return false;
            }
        };
        if frame.channels != expected {
            return self
                .reject(
                    frame.session_id,
                    frame.seq,
                    "channel_layout",
                    format!(
                        "the session's task fixes the channels {}, got {}",
                        expected.join(","),
                        frame.channels.join(",")
                    ),
                )
                .await;
        }
        let rate = frame.sample_rate_hz;
        if (rate - SAMPLE_RATE_HZ).abs() > SAMPLE_RATE_HZ * SAMPLE_RATE_TOLERANCE {
            return self
                .reject(
                    frame.session_id,
                    frame.seq,
                    "sample_rate_hz",
                    format!(
                        "{rate} Hz is outside {SAMPLE_RATE_HZ} Hz ± {} %",
                        SAMPLE_RATE_TOLERANCE * 100.0
                    ),
                )
                .await;
        }
        let (Ok(seq), Ok(first), Ok(n)) = (
            i64::try_from(frame.seq),
            i64::try_from(frame.first_sample),
            i64::try_from(frame.n_samples()),
        ) else {
            return self
                .reject(frame.session_id, frame.seq, "seq", "out of range".into())
                .await;
        };
        let block = Block {
            sample_type: match frame.sample_type {
                lar_core::protocol::link::SampleType::F32 => SampleType::F32,
                lar_core::protocol::link::SampleType::F64 => SampleType::F64,
            },
            first_sample: frame.first_sample,
            columns: std::mem::take(&mut frame.columns),
        };
        let encoded = block.encode_compact();
        frame.columns = block.columns;
        let Ok(data) = encoded else {
            return self
                .reject(
                    frame.session_id,
                    frame.seq,
                    "columns",
                    "cannot encode".into(),
                )
                .await;
        };
        let Ok(channels_json) = serde_json::to_string(&frame.channels) else {
            return false;
        };
        let stored = self
            .state
            .agents
            .ingest(&self.state.db)
            .store(NewBatch {
                session_id: frame.session_id,
                sample_rate_hz: frame.sample_rate_hz,
                channels_json,
                seq,
                first_sample: first,
                n_samples: n,
                data,
            })
            .await;
        match stored {
            Ok(BatchOutcome::Stored(kind)) => {
                // Committed: now (and only now) acknowledge.
                if kind == Stored::New {
                    self.state.metrics.link.batch("stored");
                    self.state
                        .metrics
                        .link
                        .samples
                        .inc_by(frame.n_samples() as u64);
                    self.state.live.telemetry(therapist_id, &frame);
                } else {
                    self.state.metrics.link.batch("duplicate");
                }
                self.send(ServerMessage::TelemetryAck {
                    session_id: frame.session_id,
                    seq: frame.seq,
                })
                .await
            }
            Ok(BatchOutcome::Refused { field, reason }) => {
                self.reject(frame.session_id, frame.seq, field, reason)
                    .await
            }
            Ok(BatchOutcome::LayoutMismatch) => {
                self.reject(
                    frame.session_id,
                    frame.seq,
                    "channel_layout",
                    "differs from the session's recording (sample rate or channels)".into(),
                )
                .await
            }
            Err(e) => {
                // Not committed, not acked: close so the agent resends after reconnecting.
                self.state.metrics.link.batch("failed");
                tracing::error!(agent_id = self.agent.id, error = %e, "storing a batch failed");
                let _ = self
                    .tx
                    .try_send(Outbound::Close(1011, "storage failure; resend"));
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn til_endpoints_a_master_must_not_be_pointed_at_are_refused() {
        use super::check_til_endpoint as check;
        for good in [
            "127.0.0.1:40000",
            "192.168.1.20:40000",
            "[::1]:40000",
            "10.0.0.7:9",
        ] {
            assert_eq!(check(Some(good.into())), Ok(Some(good.into())), "{good}");
        }
        assert_eq!(check(None), Ok(None));
        for bad in [
            "169.254.169.254:80",
            "[fe80::1]:40000",
            "0.0.0.0:40000",
            "224.0.0.1:40000",
            "255.255.255.255:40000",
            "127.0.0.1:0",
            "metadata.google.internal:80",
            "",
        ] {
            let err = check(Some(bad.into())).expect_err(bad);
            assert!(err.starts_with("til_endpoint"), "{err}");
        }
    }

    #[test]
    fn clip_cuts_at_a_character_boundary() {
        assert_eq!(super::clip("abc", 3), "abc");
        assert_eq!(super::clip("ζζζζ", 2), "ζζ…");
        assert_eq!(
            super::clip(&"x".repeat(3_000_000), 1000).chars().count(),
            1001
        );
    }

    use super::*;

    const S: Duration = Duration::from_secs(1);

    #[test]
    fn rtt_is_smoothed_and_loss_counts_only_judged_pings() {
        let t0 = Instant::now();
        let mut p = LinkProbe::new(S, 30 * S);
        assert_eq!(p.quality(t0), LinkQuality::default());
        let a = p.ping(t0);
        p.pong(&a, t0 + Duration::from_millis(10));
        let q = p.quality(t0 + S);
        assert_eq!(q.rtt_ms, Some(10.0));
        // The only ping is younger than the grace (2 intervals): loss not yet judged.
        assert_eq!(q.loss_percent, None);
        let _lost = p.ping(t0 + S);
        let c = p.ping(t0 + 2 * S);
        p.pong(&c, t0 + 2 * S + Duration::from_millis(18));
        // srtt = 10 + (18 - 10) / 8
        let q = p.quality(t0 + 4 * S);
        assert!((q.rtt_ms.expect("measured") - 11.0).abs() < 1e-9, "{q:?}");
        // 3 judged, 1 unanswered.
        let loss = q.loss_percent.expect("judged");
        assert!((loss - 100.0 / 3.0).abs() < 1e-9, "{loss}");
    }

    #[test]
    fn foreign_and_duplicate_pongs_are_ignored_and_the_window_slides() {
        let t0 = Instant::now();
        let mut p = LinkProbe::new(S, 5 * S);
        let a = p.ping(t0);
        p.pong(b"agent's own", t0);
        p.pong(&a, t0 + Duration::from_millis(4));
        p.pong(&a, t0 + Duration::from_millis(400));
        assert_eq!(p.quality(t0 + 3 * S).rtt_ms, Some(4.0));
        assert_eq!(p.quality(t0 + 3 * S).loss_percent, Some(0.0));
        // Unanswered pings at 1..=9 s; the answered one at 0 s leaves the 5 s window.
        for i in 1..10 {
            let _ = p.ping(t0 + i * S);
        }
        assert_eq!(p.quality(t0 + 10 * S).loss_percent, Some(100.0));
        assert!(p.sent.len() <= 6, "{}", p.sent.len());
        p.forget_last();
        assert_eq!(p.sent.back().map(|e| e.0), Some(8));
    }
}
