//! Agent ↔ server websocket link (`/api/v1/agents/ws`): JSON control messages (websocket text
//! messages, [`AgentMessage`] and [`ServerMessage`], internally tagged by `"type"`) and binary
//! telemetry batches ([`TelemetryFrame`], websocket binary messages). Byte tables, ack and
//! resume rules are in `docs/protocol.md`.
//!
//! Unlike the UDP codecs of this module tree, these run on the agent's and the server's async
//! side, never on the 1 kHz loop, so decoding allocates (channel names, columns).
//!
//! Owns: message shapes and the frame codec. Must not own: sockets, spooling, storage.

use serde::{Deserialize, Serialize};

use super::{
    Problem, WireError, at_least, check_magic_version, exactly, get_u16_le, get_u32_le, get_u64_le,
};
use crate::safety::TripReason;

/// Version of the control messages and of the telemetry frame; sent in `Hello`/`Welcome`
/// and in every frame header.
pub const LINK_VERSION: u8 = 1;
/// Magic of a telemetry frame.
pub const FRAME_MAGIC: &[u8; 4] = b"TDTF";
/// Fixed header length of a telemetry frame, bytes.
pub const FRAME_HEADER_LEN: usize = 48;
/// Trailing CRC-32 length.
pub const FRAME_CRC_LEN: usize = 4;
/// Most channels in one frame.
pub const MAX_CHANNELS: usize = 64;
/// Most samples per channel in one frame (10 s at 1 kHz).
pub const MAX_SAMPLES: usize = 10_000;
/// Longest channel layout (names joined by `\n`), bytes.
pub const MAX_LAYOUT_BYTES: usize = 4096;
/// Largest websocket message either side accepts, bytes (a full-size f64 frame fits).
pub const MAX_MESSAGE_BYTES: usize = 8 << 20;

/// The mode of an assigned session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionMode {
    /// Therapist in the loop: master and home agent teleoperate over their direct UDP link.
    Til,
    /// Therapist out of the loop: the home agent replays the approved prescription.
    Tool,
}

/// This agent's part in a TIL pairing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TilRole {
    Master,
    Home,
}

/// Key material and endpoints for the direct master ↔ home UDP link (`protocol::til`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TilPairing {
    pub role: TilRole,
    pub peer_agent_id: i64,
    /// The peer's UDP endpoint as it announced it in `Hello`, if it did and is online.
    pub peer_endpoint: Option<String>,
    /// Fresh 256-bit session key for the TIL HMAC, lowercase hex (64 characters).
    pub session_key_hex: String,
}

/// Desired impedance of one Cartesian axis, SI: M ẍ + B ẋ + K x = F.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisImpedance {
    /// Axis name of the task (`"y"`, or `"x"`/`"y"`).
    pub axis: AxisName,
    pub mass_kg: f64,
    pub damping_n_s_m: f64,
    pub stiffness_n_m: f64,
}

impl AxisImpedance {
    /// One axis of core's [`crate::Msd`] (the wire keeps its own unit-named keys).
    pub fn new(axis: AxisName, z: crate::Msd) -> Self {
        Self {
            axis,
            mass_kg: z.m_kg,
            damping_n_s_m: z.b_n_s_m,
            stiffness_n_m: z.k_n_m,
        }
    }

    pub fn msd(&self) -> crate::Msd {
        crate::Msd::new(self.mass_kg, self.damping_n_s_m, self.stiffness_n_m)
    }
}

/// A Cartesian axis name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisName {
    X,
    Y,
}

/// A field-named refusal.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FieldError {
    pub field: String,
    pub reason: String,
}

/// A prescription the server asks the agent to validate and keep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrescriptionDispatch {
    pub prescription_id: i64,
    pub version: i64,
    pub task: String,
    /// One entry per task axis (1 for screwdriving, 2 for peg-in-hole), diagonal impedance.
    pub axes: Vec<AxisImpedance>,
}

/// What the agent reports about its robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentState {
    Idle,
    Ready,
    Running,
    Stopped,
    /// Safe state (zero torque + brake), latched until `ResetEStop`.
    SafeStop,
}

/// Messages from the agent (websocket text, JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum AgentMessage {
    /// First message on every connection.
    Hello {
        protocol_version: u8,
        agent_version: String,
        capabilities: Vec<String>,
        /// The id the agent believes it has (checked against the token; informative).
        agent_id: Option<i64>,
        /// UDP endpoint for TIL teleoperation (`host:port`), if the agent listens on one.
        til_endpoint: Option<String>,
    },
    Heartbeat {
        t_ms: i64,
    },
    PrescriptionValidation {
        prescription_id: i64,
        version: i64,
        accepted: bool,
        error: Option<FieldError>,
    },
    SafetyEvent {
        session_id: Option<i64>,
        reason: TripReason,
        /// Agent loop time of the trip, s.
        t_s: f64,
        detail: String,
    },
    StateChange {
        session_id: Option<i64>,
        state: AgentState,
        detail: Option<String>,
    },
    /// The patient asks, at the home robot, to start or stop practice (a TOOL session of the
    /// approved prescription, within the plan's dose). Home agents only; answered by
    /// [`ServerMessage::PracticeAnswer`].
    PracticeRequest {
        action: PracticeAction,
    },
}

