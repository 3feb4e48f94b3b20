//! The agent's link to the hospital server (`docs/protocol.md`): a tokio +
//! tokio-tungstenite websocket client that authenticates with the agent token, says hello,
//! answers heartbeats, validates dispatched prescriptions itself
//! (`lar_core::control::Prescription::validate`, the server's rule set) before anyone may use them, hands control
//! messages to the rest of the agent, and uploads telemetry losslessly.
//!
//! **Telemetry.** [`spawn_batcher`] drains the RT loop's telemetry ring
//! (`rt::buffers::telemetry` consumer) on the async side, cuts batches of
//! [`BatchConfig::batch_samples`] contiguous samples (or fewer after
//! [`BatchConfig::max_batch_age`], at a session change or at a gap in the sample index), and
//! writes each to the [`spool::Spool`] (fsync) *before* it may be sent. The link sends spooled
//! batches in (session, seq) order with at most [`LinkConfig::max_in_flight`] unacknowledged,
//! deletes a batch only when the server acks it, and on every (re)connect resends every
//! unacked batch from the start. A restarted agent resumes from its spool.
//!
//! **Control.** [`LinkHandle::control`] is a bounded channel ([`LinkConfig::control_queue`]);
//! if the consumer falls behind, further control messages are dropped and counted
//! ([`LinkStatus::control_dropped`]). The server's e-stop does not depend on that queue: on
//! arrival the link sets the level [`LinkHandle::remote_estop`] (an atomic the running 1 kHz
//! cycle reads every period, `AgentCycle::attach_remote_estop`), so the robot is latched
//! within one cycle of the message whatever the queue holds; `reset_e_stop` clears it (the
//! loop still needs its reset). The last-value slot [`LinkHandle::estop`] tells the rest of
//! the agent the same. Only prescriptions that passed validation are forwarded.
//!
//! **Instrumentation.** [`LinkConfig::batch_events`] and [`BatchConfig::batch_events`] (off
//! by default) report each batch's cut, every send and its ack or rejection as
//! [`BatchEvent`]s, time-stamped where they happen (the ingest bench of the `tools` crate
//! measures latencies of this client with them).
//!
//! Never runs on the 1 kHz thread; must not touch the robot: what to do on `Stop`, `EStop`
//! or a lost link is the consumer's decision (see docs/protocol.md for the required one).

pub mod spool;

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use lar_core::LarError;
use lar_core::control::Prescription;
use lar_core::protocol::link::{
    AgentMessage, AxisImpedance, FieldError, LINK_VERSION, MAX_MESSAGE_BYTES, PracticeAction,
    PrescriptionDispatch, SampleType, ServerMessage, SessionMode, TelemetryFrame, TilPairing,
};
use lar_core::safety::ImpedanceBounds;
use tokio::sync::{Notify, mpsc, watch};
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{self, Message};

use crate::error::AgentError;
use crate::rt::buffers::TelemetryRx;
use spool::{BatchKey, Spool, SpoolError};

/// How to reach the server and how hard to push.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// `ws://host:port/api/v1/agents/ws` (or `wss://`).
    pub url: String,
    /// More servers (replicas of the same clinic) to try, in order, when `url` cannot be
    /// reached: a connect that fails moves to the next URL at once; after a lost connection
    /// the same URL is tried first. The backoff grows only after a whole round has failed.
    pub fallback_urls: Vec<String>,
    /// The agent token from `POST /api/v1/agents` (`tdm_agt_…`).
    pub token: String,
    pub agent_version: String,
    pub capabilities: Vec<String>,
    pub til_endpoint: Option<String>,
    /// Bounds for validating prescriptions ((4.59) by default).
    pub bounds: ImpedanceBounds,
    /// Unacknowledged batches on the wire at once.
    pub max_in_flight: usize,
    pub control_queue: usize,
    /// Reconnect delay: doubles from `backoff_min` up to `backoff_max`.
    pub backoff_min: Duration,
    pub backoff_max: Duration,
    /// Where to report [`BatchEvent::Sent`], [`BatchEvent::Acked`] and
    /// [`BatchEvent::Rejected`] (instrumentation; `None` in the agent).
    pub batch_events: Option<BatchEvents>,
    /// TLS for `wss://` URLs ([`tls_config`]); `None`: the public web roots.
    pub tls: Option<Arc<rustls::ClientConfig>>,
}

