//! Trip reasons and events. The serde names are the stable wire/log codes (snake_case); do
//! not rename variants.

use serde::{Deserialize, Serialize};

/// Why the supervisor entered the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TripReason {
    /// Hand (end-point) force magnitude above the limit.
    ForceLimit,
    /// Joint speed above the limit (Appendix E).
    VelocityLimit,
    /// Joint acceleration above the limit (Appendix E).
    AccelLimit,
    /// End point outside the workspace box.
    Workspace,
    /// Joint angle outside its range.
    JointRange,
    /// No packet from the teleoperation peer within the timeout.
    PeerSilent,
    /// A sensor sample older than the timeout.
    SensorStale,
    /// NaN or ±∞ in a sensor value, the commanded torque or the time.
    NonFinite,
    /// Too many consecutive missed loop deadlines.
    DeadlineMissed,
    /// Too many missed deadlines within one second.
    DeadlineMissRate,
    /// Loop time went backwards.
    ClockFault,
    /// Local emergency stop pressed.
    EStopLocal,
    /// Remote (peer or server) emergency stop.
    EStopRemote,
    /// A prescription or controller configuration failed validation.
    InvalidParameters,
    /// The robot controller reports holding its own safe state while the agent commands torque
    /// (its own watchdog or stop took over; the torque is not applied, and a TDE law would
    /// wind up against a joint that does not move).
    ControllerSafeState,
}

impl TripReason {
    /// Every reason, in the supervisor's check order.
    pub const ALL: [Self; 15] = [
        Self::EStopLocal,
        Self::EStopRemote,
        Self::NonFinite,
        Self::ClockFault,
        Self::SensorStale,
        Self::PeerSilent,
        Self::DeadlineMissed,
        Self::DeadlineMissRate,
        Self::ForceLimit,
        Self::JointRange,
        Self::Workspace,
        Self::VelocityLimit,
        Self::AccelLimit,
        Self::InvalidParameters,
        Self::ControllerSafeState,
    ];

    /// The stable code (same as the serde name).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::ForceLimit => "force_limit",
            Self::VelocityLimit => "velocity_limit",
            Self::AccelLimit => "accel_limit",
            Self::Workspace => "workspace",
            Self::JointRange => "joint_range",
            Self::PeerSilent => "peer_silent",
            Self::SensorStale => "sensor_stale",
            Self::NonFinite => "non_finite",
            Self::DeadlineMissed => "deadline_missed",
            Self::DeadlineMissRate => "deadline_miss_rate",
            Self::ClockFault => "clock_fault",
            Self::EStopLocal => "e_stop_local",
            Self::EStopRemote => "e_stop_remote",
            Self::InvalidParameters => "invalid_parameters",
            Self::ControllerSafeState => "controller_safe_state",
        }
    }
}

impl TripReason {
    /// The SI unit of [`TripEvent::value`] and [`TripEvent::limit`] for this reason (empty where
    /// the value is a count or not applicable).
    pub fn unit(self) -> &'static str {
        match self {
            Self::ForceLimit => "N",
            Self::VelocityLimit => "rad/s",
            Self::AccelLimit => "rad/s²",
            Self::Workspace => "m",
            Self::JointRange => "rad",
            Self::PeerSilent | Self::SensorStale => "s",
            Self::DeadlineMissed | Self::DeadlineMissRate | Self::ControllerSafeState => "periods",
            Self::NonFinite
            | Self::ClockFault
            | Self::EStopLocal
            | Self::EStopRemote
            | Self::InvalidParameters => "",
        }
    }
}

impl TripEvent {
    /// A one-line description for people: `"-15.70 rad/s² against the limit 6.545 rad/s² (axis
    /// 0)"`; just the axis (or nothing) where no measured quantity applies (an e-stop, a clock
    /// fault: no unit) or the value is NaN.
    pub fn detail(&self) -> String {
        let unit = self.reason.unit();
        let sep = if unit.is_empty() { "" } else { " " };
        let axis = self.index.map_or(String::new(), |i| format!(" (axis {i})"));
        if !unit.is_empty() && self.value.is_finite() && self.limit.is_finite() {
            format!(
                "{:.4}{sep}{unit} against the limit {:.4}{sep}{unit}{axis}",
                Sig(self.value),
                Sig(self.limit)
            )
        } else {
            axis.trim_start().to_string()
        }
    }
}

/// Four significant digits without exponent noise (`-15.70`, `6.545`, `0.3491`).
struct Sig(f64);

impl std::fmt::Display for Sig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let digits = f.precision().unwrap_or(4) as i32;
        let x = self.0;
        if x == 0.0 {
            return f.write_str("0");
        }
        let magnitude = x.abs().log10().floor() as i32;
        let decimals = (digits - 1 - magnitude).max(0) as usize;
        write!(f, "{x:.decimals$}")
    }
}

impl std::fmt::Display for TripReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One trip: what, when, and the offending value against its limit (NaN where not
/// applicable). `Copy`, no heap: created inside the 1 kHz loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripEvent {
    pub reason: TripReason,
    /// Loop time of detection (s).
    pub time_s: f64,
    /// Joint or axis index, where the reason is per joint/axis.
    pub index: Option<usize>,
    pub value: f64,
    pub limit: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detail_names_value_limit_unit_and_axis() {
        let e = TripEvent {
            reason: TripReason::AccelLimit,
            time_s: 2.4,
            index: Some(0),
            value: -15.704306879509973,
            limit: 6.544984694978735,
        };
        assert_eq!(
            e.detail(),
            "-15.70 rad/s² against the limit 6.545 rad/s² (axis 0)"
        );
        let e = TripEvent {
            reason: TripReason::EStopLocal,
            time_s: 1.0,
            index: None,
            value: f64::NAN,
            limit: f64::NAN,
        };
        assert_eq!(e.detail(), "");
        // An e-stop latch reports value 1 against 0: no quantity, no numbers.
        let e = TripEvent {
            reason: TripReason::EStopRemote,
            value: 1.0,
            limit: 0.0,
            ..e
        };
        assert_eq!(e.detail(), "");
        for r in TripReason::ALL {
            let _ = r.unit();
        }
    }

    #[test]
    fn codes_are_stable_snake_case_and_match_serde() {
        for r in TripReason::ALL {
            let json = serde_json::to_string(&r).expect("serialise");
            assert_eq!(json, format!("\"{}\"", r.as_str()));
            let back: TripReason = serde_json::from_str(&json).expect("parse");
            assert_eq!(back, r);
        }
        assert_eq!(TripReason::EStopLocal.as_str(), "e_stop_local");
        let e = TripEvent {
            reason: TripReason::ForceLimit,
            time_s: 1.5,
            index: None,
            value: 25.0,
            limit: 20.0,
        };
        let j = serde_json::to_value(e).expect("serialise");
        assert_eq!(j["reason"], "force_limit");
    }
}
