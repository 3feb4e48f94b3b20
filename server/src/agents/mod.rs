//! The agent link (`GET /api/v1/agents/ws`, `docs/protocol.md`; the upgrade is
//! `crate::http::agent_link`'s): a hub of connected agents, the per-connection protocol
//! ([`conn`]), the group-committed telemetry ingest ([`ingest`]) and the [`Dispatcher`], which
//! turns the clinic's events (a session started or stopped, a prescription approved) into
//! link messages. The e-stop relays are REST handlers (`crate::http::estop`).
//!
//! Concurrency: the hub's maps sit behind `std::sync::Mutex`es held for one insert, remove or
//! clone — never across `.await`. Each connection has a bounded outbound queue
//! ([`LinkSettings::outbound_queue`]); a relay that finds it full closes that connection (the
//! agent reconnects and is resynchronised from the database), so control messages are never
//! silently dropped and memory never grows.
//!
//! Link quality: each connection pings its agent every [`LinkSettings::ping_interval`] and
//! keeps the measured [`LinkQuality`] in the hub (for the snapshot and `GET /agents`).
//!
//! Owns: connection lifecycle, presence, link quality, dispatch. Must not own: SQL (in
//! `crate::db::link`), the wire format (`lar_core::protocol::link`), live fan-out
//! (`crate::live`, which it publishes to), HTTP types (it never imports `crate::http`).

pub mod conn;
pub mod ingest;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use lar_core::protocol::link::{
    AxisImpedance, AxisName, PrescriptionDispatch, ServerMessage, SessionMode, TilPairing, TilRole,
};
use tokio::sync::{mpsc, watch};

use crate::clinic::events::BoxFuture;
use crate::clinic::{ClinicEvent, Session, SessionKind, Subscriber};
use crate::db;
use crate::metrics::Metrics;

/// What the agent link needs from the server: the database, the hub of connected agents, the
/// live view it publishes to and the metrics. Built by the crate root from its state; the link
/// never sees the HTTP layer.
#[derive(Clone, Debug)]
pub struct LinkContext {
    pub db: crate::db::Db,
    pub agents: Arc<AgentHub>,
    pub live: Arc<crate::live::LiveHub>,
    pub metrics: Arc<Metrics>,
    /// The clinic's event bus, for what an agent's message changes in the clinic (a refused
    /// prescription aborts its running TOOL sessions). Weak: the bus's subscribers hold link
    /// contexts themselves.
    pub events: std::sync::Weak<crate::clinic::EventBus>,
}

/// Link timing and limits.
#[derive(Debug, Clone, Copy)]
pub struct LinkSettings {
    /// Both sides send a heartbeat this often.
    pub heartbeat_interval: Duration,
    /// An agent silent for this many intervals is marked offline and disconnected.
    pub missed_heartbeats: u32,
    /// Outbound control messages queued per connection before it is closed as stuck.
    pub outbound_queue: usize,
    /// Largest websocket message accepted from an agent.
    pub max_message_bytes: usize,
    /// Time allowed between the upgrade and the agent's `hello`.
    pub hello_timeout: Duration,
    /// The server sends a websocket ping this often to measure the link ([`conn::LinkProbe`]).
    pub ping_interval: Duration,
    /// Loss is the share of the pings of this last window left unanswered.
    pub link_window: Duration,
    /// Group commit of telemetry batches ([`ingest`]).
    pub ingest: ingest::IngestSettings,
}

impl Default for LinkSettings {
    fn default() -> Self {
        Self {
            heartbeat_interval: Duration::from_secs(5),
            missed_heartbeats: 3,
            outbound_queue: 256,
            max_message_bytes: lar_core::protocol::link::MAX_MESSAGE_BYTES,
            hello_timeout: Duration::from_secs(10),
            ping_interval: Duration::from_secs(1),
            link_window: Duration::from_secs(30),
            ingest: ingest::IngestSettings::default(),
        }
    }
}