/// The TLS client configuration of the server link: the public web PKI roots (Mozilla's, via
/// `webpki-roots`) plus, when given, every certificate of the PEM file `extra_ca` (a clinic's
/// own CA). Errors name the file and what is wrong with it.
pub fn tls_config(extra_ca: Option<&std::path::Path>) -> Result<Arc<rustls::ClientConfig>, String> {
    use rustls_pki_types::CertificateDer;
    use rustls_pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore::empty();
    roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned());
    if let Some(path) = extra_ca {
        let certs = CertificateDer::pem_file_iter(path)
            .map_err(|e| format!("{}: {e}", path.display()))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        if certs.is_empty() {
            return Err(format!("{}: no PEM certificate in it", path.display()));
        }
        for cert in certs {
            roots
                .add(cert)
                .map_err(|e| format!("{}: not a usable CA certificate: {e}", path.display()))?;
        }
    }
    // ring, the provider the workspace compiles in (as for the tools' HTTP client; aws-lc-rs
    // would need cmake and nasm to build). rustls deprecates it only for its lack of
    // post-quantum key exchange.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| format!("TLS set-up: {e}"))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}

impl LinkConfig {
    pub fn new(url: impl Into<String>, token: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            fallback_urls: Vec::new(),
            token: token.into(),
            agent_version: env!("CARGO_PKG_VERSION").to_owned(),
            capabilities: vec!["telemetry_v1".to_owned()],
            til_endpoint: None,
            bounds: ImpedanceBounds::THESIS,
            max_in_flight: 32,
            control_queue: 64,
            backoff_min: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            batch_events: None,
            tls: None,
        }
    }
}

/// A telemetry batch's way through the client, for instrumentation ([`LinkConfig::batch_events`],
/// [`BatchConfig::batch_events`]). `at` is when it happened: the cut (before the spool's
/// fsync), just before the frame was handed to the socket, the arrival of the server's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchEvent {
    /// The batcher cut the batch and wrote it to the spool under `key`.
    Spooled {
        key: BatchKey,
        first_sample: u64,
        samples: u64,
        at: std::time::Instant,
    },
    /// The link sent the batch (again after each reconnect until it is acknowledged).
    Sent {
        key: BatchKey,
        at: std::time::Instant,
    },
    /// The server acknowledged the batch; `deleted` is false for a repeated ack (or an ack of
    /// a batch this spool never held).
    Acked {
        key: BatchKey,
        deleted: bool,
        at: std::time::Instant,
    },
    /// The server refused the batch for good (moved to `spool/rejected`).
    Rejected {
        key: BatchKey,
        at: std::time::Instant,
    },
}

/// The receiving end of [`BatchEvent`]s is the consumer's; sending never blocks.
pub type BatchEvents = mpsc::UnboundedSender<BatchEvent>;

fn report_batch(events: Option<&BatchEvents>, event: BatchEvent) {
    if let Some(tx) = events {
        let _ = tx.send(event);
    }
}

/// A prescription that passed the agent's own validation.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidatedPrescription {
    pub dispatch: PrescriptionDispatch,
    pub impedance: Prescription,
}