/// What the patient asks for at home.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PracticeAction {
    Start,
    Stop,
}

/// Messages from the server (websocket text, JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    Welcome {
        protocol_version: u8,
        agent_id: i64,
        server_version: String,
        /// Both sides send a heartbeat this often.
        heartbeat_interval_ms: u64,
        /// The peer is considered gone after this many intervals of silence.
        missed_heartbeats: u32,
        max_message_bytes: u64,
    },
    Heartbeat {
        t_ms: i64,
    },
    SessionAssigned {
        session_id: i64,
        mode: SessionMode,
        task: String,
        dof: u8,
        /// TOOL: the prescription fixed at start.
        prescription_id: Option<i64>,
        /// TIL: peer and key material.
        til: Option<TilPairing>,
    },
    PrescriptionDispatch(PrescriptionDispatch),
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
    /// Batch `seq` of `session_id` is committed (or was already): delete it from the spool.
    TelemetryAck {
        session_id: i64,
        seq: u64,
    },
    /// Batch refused for good (malformed, not this agent's session): do not resend it.
    TelemetryReject {
        session_id: i64,
        seq: u64,
        error: FieldError,
    },
    /// The answer to a [`AgentMessage::PracticeRequest`]: accepted with its session (which
    /// then arrives as `session_assigned` + `start`, or `stop`), or refused with the reason the
    /// agent prints (no plan, the week's dose done, no approved prescription, …).
    PracticeAnswer {
        action: PracticeAction,
        accepted: bool,
        session_id: Option<i64>,
        reason: Option<String>,
    },
    /// The connection is about to be closed by the server for this reason.
    Error {
        code: String,
        message: String,
    },
}

/// Precision of the samples in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SampleType {
    F32 = 1,
    F64 = 2,
}

impl SampleType {
    pub fn width(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

/// One telemetry batch: `columns[c][i]` is sample `first_sample + i` of channel `c`.
/// Values may be non-finite (a recording keeps what the sensors said).
#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryFrame {
    pub session_id: i64,
    /// Batch sequence number per session: 0, 1, 2, … with no gaps.
    pub seq: u64,
    /// Index of the first sample in the session's sample stream.
    pub first_sample: u64,
    pub sample_rate_hz: f64,
    pub sample_type: SampleType,
    /// Channel names with units (`t_s`, `x_m`, `f_n`), in column order.
    pub channels: Vec<String>,
    pub columns: Vec<Vec<f64>>,
}

impl TelemetryFrame {
    pub fn n_samples(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Check the shape; errors name the field.
    pub fn validate(&self) -> Result<(), WireError> {
        let nc = self.channels.len();
        if nc == 0 || nc > MAX_CHANNELS {
            return Err(WireError::new(
                "n_channels",
                Problem::OutOfRange {
                    max: MAX_CHANNELS as u64,
                    got: nc as u64,
                },
            ));
        }
        exactly("columns", nc, self.columns.len())?;
        let ns = self.n_samples();
        if ns == 0 || ns > MAX_SAMPLES {
            return Err(WireError::new(
                "n_samples",
                Problem::OutOfRange {
                    max: MAX_SAMPLES as u64,
                    got: ns as u64,
                },
            ));
        }
        for (i, c) in self.columns.iter().enumerate() {
            if c.len() != ns {
                return Err(WireError::at(
                    "columns",
                    i,
                    Problem::WrongLength {
                        expected: ns,
                        got: c.len(),
                    },
                ));
            }
        }
        if self.session_id < 0 {
            return Err(WireError::new("session_id", Problem::NonZero));
        }
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(WireError::new("sample_rate_hz", Problem::NotFinite));
        }
        for (i, name) in self.channels.iter().enumerate() {
            if name.is_empty() || name.contains('\n') {
                return Err(WireError::at(
                    "channel_layout",
                    i,
                    Problem::UnknownValue { got: 0 },
                ));
            }
        }
        let layout = self.channels.iter().map(String::len).sum::<usize>() + nc - 1;
        if layout > MAX_LAYOUT_BYTES {
            return Err(WireError::new(
                "layout_len",
                Problem::OutOfRange {
                    max: MAX_LAYOUT_BYTES as u64,
                    got: layout as u64,
                },
            ));
        }
        Ok(())
    }

