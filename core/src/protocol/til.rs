//! TIL teleoperation packets between a `master` agent (hospital side, the therapist's haptic
//! device) and a `home` agent (the patient's robot), exchanged peer to peer at 1 kHz during the
//! TIL phase (thesis §3.2, Fig. B.1 "entire system runs at 1 kHz"). The thesis ran both robots
//! on one lab LAN with unauthenticated structs; across the internet each packet is
//! authenticated with a per-session key: HMAC-SHA256 (RFC 2104 / FIPS 198-1) over every preceding
//! byte, truncated to its first 16 bytes (RFC 2104 §5), verified in constant time.
//!
//! Pure encode/decode and authentication. Replay rejection (sequence window), loss handling and
//! the socket live in `agent::teleop_link`. Byte table: `docs/udp.md`.

use std::fmt;

use hmac::{Hmac, Mac};
use sha2::Sha256;

use super::{
    Problem, WireError, at_least, check_joint_arrays, check_magic_version, check_unused_zero,
    exactly, get_finite_f64s, get_u16_le, get_u64_le, put, put_f64s,
};
use crate::LarError;

type HmacSha256 = Hmac<Sha256>;

pub const MAGIC: [u8; 4] = *b"TDMT";
pub const VERSION: u8 = 1;
/// Degrees of freedom carried (the thesis's TIL uses 2; room for a 6-DOF Cartesian pair).
pub const MAX_DOF: usize = 6;
/// magic 4, version 1, role 1, payload_len 2, session_id 8, sequence 8, timestamp_ns 8,
/// echo_timestamp_ns 8, echo_delay_ns 8.
pub const HEADER_LEN: usize = 48;
/// n_dof 1, flags 1, reserved 6, then q_rad, dq_rad_s, tau_nm (6 f64 each).
pub const PAYLOAD_LEN: usize = 8 + 8 * 3 * MAX_DOF;
pub const MAC_LEN: usize = 16;
pub const PACKET_LEN: usize = HEADER_LEN + PAYLOAD_LEN + MAC_LEN;
pub const KEY_LEN: usize = 32;

/// `flags` bits.
pub mod flags {
    /// The sender is in (or commands) its safe state.
    pub const SAFE_STATE: u8 = 1 << 0;
    /// The sender has lost its peer's stream and is holding the last value.
    pub const HOLDING: u8 = 1 << 1;
    pub const ALL: u8 = SAFE_STATE | HOLDING;
}

/// Which end of the link sent a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Hospital side: the therapist's master device.
    Master = 1,
    /// Patient side: the home robot.
    Home = 2,
}

impl Role {
    pub fn peer(self) -> Self {
        match self {
            Self::Master => Self::Home,
            Self::Home => Self::Master,
        }
    }
}

/// A 256-bit per-session key, handed to both agents by the server when it opens a TIL session.
#[derive(Clone, PartialEq, Eq)]
pub struct SessionKey([u8; KEY_LEN]);

impl SessionKey {
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        Self(bytes)
    }

    /// Parse 64 hexadecimal digits (surrounding whitespace ignored).
    pub fn from_hex(hex: &str) -> Result<Self, LarError> {
        let hex = hex.trim();
        if hex.len() != 2 * KEY_LEN {
            return Err(LarError::invalid(
                "session_key",
                format!("must be {} hex digits, got {}", 2 * KEY_LEN, hex.len()),
            ));
        }
        // Byte-wise: slicing the text could split a multi-byte character (a panic), and
        // `u8::from_str_radix` would accept a sign (`"+f"`).
        let digit = |i: usize| {
            char::from(hex.as_bytes()[i]).to_digit(16).ok_or_else(|| {
                LarError::invalid("session_key", format!("not hexadecimal at digit {i}"))
            })
        };
        let mut out = [0u8; KEY_LEN];
        for (i, b) in out.iter_mut().enumerate() {
            *b = ((digit(2 * i)? << 4) | digit(2 * i + 1)?) as u8;
        }
        Ok(Self(out))
    }
}

impl fmt::Debug for SessionKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SessionKey(<redacted>)")
    }
}

/// One TIL packet's content (role and session id come from the [`TilCodec`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TilPacket {
    /// Strictly increasing per sender and session.
    pub sequence: u64,
    /// Sender's monotonic clock at sending, ns.
    pub timestamp_ns: u64,
    /// `timestamp_ns` of the newest packet the sender had received from its peer (0 if none).
    pub echo_timestamp_ns: u64,
    /// How long the sender held that packet before this send, ns. The peer's round-trip time is
    /// `now − echo_timestamp_ns − echo_delay_ns`, on the peer's own clock (NTP-style, RFC 5905).
    pub echo_delay_ns: u64,
    pub n_dof: u8,
    /// [`flags`] bits.
    pub flags: u8,
    /// Joint positions (master: θ_m; home: θ_s).
    pub q_rad: [f64; MAX_DOF],
    pub dq_rad_s: [f64; MAX_DOF],
    /// Measured interaction torque at the sender (home: the patient's; master: the therapist's).
    pub tau_nm: [f64; MAX_DOF],
}