/// A message for one connection's writer.
#[derive(Debug)]
pub(crate) enum Outbound {
    Msg(ServerMessage),
    /// Close with this code and reason.
    Close(u16, &'static str),
    /// A websocket ping with this payload (the probe's sequence number).
    Ping([u8; 8]),
}

/// What the server measured of an agent's link from its websocket pings; each `None` until
/// measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct LinkQuality {
    /// Smoothed round-trip time of the server's pings, ms.
    pub rtt_ms: Option<f64>,
    /// Share of the pings of the last window not answered, percent (0–100).
    pub loss_percent: Option<f64>,
}

#[derive(Debug, Clone)]
struct Conn {
    conn_id: u64,
    tx: mpsc::Sender<Outbound>,
    til_endpoint: Option<String>,
    link: LinkQuality,
}

/// The agents connected to the other replicas of the clinic (`crate::cluster`, over NATS):
/// what this replica's hub asks when an agent is not connected here. Must not block.
pub trait RemoteAgents: Send + Sync + std::fmt::Debug {
    /// Whether another replica reports the agent connected (recently).
    fn is_online(&self, agent_id: i64) -> bool;
    fn link(&self, agent_id: i64) -> Option<LinkQuality>;
    fn til_endpoint(&self, agent_id: i64) -> Option<String>;
    /// Forward `msg` to the replica holding the agent, without waiting; `true` when it was
    /// handed to the cluster (a replica holding the agent delivers it).
    fn send(&self, agent_id: i64, msg: &ServerMessage) -> bool;
    /// Forward `msg` and wait for the holding replica's answer: whether it queued `msg` on
    /// the agent's link (`false` also when no replica holds the agent or none answered).
    fn send_confirmed<'a>(
        &'a self,
        agent_id: i64,
        msg: &'a ServerMessage,
    ) -> std::pin::Pin<Box<dyn std::future::Future<Output = bool> + Send + 'a>>;
}

/// One locally connected agent, as announced to the other replicas.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LocalAgent {
    pub agent_id: i64,
    pub til_endpoint: Option<String>,
    pub rtt_ms: Option<f64>,
    pub loss_percent: Option<f64>,
}

/// Connected agents.
#[derive(Debug)]
pub struct AgentHub {
    settings: LinkSettings,
    metrics: Arc<Metrics>,
    conns: Mutex<HashMap<i64, Conn>>,
    /// TIL session keys of running sessions (fresh per start; in memory only).
    til_keys: Mutex<HashMap<i64, String>>,
    next_conn: AtomicU64,
    shutdown: watch::Sender<bool>,
    /// The telemetry writer, started by the first batch (on the serving runtime).
    ingest: OnceLock<ingest::Ingest>,
    /// The other replicas' agents, when there are replicas ([`RemoteAgents`]).
    remote: OnceLock<Arc<dyn RemoteAgents>>,
    /// Notified when an agent connects or disconnects here (the replicas announce it at once).
    presence_changed: tokio::sync::Notify,
}

impl AgentHub {
    pub fn new(settings: LinkSettings, metrics: Arc<Metrics>) -> Self {
        Self {
            settings,
            metrics,
            conns: Mutex::new(HashMap::new()),
            til_keys: Mutex::new(HashMap::new()),
            next_conn: AtomicU64::new(1),
            shutdown: watch::channel(false).0,
            ingest: OnceLock::new(),
            remote: OnceLock::new(),
            presence_changed: tokio::sync::Notify::new(),
        }
    }

    /// Resolves after the next agent connects or disconnects here (a permit is kept when
    /// nobody waits, so a change between two waits is not missed).
    pub async fn presence_changed(&self) {
        self.presence_changed.notified().await;
    }

    /// Ask `remote` about agents not connected here (set once, at start).
    pub fn set_remote(&self, remote: Arc<dyn RemoteAgents>) {
        let _ = self.remote.set(remote);
    }

