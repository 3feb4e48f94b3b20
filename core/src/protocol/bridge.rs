//! Robot-bridge datagrams between the home agent and a robot controller PC (the role of the
//! "Quanser PC" / "Agile Planet PC" relays of thesis Appendix B, which exchanged raw C structs
//! over Winsock UDP at 1 kHz, Appendix C). Here the struct is replaced by a versioned,
//! little-endian, CRC-protected datagram so that a truncated, corrupted or foreign packet can
//! never be mistaken for a robot state. Byte tables: `docs/udp.md`.
//!
//! Two messages: [`BridgeState`] (controller → agent: joint positions, velocities, measured
//! torques, the wrist wrench) and [`BridgeCommand`] (agent → controller: joint torques, or hold a
//! safe state). Pure encode/decode; the socket lives in `agent::drivers::udp`.

use super::{
    Problem, WireError, at_least, check_finite, check_joint_arrays, check_magic_version,
    check_unused_zero, exactly, get_finite_f64s, get_u16_le, get_u32_le, get_u64_le, put, put_f64s,
};

/// First four bytes of every bridge datagram.
pub const MAGIC: [u8; 4] = *b"TDMB";
/// The version this build writes and the only one it accepts.
pub const VERSION: u8 = 1;
/// Joint slots in every datagram (the Motoman SIA5F has 7; unused slots are zero).
pub const MAX_JOINTS: usize = 7;
/// magic 4 + version 1 + kind 1 + payload_len 2 + sequence 8 + timestamp_ns 8.
pub const HEADER_LEN: usize = 24;
/// Trailing CRC-32 (IEEE 802.3, as zlib), little-endian, over every preceding byte.
pub const CRC_LEN: usize = 4;
/// n_joints 1 + flags 1 + reserved 6, then three 7-element f64 arrays and the 6-element wrench.
pub const STATE_PAYLOAD_LEN: usize = 8 + 8 * (3 * MAX_JOINTS + 6);
/// n_joints 1 + mode 1 + reserved 6 + 7 torque f64.
pub const COMMAND_PAYLOAD_LEN: usize = 8 + 8 * MAX_JOINTS;
pub const STATE_LEN: usize = HEADER_LEN + STATE_PAYLOAD_LEN + CRC_LEN;
pub const COMMAND_LEN: usize = HEADER_LEN + COMMAND_PAYLOAD_LEN + CRC_LEN;
/// A receive buffer large enough for any bridge datagram (plus slack to detect oversize ones).
pub const MAX_DATAGRAM_LEN: usize = STATE_LEN + 64;

const KIND_STATE: u8 = 1;
const KIND_COMMAND: u8 = 2;

/// `flags` bits of a state datagram.
pub mod state_flags {
    /// The controller is holding its own safe state (brakes / zero torque).
    pub const SAFE_STATE: u8 = 1 << 0;
    /// The hardware emergency stop is pressed.
    pub const ESTOP: u8 = 1 << 1;
    /// Every defined bit; the others must be zero.
    pub const ALL: u8 = SAFE_STATE | ESTOP;
}

/// Controller → agent, once per controller period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeState {
    pub sequence: u64,
    /// Sender's monotonic clock, ns (only differences are meaningful).
    pub timestamp_ns: u64,
    /// Joints in use, 1..=[`MAX_JOINTS`].
    pub n_joints: u8,
    /// [`state_flags`] bits.
    pub flags: u8,
    pub q_rad: [f64; MAX_JOINTS],
    pub dq_rad_s: [f64; MAX_JOINTS],
    /// Measured joint torques.
    pub tau_nm: [f64; MAX_JOINTS],
    /// Wrist force/torque sensor: Fx, Fy, Fz (N), Tx, Ty, Tz (N·m), sensor frame.
    pub wrench: [f64; 6],
}

/// What the controller must do with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandMode {
    /// Apply `tau_nm`.
    Torque = 0,
    /// Ignore `tau_nm` (must be zero) and hold the controller's own safe state.
    SafeState = 1,
}

