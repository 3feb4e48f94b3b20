//! Robot drivers: the one trait the 1 kHz loop uses to read a robot and command it, and the
//! real-hardware implementations (`udp` bridge to a robot controller PC, `ati_netft` force
//! sensor). A simulated driver (`sim`, on `lar_core::sim` plants) implements the same trait.
//!
//! Contract for every implementation: `read`, `write` and `safe_state` are called from the
//! loop's thread once per period; they must not allocate, lock, log or block (sockets are
//! non-blocking; buffers are allocated at construction). Faults are returned as the `Copy`
//! [`DriverFault`]; the caller (safety layer) decides what to do with them.

pub mod ati_netft;
pub mod sim;
pub mod udp;
pub mod udp_netft;

use std::fmt;
use std::io;
use std::time::Duration;

use lar_core::protocol::WireError;

/// Joint slots in [`RobotState`] and [`TorqueCommand`] (7: the Motoman SIA5F).
pub const MAX_JOINTS: usize = lar_core::protocol::bridge::MAX_JOINTS;

/// The newest sample of a robot, in a fixed-size struct (slots ≥ `n_joints` are zero).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotState {
    pub n_joints: usize,
    pub q_rad: [f64; MAX_JOINTS],
    pub dq_rad_s: [f64; MAX_JOINTS],
    /// Measured joint torques.
    pub tau_nm: [f64; MAX_JOINTS],
    /// Fx, Fy, Fz (N), Tx, Ty, Tz (N·m) from the wrist force sensor, if `has_wrench`.
    pub wrench: [f64; 6],
    pub has_wrench: bool,
    /// The source's sequence number of this sample.
    pub sequence: u64,
    /// Agent clock time at which this sample was received.
    pub received_at: Duration,
    /// The span of robot time since the previous sample, s, where the source knows it (the
    /// simulated plant's integrated time; a controller's own timestamps). The safety
    /// supervisor differentiates by it; `None` falls back to the loop's measured dt.
    pub sample_interval_s: Option<f64>,
    /// The controller reports it is holding its own safe state.
    pub controller_safe: bool,
    /// The hardware emergency stop is pressed.
    pub estop: bool,
}

/// Joint torques for one period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TorqueCommand {
    pub n_joints: usize,
    pub tau_nm: [f64; MAX_JOINTS],
}

/// Whether `read` produced a new sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadStatus {
    /// `state` holds a sample that arrived since the last call.
    Fresh,
    /// Nothing new arrived; `state` still holds the previous sample, which is not yet stale.
    Held,
}

/// A driver fault: `Copy`, allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriverFault {
    /// No sample has ever arrived.
    NoData,
    /// The newest sample is older than the driver's staleness limit.
    Stale { age: Duration },
    /// A socket call failed.
    Io(io::ErrorKind),
    /// A value could not be encoded (e.g. a non-finite torque).
    Wire(WireError),
    /// A sensor reported a non-zero status word (latched until cleared).
    SensorStatus { status: u32 },
    /// The command does not fit this driver (e.g. wrong joint count), naming the field.
    Rejected { field: &'static str },
}

impl fmt::Display for DriverFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoData => write!(f, "no sample received yet"),
            Self::Stale { age } => write!(f, "newest sample is {} µs old", age.as_micros()),
            Self::Io(k) => write!(f, "socket error: {k}"),
            Self::Wire(e) => write!(f, "cannot encode: {e}"),
            Self::SensorStatus { status } => write!(f, "sensor status 0x{status:08x} (latched)"),
            Self::Rejected { field } => write!(f, "command rejected: `{field}`"),
        }
    }
}

impl std::error::Error for DriverFault {}

impl From<io::Error> for DriverFault {
    fn from(e: io::Error) -> Self {
        Self::Io(e.kind())
    }
}

/// A robot (or sensor) the loop can read and command. All times are the loop clock's.
pub trait RobotDriver: Send {
    /// Short stable name for logs and telemetry (`"udp"`, `"ati-netft"`, `"sim"`).
    fn name(&self) -> &'static str;

    /// Joints this driver reads and commands (0 for a pure sensor).
    fn n_joints(&self) -> usize;

    /// Update `state` with the newest sample available at `now`.
    fn read(&mut self, now: Duration, state: &mut RobotState) -> Result<ReadStatus, DriverFault>;

    /// Command joint torques for this period.
    fn write(&mut self, now: Duration, command: &TorqueCommand) -> Result<(), DriverFault>;

    /// Command the robot's own safe state (zero torque / brakes). Must be idempotent and must
    /// work even after other calls have failed.
    fn safe_state(&mut self, now: Duration) -> Result<(), DriverFault>;

    /// Clear latched sensor faults (the operator's reset; a fault still present latches again
    /// on the next read). Non-blocking, no allocation. Default: nothing latches.
    fn clear_faults(&mut self) -> Result<(), DriverFault> {
        Ok(())
    }

    /// Counters of an attached ATI Net F/T (records, sequence gaps, faults), if any.
    /// The most robot time a host stall can let pass between two reads, if bounded: `Some`
    /// only for a simulated world that runs on the agent's host and freezes with it. A real
    /// robot lives through every stalled period (`None`), and the deadline watchdog counts
    /// them all.
    fn max_stall_exposure(&self) -> Option<Duration> {
        None
    }

    fn force_sensor_stats(&self) -> Option<ati_netft::NetFtStats> {
        None
    }
}