    /// The agents connected to this replica, for the other replicas.
    pub fn local_agents(&self) -> Vec<LocalAgent> {
        let mut out: Vec<LocalAgent> = self
            .conns
            .lock()
            .map(|c| {
                c.iter()
                    .map(|(&agent_id, x)| LocalAgent {
                        agent_id,
                        til_endpoint: x.til_endpoint.clone(),
                        rtt_ms: x.link.rtt_ms,
                        loss_percent: x.link.loss_percent,
                    })
                    .collect()
            })
            .unwrap_or_default();
        out.sort_by_key(|a| a.agent_id);
        out
    }

    /// Whether the agent is connected to this replica.
    pub fn is_local(&self, agent_id: i64) -> bool {
        self.conns.lock().is_ok_and(|c| c.contains_key(&agent_id))
    }

    pub fn settings(&self) -> LinkSettings {
        self.settings
    }

    /// The group-commit writer of telemetry batches on `db`, started on first use (must be
    /// called on a tokio runtime).
    pub fn ingest(&self, db: &crate::db::Db) -> &ingest::Ingest {
        self.ingest.get_or_init(|| {
            ingest::Ingest::spawn(db.clone(), self.settings.ingest, self.metrics.clone())
        })
    }

    /// Resolves when [`AgentHub::shutdown`] is called (connection and live tasks exit).
    pub fn shutdown_signal(&self) -> watch::Receiver<bool> {
        self.shutdown.subscribe()
    }

    /// End every agent and live connection (server shutdown).
    pub fn shutdown(&self) {
        self.shutdown.send_replace(true);
    }

    /// Whether the agent has a live connection, here or (with replicas) to another replica.
    pub fn is_online(&self, agent_id: i64) -> bool {
        self.is_local(agent_id) || self.remote.get().is_some_and(|r| r.is_online(agent_id))
    }

    /// Agents connected now.
    pub fn online(&self) -> Vec<i64> {
        let mut ids: Vec<i64> = self
            .conns
            .lock()
            .map(|c| c.keys().copied().collect())
            .unwrap_or_default();
        ids.sort_unstable();
        ids
    }

    /// Register a connection, closing an older one of the same agent. Returns its id.
    pub(crate) fn register(
        &self,
        agent_id: i64,
        tx: mpsc::Sender<Outbound>,
        til_endpoint: Option<String>,
    ) -> u64 {
        let conn_id = self.next_conn.fetch_add(1, Ordering::Relaxed);
        let old = self.conns.lock().ok().and_then(|mut c| {
            c.insert(
                agent_id,
                Conn {
                    conn_id,
                    tx,
                    til_endpoint,
                    link: LinkQuality::default(),
                },
            )
        });
        match old {
            Some(old) => {
                let _ = old
                    .tx
                    .try_send(Outbound::Close(4000, "replaced by a newer connection"));
            }
            None => {
                self.metrics.link.agents_online.inc();
            }
        }
        self.presence_changed.notify_one();
        conn_id
    }

    /// The agent's measured link quality; `None` while it is offline.
    pub fn link(&self, agent_id: i64) -> Option<LinkQuality> {
        self.conns
            .lock()
            .ok()
            .and_then(|c| c.get(&agent_id).map(|x| x.link))
            .or_else(|| self.remote.get().and_then(|r| r.link(agent_id)))
    }

    /// Record a connection's measured link quality (ignored once it was replaced).
    pub(crate) fn set_link(&self, agent_id: i64, conn_id: u64, link: LinkQuality) {
        if let Ok(mut c) = self.conns.lock()
            && let Some(x) = c.get_mut(&agent_id)
            && x.conn_id == conn_id
        {
            x.link = link;
        }
    }

    /// Remove the connection if it is still the registered one; returns whether it was.
    pub(crate) fn unregister(&self, agent_id: i64, conn_id: u64) -> bool {
        let removed = self.conns.lock().is_ok_and(|mut c| {
            if c.get(&agent_id).is_some_and(|x| x.conn_id == conn_id) {
                c.remove(&agent_id);
                true
            } else {
                false
            }
        });
        if removed {
            self.metrics.link.agents_online.dec();
            self.presence_changed.notify_one();
        }
        removed
    }