/// Agent → controller, once per agent period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BridgeCommand {
    pub sequence: u64,
    pub timestamp_ns: u64,
    pub n_joints: u8,
    pub mode: CommandMode,
    pub tau_nm: [f64; MAX_JOINTS],
}

/// A decoded bridge datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BridgeMessage {
    State(BridgeState),
    Command(BridgeCommand),
}

fn check_n_joints(n: u8) -> Result<usize, WireError> {
    if n == 0 || n as usize > MAX_JOINTS {
        return Err(WireError::new(
            "n_joints",
            Problem::OutOfRange {
                max: MAX_JOINTS as u64,
                got: n as u64,
            },
        ));
    }
    Ok(n as usize)
}

fn write_header(out: &mut [u8], kind: u8, payload_len: usize, sequence: u64, timestamp_ns: u64) {
    put(out, 0, &MAGIC);
    out[4] = VERSION;
    out[5] = kind;
    put(out, 6, &(payload_len as u16).to_le_bytes());
    put(out, 8, &sequence.to_le_bytes());
    put(out, 16, &timestamp_ns.to_le_bytes());
}

fn seal_crc(out: &mut [u8], body_len: usize) {
    let crc = crc32fast::hash(&out[..body_len]);
    put(out, body_len, &crc.to_le_bytes());
}

impl BridgeState {
    /// Encode into `out`, which must hold at least [`STATE_LEN`] bytes; returns the length.
    /// Refuses values the decoder would reject, naming the field.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, WireError> {
        at_least("buffer", STATE_LEN, out.len())?;
        let n = check_n_joints(self.n_joints)?;
        if self.flags & !state_flags::ALL != 0 {
            return Err(WireError::new("flags", Problem::NonZero));
        }
        check_joint_arrays(
            &[
                (&self.q_rad[..], "q_rad"),
                (&self.dq_rad_s[..], "dq_rad_s"),
                (&self.tau_nm[..], "tau_nm"),
            ],
            n,
        )?;
        check_finite(&self.wrench, "wrench")?;
        write_header(
            out,
            KIND_STATE,
            STATE_PAYLOAD_LEN,
            self.sequence,
            self.timestamp_ns,
        );
        let p = HEADER_LEN;
        out[p] = self.n_joints;
        out[p + 1] = self.flags;
        put(out, p + 2, &[0u8; 6]);
        put_f64s(out, p + 8, &self.q_rad);
        put_f64s(out, p + 8 + 8 * MAX_JOINTS, &self.dq_rad_s);
        put_f64s(out, p + 8 + 16 * MAX_JOINTS, &self.tau_nm);
        put_f64s(out, p + 8 + 24 * MAX_JOINTS, &self.wrench);
        seal_crc(out, HEADER_LEN + STATE_PAYLOAD_LEN);
        Ok(STATE_LEN)
    }
}

impl BridgeCommand {
    /// Encode into `out` (at least [`COMMAND_LEN`] bytes); returns the length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, WireError> {
        at_least("buffer", COMMAND_LEN, out.len())?;
        let n = check_n_joints(self.n_joints)?;
        let used = match self.mode {
            CommandMode::Torque => n,
            CommandMode::SafeState => 0,
        };
        check_joint_arrays(&[(&self.tau_nm[..], "tau_nm")], used)?;
        write_header(
            out,
            KIND_COMMAND,
            COMMAND_PAYLOAD_LEN,
            self.sequence,
            self.timestamp_ns,
        );
        let p = HEADER_LEN;
        out[p] = self.n_joints;
        out[p + 1] = self.mode as u8;
        put(out, p + 2, &[0u8; 6]);
        put_f64s(out, p + 8, &self.tau_nm);
        seal_crc(out, HEADER_LEN + COMMAND_PAYLOAD_LEN);
        Ok(COMMAND_LEN)
    }
}

