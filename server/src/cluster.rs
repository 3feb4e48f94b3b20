//! Replicas of one clinic: what a `server serve` process tells the other replicas that share
//! its database, over NATS (`--nats-url`; async-nats). Without `--nats-url` there is one
//! replica and none of this runs.
//!
//! Subjects (payloads are JSON):
//! - `tandem.therapist.<id>.live`: one dashboard frame, exactly as this replica's live view
//!   sent it to its own browsers ([`crate::live::LiveHub`]); headers `Tandem-Replica` (the
//!   sender, which ignores its own frames) and `Tandem-Droppable` (`1` for telemetry and
//!   other superseded figures). Every replica's browsers therefore see the telemetry, session
//!   and agent states, safety events and estimates of every replica.
//! - `tandem.agent.<id>.control`: a link message ([`ServerMessage`]) for agent `<id>`, sent
//!   by a replica that does not hold the agent's connection (an e-stop pressed on B for an
//!   agent connected to A, a session assignment, a prescription dispatch); the replica holding
//!   it queues it on the agent's link. Safety messages (e-stop, reset) are NATS requests: the
//!   holding replica answers whether it queued the message, and the REST answer lists the
//!   agent as delivered only then. The agent's own answer (its `e_stop_remote` safety event, a
//!   validation) comes back as stored data and live frames.
//! - `tandem.replicas.presence`: each replica's connected agents (id, TIL endpoint, link
//!   quality), at once when one connects or disconnects and every [`PRESENCE_INTERVAL`].
//!   Another replica counts an agent as online while the last announcement naming it is
//!   younger than [`PRESENCE_TTL`].
//!
//! Slow-consumer policy: frames leave through one bounded queue ([`OUTBOX`] messages) to the
//! publishing task; when it is full, a droppable frame is dropped (counted in
//! `tandem_cluster_dropped_total`), a control message is refused (`send` answers `false`, as
//! for an offline agent), and an event frame is dropped and logged. NATS itself is at most
//! once: a replica that is down misses frames (its browsers reload state over REST on
//! reconnect, as after any lost live connection); nothing stored depends on NATS.
//!
//! Owns: the NATS connection, the subjects, the other replicas' presence. Must not touch:
//! storage (the replicas share the database), HTTP types.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use futures_util::StreamExt;
use lar_core::protocol::link::ServerMessage;
use tokio::sync::mpsc;

use prometheus_client::metrics::counter::Counter;

use crate::agents::{AgentHub, LinkQuality, LocalAgent, RemoteAgents};
use crate::live::{LiveHub, LiveRelay};
use crate::metrics::Metrics;

/// How often a replica announces its connected agents.
pub const PRESENCE_INTERVAL: Duration = Duration::from_millis(500);
/// How long an announcement counts: an agent whose replica died is offline after this.
pub const PRESENCE_TTL: Duration = Duration::from_millis(2000);
/// How long a confirmed control message (an e-stop) waits for the holding replica's answer.
pub const CONTROL_TIMEOUT: Duration = Duration::from_secs(2);
/// Messages queued for NATS before the policy of the module docs applies.
pub const OUTBOX: usize = 8192;

const PRESENCE_SUBJECT: &str = "tandem.replicas.presence";
const REPLICA_HEADER: &str = "Tandem-Replica";
const DROPPABLE_HEADER: &str = "Tandem-Droppable";

#[derive(Debug)]
enum Outgoing {
    Live {
        therapist_id: i64,
        frame: String,
        droppable: bool,
    },
    Control {
        agent_id: i64,
        msg: String,
    },
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Presence {
    replica: String,
    agents: Vec<LocalAgent>,
}

/// This replica's view of the others; see the module docs.
#[derive(Debug)]
pub struct Cluster {
    replica: String,
    client: async_nats::Client,
    outbox: mpsc::Sender<Outgoing>,
    outbox_rx: Mutex<Option<mpsc::Receiver<Outgoing>>>,
    /// Per other replica: when it last announced, and its agents.
    remote: Mutex<HashMap<String, (Instant, Vec<LocalAgent>)>>,
    dropped: Counter,
}

impl Cluster {
    /// Connect to NATS at `url` as replica `replica` (a name unique among the replicas).
    pub async fn connect(url: &str, replica: &str, metrics: &Metrics) -> anyhow::Result<Arc<Self>> {
        let client = async_nats::ConnectOptions::new()
            .name(format!("tandem-server {replica}"))
            .connect(url)
            .await
            .with_context(|| format!("cannot connect to NATS at {url}"))?;
        let (outbox, rx) = mpsc::channel(OUTBOX);
        let dropped = metrics.link.cluster_dropped.clone();
        Ok(Arc::new(Self {
            replica: replica.to_owned(),
            client,
            outbox,
            outbox_rx: Mutex::new(Some(rx)),
            remote: Mutex::new(HashMap::new()),
            dropped,
        }))
    }