/// Control messages for the rest of the agent.
#[derive(Debug, Clone, PartialEq)]
pub enum Control {
    SessionAssigned {
        session_id: i64,
        mode: SessionMode,
        task: String,
        dof: u8,
        prescription_id: Option<i64>,
        til: Option<TilPairing>,
    },
    Prescription(ValidatedPrescription),
    Start {
        session_id: i64,
    },
    Stop {
        session_id: i64,
        outcome: String,
    },
    EStop {
        session_id: Option<i64>,
        reason: String,
    },
    ResetEStop {
        session_id: Option<i64>,
    },
    /// The server's answer to the patient's practice request.
    PracticeAnswer {
        action: PracticeAction,
        accepted: bool,
        session_id: Option<i64>,
        reason: Option<String>,
    },
}

/// The remote e-stop, last value wins.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EStopState {
    pub latched: bool,
    pub session_id: Option<i64>,
    pub reason: Option<String>,
    /// E-stops received since start.
    pub count: u64,
}

/// What the link is doing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkStatus {
    pub connected: bool,
    pub agent_id: Option<i64>,
    /// Successful connections since start.
    pub connections: u64,
    pub acked: u64,
    pub rejected: u64,
    pub control_dropped: u64,
    pub last_error: Option<String>,
}

/// The rest of the agent's side of the link.
#[derive(Debug)]
pub struct LinkHandle {
    pub control: mpsc::Receiver<Control>,
    pub estop: watch::Receiver<EStopState>,
    /// The server's e-stop as a level: set when `e_stop` arrives, cleared by `reset_e_stop`.
    pub remote_estop: Arc<AtomicBool>,
    pub status: watch::Receiver<LinkStatus>,
    outbound: mpsc::Sender<AgentMessage>,
    stop: watch::Sender<bool>,
    task: JoinHandle<()>,
}

impl LinkHandle {
    /// Queue a safety event or state change for the server (kept across reconnects, bounded:
    /// `Err` when full).
    pub fn report(&self, msg: AgentMessage) -> Result<(), AgentMessage> {
        self.outbound.try_send(msg).map_err(|e| e.into_inner())
    }

    /// A sender for reports, for other tasks.
    pub fn reporter(&self) -> mpsc::Sender<AgentMessage> {
        self.outbound.clone()
    }

    /// Close the connection and end the link task.
    pub async fn shutdown(self) {
        self.stop.send_replace(true);
        let _ = self.task.await;
    }

    /// End the link task at once, as a crash would (tests of resume).
    pub fn abort(self) {
        self.task.abort();
    }
}

/// Check a dispatched prescription with `lar_core::safety` (finite, (4.59) bounds, passive,
/// ζ ≥ ζ_min). The error names the field.
pub fn validate_prescription(
    d: &PrescriptionDispatch,
    bounds: &ImpedanceBounds,
) -> Result<Prescription, FieldError> {
    let to_field = |e: LarError| match e {
        LarError::Invalid { field, reason } | LarError::Infeasible { field, reason } => {
            FieldError { field, reason }
        }
        LarError::Solver(reason) => FieldError {
            field: "impedance".to_owned(),
            reason,
        },
    };
    let axes: Vec<lar_core::Msd> = d.axes.iter().map(AxisImpedance::msd).collect();
    let p = Prescription::new(&axes).map_err(to_field)?;
    p.validate(bounds).map_err(to_field)?;
    Ok(p)
}

/// Start the link on the current tokio runtime, uploading from `spool`. `spool_notify` is
/// the batcher's "new batch" signal ([`Batcher::notify`]).
pub fn spawn_link(config: LinkConfig, spool: Arc<Spool>, spool_notify: Arc<Notify>) -> LinkHandle {
    let (control_tx, control) = mpsc::channel(config.control_queue.max(1));
    let (estop_tx, estop) = watch::channel(EStopState::default());
    let remote_estop = Arc::new(AtomicBool::new(false));
    let (status_tx, status) = watch::channel(LinkStatus::default());
    let (outbound, outbound_rx) = mpsc::channel(256);
    let (stop, stop_rx) = watch::channel(false);
    let link = Link {
        config,
        spool,
        spool_notify,
        control_tx,
        estop_tx,
        remote_estop: remote_estop.clone(),
        status_tx,
        outbound_rx,
        stop_rx,
    };
    let task = tokio::spawn(link.run());
    LinkHandle {
        control,
        estop,
        remote_estop,
        status,
        outbound,
        stop,
        task,
    }
}