/// Seals and opens packets for one end of one session.
#[derive(Clone)]
pub struct TilCodec {
    local: Role,
    session_id: u64,
    /// Keyed once; cloned per packet (a copy of the inner state, no allocation).
    mac: HmacSha256,
}

impl fmt::Debug for TilCodec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TilCodec")
            .field("local", &self.local)
            .field("session_id", &self.session_id)
            .finish_non_exhaustive()
    }
}

fn check_n_dof(n: u8) -> Result<usize, WireError> {
    if n == 0 || n as usize > MAX_DOF {
        return Err(WireError::new(
            "n_dof",
            Problem::OutOfRange {
                max: MAX_DOF as u64,
                got: n as u64,
            },
        ));
    }
    Ok(n as usize)
}

impl TilCodec {
    pub fn new(local: Role, session_id: u64, key: &SessionKey) -> Result<Self, LarError> {
        let Ok(mac) = HmacSha256::new_from_slice(&key.0) else {
            return Err(LarError::invalid("session_key", "rejected by HMAC-SHA256"));
        };
        Ok(Self {
            local,
            session_id,
            mac,
        })
    }

    pub fn local_role(&self) -> Role {
        self.local
    }

    pub fn session_id(&self) -> u64 {
        self.session_id
    }

    fn tag(&self, body: &[u8]) -> [u8; MAC_LEN] {
        let mut m = self.mac.clone();
        m.update(body);
        let full = m.finalize().into_bytes();
        let mut out = [0u8; MAC_LEN];
        out.copy_from_slice(&full[..MAC_LEN]);
        out
    }

    /// Encode and authenticate `pkt` as sent by the local role into `out` (at least
    /// [`PACKET_LEN`] bytes); returns the length.
    pub fn seal(&self, pkt: &TilPacket, out: &mut [u8]) -> Result<usize, WireError> {
        at_least("buffer", PACKET_LEN, out.len())?;
        let n = check_n_dof(pkt.n_dof)?;
        if pkt.flags & !flags::ALL != 0 {
            return Err(WireError::new("flags", Problem::NonZero));
        }
        check_joint_arrays(
            &[
                (&pkt.q_rad[..], "q_rad"),
                (&pkt.dq_rad_s[..], "dq_rad_s"),
                (&pkt.tau_nm[..], "tau_nm"),
            ],
            n,
        )?;
        put(out, 0, &MAGIC);
        out[4] = VERSION;
        out[5] = self.local as u8;
        put(out, 6, &(PAYLOAD_LEN as u16).to_le_bytes());
        put(out, 8, &self.session_id.to_le_bytes());
        put(out, 16, &pkt.sequence.to_le_bytes());
        put(out, 24, &pkt.timestamp_ns.to_le_bytes());
        put(out, 32, &pkt.echo_timestamp_ns.to_le_bytes());
        put(out, 40, &pkt.echo_delay_ns.to_le_bytes());
        let p = HEADER_LEN;
        out[p] = pkt.n_dof;
        out[p + 1] = pkt.flags;
        put(out, p + 2, &[0u8; 6]);
        put_f64s(out, p + 8, &pkt.q_rad);
        put_f64s(out, p + 8 + 8 * MAX_DOF, &pkt.dq_rad_s);
        put_f64s(out, p + 8 + 16 * MAX_DOF, &pkt.tau_nm);
        let body = HEADER_LEN + PAYLOAD_LEN;
        let tag = self.tag(&out[..body]);
        put(out, body, &tag);
        Ok(PACKET_LEN)
    }