/// Decode one datagram. Checks, in order: minimum length, magic, version, kind, declared payload
/// length against the kind, total length, CRC-32, then every payload field.
pub fn decode(buf: &[u8]) -> Result<BridgeMessage, WireError> {
    let min = HEADER_LEN + CRC_LEN;
    at_least("datagram", min, buf.len())?;
    check_magic_version(buf, &MAGIC, VERSION)?;
    let kind = buf[5];
    let expected_payload = match kind {
        KIND_STATE => STATE_PAYLOAD_LEN,
        KIND_COMMAND => COMMAND_PAYLOAD_LEN,
        other => {
            return Err(WireError::new(
                "kind",
                Problem::UnknownValue { got: other as u64 },
            ));
        }
    };
    let payload_len = get_u16_le(buf, 6) as usize;
    exactly("payload_len", expected_payload, payload_len)?;
    let total = HEADER_LEN + payload_len + CRC_LEN;
    exactly("datagram", total, buf.len())?;
    let body = HEADER_LEN + payload_len;
    if crc32fast::hash(&buf[..body]) != get_u32_le(buf, body) {
        return Err(WireError::new("crc32", Problem::BadChecksum));
    }
    let sequence = get_u64_le(buf, 8);
    let timestamp_ns = get_u64_le(buf, 16);
    let p = HEADER_LEN;
    let n = check_n_joints(buf[p])?;
    if buf[p + 2..p + 8].iter().any(|b| *b != 0) {
        return Err(WireError::new("reserved", Problem::NonZero));
    }
    match kind {
        KIND_STATE => {
            let flags = buf[p + 1];
            if flags & !state_flags::ALL != 0 {
                return Err(WireError::new("flags", Problem::NonZero));
            }
            let q_rad: [f64; MAX_JOINTS] = get_finite_f64s(buf, p + 8, "q_rad")?;
            let dq_rad_s: [f64; MAX_JOINTS] =
                get_finite_f64s(buf, p + 8 + 8 * MAX_JOINTS, "dq_rad_s")?;
            let tau_nm: [f64; MAX_JOINTS] =
                get_finite_f64s(buf, p + 8 + 16 * MAX_JOINTS, "tau_nm")?;
            let wrench: [f64; 6] = get_finite_f64s(buf, p + 8 + 24 * MAX_JOINTS, "wrench")?;
            check_unused_zero(&q_rad, n, "q_rad")?;
            check_unused_zero(&dq_rad_s, n, "dq_rad_s")?;
            check_unused_zero(&tau_nm, n, "tau_nm")?;
            Ok(BridgeMessage::State(BridgeState {
                sequence,
                timestamp_ns,
                n_joints: n as u8,
                flags,
                q_rad,
                dq_rad_s,
                tau_nm,
                wrench,
            }))
        }
        _ => {
            let mode = match buf[p + 1] {
                0 => CommandMode::Torque,
                1 => CommandMode::SafeState,
                other => {
                    return Err(WireError::new(
                        "mode",
                        Problem::UnknownValue { got: other as u64 },
                    ));
                }
            };
            let tau_nm: [f64; MAX_JOINTS] = get_finite_f64s(buf, p + 8, "tau_nm")?;
            let used = if mode == CommandMode::Torque { n } else { 0 };
            check_unused_zero(&tau_nm, used, "tau_nm")?;
            Ok(BridgeMessage::Command(BridgeCommand {
                sequence,
                timestamp_ns,
                n_joints: n as u8,
                mode,
                tau_nm,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> BridgeState {
        BridgeState {
            sequence: 0x0102_0304_0506_0708,
            timestamp_ns: 123_456_789,
            n_joints: 2,
            flags: state_flags::SAFE_STATE,
            q_rad: [-0.157, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0],
            dq_rad_s: [0.5, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0],
            tau_nm: [1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            wrench: [1.5, -2.5, 3.5, 0.1, -0.2, 0.3],
        }
    }

    fn command() -> BridgeCommand {
        BridgeCommand {
            sequence: 42,
            timestamp_ns: 7,
            n_joints: 7,
            mode: CommandMode::Torque,
            tau_nm: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -7.0],
        }
    }

    fn encoded_state() -> Vec<u8> {
        let mut buf = vec![0u8; STATE_LEN];
        let n = state().encode(&mut buf).expect("valid state encodes");
        assert_eq!(n, STATE_LEN);
        buf
    }

    /// Recompute the trailing CRC after a deliberate edit, so the check under test is reached.
    fn reseal(buf: &mut [u8]) {
        let body = buf.len() - CRC_LEN;
        let crc = crc32fast::hash(&buf[..body]);
        buf[body..].copy_from_slice(&crc.to_le_bytes());
    }

    fn field_of(buf: &[u8]) -> (&'static str, Option<u16>, Problem) {
        let e = decode(buf).expect_err("malformed datagram must be rejected");
        (e.field, e.index, e.problem)
    }

    #[test]
    fn sizes_match_the_byte_tables() {
        assert_eq!(STATE_LEN, 252);
        assert_eq!(COMMAND_LEN, 92);
    }

    #[test]
    fn state_round_trips_bit_exactly() {
        let buf = encoded_state();
        assert_eq!(&buf[0..4], b"TDMB");
        assert_eq!(buf[4], VERSION);
        assert_eq!(&buf[8..16], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(decode(&buf), Ok(BridgeMessage::State(state())));
    }

    #[test]
    fn command_round_trips_in_both_modes() {
        let mut buf = [0u8; COMMAND_LEN];
        command().encode(&mut buf).expect("valid command encodes");
        assert_eq!(decode(&buf), Ok(BridgeMessage::Command(command())));
        let safe = BridgeCommand {
            mode: CommandMode::SafeState,
            tau_nm: [0.0; MAX_JOINTS],
            ..command()
        };
        safe.encode(&mut buf).expect("safe command encodes");
        assert_eq!(decode(&buf), Ok(BridgeMessage::Command(safe)));
    }

    #[test]
    fn short_datagrams_are_rejected() {
        let buf = encoded_state();
        for len in [0, 1, HEADER_LEN, HEADER_LEN + CRC_LEN - 1] {
            assert!(matches!(
                field_of(&buf[..len]),
                ("datagram", None, Problem::Short { .. })
            ));
        }
    }

    #[test]
    fn truncated_or_padded_datagrams_are_wrong_length() {
        let buf = encoded_state();
        assert_eq!(
            field_of(&buf[..STATE_LEN - 1]),
            (
                "datagram",
                None,
                Problem::WrongLength {
                    expected: STATE_LEN,
                    got: STATE_LEN - 1
                }
            )
        );
        let mut long = buf.clone();
        long.push(0);
        assert!(matches!(
            field_of(&long),
            ("datagram", None, Problem::WrongLength { .. })
        ));
    }

    #[test]
    fn bad_magic_version_kind_and_payload_len_are_named() {
        let mut b = encoded_state();
        b[0] = b'X';
        assert_eq!(field_of(&b).0, "magic");
        let mut b = encoded_state();
        b[4] = 2;
        assert_eq!(
            field_of(&b),
            ("version", None, Problem::UnsupportedVersion { got: 2 })
        );
        let mut b = encoded_state();
        b[5] = 9;
        assert_eq!(
            field_of(&b),
            ("kind", None, Problem::UnknownValue { got: 9 })
        );
        let mut b = encoded_state();
        b[6] = 0;
        b[7] = 0;
        assert!(matches!(
            field_of(&b),
            ("payload_len", None, Problem::WrongLength { .. })
        ));
        // A state payload length under the command kind is also a length error.
        let mut b = encoded_state();
        b[5] = 2;
        assert_eq!(field_of(&b).0, "payload_len");
    }

    #[test]
    fn every_single_bit_flip_is_caught() {
        let good = encoded_state();
        for byte in 0..STATE_LEN {
            for bit in 0..8 {
                let mut b = good.clone();
                b[byte] ^= 1 << bit;
                assert!(
                    decode(&b).is_err(),
                    "flip of byte {byte} bit {bit} accepted"
                );
            }
        }
    }

    #[test]
    fn crc_mismatch_is_named() {
        let mut b = encoded_state();
        b[HEADER_LEN + 10] ^= 0x40;
        assert_eq!(field_of(&b), ("crc32", None, Problem::BadChecksum));
    }

    #[test]
    fn nan_and_infinite_payload_values_are_rejected_by_field_and_index() {
        let offsets = [
            ("q_rad", HEADER_LEN + 8, MAX_JOINTS),
            ("dq_rad_s", HEADER_LEN + 8 + 8 * MAX_JOINTS, MAX_JOINTS),
            ("tau_nm", HEADER_LEN + 8 + 16 * MAX_JOINTS, MAX_JOINTS),
            ("wrench", HEADER_LEN + 8 + 24 * MAX_JOINTS, 6),
        ];
        for (field, off, n) in offsets {
            for i in 0..n {
                for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                    let mut b = encoded_state();
                    b[off + 8 * i..off + 8 * i + 8].copy_from_slice(&bad.to_le_bytes());
                    reseal(&mut b);
                    assert_eq!(
                        field_of(&b),
                        (field, Some(i as u16), Problem::NotFinite),
                        "{field}[{i}] = {bad}"
                    );
                }
            }
        }
    }

    #[test]
    fn payload_fields_out_of_range_are_named() {
        for n in [0u8, 8, 255] {
            let mut b = encoded_state();
            b[HEADER_LEN] = n;
            reseal(&mut b);
            assert_eq!(field_of(&b).0, "n_joints");
        }
        let mut b = encoded_state();
        b[HEADER_LEN + 1] = 0x80;
        reseal(&mut b);
        assert_eq!(field_of(&b), ("flags", None, Problem::NonZero));
        let mut b = encoded_state();
        b[HEADER_LEN + 5] = 1;
        reseal(&mut b);
        assert_eq!(field_of(&b), ("reserved", None, Problem::NonZero));
        // Joint 3 is unused (n_joints = 2) and must be zero.
        let mut b = encoded_state();
        let off = HEADER_LEN + 8 + 8 * 3;
        b[off..off + 8].copy_from_slice(&1.0f64.to_le_bytes());
        reseal(&mut b);
        assert_eq!(field_of(&b), ("q_rad", Some(3), Problem::NonZero));

        let mut c = [0u8; COMMAND_LEN];
        command().encode(&mut c).expect("valid");
        c[HEADER_LEN + 1] = 7;
        reseal(&mut c);
        assert_eq!(
            field_of(&c),
            ("mode", None, Problem::UnknownValue { got: 7 })
        );
        // A safe-state command must carry zero torques.
        let mut c = [0u8; COMMAND_LEN];
        command().encode(&mut c).expect("valid");
        c[HEADER_LEN + 1] = 1;
        reseal(&mut c);
        assert_eq!(field_of(&c), ("tau_nm", Some(0), Problem::NonZero));
    }

    #[test]
    fn encoder_refuses_what_the_decoder_would_reject() {
        let mut buf = [0u8; STATE_LEN];
        let mut s = state();
        s.tau_nm[1] = f64::NAN;
        assert_eq!(
            s.encode(&mut buf),
            Err(WireError::at("tau_nm", 1, Problem::NotFinite))
        );
        let mut s = state();
        s.n_joints = 8;
        assert_eq!(s.encode(&mut buf).map_err(|e| e.field), Err("n_joints"));
        assert_eq!(
            state().encode(&mut buf[..10]).map_err(|e| e.field),
            Err("buffer")
        );
        let e: crate::LarError = WireError::at("q_rad", 3, Problem::NotFinite).into();
        assert_eq!(e.field(), Some("q_rad[3]"));
    }
}