    /// Queue `msg` for the agent, here or (with replicas) through the replica it is connected
    /// to. `false` if it is offline or its queue was full (then the connection is closed so it
    /// resynchronises on reconnect).
    pub fn send(&self, agent_id: i64, msg: ServerMessage) -> bool {
        if !self.is_local(agent_id)
            && let Some(remote) = self.remote.get()
        {
            return remote.send(agent_id, &msg);
        }
        self.send_local(agent_id, msg)
    }

    /// [`AgentHub::send`], and when the agent is on another replica, wait for that replica to
    /// confirm it queued `msg` (safety messages: the answer says who got it).
    pub async fn send_confirmed(&self, agent_id: i64, msg: ServerMessage) -> bool {
        if !self.is_local(agent_id)
            && let Some(remote) = self.remote.get()
        {
            return remote.send_confirmed(agent_id, &msg).await;
        }
        self.send_local(agent_id, msg)
    }

    /// [`AgentHub::send`] to an agent connected to this replica only.
    pub fn send_local(&self, agent_id: i64, msg: ServerMessage) -> bool {
        let Some(conn) = self
            .conns
            .lock()
            .ok()
            .and_then(|c| c.get(&agent_id).cloned())
        else {
            return false;
        };
        match conn.tx.try_send(Outbound::Msg(msg)) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Full(_)) => {
                tracing::warn!(
                    agent_id,
                    "agent outbound queue full; closing its connection"
                );
                self.unregister(agent_id, conn.conn_id);
                false
            }
            Err(mpsc::error::TrySendError::Closed(_)) => false,
        }
    }

    fn til_endpoint(&self, agent_id: i64) -> Option<String> {
        if self.is_local(agent_id) {
            return self
                .conns
                .lock()
                .ok()
                .and_then(|c| c.get(&agent_id).and_then(|x| x.til_endpoint.clone()));
        }
        self.remote.get().and_then(|r| r.til_endpoint(agent_id))
    }

    fn til_key(&self, session_id: i64) -> anyhow::Result<String> {
        if let Some(k) = self
            .til_keys
            .lock()
            .ok()
            .and_then(|k| k.get(&session_id).cloned())
        {
            return Ok(k);
        }
        let mut bytes = [0u8; 32];
        rand::TryRngCore::try_fill_bytes(&mut rand::rngs::OsRng, &mut bytes)
            .map_err(|e| anyhow::anyhow!("OS random generator failed: {e}"))?;
        let key: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        if let Ok(mut k) = self.til_keys.lock() {
            return Ok(k.entry(session_id).or_insert(key).clone());
        }
        Ok(key)
    }

    fn forget_til_key(&self, session_id: i64) {
        if let Ok(mut k) = self.til_keys.lock() {
            k.remove(&session_id);
        }
    }
}

/// The `session_assigned` message for `agent_id`'s part in session `s`.
pub(crate) async fn assignment(
    state: &LinkContext,
    s: &Session,
    agent_id: i64,
) -> anyhow::Result<ServerMessage> {
    let task = db::tasks::by_id(&state.db, s.task_id)
        .await?
        .ok_or_else(|| anyhow::anyhow!("task {} of session {} missing", s.task_id, s.id))?;
    let mode = match s.kind {
        SessionKind::Til => SessionMode::Til,
        SessionKind::Tool => SessionMode::Tool,
    };
    let til = match (mode, s.home_agent_id, s.master_agent_id) {
        (SessionMode::Til, Some(home), Some(master)) => {
            let (role, peer) = if agent_id == master {
                (TilRole::Master, home)
            } else {
                (TilRole::Home, master)
            };
            Some(TilPairing {
                role,
                peer_agent_id: peer,
                peer_endpoint: state.agents.til_endpoint(peer),
                session_key_hex: state.agents.til_key(s.id)?,
            })
        }
        _ => None,
    };
    Ok(ServerMessage::SessionAssigned {
        session_id: s.id,
        mode,
        task: task.code,
        dof: u8::try_from(task.dof).unwrap_or(0),
        prescription_id: s.prescription_id,
        til,
    })
}