    pub fn replica(&self) -> &str {
        &self.replica
    }

    /// Start relaying for this replica's hubs: subscribe, announce, publish. The tasks end
    /// when `shutdown` turns true.
    pub async fn attach(
        self: &Arc<Self>,
        agents: &Arc<AgentHub>,
        live: &Arc<LiveHub>,
        mut shutdown: tokio::sync::watch::Receiver<bool>,
    ) -> anyhow::Result<()> {
        let Some(mut rx) = self.outbox_rx.lock().ok().and_then(|mut r| r.take()) else {
            anyhow::bail!("the cluster is attached already");
        };
        let mut live_sub = self.client.subscribe("tandem.therapist.*.live").await?;
        let mut control_sub = self.client.subscribe("tandem.agent.*.control").await?;
        let mut presence_sub = self.client.subscribe(PRESENCE_SUBJECT).await?;
        agents.set_remote(self.clone());
        live.set_relay(self.clone());

        // Publisher: the outbox to NATS.
        let me = self.clone();
        tokio::spawn(async move {
            while let Some(out) = rx.recv().await {
                let result = match out {
                    Outgoing::Live {
                        therapist_id,
                        frame,
                        droppable,
                    } => {
                        let mut headers = async_nats::HeaderMap::new();
                        headers.insert(REPLICA_HEADER, me.replica.as_str());
                        headers.insert(DROPPABLE_HEADER, if droppable { "1" } else { "0" });
                        me.client
                            .publish_with_headers(
                                format!("tandem.therapist.{therapist_id}.live"),
                                headers,
                                frame.into(),
                            )
                            .await
                    }
                    Outgoing::Control { agent_id, msg } => {
                        me.client
                            .publish(format!("tandem.agent.{agent_id}.control"), msg.into())
                            .await
                    }
                };
                if let Err(e) = result {
                    tracing::warn!(error = %e, "NATS publish failed");
                }
            }
        });

        // Frames of the other replicas to this replica's browsers.
        let hub = live.clone();
        let me = self.clone();
        let mut stop = shutdown.clone();
        tokio::spawn(async move {
            loop {
                let msg = tokio::select! {
                    m = live_sub.next() => m,
                    _ = stop.changed() => None,
                };
                let Some(msg) = msg else { return };
                let header = |name: &str| {
                    msg.headers
                        .as_ref()
                        .and_then(|h| h.get(name))
                        .map(|v| v.as_str().to_owned())
                };
                if header(REPLICA_HEADER).as_deref() == Some(me.replica.as_str()) {
                    continue;
                }
                let Some(therapist_id) = subject_id(&msg.subject, "tandem.therapist.", ".live")
                else {
                    continue;
                };
                let Ok(text) = std::str::from_utf8(&msg.payload) else {
                    continue;
                };
                let droppable = header(DROPPABLE_HEADER).as_deref() == Some("1");
                hub.publish_relayed(therapist_id, text, droppable);
            }
        });

        // Control messages for the agents connected here.
        let hub = agents.clone();
        let client = self.client.clone();
        let mut stop = shutdown.clone();
        tokio::spawn(async move {
            loop {
                let msg = tokio::select! {
                    m = control_sub.next() => m,
                    _ = stop.changed() => None,
                };
                let Some(msg) = msg else { return };
                let Some(agent_id) = subject_id(&msg.subject, "tandem.agent.", ".control") else {
                    continue;
                };
                if !hub.is_local(agent_id) {
                    continue;
                }
                let queued = match serde_json::from_slice::<ServerMessage>(&msg.payload) {
                    Ok(m) => {
                        let queued = hub.send_local(agent_id, m);
                        if !queued {
                            tracing::warn!(agent_id, "relayed control message not queued");
                        }
                        queued
                    }
                    Err(e) => {
                        tracing::warn!(agent_id, error = %e, "bad relayed control message");
                        false
                    }
                };
                // A confirmed send (an e-stop) waits for this answer.
                if let Some(reply) = msg.reply
                    && let Err(e) = client
                        .publish(reply, if queued { "1" } else { "0" }.into())
                        .await
                {
                    tracing::warn!(agent_id, error = %e, "NATS reply failed");
                }
            }
        });

        // Presence: announce ours, remember theirs.
        let me = self.clone();
        let hub = agents.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(PRESENCE_INTERVAL);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                let announce = tokio::select! {
                    _ = tick.tick() => true,
                    () = hub.presence_changed() => true,
                    m = presence_sub.next() => {
                        let Some(m) = m else { return };
                        if let Ok(p) = serde_json::from_slice::<Presence>(&m.payload)
                            && p.replica != me.replica
                            && let Ok(mut remote) = me.remote.lock()
                        {
                            // Replicas gone for long (restarts take new names) are forgotten.
                            remote.retain(|_, (at, _)| at.elapsed() < 4 * PRESENCE_TTL);
                            remote.insert(p.replica, (Instant::now(), p.agents));
                        }
                        false
                    }
                    _ = shutdown.changed() => {
                        // Going away: our agents are no longer here, at once.
                        let p = Presence { replica: me.replica.clone(), agents: Vec::new() };
                        if let Ok(body) = serde_json::to_vec(&p) {
                            let _ = me.client.publish(PRESENCE_SUBJECT, body.into()).await;
                            let _ = me.client.flush().await;
                        }
                        return;
                    }
                };
                if announce {
                    let p = Presence {
                        replica: me.replica.clone(),
                        agents: hub.local_agents(),
                    };
                    if let Ok(body) = serde_json::to_vec(&p)
                        && let Err(e) = me.client.publish(PRESENCE_SUBJECT, body.into()).await
                    {
                        tracing::warn!(error = %e, "NATS presence publish failed");
                    }
                }
            }
        });
        Ok(())
    }

    /// The freshest live announcement of `agent_id` by another replica.
    fn remote_agent(&self, agent_id: i64) -> Option<LocalAgent> {
        let remote = self.remote.lock().ok()?;
        remote
            .values()
            .filter(|(at, _)| at.elapsed() < PRESENCE_TTL)
            .filter_map(|(at, agents)| {
                agents
                    .iter()
                    .find(|a| a.agent_id == agent_id)
                    .map(|a| (*at, a))
            })
            .max_by_key(|(at, _)| *at)
            .map(|(_, a)| a.clone())
    }
}

