//! `udp` driver: the agent's side of the bridge to a robot controller PC (thesis Appendix B:
//! the WinCE/Quanser PCs exchanged robot state and commands over UDP at 1 kHz, Appendix C's
//! Winsock class). Datagrams are [`lar_core::protocol::bridge`] (CRC-32, sequence numbers);
//! this module owns only the non-blocking socket, staleness, and loss/reorder accounting.
//!
//! Receive policy per `read`: drain every queued datagram (bounded per call), keep the newest
//! valid state by sequence number; reordered and duplicate states are counted and dropped (a
//! controller wants the newest sample, not the arrival order). If the controller restarts its
//! sequence, [`RESYNC_AFTER`] consecutive too-old states re-synchronise the window.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use lar_core::protocol::WireError;
use lar_core::protocol::bridge::{
    self, BridgeCommand, BridgeMessage, BridgeState, COMMAND_LEN, CommandMode, MAX_DATAGRAM_LEN,
    state_flags,
};
use lar_core::protocol::seq::{SeqVerdict, SequenceStats, SequenceWindow};

use super::{DriverFault, MAX_JOINTS, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use crate::error::AgentError;

/// Consecutive too-old states after which the controller is assumed to have restarted.
pub const RESYNC_AFTER: u32 = 32;
/// Datagrams drained per `read` at most (bounds the time spent in one period).
pub const MAX_DRAIN: usize = 64;

#[derive(Debug, Clone, Copy)]
pub struct UdpBridgeConfig {
    /// Local address to bind (e.g. `0.0.0.0:18000`).
    pub local: SocketAddr,
    /// The controller PC; datagrams from other addresses are discarded by the kernel
    /// (connected socket).
    pub controller: SocketAddr,
    pub n_joints: usize,
    /// A sample older than this is a fault (default 5 ms = 5 controller periods).
    pub stale_after: Duration,
}

/// Counters since connection.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BridgeStats {
    pub datagrams: u64,
    pub malformed: u64,
    /// Valid datagrams of the wrong kind (a command sent to the agent).
    pub wrong_kind: u64,
    /// States whose `n_joints` differs from the configuration.
    pub wrong_joints: u64,
    pub sequence: SequenceStats,
    pub resyncs: u64,
    pub commands_sent: u64,
    pub send_errors: u64,
    #[serde(skip)]
    pub last_error: Option<WireError>,
}

#[derive(Debug)]
pub struct UdpBridgeDriver {
    socket: UdpSocket,
    config: UdpBridgeConfig,
    window: SequenceWindow,
    too_old_run: u32,
    newest: Option<(BridgeState, Duration)>,
    tx_sequence: u64,
    stats: BridgeStats,
    rx: [u8; MAX_DATAGRAM_LEN],
    tx: [u8; COMMAND_LEN],
}