struct Link {
    config: LinkConfig,
    spool: Arc<Spool>,
    spool_notify: Arc<Notify>,
    control_tx: mpsc::Sender<Control>,
    estop_tx: watch::Sender<EStopState>,
    remote_estop: Arc<AtomicBool>,
    status_tx: watch::Sender<LinkStatus>,
    outbound_rx: mpsc::Receiver<AgentMessage>,
    stop_rx: watch::Receiver<bool>,
}

/// Why a connection ended.
enum End {
    Stop,
    Lost(String),
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

impl Link {
    async fn run(mut self) {
        let mut backoff = self.config.backoff_min;
        let urls: Vec<String> = std::iter::once(self.config.url.clone())
            .chain(self.config.fallback_urls.iter().cloned())
            .collect();
        let mut current = 0;
        let mut failed_in_round = 0;
        loop {
            if *self.stop_rx.borrow() {
                return;
            }
            let url = &urls[current % urls.len()];
            match self.connect(url).await {
                Ok(ws) => {
                    tracing::debug!(%url, "server link connected");
                    let welcomed_before = self.status_tx.borrow().connections;
                    let end = self.session(ws).await;
                    // Only a welcome counts as reaching the server: one that accepts the
                    // socket and then closes it or never welcomes (its database hung) is a
                    // failed connect, so the agent moves on and the backoff grows.
                    let welcomed = self.status_tx.borrow().connections > welcomed_before;
                    self.status_tx.send_modify(|s| s.connected = false);
                    match end {
                        End::Stop => return,
                        End::Lost(why) => {
                            tracing::warn!(%why, "server link lost; reconnecting");
                            self.status_tx.send_modify(|s| s.last_error = Some(why));
                        }
                    }
                    if welcomed {
                        // Back to the same server first, at once after a short pause.
                        backoff = self.config.backoff_min;
                        failed_in_round = 0;
                    } else {
                        current = (current + 1) % urls.len();
                        failed_in_round += 1;
                        if failed_in_round < urls.len() {
                            continue; // the next server at once
                        }
                        failed_in_round = 0;
                    }
                }
                Err(why) => {
                    tracing::info!(%url, %why, ?backoff, "server link: connect failed");
                    self.status_tx.send_modify(|s| s.last_error = Some(why));
                    current = (current + 1) % urls.len();
                    failed_in_round += 1;
                    if failed_in_round < urls.len() {
                        continue; // the next server at once
                    }
                    failed_in_round = 0;
                }
            }
            // Backoff with a little jitter (sub-millisecond clock bits), interruptible by stop.
            let jitter = Duration::from_micros(u64::from(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.subsec_micros())
                    % 1000,
            ));
            tokio::select! {
                () = tokio::time::sleep(backoff + jitter) => {}
                _ = self.stop_rx.changed() => return,
            }
            backoff = (backoff * 2).min(self.config.backoff_max);
        }
    }

    async fn connect(&self, url: &str) -> Result<Ws, String> {
        let mut req = url
            .into_client_request()
            .map_err(|e| format!("bad server URL: {e}"))?;
        let value = format!("Bearer {}", self.config.token)
            .parse()
            .map_err(|_| "token is not a valid header value".to_owned())?;
        req.headers_mut()
            .insert(tungstenite::http::header::AUTHORIZATION, value);
        let config = WebSocketConfig::default()
            .max_message_size(Some(MAX_MESSAGE_BYTES))
            .max_frame_size(Some(MAX_MESSAGE_BYTES));
        let (ws, _) = tokio::time::timeout(
            Duration::from_secs(10),
            tokio_tungstenite::connect_async_tls_with_config(
                req,
                Some(config),
                true,
                self.config
                    .tls
                    .clone()
                    .map(tokio_tungstenite::Connector::Rustls),
            ),
        )
        .await
        .map_err(|_| "connect timed out".to_owned())?
        .map_err(|e| match e {
            tungstenite::Error::Http(resp) if resp.status().as_u16() == 401 => {
                "server refused the agent token (401)".to_owned()
            }
            other => other.to_string(),
        })?;
        Ok(ws)
    }

