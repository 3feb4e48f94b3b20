//! TIL teleoperation link between two agents: the `master` agent (hospital side) and the `home`
//! agent exchange authenticated 1 kHz state packets ([`lar_core::protocol::til`]) directly over
//! UDP. This module owns the non-blocking socket, replay rejection (sequence window), loss and
//! round-trip statistics, and the loss behaviour ([`loss::LossMonitor`]).
//!
//! Per [`TilEndpoint::poll`]: drain queued datagrams (bounded), drop and count everything that
//! is malformed, from another session, fails the MAC, comes from an unexpected address, or
//! is not newer than the newest accepted packet (replays, duplicates, reordered); keep the
//! newest. Both `send` and `poll` take the loop clock's `now`, allocate nothing and never
//! block, so they run inside the 1 kHz cycle.
//!
//! Must not own: the teleoperation control law (`lar_core::control`) or safety decisions beyond
//! signalling the link state.

pub mod loss;

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use lar_core::protocol::seq::{SeqVerdict, SequenceStats, SequenceWindow};
use lar_core::protocol::til::{self, PACKET_LEN, Role, SessionKey, TilCodec, TilPacket};
use lar_core::protocol::{Problem, WireError};

use crate::drivers::DriverFault;
use crate::error::AgentError;
use crate::rt::Histogram;

pub use loss::{LinkState, LossMonitor, LossPolicy, SafeReason};

/// Datagrams drained per `poll` at most.
pub const MAX_DRAIN: usize = 64;

#[derive(Debug, Clone)]
pub struct TilConfig {
    pub role: Role,
    pub local: SocketAddr,
    /// The peer agent; authenticated packets from any other address are dropped and counted.
    pub peer: SocketAddr,
    pub session_id: u64,
    pub key: SessionKey,
    pub n_dof: usize,
    pub loss: LossPolicy,
}

/// Counters since bind.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct TilStats {
    pub datagrams: u64,
    pub accepted: u64,
    pub malformed: u64,
    pub wrong_session: u64,
    pub bad_mac: u64,
    /// Authenticated packets from an address other than the configured peer.
    pub wrong_source: u64,
    /// Packets seen before (duplicates, replays, or older than the window).
    pub replayed: u64,
    /// Late packets older than the newest accepted one (dropped: newest value wins).
    pub reordered: u64,
    pub sequence: SequenceStats,
    pub sent: u64,
    pub send_errors: u64,
    /// Hold episodes and safe-state entries of the loss monitor.
    pub holds: u64,
    pub safe_trips: u64,
}

/// What the cycle gets from the link each period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TilView {
    pub state: LinkState,
    /// The newest packet from the peer (held while `Holding`; `None` before the first).
    pub peer: Option<TilPacket>,
    /// Whether `peer` arrived during this poll.
    pub fresh: bool,
}

/// Round-trip-time histogram: 10 µs bins up to 200 ms.
fn rtt_histogram() -> Histogram {
    Histogram::new(Duration::from_micros(10), 20_000)
}

#[derive(Debug)]
pub struct TilEndpoint {
    socket: UdpSocket,
    config: TilConfig,
    codec: TilCodec,
    window: SequenceWindow,
    monitor: LossMonitor,
    newest: Option<TilPacket>,
    /// Our clock time when `newest` arrived.
    newest_at: Duration,
    tx_sequence: u64,
    stats: TilStats,
    rtt: Histogram,
    rx: [u8; PACKET_LEN + 64],
    tx: [u8; PACKET_LEN],
}