impl UdpBridgeDriver {
    /// Bind `local`, connect to the controller, go non-blocking. Errors name the field.
    pub fn connect(config: UdpBridgeConfig) -> Result<Self, AgentError> {
        if config.n_joints == 0 || config.n_joints > MAX_JOINTS {
            return Err(AgentError::config(
                "n_joints",
                format!("must be in 1..={MAX_JOINTS}, got {}", config.n_joints),
            ));
        }
        if config.stale_after.is_zero() {
            return Err(AgentError::config("stale_after", "must be > 0"));
        }
        let local = |e: io::Error| AgentError::io_at("local", config.local, e);
        let remote = |e: io::Error| AgentError::io_at("controller", config.controller, e);
        let socket = UdpSocket::bind(config.local).map_err(local)?;
        socket.connect(config.controller).map_err(remote)?;
        socket.set_nonblocking(true).map_err(local)?;
        Ok(Self {
            socket,
            config,
            window: SequenceWindow::new(),
            too_old_run: 0,
            newest: None,
            tx_sequence: 0,
            stats: BridgeStats::default(),
            rx: [0; MAX_DATAGRAM_LEN],
            tx: [0; COMMAND_LEN],
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    pub fn stats(&self) -> BridgeStats {
        let mut s = self.stats;
        s.sequence = self.window.stats();
        s
    }

    fn accept(&mut self, s: BridgeState, now: Duration) {
        if s.n_joints as usize != self.config.n_joints {
            self.stats.wrong_joints += 1;
            return;
        }
        match self.window.observe(s.sequence) {
            SeqVerdict::Fresh { .. } => {
                self.too_old_run = 0;
                self.newest = Some((s, now));
            }
            SeqVerdict::TooOld => {
                self.too_old_run += 1;
                if self.too_old_run >= RESYNC_AFTER {
                    self.window.resync();
                    self.window.observe(s.sequence);
                    self.stats.resyncs += 1;
                    self.too_old_run = 0;
                    self.newest = Some((s, now));
                }
            }
            SeqVerdict::Reordered | SeqVerdict::Duplicate => {}
        }
    }

    fn send(&mut self, cmd: &BridgeCommand) -> Result<(), DriverFault> {
        let n = cmd.encode(&mut self.tx).map_err(DriverFault::Wire)?;
        match self.socket.send(&self.tx[..n]) {
            Ok(_) => {
                self.stats.commands_sent += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.send_errors += 1;
                Err(e.into())
            }
        }
    }

    fn next_sequence(&mut self) -> u64 {
        let s = self.tx_sequence;
        self.tx_sequence += 1;
        s
    }
}

impl RobotDriver for UdpBridgeDriver {
    fn name(&self) -> &'static str {
        "udp"
    }

    fn n_joints(&self) -> usize {
        self.config.n_joints
    }

    fn read(&mut self, now: Duration, state: &mut RobotState) -> Result<ReadStatus, DriverFault> {
        let before = self.newest.map(|(s, _)| s.sequence);
        for _ in 0..MAX_DRAIN {
            let n = match self.socket.recv(&mut self.rx) {
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                // A previous send hit an ICMP port-unreachable: the controller is not there yet.
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e.into()),
            };
            self.stats.datagrams += 1;
            match bridge::decode(&self.rx[..n]) {
                Ok(BridgeMessage::State(s)) => self.accept(s, now),
                Ok(BridgeMessage::Command(_)) => self.stats.wrong_kind += 1,
                Err(e) => {
                    self.stats.malformed += 1;
                    self.stats.last_error = Some(e);
                }
            }
        }
        let Some((s, at)) = self.newest else {
            return Err(DriverFault::NoData);
        };
        let age = now.saturating_sub(at);
        if age > self.config.stale_after {
            return Err(DriverFault::Stale { age });
        }
        let n = self.config.n_joints;
        *state = RobotState {
            n_joints: n,
            q_rad: s.q_rad,
            dq_rad_s: s.dq_rad_s,
            tau_nm: s.tau_nm,
            wrench: s.wrench,
            has_wrench: true,
            sequence: s.sequence,
            received_at: at,
            sample_interval_s: None,
            controller_safe: s.flags & state_flags::SAFE_STATE != 0,
            estop: s.flags & state_flags::ESTOP != 0,
        };
        if before == Some(s.sequence) {
            Ok(ReadStatus::Held)
        } else {
            Ok(ReadStatus::Fresh)
        }
    }

    fn write(&mut self, now: Duration, command: &TorqueCommand) -> Result<(), DriverFault> {
        if command.n_joints != self.config.n_joints {
            return Err(DriverFault::Rejected { field: "n_joints" });
        }
        let mut tau_nm = [0.0; MAX_JOINTS];
        tau_nm[..command.n_joints].copy_from_slice(&command.tau_nm[..command.n_joints]);
        let cmd = BridgeCommand {
            sequence: self.next_sequence(),
            timestamp_ns: now.as_nanos() as u64,
            n_joints: command.n_joints as u8,
            mode: CommandMode::Torque,
            tau_nm,
        };
        self.send(&cmd)
    }

    fn safe_state(&mut self, now: Duration) -> Result<(), DriverFault> {
        let cmd = BridgeCommand {
            sequence: self.next_sequence(),
            timestamp_ns: now.as_nanos() as u64,
            n_joints: self.config.n_joints as u8,
            mode: CommandMode::SafeState,
            tau_nm: [0.0; MAX_JOINTS],
        };
        self.send(&cmd)
    }
}