    async fn send_json(ws: &mut Ws, msg: &AgentMessage) -> Result<(), String> {
        let text = serde_json::to_string(msg).map_err(|e| e.to_string())?;
        ws.send(Message::text(text))
            .await
            .map_err(|e| e.to_string())
    }

    /// One connection: hello/welcome, then the upload and control loop.
    async fn session(&mut self, mut ws: Ws) -> End {
        let hello = AgentMessage::Hello {
            protocol_version: LINK_VERSION,
            agent_version: self.config.agent_version.clone(),
            capabilities: self.config.capabilities.clone(),
            agent_id: self.status_tx.borrow().agent_id,
            til_endpoint: self.config.til_endpoint.clone(),
        };
        if let Err(e) = Self::send_json(&mut ws, &hello).await {
            return End::Lost(e);
        }
        let welcome = tokio::time::timeout(Duration::from_secs(10), ws.next()).await;
        let (interval, missed) = match welcome {
            Ok(Some(Ok(Message::Text(t)))) => match serde_json::from_str::<ServerMessage>(&t) {
                Ok(ServerMessage::Welcome {
                    agent_id,
                    heartbeat_interval_ms,
                    missed_heartbeats,
                    ..
                }) => {
                    self.status_tx.send_modify(|s| {
                        s.agent_id = Some(agent_id);
                        s.connected = true;
                        s.connections += 1;
                        s.last_error = None;
                    });
                    (
                        Duration::from_millis(heartbeat_interval_ms.max(10)),
                        missed_heartbeats.max(1),
                    )
                }
                Ok(ServerMessage::Error { code, message }) => {
                    return End::Lost(format!("server refused hello: {code}: {message}"));
                }
                _ => return End::Lost("expected welcome".to_owned()),
            },
            _ => return End::Lost("no welcome".to_owned()),
        };
        let mut in_flight: BTreeSet<BatchKey> = BTreeSet::new();
        let mut heartbeat = tokio::time::interval(interval);
        let mut last_rx = tokio::time::Instant::now();
        loop {
            // Fill the window with spooled batches not yet sent on this connection, in order.
            let room = self.config.max_in_flight.saturating_sub(in_flight.len());
            if room > 0 {
                for key in self.spool.next_unsent(&in_flight, room) {
                    let spool = self.spool.clone();
                    let bytes = match tokio::task::spawn_blocking(move || spool.read(key)).await {
                        Ok(Ok(b)) => b,
                        Ok(Err(e)) => return End::Lost(format!("spool read: {e}")),
                        Err(e) => return End::Lost(format!("spool read task: {e}")),
                    };
                    report_batch(
                        self.config.batch_events.as_ref(),
                        BatchEvent::Sent {
                            key,
                            at: std::time::Instant::now(),
                        },
                    );
                    if let Err(e) = ws.send(Message::binary(bytes)).await {
                        return End::Lost(e.to_string());
                    }
                    in_flight.insert(key);
                }
            }
            tokio::select! {
                incoming = ws.next() => {
                    last_rx = tokio::time::Instant::now();
                    match incoming {
                        Some(Ok(Message::Text(t))) => {
                            match serde_json::from_str::<ServerMessage>(&t) {
                                Ok(msg) => {
                                    if let Err(e) = self.on_message(&mut ws, msg, &mut in_flight).await {
                                        return End::Lost(e);
                                    }
                                }
                                Err(e) => return End::Lost(format!("malformed server message: {e}")),
                            }
                        }
                        Some(Ok(Message::Close(frame))) => {
                            return End::Lost(format!("server closed: {frame:?}"));
                        }
                        Some(Ok(_)) => {}
                        Some(Err(e)) => return End::Lost(e.to_string()),
                        None => return End::Lost("connection closed".to_owned()),
                    }
                }
                () = self.spool_notify.notified() => {}
                report = self.outbound_rx.recv() => {
                    if let Some(msg) = report
                        && let Err(e) = Self::send_json(&mut ws, &msg).await
                    {
                        // Not sent: it is lost with the connection (documented).
                        return End::Lost(e);
                    }
                }
                _ = heartbeat.tick() => {
                    if last_rx.elapsed() > interval * missed {
                        return End::Lost("server missed heartbeats".to_owned());
                    }
                    let t_ms = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_millis() as i64);
                    if let Err(e) = Self::send_json(&mut ws, &AgentMessage::Heartbeat { t_ms }).await {
                        return End::Lost(e);
                    }
                }
                _ = self.stop_rx.changed() => {
                    let _ = ws.close(None).await;
                    return End::Stop;
                }
            }
        }
    }

    fn forward(&self, c: Control) {
        if self.control_tx.try_send(c).is_err() {
            tracing::warn!("control queue full; control message dropped");
            self.status_tx.send_modify(|s| s.control_dropped += 1);
        }
    }

    async fn on_message(
        &mut self,
        ws: &mut Ws,
        msg: ServerMessage,
        in_flight: &mut BTreeSet<BatchKey>,
    ) -> Result<(), String> {
        let arrived = std::time::Instant::now();
        match msg {
            ServerMessage::TelemetryAck { session_id, seq } => {
                let key = (session_id, seq);
                in_flight.remove(&key);
                let spool = self.spool.clone();
                let deleted = tokio::task::spawn_blocking(move || spool.ack(key))
                    .await
                    .map_err(|e| e.to_string())?
                    .map_err(|e| format!("spool delete: {e}"))?;
                report_batch(
                    self.config.batch_events.as_ref(),
                    BatchEvent::Acked {
                        key,
                        deleted,
                        at: arrived,
                    },
                );
                if deleted {
                    self.status_tx.send_modify(|s| s.acked += 1);
                }
            }
            ServerMessage::TelemetryReject {
                session_id,
                seq,
                error,
            } => {
                tracing::error!(session_id, seq, field = %error.field, reason = %error.reason,
                    "server rejected a telemetry batch; kept in spool/rejected");
                let key = (session_id, seq);
                in_flight.remove(&key);
                let spool = self.spool.clone();
                tokio::task::spawn_blocking(move || spool.reject(key))
                    .await
                    .map_err(|e| e.to_string())?
                    .map_err(|e| format!("spool reject: {e}"))?;
                report_batch(
                    self.config.batch_events.as_ref(),
                    BatchEvent::Rejected { key, at: arrived },
                );
                self.status_tx.send_modify(|s| s.rejected += 1);
            }
            ServerMessage::PrescriptionDispatch(d) => {
                let result = validate_prescription(&d, &self.config.bounds);
                let reply = AgentMessage::PrescriptionValidation {
                    prescription_id: d.prescription_id,
                    version: d.version,
                    accepted: result.is_ok(),
                    error: result.as_ref().err().cloned(),
                };
                match result {
                    Ok(impedance) => self.forward(Control::Prescription(ValidatedPrescription {
                        dispatch: d,
                        impedance,
                    })),
                    Err(e) => tracing::warn!(field = %e.field, reason = %e.reason,
                        "prescription refused by the agent's validation"),
                }
                Self::send_json(ws, &reply).await?;
            }
            ServerMessage::SessionAssigned {
                session_id,
                mode,
                task,
                dof,
                prescription_id,
                til,
            } => self.forward(Control::SessionAssigned {
                session_id,
                mode,
                task,
                dof,
                prescription_id,
                til,
            }),
            ServerMessage::Start { session_id } => self.forward(Control::Start { session_id }),
            ServerMessage::Stop {
                session_id,
                outcome,
            } => self.forward(Control::Stop {
                session_id,
                outcome,
            }),
            ServerMessage::EStop { session_id, reason } => {
                // First the level the loop reads: nothing below can delay or drop it.
                self.remote_estop.store(true, Ordering::SeqCst);
                self.estop_tx.send_modify(|e| {
                    e.latched = true;
                    e.session_id = session_id;
                    e.reason = Some(reason.clone());
                    e.count += 1;
                });
                self.forward(Control::EStop { session_id, reason });
            }
            ServerMessage::ResetEStop { session_id } => {
                self.remote_estop.store(false, Ordering::SeqCst);
                self.estop_tx.send_modify(|e| {
                    e.latched = false;
                    e.session_id = session_id;
                });
                self.forward(Control::ResetEStop { session_id });
            }
            ServerMessage::PracticeAnswer {
                action,
                accepted,
                session_id,
                reason,
            } => self.forward(Control::PracticeAnswer {
                action,
                accepted,
                session_id,
                reason,
            }),
            ServerMessage::Heartbeat { .. } | ServerMessage::Welcome { .. } => {}
            ServerMessage::Error { code, message } => {
                tracing::warn!(%code, %message, "server reported an error");
            }
        }
        Ok(())
    }
}

