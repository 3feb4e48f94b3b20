//! `ati-netft` driver: a client for the ATI Net F/T's RDT interface (UDP 49152), the force
//! sensors of thesis Appendix B/C. Codec in [`lar_core::protocol::rdt`]; this module owns the
//! non-blocking socket, the count→SI conversion, sequence-gap counting and the status latch.
//!
//! Streaming: [`NetFtSensor::start_streaming`] sends command 0x0002 with `sample_count = 0`
//! (stream until stopped). Each `read` drains the queued records (bounded) and keeps the newest
//! by `rdt_sequence`. A record with a non-zero `status` latches a fault: every `read` returns
//! [`DriverFault::SensorStatus`] until [`NetFtSensor::clear_fault`]. As a [`RobotDriver`] it
//! has zero joints: `write` accepts only a zero-joint command and `safe_state` has nothing to
//! actuate.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use lar_core::protocol::rdt::{
    self, RECORD_LEN, RdtCommand, RdtRecord, RdtRequest, RdtScale, rdt_gap,
};

use super::{DriverFault, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use crate::error::AgentError;

/// Datagrams drained per `read` at most.
pub const MAX_DRAIN: usize = 64;
/// Receive buffer: room for a buffered-mode datagram of up to 40 records.
const RX_LEN: usize = 40 * RECORD_LEN;

#[derive(Debug, Clone, Copy)]
pub struct NetFtConfig {
    /// The sensor (`<ip>:49152`).
    pub sensor: SocketAddr,
    /// Local address to bind (port 0 for any).
    pub local: SocketAddr,
    pub scale: RdtScale,
    /// A sample older than this is a fault.
    pub stale_after: Duration,
}

impl NetFtConfig {
    /// A sensor at `sensor` (normally `<ip>:`[`rdt::PORT`]) with its calibration's counts per
    /// force and per torque (read them from the sensor's web page), stale after 5 ms.
    pub fn new(sensor: SocketAddr, local: SocketAddr, scale: RdtScale) -> Self {
        Self {
            sensor,
            local,
            scale,
            stale_after: Duration::from_millis(5),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NetFtStats {
    pub datagrams: u64,
    pub records: u64,
    pub malformed: u64,
    /// Records skipped according to `rdt_sequence`.
    pub gap_records: u64,
    /// Gaps (events), however long.
    pub gaps: u64,
    /// Records at or behind the newest (duplicates, reordering).
    pub stale_records: u64,
    /// Records whose status was non-zero.
    pub fault_records: u64,
}

/// The newest record, converted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetFtSample {
    pub status: ReadStatus,
    /// Fx, Fy, Fz (N), Tx, Ty, Tz (N·m), sensor frame.
    pub wrench: [f64; 6],
    pub rdt_sequence: u32,
    pub ft_sequence: u32,
    /// Agent clock time at which the record arrived.
    pub received_at: Duration,
}

#[derive(Debug)]
pub struct NetFtSensor {
    socket: UdpSocket,
    config: NetFtConfig,
    newest: Option<(RdtRecord, Duration)>,
    latched_status: Option<u32>,
    stats: NetFtStats,
    rx: [u8; RX_LEN],
}

impl NetFtSensor {
    /// Bind `local`, connect to the sensor, go non-blocking (does not start streaming).
    pub fn connect(config: NetFtConfig) -> Result<Self, AgentError> {
        if config.stale_after.is_zero() {
            return Err(AgentError::config("stale_after", "must be > 0"));
        }
        let local = |e: io::Error| AgentError::io_at("local", config.local, e);
        let remote = |e: io::Error| AgentError::io_at("sensor", config.sensor, e);
        let socket = UdpSocket::bind(config.local).map_err(local)?;
        socket.connect(config.sensor).map_err(remote)?;
        socket.set_nonblocking(true).map_err(local)?;
        Ok(Self {
            socket,
            config,
            newest: None,
            latched_status: None,
            stats: NetFtStats::default(),
            rx: [0; RX_LEN],
        })
    }

    fn request(&self, command: RdtCommand, sample_count: u32) -> io::Result<()> {
        let r = RdtRequest {
            command,
            sample_count,
        };
        self.socket.send(&r.encode()).map(|_| ())
    }

    /// Ask the sensor to stream records until stopped.
    pub fn start_streaming(&self) -> io::Result<()> {
        self.request(RdtCommand::StartRealtime, 0)
    }

    pub fn stop_streaming(&self) -> io::Result<()> {
        self.request(RdtCommand::StopStreaming, 0)
    }

    /// Zero the sensor's readings at the current load (RDT 0x0042).
    pub fn set_software_bias(&self) -> io::Result<()> {
        self.request(RdtCommand::SetSoftwareBias, 0)
    }

    /// Clear the local status latch and ask the sensor to reset its threshold latch (0x0041).
    pub fn clear_fault(&mut self) -> io::Result<()> {
        self.latched_status = None;
        self.request(RdtCommand::ResetThresholdLatch, 0)
    }

    pub fn latched_status(&self) -> Option<u32> {
        self.latched_status
    }

    pub fn stats(&self) -> NetFtStats {
        self.stats
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    fn accept(&mut self, r: RdtRecord, now: Duration) {
        self.stats.records += 1;
        if r.status != 0 {
            self.stats.fault_records += 1;
            self.latched_status.get_or_insert(r.status);
        }
        match self.newest {
            None => self.newest = Some((r, now)),
            Some((prev, _)) => match rdt_gap(prev.rdt_sequence, r.rdt_sequence) {
                Some(gap) => {
                    if gap > 0 {
                        self.stats.gaps += 1;
                        self.stats.gap_records += gap as u64;
                    }
                    self.newest = Some((r, now));
                }
                None => self.stats.stale_records += 1,
            },
        }
    }

    /// Drain queued records and return the newest sample.
    pub fn poll(&mut self, now: Duration) -> Result<NetFtSample, DriverFault> {
        let before = self.newest.map(|(r, _)| r.rdt_sequence);
        for _ in 0..MAX_DRAIN {
            let n = match self.socket.recv(&mut self.rx) {
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e.into()),
            };
            self.stats.datagrams += 1;
            if rdt::records(&self.rx[..n]).is_err() {
                self.stats.malformed += 1;
                continue;
            }
            for i in 0..n / RECORD_LEN {
                let chunk = &self.rx[i * RECORD_LEN..(i + 1) * RECORD_LEN];
                let Ok(r) = RdtRecord::decode(chunk) else {
                    continue;
                };
                self.accept(r, now);
            }
        }
        if let Some(status) = self.latched_status {
            return Err(DriverFault::SensorStatus { status });
        }
        let Some((r, at)) = self.newest else {
            return Err(DriverFault::NoData);
        };
        let age = now.saturating_sub(at);
        if age > self.config.stale_after {
            return Err(DriverFault::Stale { age });
        }
        let status = if before == Some(r.rdt_sequence) {
            ReadStatus::Held
        } else {
            ReadStatus::Fresh
        };
        Ok(NetFtSample {
            status,
            wrench: self.config.scale.wrench_from_counts(&r.counts),
            rdt_sequence: r.rdt_sequence,
            ft_sequence: r.ft_sequence,
            received_at: at,
        })
    }
}

impl RobotDriver for NetFtSensor {
    fn name(&self) -> &'static str {
        "ati-netft"
    }

    fn n_joints(&self) -> usize {
        0
    }

    fn read(&mut self, now: Duration, state: &mut RobotState) -> Result<ReadStatus, DriverFault> {
        let s = self.poll(now)?;
        state.wrench = s.wrench;
        state.has_wrench = true;
        state.sequence = s.rdt_sequence as u64;
        state.received_at = s.received_at;
        Ok(s.status)
    }

    fn write(&mut self, _now: Duration, command: &TorqueCommand) -> Result<(), DriverFault> {
        if command.n_joints != 0 {
            return Err(DriverFault::Rejected { field: "n_joints" });
        }
        Ok(())
    }

    fn safe_state(&mut self, _now: Duration) -> Result<(), DriverFault> {
        // A sensor has nothing to actuate; it keeps streaming so the safety layer can watch.
        Ok(())
    }
}