impl TilEndpoint {
    pub fn bind(config: TilConfig) -> Result<Self, AgentError> {
        if config.n_dof == 0 || config.n_dof > til::MAX_DOF {
            return Err(AgentError::config(
                "n_dof",
                format!("must be in 1..={}, got {}", til::MAX_DOF, config.n_dof),
            ));
        }
        let monitor = LossMonitor::new(config.loss)?;
        let codec = TilCodec::new(config.role, config.session_id, &config.key)?;
        let io_err = |e: io::Error| AgentError::io_at("local", config.local, e);
        let socket = UdpSocket::bind(config.local).map_err(io_err)?;
        socket.set_nonblocking(true).map_err(io_err)?;
        Ok(Self {
            socket,
            codec,
            window: SequenceWindow::new(),
            monitor,
            newest: None,
            newest_at: Duration::ZERO,
            tx_sequence: 1,
            stats: TilStats::default(),
            rtt: rtt_histogram(),
            rx: [0; PACKET_LEN + 64],
            tx: [0; PACKET_LEN],
            config,
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Point the link at a new peer address (e.g. once the other agent has bound its port).
    pub fn set_peer(&mut self, peer: SocketAddr) {
        self.config.peer = peer;
    }

    pub fn role(&self) -> Role {
        self.config.role
    }

    pub fn stats(&self) -> TilStats {
        let mut s = self.stats;
        s.sequence = self.window.stats();
        s.holds = self.monitor.holds();
        s.safe_trips = self.monitor.safe_trips();
        s
    }

    /// Round-trip times measured from the peer's echoes.
    pub fn rtt(&self) -> &Histogram {
        &self.rtt
    }

    pub fn state(&self) -> LinkState {
        self.monitor.state()
    }

    /// Leave a latched safe state (operator action); the link goes live on the next packet.
    pub fn rearm(&mut self) {
        self.monitor.rearm();
    }

    /// Send our state for this period. `flags` are [`til::flags`] bits; the echo fields are
    /// filled from the newest packet received.
    pub fn send(
        &mut self,
        now: Duration,
        q_rad: &[f64],
        dq_rad_s: &[f64],
        tau_nm: &[f64],
        flags: u8,
    ) -> Result<(), DriverFault> {
        let n = self.config.n_dof;
        if q_rad.len() != n || dq_rad_s.len() != n || tau_nm.len() != n {
            return Err(DriverFault::Rejected { field: "n_dof" });
        }
        let mut pkt = TilPacket {
            sequence: self.tx_sequence,
            timestamp_ns: now.as_nanos() as u64,
            n_dof: n as u8,
            flags,
            ..TilPacket::default()
        };
        pkt.q_rad[..n].copy_from_slice(q_rad);
        pkt.dq_rad_s[..n].copy_from_slice(dq_rad_s);
        pkt.tau_nm[..n].copy_from_slice(tau_nm);
        if let Some(peer) = &self.newest {
            pkt.echo_timestamp_ns = peer.timestamp_ns;
            pkt.echo_delay_ns = now.saturating_sub(self.newest_at).as_nanos() as u64;
        }
        let len = self
            .codec
            .seal(&pkt, &mut self.tx)
            .map_err(DriverFault::Wire)?;
        self.tx_sequence += 1;
        match self.socket.send_to(&self.tx[..len], self.config.peer) {
            Ok(_) => {
                self.stats.sent += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.send_errors += 1;
                Err(e.into())
            }
        }
    }

    fn count_rejection(&mut self, e: WireError) {
        match e.problem {
            Problem::WrongSession => self.stats.wrong_session += 1,
            Problem::BadMac => self.stats.bad_mac += 1,
            _ => self.stats.malformed += 1,
        }
    }

    /// Drain the socket and advance the loss monitor to `now`.
    pub fn poll(&mut self, now: Duration) -> TilView {
        let mut fresh = false;
        for _ in 0..MAX_DRAIN {
            let (n, from) = match self.socket.recv_from(&mut self.rx) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                // ICMP errors from earlier sends, interrupted calls: nothing to read here.
                Err(_) => continue,
            };
            self.stats.datagrams += 1;
            let pkt = match self.codec.open(&self.rx[..n]) {
                Ok(p) => p,
                Err(e) => {
                    self.count_rejection(e);
                    continue;
                }
            };
            if from != self.config.peer {
                self.stats.wrong_source += 1;
                continue;
            }
            if pkt.n_dof as usize != self.config.n_dof {
                self.stats.malformed += 1;
                continue;
            }
            match self.window.observe(pkt.sequence) {
                SeqVerdict::Fresh { .. } => {}
                SeqVerdict::Reordered => {
                    self.stats.reordered += 1;
                    continue;
                }
                SeqVerdict::Duplicate | SeqVerdict::TooOld => {
                    self.stats.replayed += 1;
                    continue;
                }
            }
            self.stats.accepted += 1;
            if pkt.echo_timestamp_ns != 0 {
                let now_ns = now.as_nanos() as u64;
                let rtt = now_ns
                    .saturating_sub(pkt.echo_timestamp_ns)
                    .saturating_sub(pkt.echo_delay_ns);
                self.rtt.record(Duration::from_nanos(rtt));
            }
            self.monitor
                .on_packet(now, pkt.flags & til::flags::SAFE_STATE != 0);
            self.newest = Some(pkt);
            self.newest_at = now;
            fresh = true;
        }
        TilView {
            state: self.monitor.update(now),
            peer: self.newest,
            fresh,
        }
    }
}