/// One sample from the RT loop's telemetry ring: `N` channel values of sample `index` of a
/// session (indices increase by one per loop period).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetrySample<const N: usize> {
    pub session_id: i64,
    pub index: u64,
    pub values: [f64; N],
}

/// How telemetry is cut into batches.
#[derive(Debug, Clone)]
pub struct BatchConfig {
    /// Channel names with units, one per value of [`TelemetrySample::values`].
    pub channels: Vec<String>,
    pub sample_rate_hz: f64,
    pub sample_type: SampleType,
    /// Samples per batch (100 = 100 ms at 1 kHz; 1000 = 1 s).
    pub batch_samples: usize,
    /// A partial batch is cut after this long.
    pub max_batch_age: Duration,
    /// How often the ring is drained.
    pub poll: Duration,
    /// Where to report [`BatchEvent::Spooled`] (instrumentation; `None` in the agent).
    pub batch_events: Option<BatchEvents>,
}

impl BatchConfig {
    pub fn new(channels: Vec<String>, sample_rate_hz: f64) -> Self {
        Self {
            channels,
            sample_rate_hz,
            sample_type: SampleType::F64,
            batch_samples: 100,
            max_batch_age: Duration::from_millis(500),
            poll: Duration::from_millis(10),
            batch_events: None,
        }
    }
}