    /// Encode (f32 frames round each value to the nearest f32).
    pub fn encode(&self) -> Result<Vec<u8>, WireError> {
        self.validate()?;
        let layout = self.channels.join("\n");
        let nc = self.channels.len();
        let ns = self.n_samples();
        let w = self.sample_type.width();
        let mut out =
            Vec::with_capacity(FRAME_HEADER_LEN + layout.len() + nc * ns * w + FRAME_CRC_LEN);
        out.extend_from_slice(FRAME_MAGIC);
        out.push(LINK_VERSION);
        out.push(self.sample_type as u8);
        out.extend_from_slice(&(nc as u16).to_le_bytes());
        out.extend_from_slice(&(self.session_id as u64).to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.first_sample.to_le_bytes());
        out.extend_from_slice(&(ns as u32).to_le_bytes());
        out.extend_from_slice(&(layout.len() as u16).to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(&self.sample_rate_hz.to_le_bytes());
        out.extend_from_slice(layout.as_bytes());
        for col in &self.columns {
            for &v in col {
                match self.sample_type {
                    SampleType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
                    SampleType::F64 => out.extend_from_slice(&v.to_le_bytes()),
                }
            }
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// Decode exactly one frame; anything malformed is refused naming the field.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let min = FRAME_HEADER_LEN + FRAME_CRC_LEN;
        at_least("frame", min, bytes.len())?;
        check_magic_version(bytes, FRAME_MAGIC, LINK_VERSION)?;
        let sample_type = match bytes[5] {
            1 => SampleType::F32,
            2 => SampleType::F64,
            other => {
                return Err(WireError::new(
                    "sample_type",
                    Problem::UnknownValue {
                        got: u64::from(other),
                    },
                ));
            }
        };
        let nc = usize::from(get_u16_le(bytes, 6));
        if nc == 0 || nc > MAX_CHANNELS {
            return Err(WireError::new(
                "n_channels",
                Problem::OutOfRange {
                    max: MAX_CHANNELS as u64,
                    got: nc as u64,
                },
            ));
        }
        let session = get_u64_le(bytes, 8);
        let Ok(session_id) = i64::try_from(session) else {
            return Err(WireError::new(
                "session_id",
                Problem::OutOfRange {
                    max: i64::MAX as u64,
                    got: session,
                },
            ));
        };
        let seq = get_u64_le(bytes, 16);
        let first_sample = get_u64_le(bytes, 24);
        let ns = get_u32_le(bytes, 32) as usize;
        if ns == 0 || ns > MAX_SAMPLES {
            return Err(WireError::new(
                "n_samples",
                Problem::OutOfRange {
                    max: MAX_SAMPLES as u64,
                    got: ns as u64,
                },
            ));
        }
        let layout_len = usize::from(get_u16_le(bytes, 36));
        if layout_len > MAX_LAYOUT_BYTES {
            return Err(WireError::new(
                "layout_len",
                Problem::OutOfRange {
                    max: MAX_LAYOUT_BYTES as u64,
                    got: layout_len as u64,
                },
            ));
        }
        if get_u16_le(bytes, 38) != 0 {
            return Err(WireError::new("reserved", Problem::NonZero));
        }
        let sample_rate_hz = f64::from_le_bytes(super::arr(bytes, 40));
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(WireError::new("sample_rate_hz", Problem::NotFinite));
        }
        let w = sample_type.width();
        let expected = FRAME_HEADER_LEN + layout_len + nc * ns * w + FRAME_CRC_LEN;
        exactly("frame", expected, bytes.len())?;
        let body_end = expected - FRAME_CRC_LEN;
        if crc32fast::hash(&bytes[..body_end]) != get_u32_le(bytes, body_end) {
            return Err(WireError::new("crc32", Problem::BadChecksum));
        }
        let layout_bytes = &bytes[FRAME_HEADER_LEN..FRAME_HEADER_LEN + layout_len];
        let Ok(layout) = std::str::from_utf8(layout_bytes) else {
            return Err(WireError::new(
                "channel_layout",
                Problem::UnknownValue { got: 0 },
            ));
        };
        let channels: Vec<String> = layout.split('\n').map(str::to_owned).collect();
        if channels.len() != nc || channels.iter().any(String::is_empty) {
            return Err(WireError::new(
                "channel_layout",
                Problem::WrongLength {
                    expected: nc,
                    got: channels.len(),
                },
            ));
        }
        let body = &bytes[FRAME_HEADER_LEN + layout_len..body_end];
        let columns = body
            .chunks_exact(ns * w)
            .map(|col| {
                col.chunks_exact(w)
                    .map(|v| match sample_type {
                        SampleType::F32 => f64::from(f32::from_le_bytes(super::arr(v, 0))),
                        SampleType::F64 => f64::from_le_bytes(super::arr(v, 0)),
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            session_id,
            seq,
            first_sample,
            sample_rate_hz,
            sample_type,
            channels,
            columns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(sample_type: SampleType) -> TelemetryFrame {
        let n = 100;
        TelemetryFrame {
            session_id: 7,
            seq: 3,
            first_sample: 300,
            sample_rate_hz: 1000.0,
            sample_type,
            channels: vec!["t_s".into(), "x_m".into(), "f_n".into()],
            columns: vec![
                (0..n).map(|i| (300 + i) as f64 * 1e-3).collect(),
                (0..n).map(|i| 0.01 * (i as f64 * 0.1).sin()).collect(),
                (0..n).map(|i| -(i as f64)).collect(),
            ],
        }
    }

    #[test]
    fn f64_frame_round_trips_exactly() {
        let f = frame(SampleType::F64);
        let bytes = f.encode().expect("encodes");
        assert_eq!(
            bytes.len(),
            FRAME_HEADER_LEN + "t_s\nx_m\nf_n".len() + 3 * 100 * 8 + 4
        );
        assert_eq!(TelemetryFrame::decode(&bytes).expect("decodes"), f);
    }

    #[test]
    fn f32_frame_round_trips_within_f32() {
        let f = frame(SampleType::F32);
        let back = TelemetryFrame::decode(&f.encode().expect("encodes")).expect("decodes");
        for (a, b) in f
            .columns
            .iter()
            .flatten()
            .zip(back.columns.iter().flatten())
        {
            assert!((a - b).abs() <= a.abs() * f64::from(f32::EPSILON));
        }
    }

    #[test]
    fn malformed_frames_are_refused_naming_the_field() {
        let good = frame(SampleType::F64).encode().expect("encodes");
        let field = |b: &[u8]| TelemetryFrame::decode(b).map(|_| ()).unwrap_err().field;
        assert_eq!(field(&good[..10]), "frame");
        assert_eq!(field(&good[..good.len() - 1]), "frame");
        let mut b = good.clone();
        b[0] = b'X';
        assert_eq!(field(&b), "magic");
        let mut b = good.clone();
        b[4] = 9;
        assert_eq!(field(&b), "version");
        let mut b = good.clone();
        b[5] = 3;
        assert_eq!(field(&b), "sample_type");
        let mut b = good.clone();
        b[6] = 0;
        b[7] = 0;
        assert_eq!(field(&b), "n_channels");
        let mut b = good.clone();
        b[32..36].copy_from_slice(&0u32.to_le_bytes());
        assert_eq!(field(&b), "n_samples");
        let mut b = good.clone();
        b[38] = 1;
        assert_eq!(field(&b), "reserved");
        let mut b = good.clone();
        b[40..48].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(field(&b), "sample_rate_hz");
        let mut b = good.clone();
        b[100] ^= 0x55;
        assert_eq!(field(&b), "crc32");
        let mut b = good.clone();
        b[15] = 0x80;
        assert_eq!(field(&b), "session_id");
        let mut ragged = frame(SampleType::F64);
        ragged.columns[1].pop();
        assert_eq!(ragged.encode().unwrap_err().field, "columns");
    }

    #[test]
    fn control_messages_use_stable_json_tags() {
        let m = ServerMessage::TelemetryAck {
            session_id: 4,
            seq: 9,
        };
        let s = serde_json::to_string(&m).expect("serialises");
        assert_eq!(s, r#"{"type":"telemetry_ack","session_id":4,"seq":9}"#);
        let e: AgentMessage = serde_json::from_str(
            r#"{"type":"safety_event","session_id":null,"reason":"force_limit","t_s":1.5,"detail":"41 N"}"#,
        )
        .expect("parses");
        assert!(matches!(
            e,
            AgentMessage::SafetyEvent {
                reason: TripReason::ForceLimit,
                ..
            }
        ));
        let d = ServerMessage::PrescriptionDispatch(PrescriptionDispatch {
            prescription_id: 1,
            version: 2,
            task: "screwdriving".into(),
            axes: vec![AxisImpedance {
                axis: AxisName::Y,
                mass_kg: 3.89,
                damping_n_s_m: 160.14,
                stiffness_n_m: 3467.36,
            }],
        });
        let s = serde_json::to_string(&d).expect("serialises");
        assert!(s.starts_with(r#"{"type":"prescription_dispatch","prescription_id":1"#));
        assert_eq!(
            serde_json::from_str::<ServerMessage>(&s).expect("parses"),
            d
        );
    }
}