    /// Verify and decode a packet from the peer. Checks, in order: length, magic, version,
    /// session id, MAC (constant time), role (must be the peer's: a reflected copy of our own
    /// packet is rejected), payload length, then every payload field.
    pub fn open(&self, buf: &[u8]) -> Result<TilPacket, WireError> {
        if buf.len() < HEADER_LEN + MAC_LEN {
            return Err(WireError::new(
                "datagram",
                Problem::Short {
                    need: PACKET_LEN,
                    got: buf.len(),
                },
            ));
        }
        exactly("datagram", PACKET_LEN, buf.len())?;
        check_magic_version(buf, &MAGIC, VERSION)?;
        if get_u64_le(buf, 8) != self.session_id {
            return Err(WireError::new("session_id", Problem::WrongSession));
        }
        let body = HEADER_LEN + PAYLOAD_LEN;
        let mut m = self.mac.clone();
        m.update(&buf[..body]);
        if m.verify_truncated_left(&buf[body..]).is_err() {
            return Err(WireError::new("mac", Problem::BadMac));
        }
        if buf[5] != self.local.peer() as u8 {
            return Err(WireError::new(
                "role",
                Problem::UnknownValue { got: buf[5] as u64 },
            ));
        }
        let payload_len = get_u16_le(buf, 6) as usize;
        exactly("payload_len", PAYLOAD_LEN, payload_len)?;
        let p = HEADER_LEN;
        let n = check_n_dof(buf[p])?;
        let fl = buf[p + 1];
        if fl & !flags::ALL != 0 {
            return Err(WireError::new("flags", Problem::NonZero));
        }
        if buf[p + 2..p + 8].iter().any(|b| *b != 0) {
            return Err(WireError::new("reserved", Problem::NonZero));
        }
        let q_rad: [f64; MAX_DOF] = get_finite_f64s(buf, p + 8, "q_rad")?;
        let dq_rad_s: [f64; MAX_DOF] = get_finite_f64s(buf, p + 8 + 8 * MAX_DOF, "dq_rad_s")?;
        let tau_nm: [f64; MAX_DOF] = get_finite_f64s(buf, p + 8 + 16 * MAX_DOF, "tau_nm")?;
        check_unused_zero(&q_rad, n, "q_rad")?;
        check_unused_zero(&dq_rad_s, n, "dq_rad_s")?;
        check_unused_zero(&tau_nm, n, "tau_nm")?;
        Ok(TilPacket {
            sequence: get_u64_le(buf, 16),
            timestamp_ns: get_u64_le(buf, 24),
            echo_timestamp_ns: get_u64_le(buf, 32),
            echo_delay_ns: get_u64_le(buf, 40),
            n_dof: n as u8,
            flags: fl,
            q_rad,
            dq_rad_s,
            tau_nm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(b: u8) -> SessionKey {
        SessionKey::from_bytes([b; KEY_LEN])
    }

    fn pair() -> (TilCodec, TilCodec) {
        (
            TilCodec::new(Role::Master, 77, &key(1)).expect("key"),
            TilCodec::new(Role::Home, 77, &key(1)).expect("key"),
        )
    }

    fn pkt() -> TilPacket {
        TilPacket {
            sequence: 9,
            timestamp_ns: 1_000_000,
            echo_timestamp_ns: 990_000,
            echo_delay_ns: 250,
            n_dof: 2,
            flags: flags::HOLDING,
            q_rad: [-0.157, 0.1, 0.0, 0.0, 0.0, 0.0],
            dq_rad_s: [0.2, -0.3, 0.0, 0.0, 0.0, 0.0],
            tau_nm: [1.25, -4.0, 0.0, 0.0, 0.0, 0.0],
        }
    }

    fn sealed() -> Vec<u8> {
        let (m, _) = pair();
        let mut b = vec![0u8; PACKET_LEN];
        m.seal(&pkt(), &mut b).expect("valid packet seals");
        b
    }

    /// Re-authenticate after a deliberate edit so that the check under test is reached.
    fn reseal(buf: &mut [u8]) {
        let (m, _) = pair();
        let body = HEADER_LEN + PAYLOAD_LEN;
        let tag = m.tag(&buf[..body]);
        buf[body..].copy_from_slice(&tag);
    }

    fn err(buf: &[u8]) -> (&'static str, Option<u16>, Problem) {
        let (_, h) = pair();
        let e = h.open(buf).expect_err("must be rejected");
        (e.field, e.index, e.problem)
    }

    #[test]
    fn sizes_match_the_byte_table() {
        assert_eq!(PACKET_LEN, 216);
    }

    #[test]
    fn round_trip_master_to_home_and_back() {
        let (m, h) = pair();
        let mut b = [0u8; PACKET_LEN];
        m.seal(&pkt(), &mut b).expect("seal");
        assert_eq!(h.open(&b), Ok(pkt()));
        h.seal(&pkt(), &mut b).expect("seal");
        assert_eq!(m.open(&b), Ok(pkt()));
    }

    #[test]
    fn mac_matches_an_independent_hmac_sha256() {
        // RFC 4231 test case 2 checks the primitive; here: our tag is the left 16 bytes of a
        // fresh HMAC over the body with the same key.
        let b = sealed();
        let body = HEADER_LEN + PAYLOAD_LEN;
        let mut m = HmacSha256::new_from_slice(&[1u8; KEY_LEN]).expect("any length");
        m.update(&b[..body]);
        let full = m.finalize().into_bytes();
        assert_eq!(&b[body..], &full[..MAC_LEN]);
    }

    #[test]
    fn hmac_sha256_matches_rfc4231_case_2() {
        let mut m = HmacSha256::new_from_slice(b"Jefe").expect("any length");
        m.update(b"what do ya want for nothing?");
        let hex: String = m
            .finalize()
            .into_bytes()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(
            hex,
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn wrong_key_wrong_session_and_tampering_are_rejected() {
        let b = sealed();
        let other_key = TilCodec::new(Role::Home, 77, &key(2)).expect("key");
        assert_eq!(other_key.open(&b).map_err(|e| e.field), Err("mac"));
        let other_session = TilCodec::new(Role::Home, 78, &key(1)).expect("key");
        assert_eq!(
            other_session.open(&b).map_err(|e| e.problem),
            Err(Problem::WrongSession)
        );
        for byte in [5, 16, 30, HEADER_LEN + 20, PACKET_LEN - 1] {
            let mut t = b.clone();
            t[byte] ^= 0x01;
            assert_eq!(err(&t), ("mac", None, Problem::BadMac), "byte {byte}");
        }
    }

    #[test]
    fn every_single_bit_flip_is_caught() {
        let good = sealed();
        let (_, h) = pair();
        for byte in 0..PACKET_LEN {
            for bit in 0..8 {
                let mut b = good.clone();
                b[byte] ^= 1 << bit;
                assert!(
                    h.open(&b).is_err(),
                    "flip of byte {byte} bit {bit} accepted"
                );
            }
        }
    }

    #[test]
    fn reflected_own_packets_are_rejected() {
        let (m, _) = pair();
        assert_eq!(m.open(&sealed()).map_err(|e| e.field), Err("role"));
    }

    #[test]
    fn framing_errors_are_named() {
        let b = sealed();
        assert!(matches!(
            err(&b[..10]),
            ("datagram", None, Problem::Short { .. })
        ));
        assert!(matches!(
            err(&b[..PACKET_LEN - 1]),
            ("datagram", None, Problem::WrongLength { .. })
        ));
        let mut t = b.clone();
        t[1] = b'X';
        assert_eq!(err(&t).0, "magic");
        let mut t = b.clone();
        t[4] = 0;
        assert_eq!(
            err(&t),
            ("version", None, Problem::UnsupportedVersion { got: 0 })
        );
        let mut t = b.clone();
        t[6] = 1;
        reseal(&mut t);
        assert_eq!(err(&t).0, "payload_len");
    }

    #[test]
    fn authenticated_but_invalid_payloads_are_named() {
        let p = HEADER_LEN;
        let mut t = sealed();
        t[p] = 7;
        reseal(&mut t);
        assert_eq!(err(&t).0, "n_dof");
        let mut t = sealed();
        t[p + 1] = 0x10;
        reseal(&mut t);
        assert_eq!(err(&t), ("flags", None, Problem::NonZero));
        let mut t = sealed();
        t[p + 3] = 1;
        reseal(&mut t);
        assert_eq!(err(&t), ("reserved", None, Problem::NonZero));
        for (field, off) in [
            ("q_rad", p + 8),
            ("dq_rad_s", p + 8 + 8 * MAX_DOF),
            ("tau_nm", p + 8 + 16 * MAX_DOF),
        ] {
            for i in 0..MAX_DOF {
                let mut t = sealed();
                t[off + 8 * i..off + 8 * i + 8].copy_from_slice(&f64::NAN.to_le_bytes());
                reseal(&mut t);
                assert_eq!(err(&t), (field, Some(i as u16), Problem::NotFinite));
            }
        }
        let mut t = sealed();
        t[p + 8 + 8 * 4..p + 8 + 8 * 5].copy_from_slice(&2.0f64.to_le_bytes());
        reseal(&mut t);
        assert_eq!(err(&t), ("q_rad", Some(4), Problem::NonZero));
    }

    #[test]
    fn seal_refuses_invalid_content() {
        let (m, _) = pair();
        let mut b = [0u8; PACKET_LEN];
        let mut p = pkt();
        p.dq_rad_s[0] = f64::INFINITY;
        assert_eq!(
            m.seal(&p, &mut b),
            Err(WireError::at("dq_rad_s", 0, Problem::NotFinite))
        );
        let mut p = pkt();
        p.n_dof = 0;
        assert_eq!(m.seal(&p, &mut b).map_err(|e| e.field), Err("n_dof"));
    }

    #[test]
    fn session_keys_parse_from_hex_and_never_print() {
        let k = SessionKey::from_hex(&"ab".repeat(32)).expect("64 hex digits");
        assert_eq!(k, SessionKey::from_bytes([0xab; 32]));
        assert_eq!(format!("{k:?}"), "SessionKey(<redacted>)");
        assert!(SessionKey::from_hex("abc").is_err());
        assert!(SessionKey::from_hex(&"zz".repeat(32)).is_err());
        // 64 bytes, but a multi-byte character straddles a digit pair; and a sign is no digit.
        assert!(SessionKey::from_hex(&format!("a{}a", "é".repeat(31))).is_err());
        assert!(SessionKey::from_hex(&"+f".repeat(32)).is_err());
    }
}