/// The running batcher.
#[derive(Debug)]
pub struct Batcher {
    /// Signalled after each spooled batch (hand to [`spawn_link`]).
    pub notify: Arc<Notify>,
    /// Samples refused because the spool was full.
    pub spool_full_samples: watch::Receiver<u64>,
    stop: watch::Sender<bool>,
    task: JoinHandle<()>,
}

impl Batcher {
    /// Flush the partial batch and end.
    pub async fn finish(self) {
        self.stop.send_replace(true);
        let _ = self.task.await;
    }
}

struct Pending {
    session_id: i64,
    first: u64,
    columns: Vec<Vec<f64>>,
    started: tokio::time::Instant,
}

/// Drain `ring` into `spool` on the current runtime (never on the loop's thread).
pub fn spawn_batcher<const N: usize>(
    ring: TelemetryRx<TelemetrySample<N>>,
    config: BatchConfig,
    spool: Arc<Spool>,
) -> Result<Batcher, AgentError> {
    if config.channels.len() != N {
        return Err(AgentError::config(
            "channels",
            format!("{} names for {N} values", config.channels.len()),
        ));
    }
    if config.batch_samples == 0 || config.batch_samples > lar_core::protocol::link::MAX_SAMPLES {
        return Err(AgentError::config(
            "batch_samples",
            format!("must be in 1..={}", lar_core::protocol::link::MAX_SAMPLES),
        ));
    }
    let notify = Arc::new(Notify::new());
    let (stop, mut stop_rx) = watch::channel(false);
    let (full_tx, spool_full_samples) = watch::channel(0u64);
    let n2 = notify.clone();
    let task = tokio::spawn(async move {
        let mut pending: Option<Pending> = None;
        let mut tick = tokio::time::interval(config.poll);
        loop {
            let stopping = tokio::select! {
                _ = tick.tick() => false,
                _ = stop_rx.changed() => true,
            };
            while let Some(s) = ring.pop() {
                let fits = pending.as_ref().is_some_and(|p| {
                    p.session_id == s.session_id && p.first + p.columns[0].len() as u64 == s.index
                });
                if !fits && let Some(p) = pending.take() {
                    flush(&spool, &config, p, &n2, &full_tx).await;
                }
                let p = pending.get_or_insert_with(|| Pending {
                    session_id: s.session_id,
                    first: s.index,
                    columns: vec![Vec::with_capacity(config.batch_samples); N],
                    started: tokio::time::Instant::now(),
                });
                for (c, v) in p.columns.iter_mut().zip(s.values) {
                    c.push(v);
                }
                if p.columns[0].len() >= config.batch_samples
                    && let Some(p) = pending.take()
                {
                    flush(&spool, &config, p, &n2, &full_tx).await;
                }
            }
            let old = pending
                .as_ref()
                .is_some_and(|p| p.started.elapsed() >= config.max_batch_age);
            if (old || stopping)
                && let Some(p) = pending.take()
            {
                flush(&spool, &config, p, &n2, &full_tx).await;
            }
            if stopping {
                return;
            }
        }
    });
    Ok(Batcher {
        notify,
        spool_full_samples,
        stop,
        task,
    })
}