/// The dispatch message of a stored prescription.
pub(crate) async fn dispatch_message(
    state: &LinkContext,
    p: &db::prescriptions::Prescription,
) -> anyhow::Result<ServerMessage> {
    let task = db::tasks::by_id(&state.db, p.task_id)
        .await?
        .map(|t| t.code)
        .unwrap_or_default();
    let axes = crate::clinic::prescriptions::AxisImpedance::parse_stored(&p.impedance)?;
    let axes = axes
        .into_iter()
        .map(|a| {
            let axis = match a.axis.as_str() {
                "x" => AxisName::X,
                "y" => AxisName::Y,
                other => anyhow::bail!("prescription {}: unknown axis {other:?}", p.id),
            };
            Ok(AxisImpedance::new(axis, a.msd()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(ServerMessage::PrescriptionDispatch(PrescriptionDispatch {
        prescription_id: p.id,
        version: p.version,
        task,
        axes,
    }))
}

impl crate::clinic::Presence for AgentHub {
    fn is_online(&self, agent_id: i64) -> bool {
        AgentHub::is_online(self, agent_id)
    }
}

impl crate::live::AgentPresence for AgentHub {
    fn is_online(&self, agent_id: i64) -> bool {
        AgentHub::is_online(self, agent_id)
    }

    fn link(&self, agent_id: i64) -> (Option<f64>, Option<f64>) {
        let l = AgentHub::link(self, agent_id).unwrap_or_default();
        (l.rtt_ms, l.loss_percent)
    }
}

/// The agent dispatcher: the clinic's events become link messages — a started session's
/// assignment and start to each of its agents, a stop to each, an approved prescription to
/// the patient's online home agents (offline ones get it when they connect). Failures are
/// logged; an agent resynchronises from the database when it reconnects.
#[derive(Debug)]
pub struct Dispatcher {
    pub link: LinkContext,
}

impl Subscriber for Dispatcher {
    fn on_event<'a>(&'a self, event: &'a ClinicEvent) -> BoxFuture<'a> {
        Box::pin(async move {
            match event {
                ClinicEvent::SessionStarted { session } => {
                    if let Err(e) = session_started(&self.link, session).await {
                        tracing::warn!(session_id = session.id, error = %e, "notifying agents of a session start failed");
                    }
                }
                ClinicEvent::SessionStopped { session, .. } => {
                    for agent_id in session.agents() {
                        self.link.agents.send(
                            agent_id,
                            ServerMessage::Stop {
                                session_id: session.id,
                                outcome: session.state.as_str().to_owned(),
                            },
                        );
                    }
                    self.link.agents.forget_til_key(session.id);
                }
                ClinicEvent::SessionChanged { .. } => {}
                ClinicEvent::PrescriptionApproved {
                    prescription_id, ..
                } => {
                    if let Err(e) = prescription_approved(&self.link, *prescription_id).await {
                        tracing::warn!(prescription_id, error = %e, "dispatching a prescription failed");
                    }
                }
            }
        })
    }
}

async fn session_started(state: &LinkContext, s: &Session) -> anyhow::Result<()> {
    for agent_id in s.agents() {
        let msg = assignment(state, s, agent_id).await?;
        if state.agents.send(agent_id, msg) {
            state
                .agents
                .send(agent_id, ServerMessage::Start { session_id: s.id });
        }
    }
    Ok(())
}

async fn prescription_approved(state: &LinkContext, prescription_id: i64) -> anyhow::Result<()> {
    let Some(p) = db::prescriptions::get(&state.db, prescription_id).await? else {
        return Ok(());
    };
    let msg = dispatch_message(state, &p).await?;
    for agent_id in db::link::home_agents_of_patient(&state.db, p.patient_id).await? {
        if state.agents.send(agent_id, msg.clone()) {
            db::link::mark_dispatched(&state.db, p.id, agent_id, db::now_ms()).await?;
        }
    }
    Ok(())
}