/// `<id>` of `prefix<id>suffix`.
fn subject_id(subject: &str, prefix: &str, suffix: &str) -> Option<i64> {
    subject
        .strip_prefix(prefix)?
        .strip_suffix(suffix)?
        .parse()
        .ok()
}

impl LiveRelay for Cluster {
    fn relay(&self, therapist_id: i64, frame: &str, droppable: bool) {
        let out = Outgoing::Live {
            therapist_id,
            frame: frame.to_owned(),
            droppable,
        };
        if self.outbox.try_send(out).is_err() {
            self.dropped.inc();
            if !droppable {
                tracing::warn!(
                    therapist_id,
                    "NATS outbox full: a live event was not relayed"
                );
            }
        }
    }
}

impl RemoteAgents for Cluster {
    fn is_online(&self, agent_id: i64) -> bool {
        self.remote_agent(agent_id).is_some()
    }

    fn link(&self, agent_id: i64) -> Option<LinkQuality> {
        self.remote_agent(agent_id).map(|a| LinkQuality {
            rtt_ms: a.rtt_ms,
            loss_percent: a.loss_percent,
        })
    }

    fn til_endpoint(&self, agent_id: i64) -> Option<String> {
        self.remote_agent(agent_id).and_then(|a| a.til_endpoint)
    }

    /// Published whether or not another replica has announced the agent yet (one that
    /// connected elsewhere a moment ago may not be announced); a message nobody holds the
    /// agent for is simply not delivered, and that agent resynchronises from the database
    /// when it connects. The answer is whether it was handed to the outbox.
    fn send(&self, agent_id: i64, msg: &ServerMessage) -> bool {
        let Ok(msg) = serde_json::to_string(msg) else {
            return false;
        };
        self.outbox
            .try_send(Outgoing::Control { agent_id, msg })
            .is_ok()
    }

    /// NATS request/reply on the control subject: the replica holding the agent answers
    /// whether it queued `msg` ([`CONTROL_TIMEOUT`]; no answer is `false`). Not attempted when
    /// no replica announces the agent.
    fn send_confirmed<'a>(
        &'a self,
        agent_id: i64,
        msg: &'a ServerMessage,
    ) -> std::pin::Pin<Box<dyn std::future::Future<Output = bool> + Send + 'a>> {
        Box::pin(async move {
            if !self.is_online(agent_id) {
                return false;
            }
            let Ok(body) = serde_json::to_vec(msg) else {
                return false;
            };
            let request = self
                .client
                .request(format!("tandem.agent.{agent_id}.control"), body.into());
            match tokio::time::timeout(CONTROL_TIMEOUT, request).await {
                Ok(Ok(reply)) => reply.payload.as_ref() == b"1",
                Ok(Err(e)) => {
                    tracing::warn!(agent_id, error = %e, "confirmed control message failed");
                    false
                }
                Err(_) => {
                    tracing::warn!(agent_id, "no replica confirmed the control message in time");
                    false
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::subject_id;

    #[test]
    fn ids_are_read_from_subjects() {
        assert_eq!(
            subject_id("tandem.agent.42.control", "tandem.agent.", ".control"),
            Some(42)
        );
        assert_eq!(
            subject_id("tandem.agent.x.control", "tandem.agent.", ".control"),
            None
        );
        assert_eq!(
            subject_id("tandem.therapist.7.live", "tandem.therapist.", ".live"),
            Some(7)
        );
    }
}