async fn flush(
    spool: &Arc<Spool>,
    config: &BatchConfig,
    p: Pending,
    notify: &Notify,
    full: &watch::Sender<u64>,
) {
    let n = p.columns[0].len() as u64;
    let cut = std::time::Instant::now();
    let first_sample = p.first;
    let mut frame = TelemetryFrame {
        session_id: p.session_id,
        seq: 0,
        first_sample: p.first,
        sample_rate_hz: config.sample_rate_hz,
        sample_type: config.sample_type,
        channels: config.channels.clone(),
        columns: p.columns,
    };
    let spool = spool.clone();
    let result = tokio::task::spawn_blocking(move || spool.append(&mut frame)).await;
    match result {
        Ok(Ok(key)) => {
            report_batch(
                config.batch_events.as_ref(),
                BatchEvent::Spooled {
                    key,
                    first_sample,
                    samples: n,
                    at: cut,
                },
            );
            notify.notify_one();
        }
        Ok(Err(SpoolError::Full { bytes, limit })) => {
            tracing::error!(
                bytes,
                limit,
                samples = n,
                "telemetry spool full; batch dropped"
            );
            full.send_modify(|c| *c += n);
        }
        Ok(Err(e)) => {
            tracing::error!(error = %e, samples = n, "telemetry batch could not be spooled");
            full.send_modify(|c| *c += n);
        }
        Err(e) => tracing::error!(error = %e, "spool task failed"),
    }
}

/// Default spool location under a data directory.
pub fn default_spool_dir(data_dir: impl Into<PathBuf>) -> PathBuf {
    data_dir.into().join("spool")
}
