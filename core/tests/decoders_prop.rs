//! Property tests for every wire and file decoder of lar-core (issue 12, item 9): the agent link
//! telemetry frame, the TIL datagram (and its session key), the robot-bridge datagrams, the ATI
//! RDT request and record, and the session CSV.
//!
//! For each decoder: (a) arbitrary (and adversarially mutated) input never panics, and every
//! refusal is a clean `Err` naming one of the decoder's documented fields; (b) encode → decode of
//! arbitrary valid values is exact (bit for bit on every float, `-0.0` included). Where a decoder
//! accepts mutated input, re-encoding what it decoded must reproduce the input bytes (one
//! datagram, one meaning).
//!
//! Every property runs [`CASES`] cases. Float conventions: the f64 paths copy bits, so NaN
//! payloads survive an f64 telemetry frame bit for bit; the f32 telemetry path converts with
//! `as f32` / `f64::from`, which Rust does not promise to keep NaN payloads through, so there a
//! NaN is only required to come back as a NaN, and every other value comes back as
//! `f64::from(v as f32)` exactly (values beyond the f32 range become ±∞, as IEEE rounding says).

use hmac::{Hmac, Mac};
use lar_core::cases::channels::csv_header;
use lar_core::cases::identify::parse_session_csv;
use lar_core::protocol::bridge::{
    self, BridgeCommand, BridgeMessage, BridgeState, COMMAND_LEN, CommandMode, MAX_JOINTS,
    STATE_LEN, state_flags,
};
use lar_core::protocol::link::{
    FRAME_CRC_LEN, FRAME_HEADER_LEN, MAX_CHANNELS, MAX_LAYOUT_BYTES, MAX_SAMPLES, SampleType,
    TelemetryFrame,
};
use lar_core::protocol::rdt::{self, RECORD_LEN, REQUEST_LEN, RdtCommand, RdtRecord, RdtRequest};
use lar_core::protocol::til::{
    self, KEY_LEN, MAX_DOF, PACKET_LEN, Role, SessionKey, TilCodec, TilPacket,
};
use lar_core::protocol::{Problem, WireError};
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::sample::select;
use sha2::Sha256;

/// Cases per property.
const CASES: u32 = 10_000;

// ---------------------------------------------------------------------------------------------
// Shared strategies and checks
// ---------------------------------------------------------------------------------------------

const FINITE_EDGES: [f64; 11] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    f64::MIN_POSITIVE,
    -f64::MIN_POSITIVE,
    5e-324,
    -5e-324,
    f64::MAX,
    f64::MIN,
    f64::EPSILON,
];

const NON_FINITE: [f64; 6] = [
    f64::NAN,
    -f64::NAN,
    f64::from_bits(0x7ff0_0000_0000_0001), // signalling NaN
    f64::from_bits(0xfff8_dead_beef_0001), // negative quiet NaN with a payload
    f64::INFINITY,
    f64::NEG_INFINITY,
];

/// A finite f64 from a selector and 64 random bits: 4/7 arbitrary bit patterns (every exponent;
/// non-finite ones folded back into range), 2/7 everyday values in ±1000, 1/7 edge cases (±0,
/// subnormals, ±MAX). A plain map of two integers: samples are cheap to draw (the generator
/// runs unoptimised), which keeps 10 000 cases of a 100-sample frame fast.
fn finite_from(k: u8, b: u64) -> f64 {
    match k % 7 {
        0..4 => {
            let v = f64::from_bits(b);
            if v.is_finite() {
                v
            } else {
                f64::from_bits(b & !(1 << 62))
            }
        }
        4 | 5 => (b >> 11) as f64 / (1u64 << 53) as f64 * 2e3 - 1e3,
        _ => FINITE_EDGES[(b % FINITE_EDGES.len() as u64) as usize],
    }
}

/// Finite f64 with every exponent, everyday values and the edge cases ([`finite_from`]).
fn finite_f64() -> impl Strategy<Value = f64> + Clone {
    any::<(u8, u64)>().prop_map(|(k, b)| finite_from(k, b))
}

/// Any f64 bit pattern: 3/5 [`finite_from`], 1/5 arbitrary bits, 1/5 NaNs (quiet, signalling,
/// negative, with payloads) and ±∞.
fn any_f64() -> impl Strategy<Value = f64> + Clone {
    any::<(u8, u64)>().prop_map(|(k, b)| match k % 5 {
        0..3 => finite_from(k / 5, b),
        3 => f64::from_bits(b),
        _ => NON_FINITE[(b % NON_FINITE.len() as u64) as usize],
    })
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Overwrite `buf[off..off + 8]` with `v`, little-endian.
fn put_f64_le(buf: &mut [u8], off: usize, v: f64) {
    buf[off..off + 8].copy_from_slice(&v.to_le_bytes());
}

/// One edit of an encoded datagram: set a byte, or overwrite an 8-byte float slot.
#[derive(Debug, Clone)]
enum Edit {
    Byte(usize, u8),
    Slot(usize, f64),
}

/// Edits aimed at a datagram whose header is `header` bytes long and whose float slots start at
/// `slots_at` (`n_slots` of them): header and payload-header bytes are hit often.
fn edits(header: usize, slots_at: usize, n_slots: usize) -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        2 => (0..header, any::<u8>()).prop_map(|(i, b)| Edit::Byte(i, b)),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Byte(i, b)),
        2 => (0..n_slots, any_f64()).prop_map(move |(s, v)| Edit::Slot(slots_at + 8 * s, v)),
    ];
    vec(edit, 0..4)
}

fn apply(buf: &mut [u8], edits: &[Edit]) {
    let len = buf.len();
    for e in edits {
        match *e {
            Edit::Byte(i, b) => buf[i % len] = b,
            Edit::Slot(off, v) => {
                if off + 8 <= len {
                    put_f64_le(buf, off, v);
                }
            }
        }
    }
}

/// Truncate (`Some(n)`: keep `n % (len + 1)` bytes) and/or append bytes.
fn reframe(mut buf: Vec<u8>, keep: Option<usize>, extra: &[u8]) -> Vec<u8> {
    if let Some(n) = keep {
        buf.truncate(n % (buf.len() + 1));
    }
    buf.extend_from_slice(extra);
    buf
}

/// Rewrite a trailing little-endian CRC-32 over every preceding byte.
fn fix_crc(buf: &mut [u8]) {
    if buf.len() >= 4 {
        let body = buf.len() - 4;
        let crc = crc32fast::hash(&buf[..body]);
        buf[body..].copy_from_slice(&crc.to_le_bytes());
    }
}

fn check_named(e: &WireError, fields: &[&str]) -> Result<(), TestCaseError> {
    prop_assert!(
        fields.contains(&e.field),
        "refusal names an undocumented field: {e:?}"
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Agent link telemetry frames (protocol::link)
// ---------------------------------------------------------------------------------------------

const LINK_FIELDS: &[&str] = &[
    "frame",
    "magic",
    "version",
    "sample_type",
    "n_channels",
    "session_id",
    "n_samples",
    "layout_len",
    "reserved",
    "sample_rate_hz",
    "crc32",
    "channel_layout",
];

const LINK_ENCODE_FIELDS: &[&str] = &[
    "n_channels",
    "columns",
    "n_samples",
    "session_id",
    "sample_rate_hz",
    "channel_layout",
    "layout_len",
];

/// Channel names: any non-empty text without a newline (multi-byte characters included).
fn channel_name() -> impl Strategy<Value = String> {
    "[^\n]{1,8}"
}

fn sample_rate() -> impl Strategy<Value = f64> {
    prop_oneof![
        select(vec![1000.0, 500.0, 100.0]),
        finite_f64().prop_map(|v| if v == 0.0 { 1000.0 } else { v.abs() }),
    ]
}

/// A valid frame of `sample_type` whose samples come from `values`.
fn valid_frame(
    sample_type: SampleType,
    values: impl Strategy<Value = f64> + Clone,
) -> impl Strategy<Value = TelemetryFrame> {
    (1usize..=6, 1usize..=24).prop_flat_map(move |(nc, ns)| {
        (
            0..=i64::MAX,
            any::<u64>(),
            any::<u64>(),
            sample_rate(),
            vec(channel_name(), nc),
            vec(vec(values.clone(), ns), nc),
        )
            .prop_map(
                move |(session_id, seq, first_sample, sample_rate_hz, channels, columns)| {
                    TelemetryFrame {
                        session_id,
                        seq,
                        first_sample,
                        sample_rate_hz,
                        sample_type,
                        channels,
                        columns,
                    }
                },
            )
    })
}

fn sample_type() -> impl Strategy<Value = SampleType> {
    select(vec![SampleType::F32, SampleType::F64])
}

/// Frames that may break any shape rule: empty or newline names, ragged or empty columns,
/// negative session ids, zero / negative / non-finite rates.
fn any_frame() -> impl Strategy<Value = TelemetryFrame> {
    (
        prop_oneof![4 => 0..=i64::MAX, 1 => any::<i64>()],
        any::<u64>(),
        any::<u64>(),
        prop_oneof![3 => sample_rate(), 1 => any_f64()],
        sample_type(),
        vec(prop_oneof![4 => channel_name(), 1 => "[a\n]{0,3}"], 0..5),
        vec(vec(any_f64(), 0..6), 0..5),
    )
        .prop_map(
            |(session_id, seq, first_sample, sample_rate_hz, sample_type, channels, columns)| {
                TelemetryFrame {
                    session_id,
                    seq,
                    first_sample,
                    sample_rate_hz,
                    sample_type,
                    channels,
                    columns,
                }
            },
        )
}

/// Every field but the samples is equal; the samples are equal bit for bit.
fn frame_bits_eq(a: &TelemetryFrame, b: &TelemetryFrame) -> bool {
    a.session_id == b.session_id
        && a.seq == b.seq
        && a.first_sample == b.first_sample
        && a.sample_rate_hz.to_bits() == b.sample_rate_hz.to_bits()
        && a.sample_type == b.sample_type
        && a.channels == b.channels
        && a.columns.len() == b.columns.len()
        && a.columns
            .iter()
            .zip(&b.columns)
            .all(|(x, y)| same_bits(x, y))
}

/// What an f32 frame carries for `v`: `f64::from(v as f32)`, NaN for NaN (payload unspecified).
fn f32_equivalent(sent: f64, got: f64) -> bool {
    if sent.is_nan() {
        got.is_nan()
    } else {
        got.to_bits() == f64::from(sent as f32).to_bits()
    }
}

/// Decode `bytes`; a refusal must name a documented field, and an accepted frame must re-encode
/// to the same bytes (f32 NaN samples excepted: only their NaN-ness is promised).
fn check_link_decode(bytes: &[u8]) -> Result<(), TestCaseError> {
    match TelemetryFrame::decode(bytes) {
        Err(e) => check_named(&e, LINK_FIELDS)?,
        Ok(f) => {
            let again = f.encode().expect("a decoded frame re-encodes");
            let has_nan = f.columns.iter().flatten().any(|v| v.is_nan());
            if f.sample_type == SampleType::F64 || !has_nan {
                prop_assert_eq!(&again[..], bytes);
            } else {
                prop_assert_eq!(again.len(), bytes.len());
                let back = TelemetryFrame::decode(&again).expect("re-encoded frame decodes");
                prop_assert!(
                    back.columns
                        .iter()
                        .flatten()
                        .zip(f.columns.iter().flatten())
                        .all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
                );
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// Arbitrary bytes (random, or behind a valid magic/version prefix) never make
    /// `TelemetryFrame::decode` panic; it refuses them naming a documented field.
    #[test]
    fn link_decode_arbitrary_bytes(
        prefix in select(vec![&b""[..], &b"TDTF"[..], &b"TDTF\x01\x01"[..], &b"TDTF\x01\x02"[..]]),
        tail in vec(any::<u8>(), 0..160),
    ) {
        let mut bytes = prefix.to_vec();
        bytes.extend_from_slice(&tail);
        check_link_decode(&bytes)?;
    }

    /// A valid frame with random byte/sample edits, truncation or padding, with or without a
    /// re-computed CRC (so that every check after the CRC is reached), never panics; refusals
    /// name a documented field; accepted frames re-encode to the same bytes.
    #[test]
    fn link_decode_mutated_frames(
        frame in sample_type().prop_flat_map(|st| valid_frame(st, any_f64())),
        edits in edits(FRAME_HEADER_LEN + 8, FRAME_HEADER_LEN, 16),
        keep in prop::option::weighted(0.15, any::<usize>()),
        extra in vec(any::<u8>(), 0..3),
        recrc in any::<bool>(),
    ) {
        let mut bytes = frame.encode().expect("valid frame encodes");
        apply(&mut bytes, &edits);
        let mut bytes = reframe(bytes, keep, &extra);
        if recrc {
            fix_crc(&mut bytes);
        }
        check_link_decode(&bytes)?;
    }

    /// f64 frames of arbitrary valid shape and content (NaN payloads, ±∞, subnormals, -0.0)
    /// round-trip exactly: every sample bit for bit.
    #[test]
    fn link_f64_frames_round_trip_bit_exactly(frame in valid_frame(SampleType::F64, any_f64())) {
        let bytes = frame.encode().expect("valid frame encodes");
        let nc = frame.channels.len();
        let layout = frame.channels.iter().map(String::len).sum::<usize>() + nc - 1;
        prop_assert_eq!(
            bytes.len(),
            FRAME_HEADER_LEN + layout + nc * frame.n_samples() * 8 + FRAME_CRC_LEN
        );
        let back = TelemetryFrame::decode(&bytes).expect("encoded frame decodes");
        prop_assert!(frame_bits_eq(&frame, &back), "{:?} != {:?}", frame, back);
    }

    /// f32 frames of values exactly representable as f32 (any f32 bit pattern widened to f64)
    /// round-trip bit for bit, except that a NaN is only promised to come back as a NaN.
    #[test]
    fn link_f32_frames_of_f32_values_round_trip(
        frame in valid_frame(
            SampleType::F32,
            any::<u32>().prop_map(|b| f64::from(f32::from_bits(b))),
        ),
    ) {
        let back = TelemetryFrame::decode(&frame.encode().expect("valid frame encodes"))
            .expect("encoded frame decodes");
        let mut expected = frame.clone();
        let mut got = back.clone();
        for (e, g) in expected.columns.iter_mut().flatten().zip(got.columns.iter_mut().flatten()) {
            prop_assert!(e.is_nan() == g.is_nan(), "{} came back as {}", e, g);
            if e.is_nan() {
                *e = 0.0;
                *g = 0.0;
            }
        }
        prop_assert!(frame_bits_eq(&expected, &got), "{:?} != {:?}", frame, back);
    }

    /// f32 frames of arbitrary f64 values come back as the f32 rounding of each value,
    /// `f64::from(v as f32)` exactly (overflow to ±∞ included); NaN comes back as a NaN.
    #[test]
    fn link_f32_frames_round_to_f32(frame in valid_frame(SampleType::F32, any_f64())) {
        let back = TelemetryFrame::decode(&frame.encode().expect("valid frame encodes"))
            .expect("encoded frame decodes");
        prop_assert_eq!(&back.channels, &frame.channels);
        prop_assert_eq!(
            (back.session_id, back.seq, back.first_sample, back.sample_rate_hz.to_bits()),
            (frame.session_id, frame.seq, frame.first_sample, frame.sample_rate_hz.to_bits())
        );
        for (s, g) in frame.columns.iter().flatten().zip(back.columns.iter().flatten()) {
            prop_assert!(f32_equivalent(*s, *g), "{} came back as {}", s, g);
        }
    }

    /// `encode` of an arbitrary (possibly ill-shaped) frame either refuses it naming a field
    /// of the shape rules, or produces bytes that decode back to it (modulo f32 rounding).
    #[test]
    fn link_encode_refuses_or_round_trips(frame in any_frame()) {
        match frame.encode() {
            Err(e) => check_named(&e, LINK_ENCODE_FIELDS)?,
            Ok(bytes) => {
                let back = TelemetryFrame::decode(&bytes).expect("encoded frame decodes");
                match frame.sample_type {
                    SampleType::F64 => prop_assert!(frame_bits_eq(&frame, &back)),
                    SampleType::F32 => {
                        prop_assert_eq!(&back.channels, &frame.channels);
                        for (s, g) in frame.columns.iter().flatten().zip(back.columns.iter().flatten()) {
                            prop_assert!(f32_equivalent(*s, *g));
                        }
                    }
                }
            }
        }
    }
}

/// The size limits are inclusive: the largest frame (64 channels, 10 000 samples, a 4096-byte
/// layout) round-trips; one more channel, sample or layout byte is refused by name.
#[test]
fn link_frame_limits_are_inclusive() {
    let name_len = (MAX_LAYOUT_BYTES - (MAX_CHANNELS - 1)) / MAX_CHANNELS;
    let mut channels: Vec<String> = (0..MAX_CHANNELS)
        .map(|c| format!("{c:0>name_len$}"))
        .collect();
    let used = channels.iter().map(String::len).sum::<usize>() + MAX_CHANNELS - 1;
    channels[0].push_str(&"z".repeat(MAX_LAYOUT_BYTES - used));
    let big = TelemetryFrame {
        session_id: i64::MAX,
        seq: u64::MAX,
        first_sample: u64::MAX,
        sample_rate_hz: f64::MAX,
        sample_type: SampleType::F64,
        channels,
        columns: (0..MAX_CHANNELS)
            .map(|c| (0..MAX_SAMPLES).map(|i| (c * i) as f64 - 0.5).collect())
            .collect(),
    };
    let bytes = big.encode().expect("the largest frame encodes");
    assert_eq!(TelemetryFrame::decode(&bytes).expect("and decodes"), big);

    let mut f = big.clone();
    f.channels[1].push('z');
    assert_eq!(f.encode().map_err(|e| e.field), Err("layout_len"));
    let mut f = big.clone();
    f.channels.push("extra".into());
    f.columns.push(vec![0.0; MAX_SAMPLES]);
    assert_eq!(f.encode().map_err(|e| e.field), Err("n_channels"));
    let mut f = big;
    f.columns.iter_mut().for_each(|c| c.push(0.0));
    assert_eq!(f.encode().map_err(|e| e.field), Err("n_samples"));
}

// ---------------------------------------------------------------------------------------------
// TIL datagrams (protocol::til)
// ---------------------------------------------------------------------------------------------

const TIL_FIELDS: &[&str] = &[
    "datagram",
    "magic",
    "version",
    "session_id",
    "mac",
    "role",
    "payload_len",
    "n_dof",
    "flags",
    "reserved",
    "q_rad",
    "dq_rad_s",
    "tau_nm",
];

const TIL_HEADER_LEN: usize = til::HEADER_LEN;
const TIL_BODY_LEN: usize = til::HEADER_LEN + til::PAYLOAD_LEN;
const TIL_SLOTS_AT: usize = til::HEADER_LEN + 8;

fn role() -> impl Strategy<Value = Role> {
    select(vec![Role::Master, Role::Home])
}

/// `[f64; N]` with `n` used slots from `used` and the rest `0.0` or `-0.0` (both are zero).
fn slots<const N: usize>(
    n: usize,
    used: impl Strategy<Value = f64>,
) -> impl Strategy<Value = [f64; N]> {
    (vec(used, n), vec(select(vec![0.0, -0.0]), N - n)).prop_map(|(u, z)| {
        let mut a = [0.0; N];
        a[..u.len()].copy_from_slice(&u);
        a[u.len()..].copy_from_slice(&z);
        a
    })
}

fn til_packet() -> impl Strategy<Value = TilPacket> {
    (1..=MAX_DOF).prop_flat_map(|n| {
        (
            [any::<u64>(), any::<u64>(), any::<u64>(), any::<u64>()],
            0..=til::flags::ALL,
            slots::<MAX_DOF>(n, finite_f64()),
            slots::<MAX_DOF>(n, finite_f64()),
            slots::<MAX_DOF>(n, finite_f64()),
        )
            .prop_map(
                move |(
                    [sequence, timestamp_ns, echo_timestamp_ns, echo_delay_ns],
                    flags,
                    q_rad,
                    dq_rad_s,
                    tau_nm,
                )| TilPacket {
                    sequence,
                    timestamp_ns,
                    echo_timestamp_ns,
                    echo_delay_ns,
                    n_dof: n as u8,
                    flags,
                    q_rad,
                    dq_rad_s,
                    tau_nm,
                },
            )
    })
}

fn til_packet_bits_eq(a: &TilPacket, b: &TilPacket) -> bool {
    (
        a.sequence,
        a.timestamp_ns,
        a.echo_timestamp_ns,
        a.echo_delay_ns,
        a.n_dof,
        a.flags,
    ) == (
        b.sequence,
        b.timestamp_ns,
        b.echo_timestamp_ns,
        b.echo_delay_ns,
        b.n_dof,
        b.flags,
    ) && same_bits(&a.q_rad, &b.q_rad)
        && same_bits(&a.dq_rad_s, &b.dq_rad_s)
        && same_bits(&a.tau_nm, &b.tau_nm)
}

/// The two ends of one session: (sender with `role`, its peer).
fn til_pair(role: Role, session_id: u64, key: [u8; KEY_LEN]) -> (TilCodec, TilCodec) {
    let key = SessionKey::from_bytes(key);
    (
        TilCodec::new(role, session_id, &key).expect("any 32-byte key"),
        TilCodec::new(role.peer(), session_id, &key).expect("any 32-byte key"),
    )
}

/// HMAC-SHA256/128 over the body, written into the tag (an independent implementation of the
/// sender's authentication, so that authenticated garbage reaches the payload checks).
fn til_remac(buf: &mut [u8], key: &[u8; KEY_LEN]) {
    let mut m = Hmac::<Sha256>::new_from_slice(key).expect("any key length");
    m.update(&buf[..TIL_BODY_LEN]);
    let full = m.finalize().into_bytes();
    buf[TIL_BODY_LEN..].copy_from_slice(&full[..til::MAC_LEN]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// Arbitrary bytes into `TilCodec::open` (random lengths, or a full-length datagram behind a
    /// valid magic/version/session prefix so the MAC check is reached) never panic and are
    /// always refused naming a documented field.
    #[test]
    fn til_open_arbitrary_bytes(
        key in any::<[u8; KEY_LEN]>(),
        session_id in any::<u64>(),
        local in role(),
        shaped in any::<bool>(),
        bytes in vec(any::<u8>(), 0..2 * PACKET_LEN),
    ) {
        let codec = TilCodec::new(local, session_id, &SessionKey::from_bytes(key)).expect("key");
        let mut bytes = bytes;
        if shaped {
            bytes.resize(PACKET_LEN, 0);
            bytes[..4].copy_from_slice(&til::MAGIC);
            bytes[4] = til::VERSION;
            bytes[8..16].copy_from_slice(&session_id.to_le_bytes());
        }
        let e = codec.open(&bytes).expect_err("unauthenticated bytes are refused");
        check_named(&e, TIL_FIELDS)?;
        if shaped {
            prop_assert_eq!(e, WireError::new("mac", Problem::BadMac));
        }
    }

    /// Arbitrary valid packets sealed by either role open exactly (bit for bit) at its peer
    /// under the same key and session; the sender's own codec refuses the reflection (`role`).
    #[test]
    fn til_sealed_packets_open_exactly(
        key in any::<[u8; KEY_LEN]>(),
        session_id in any::<u64>(),
        sender in role(),
        pkt in til_packet(),
    ) {
        let (tx, rx) = til_pair(sender, session_id, key);
        let mut buf = [0u8; PACKET_LEN];
        prop_assert_eq!(tx.seal(&pkt, &mut buf), Ok(PACKET_LEN));
        let back = rx.open(&buf).expect("a sealed packet opens at the peer");
        prop_assert!(til_packet_bits_eq(&pkt, &back), "{:?} != {:?}", pkt, back);
        prop_assert_eq!(tx.open(&buf).map_err(|e| e.field), Err("role"));
    }

    /// Flipping any one bit of a sealed packet makes `open` refuse it: the framing fields by
    /// name (`magic`, `version`, `session_id`), everything else as `mac`.
    #[test]
    fn til_any_single_bit_flip_is_refused(
        key in any::<[u8; KEY_LEN]>(),
        session_id in any::<u64>(),
        sender in role(),
        pkt in til_packet(),
        bit in 0..PACKET_LEN * 8,
    ) {
        let (tx, rx) = til_pair(sender, session_id, key);
        let mut buf = [0u8; PACKET_LEN];
        tx.seal(&pkt, &mut buf).expect("valid packet seals");
        buf[bit / 8] ^= 1 << (bit % 8);
        let e = rx.open(&buf).expect_err("a flipped bit is refused");
        let expected = match bit / 8 {
            0..4 => "magic",
            4 => "version",
            8..16 => "session_id",
            _ => "mac",
        };
        prop_assert_eq!(e.field, expected, "bit {}: {:?}", bit, e);
    }

    /// Authenticated but edited packets (random header/payload bytes and float slots, then a
    /// valid MAC) never panic `open`: refusals name a payload field, and accepted ones re-seal
    /// to the very same bytes.
    #[test]
    fn til_authenticated_edits_are_refused_by_field_or_canonical(
        key in any::<[u8; KEY_LEN]>(),
        session_id in any::<u64>(),
        sender in role(),
        pkt in til_packet(),
        edits in edits(TIL_HEADER_LEN + 8, TIL_SLOTS_AT, 3 * MAX_DOF),
    ) {
        let (tx, rx) = til_pair(sender, session_id, key);
        let mut buf = [0u8; PACKET_LEN];
        tx.seal(&pkt, &mut buf).expect("valid packet seals");
        // Keep the framing (magic, version, session id) so the payload is what is tested.
        let edits: Vec<Edit> = edits
            .into_iter()
            .filter(|e| match *e {
                Edit::Byte(i, _) => !matches!(i % TIL_BODY_LEN, 0..5 | 8..16),
                Edit::Slot(..) => true,
            })
            .collect();
        apply(&mut buf[..TIL_BODY_LEN], &edits);
        til_remac(&mut buf, &key);
        match rx.open(&buf) {
            Err(e) => {
                check_named(&e, &TIL_FIELDS[5..])?;
            }
            Ok(p) => {
                let mut again = [0u8; PACKET_LEN];
                tx.seal(&p, &mut again).expect("an opened packet re-seals");
                prop_assert_eq!(&again[..], &buf[..]);
            }
        }
    }

    /// `SessionKey::from_hex` of arbitrary text (64-byte strings with multi-byte characters,
    /// signs, whitespace) never panics; it accepts exactly 64 hex digits (surrounding whitespace
    /// trimmed) and refuses everything else naming `session_key`.
    #[test]
    fn til_session_key_hex_never_panics(
        text in prop_oneof![
            "\\PC{0,70}",
            "[0-9a-fA-F+\\-é ]{60,66}",
            "[0-9a-f]{0,63}[é+\\-][0-9a-f]{0,63}",
        ],
    ) {
        match SessionKey::from_hex(&text) {
            Ok(_) => {
                let t = text.trim();
                prop_assert!(t.len() == 64 && t.bytes().all(|b| b.is_ascii_hexdigit()), "{:?}", text);
            }
            Err(e) => prop_assert_eq!(e.field(), Some("session_key")),
        }
    }

    /// Any 32-byte key written as hex (lower or upper case, padded with whitespace) parses back
    /// to the same key.
    #[test]
    fn til_session_key_hex_round_trips(
        key in any::<[u8; KEY_LEN]>(),
        upper in any::<bool>(),
        pad in select(vec!["", " ", "\n", " \t"]),
    ) {
        let hex: String = key
            .iter()
            .map(|b| if upper { format!("{b:02X}") } else { format!("{b:02x}") })
            .collect();
        let parsed = SessionKey::from_hex(&format!("{pad}{hex}{pad}")).expect("64 hex digits");
        prop_assert_eq!(parsed, SessionKey::from_bytes(key));
    }
}

// ---------------------------------------------------------------------------------------------
// Robot bridge (protocol::bridge)
// ---------------------------------------------------------------------------------------------

const BRIDGE_FIELDS: &[&str] = &[
    "datagram",
    "magic",
    "version",
    "kind",
    "payload_len",
    "crc32",
    "n_joints",
    "reserved",
    "flags",
    "mode",
    "q_rad",
    "dq_rad_s",
    "tau_nm",
    "wrench",
];

const BRIDGE_ENCODE_FIELDS: &[&str] =
    &["n_joints", "flags", "q_rad", "dq_rad_s", "tau_nm", "wrench"];

fn bridge_state() -> impl Strategy<Value = BridgeState> {
    (1..=MAX_JOINTS).prop_flat_map(|n| {
        (
            any::<u64>(),
            any::<u64>(),
            0..=state_flags::ALL,
            slots::<MAX_JOINTS>(n, finite_f64()),
            slots::<MAX_JOINTS>(n, finite_f64()),
            slots::<MAX_JOINTS>(n, finite_f64()),
            slots::<6>(6, finite_f64()),
        )
            .prop_map(
                move |(sequence, timestamp_ns, flags, q_rad, dq_rad_s, tau_nm, wrench)| {
                    BridgeState {
                        sequence,
                        timestamp_ns,
                        n_joints: n as u8,
                        flags,
                        q_rad,
                        dq_rad_s,
                        tau_nm,
                        wrench,
                    }
                },
            )
    })
}

fn bridge_command() -> impl Strategy<Value = BridgeCommand> {
    (
        1..=MAX_JOINTS,
        select(vec![CommandMode::Torque, CommandMode::SafeState]),
    )
        .prop_flat_map(|(n, mode)| {
            let used = if mode == CommandMode::Torque { n } else { 0 };
            (
                any::<u64>(),
                any::<u64>(),
                slots::<MAX_JOINTS>(used, finite_f64()),
            )
                .prop_map(move |(sequence, timestamp_ns, tau_nm)| BridgeCommand {
                    sequence,
                    timestamp_ns,
                    n_joints: n as u8,
                    mode,
                    tau_nm,
                })
        })
}

fn bridge_message() -> impl Strategy<Value = BridgeMessage> {
    prop_oneof![
        bridge_state().prop_map(BridgeMessage::State),
        bridge_command().prop_map(BridgeMessage::Command),
    ]
}

fn bridge_encode(m: &BridgeMessage) -> Result<Vec<u8>, WireError> {
    let mut buf = vec![0u8; bridge::MAX_DATAGRAM_LEN];
    let n = match m {
        BridgeMessage::State(s) => s.encode(&mut buf)?,
        BridgeMessage::Command(c) => c.encode(&mut buf)?,
    };
    buf.truncate(n);
    Ok(buf)
}

fn bridge_bits_eq(a: &BridgeMessage, b: &BridgeMessage) -> bool {
    match (a, b) {
        (BridgeMessage::State(a), BridgeMessage::State(b)) => {
            (a.sequence, a.timestamp_ns, a.n_joints, a.flags)
                == (b.sequence, b.timestamp_ns, b.n_joints, b.flags)
                && same_bits(&a.q_rad, &b.q_rad)
                && same_bits(&a.dq_rad_s, &b.dq_rad_s)
                && same_bits(&a.tau_nm, &b.tau_nm)
                && same_bits(&a.wrench, &b.wrench)
        }
        (BridgeMessage::Command(a), BridgeMessage::Command(b)) => {
            (a.sequence, a.timestamp_ns, a.n_joints, a.mode)
                == (b.sequence, b.timestamp_ns, b.n_joints, b.mode)
                && same_bits(&a.tau_nm, &b.tau_nm)
        }
        _ => false,
    }
}

/// Decode; a refusal must name a documented field, an acceptance must re-encode to `bytes`.
fn check_bridge_decode(bytes: &[u8]) -> Result<(), TestCaseError> {
    match bridge::decode(bytes) {
        Err(e) => check_named(&e, BRIDGE_FIELDS)?,
        Ok(m) => {
            let again = bridge_encode(&m).expect("a decoded datagram re-encodes");
            prop_assert_eq!(&again[..], bytes);
        }
    }
    Ok(())
}

/// Arbitrary state/command values, valid or not (NaN, ±∞, non-zero unused slots, bad counts or
/// flags), for the encoder.
fn any_bridge_message() -> impl Strategy<Value = BridgeMessage> {
    let arr7 = || {
        [
            any_f64(),
            any_f64(),
            any_f64(),
            any_f64(),
            any_f64(),
            any_f64(),
            any_f64(),
        ]
    };
    let small = || prop_oneof![3 => 0..=MAX_JOINTS as u8 + 1, 1 => any::<u8>()];
    prop_oneof![
        (
            any::<u64>(),
            any::<u64>(),
            small(),
            small(),
            arr7(),
            arr7(),
            arr7(),
            [
                any_f64(),
                any_f64(),
                any_f64(),
                any_f64(),
                any_f64(),
                any_f64()
            ]
        )
            .prop_map(
                |(sequence, timestamp_ns, n_joints, flags, q_rad, dq_rad_s, tau_nm, wrench)| {
                    BridgeMessage::State(BridgeState {
                        sequence,
                        timestamp_ns,
                        n_joints,
                        flags,
                        q_rad,
                        dq_rad_s,
                        tau_nm,
                        wrench,
                    })
                }
            ),
        (
            any::<u64>(),
            any::<u64>(),
            small(),
            select(vec![CommandMode::Torque, CommandMode::SafeState]),
            arr7()
        )
            .prop_map(|(sequence, timestamp_ns, n_joints, mode, tau_nm)| {
                BridgeMessage::Command(BridgeCommand {
                    sequence,
                    timestamp_ns,
                    n_joints,
                    mode,
                    tau_nm,
                })
            }),
        // Mostly-valid values with a single slot overwritten, so each rule is hit alone.
        (bridge_message(), 0..3 * MAX_JOINTS + 6, any_f64()).prop_map(|(mut m, slot, v)| {
            match &mut m {
                BridgeMessage::State(s) => match slot / MAX_JOINTS {
                    0 => s.q_rad[slot % MAX_JOINTS] = v,
                    1 => s.dq_rad_s[slot % MAX_JOINTS] = v,
                    2 => s.tau_nm[slot % MAX_JOINTS] = v,
                    _ => s.wrench[slot - 3 * MAX_JOINTS] = v,
                },
                BridgeMessage::Command(c) => c.tau_nm[slot % MAX_JOINTS] = v,
            }
            m
        }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// Arbitrary bytes (random, or behind a valid magic/version/kind/payload_len prefix) never
    /// make `bridge::decode` panic; refusals name a documented field.
    #[test]
    fn bridge_decode_arbitrary_bytes(
        prefix in select(vec![
            &b""[..],
            &b"TDMB"[..],
            &b"TDMB\x01\x01\xe0\x00"[..],
            &b"TDMB\x01\x02\x40\x00"[..],
        ]),
        tail in vec(any::<u8>(), 0..STATE_LEN + 8),
        sized in any::<bool>(),
        recrc in any::<bool>(),
    ) {
        let mut bytes = prefix.to_vec();
        bytes.extend_from_slice(&tail);
        if sized && prefix.len() == 8 {
            bytes.resize(if prefix[5] == 1 { STATE_LEN } else { COMMAND_LEN }, 0);
        }
        if recrc {
            fix_crc(&mut bytes);
        }
        check_bridge_decode(&bytes)?;
    }

    /// Valid datagrams with random byte/float-slot edits, truncation or padding, with or without
    /// a re-computed CRC, never panic `decode`; refusals name a documented field; accepted
    /// datagrams re-encode to the same bytes.
    #[test]
    fn bridge_decode_mutated_datagrams(
        msg in bridge_message(),
        edits in edits(bridge::HEADER_LEN + 8, bridge::HEADER_LEN + 8, 3 * MAX_JOINTS + 6),
        keep in prop::option::weighted(0.15, any::<usize>()),
        extra in vec(any::<u8>(), 0..3),
        recrc in any::<bool>(),
    ) {
        let mut bytes = bridge_encode(&msg).expect("valid message encodes");
        apply(&mut bytes, &edits);
        let mut bytes = reframe(bytes, keep, &extra);
        if recrc {
            fix_crc(&mut bytes);
        }
        check_bridge_decode(&bytes)?;
    }

    /// Arbitrary valid states and commands (both modes, every joint count, -0.0 in unused slots)
    /// round-trip bit for bit.
    #[test]
    fn bridge_valid_messages_round_trip_bit_exactly(msg in bridge_message()) {
        let bytes = bridge_encode(&msg).expect("valid message encodes");
        let expected_len = match msg {
            BridgeMessage::State(_) => STATE_LEN,
            BridgeMessage::Command(_) => COMMAND_LEN,
        };
        prop_assert_eq!(bytes.len(), expected_len);
        let back = bridge::decode(&bytes).expect("encoded message decodes");
        prop_assert!(bridge_bits_eq(&msg, &back), "{:?} != {:?}", msg, back);
    }

    /// The encoders refuse exactly what the decoder would reject: arbitrary (often invalid)
    /// values are either refused naming a field or decode back bit for bit.
    #[test]
    fn bridge_encode_refuses_or_round_trips(msg in any_bridge_message()) {
        match bridge_encode(&msg) {
            Err(e) => check_named(&e, BRIDGE_ENCODE_FIELDS)?,
            Ok(bytes) => {
                let back = bridge::decode(&bytes).expect("encoded message decodes");
                prop_assert!(bridge_bits_eq(&msg, &back), "{:?} != {:?}", msg, back);
            }
        }
    }

    /// Flipping any one bit of a valid datagram makes `decode` refuse it (CRC-32 catches every
    /// single-bit error the framing checks do not).
    #[test]
    fn bridge_any_single_bit_flip_is_refused(msg in bridge_message(), bit in any::<usize>()) {
        let mut bytes = bridge_encode(&msg).expect("valid message encodes");
        let bit = bit % (bytes.len() * 8);
        bytes[bit / 8] ^= 1 << (bit % 8);
        let e = bridge::decode(&bytes).expect_err("a flipped bit is refused");
        check_named(&e, &["magic", "version", "kind", "payload_len", "crc32"])?;
    }
}

// ---------------------------------------------------------------------------------------------
// ATI Net F/T RDT (protocol::rdt)
// ---------------------------------------------------------------------------------------------

const RDT_COMMANDS: [RdtCommand; 6] = [
    RdtCommand::StopStreaming,
    RdtCommand::StartRealtime,
    RdtCommand::StartBuffered,
    RdtCommand::StartMultiUnit,
    RdtCommand::ResetThresholdLatch,
    RdtCommand::SetSoftwareBias,
];

fn rdt_record() -> impl Strategy<Value = RdtRecord> {
    (any::<u32>(), any::<u32>(), any::<u32>(), any::<[i32; 6]>()).prop_map(
        |(rdt_sequence, ft_sequence, status, counts)| RdtRecord {
            rdt_sequence,
            ft_sequence,
            status,
            counts,
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// Arbitrary bytes (random, or an 8-byte request with the 0x1234 header and a random command
    /// code) never make `RdtRequest::decode` panic; refusals name `request`, `header` or
    /// `command`; accepted requests re-encode to the same bytes.
    #[test]
    fn rdt_request_decode_arbitrary_bytes(
        bytes in prop_oneof![
            vec(any::<u8>(), 0..16),
            (prop_oneof![any::<u16>(), select(vec![0u16, 2, 3, 4, 0x41, 0x42])], any::<u32>())
                .prop_map(|(c, n)| {
                    let mut b = vec![0x12, 0x34];
                    b.extend_from_slice(&c.to_be_bytes());
                    b.extend_from_slice(&n.to_be_bytes());
                    b
                }),
        ],
    ) {
        match RdtRequest::decode(&bytes) {
            Err(e) => check_named(&e, &["request", "header", "command"])?,
            Ok(r) => prop_assert_eq!(&r.encode()[..], &bytes[..]),
        }
    }

    /// Every command with any sample count round-trips exactly, big-endian as in the manual.
    #[test]
    fn rdt_request_round_trips(command in select(RDT_COMMANDS.to_vec()), sample_count in any::<u32>()) {
        let r = RdtRequest { command, sample_count };
        let b = r.encode();
        prop_assert_eq!(b.len(), REQUEST_LEN);
        prop_assert_eq!(&b[..4], &[0x12, 0x34, 0, command as u8][..]);
        prop_assert_eq!(RdtRequest::decode(&b), Ok(r));
    }

    /// Arbitrary bytes never make `RdtRecord::decode` panic: every 36-byte input is a record
    /// (it has no invalid values) that re-encodes to the same bytes; any other length is
    /// refused naming `record`.
    #[test]
    fn rdt_record_decode_arbitrary_bytes(
        bytes in prop_oneof![vec(any::<u8>(), 0..80), vec(any::<u8>(), RECORD_LEN)],
    ) {
        match RdtRecord::decode(&bytes) {
            Err(e) => {
                prop_assert_ne!(bytes.len(), RECORD_LEN);
                prop_assert_eq!(e.field, "record");
            }
            Ok(r) => prop_assert_eq!(&r.encode()[..], &bytes[..]),
        }
    }

    /// Arbitrary records round-trip exactly.
    #[test]
    fn rdt_record_round_trips(r in rdt_record()) {
        prop_assert_eq!(RdtRecord::decode(&r.encode()), Ok(r));
    }

    /// `rdt::records` of arbitrary bytes never panics; it accepts exactly the non-empty
    /// multiples of 36 bytes, yielding every record in order, and otherwise names `datagram`.
    #[test]
    fn rdt_buffered_datagrams_split_exactly(
        recs in vec(rdt_record(), 0..5),
        extra in vec(any::<u8>(), 0..40),
    ) {
        let mut bytes: Vec<u8> = recs.iter().flat_map(|r| r.encode()).collect();
        bytes.extend_from_slice(&extra);
        match rdt::records(&bytes) {
            Ok(it) => {
                let got: Vec<RdtRecord> = it.collect();
                prop_assert!(!bytes.is_empty() && bytes.len().is_multiple_of(RECORD_LEN));
                prop_assert_eq!(got.len(), bytes.len() / RECORD_LEN);
                prop_assert_eq!(&got[..recs.len()], &recs[..]);
            }
            Err(e) => {
                prop_assert!(bytes.is_empty() || !bytes.len().is_multiple_of(RECORD_LEN));
                prop_assert_eq!(e.field, "datagram");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Session CSV (cases::identify::parse_session_csv)
// ---------------------------------------------------------------------------------------------

/// A session as the test writes it: `t` and, per axis (`y` or `x, y`), position and force.
#[derive(Debug, Clone)]
struct CsvSession {
    axes: Vec<&'static str>,
    t: Vec<f64>,
    /// Per axis: (position, force).
    data: Vec<(Vec<f64>, Vec<f64>)>,
}

/// Valid sessions: 2..24 rows, uniform `t` (t0 + i·dt, well inside the 1 % tolerance), finite
/// positions and forces of any magnitude (subnormals, ±MAX, -0.0).
fn csv_session() -> impl Strategy<Value = CsvSession> {
    (
        select(vec![vec!["y"], vec!["x", "y"]]),
        2usize..24,
        -1e3f64..1e3,
        // Steps of 0.1 to 50 ms: at least `MIN_SAMPLE_RATE_HZ` (20 Hz).
        prop_oneof![select(vec![1e-3, 1e-4, 0.01]), 1e-4f64..0.05],
    )
        .prop_flat_map(|(axes, n, t0, dt)| {
            let data = vec((vec(finite_f64(), n), vec(finite_f64(), n)), axes.len());
            (
                Just(axes),
                Just((0..n).map(|i| t0 + i as f64 * dt).collect::<Vec<f64>>()),
                data,
            )
        })
        .prop_map(|(axes, t, data)| CsvSession { axes, t, data })
}

/// Write `s` with the project's header (`cases::channels::csv_header`) and `{}` of f64 (the
/// shortest text that parses back to the same value), columns in the order `order` permutes.
fn write_csv(s: &CsvSession, order: &[usize], crlf: bool, pad: &str) -> String {
    let header = csv_header(&s.axes);
    let names: Vec<&str> = header.split(',').collect();
    let mut cols: Vec<&[f64]> = vec![&s.t];
    cols.extend(s.data.iter().map(|(p, _)| p.as_slice()));
    cols.extend(s.data.iter().map(|(_, f)| f.as_slice()));
    let eol = if crlf { "\r\n" } else { "\n" };
    let mut out = String::new();
    let line = |cells: Vec<String>| cells.join(",");
    out.push_str(&line(
        order
            .iter()
            .map(|&c| format!("{pad}{}{pad}", names[c]))
            .collect(),
    ));
    out.push_str(eol);
    for i in 0..s.t.len() {
        out.push_str(&line(
            order
                .iter()
                .map(|&c| format!("{pad}{}{pad}", cols[c][i]))
                .collect(),
        ));
        out.push_str(eol);
    }
    out
}

/// What any accepted session must satisfy, whatever the text was.
fn check_session_invariants(s: &lar_core::cases::identify::Session) -> Result<(), TestCaseError> {
    prop_assert!(
        s.sample_rate_hz.is_finite() && s.sample_rate_hz > 0.0,
        "sample rate {}",
        s.sample_rate_hz
    );
    let n = s.axes[0].position_m.len();
    prop_assert!(n >= 2);
    for a in &s.axes {
        prop_assert_eq!(a.position_m.len(), n);
        prop_assert_eq!(a.force_n.len(), n);
        prop_assert!(a.position_m.iter().chain(&a.force_n).all(|v| v.is_finite()));
    }
    Ok(())
}

fn check_csv_parse(text: &str) -> Result<(), TestCaseError> {
    match parse_session_csv(text) {
        Ok(s) => check_session_invariants(&s)?,
        Err(e) => {
            let field = e.field();
            prop_assert!(
                field.is_some_and(|f| !f.is_empty()),
                "refusal names no field: {:?} ({})",
                field,
                e
            );
        }
    }
    Ok(())
}

/// Near-CSV text from the tokens that matter: column names (right ones in any order, wrong,
/// blank, repeated, quoted, padded), numbers of every kind (extremes whose differences overflow,
/// subnormals whose reciprocal overflows, non-finite spellings, junk), quotes, blank lines,
/// CR/LF and ragged rows. Headers are mostly valid and rows mostly of the header's width, so that
/// the value and `t` checks (and acceptance) are reached often.
fn csv_soup() -> impl Strategy<Value = String> {
    let header = prop_oneof![
        3 => select(vec![
            "t,y,fy", "y,t,fy", "fy,y,t", "t,x,y,fx,fy", "fy,x,t,fx,y", " t , y ,fy",
            "\"t\",y,fy", "t,y,fy,y", "t,t,y,fy",
        ])
        .prop_map(str::to_owned),
        1 => vec(
            select(vec!["t", "x", "y", "fx", "fy", "z", "", " t ", "\"y\"", "T"]),
            0..7,
        )
        .prop_map(|cells| cells.join(",")),
    ];
    let number = prop_oneof![
        3 => select(vec![
            "0", "-0", "1", "2", "0.001", "0.002", "1e308", "-1e308", "1.7976931348623157e308",
            "-1.7976931348623157e308", "5e-324", "1e-323", "1.5e-323", "1e-300", "1e-310",
        ]),
        1 => select(vec![
            "NaN", "inf", "-inf", "infinity", "", " ", "abc", "\"1\"", "\"", "0x10", "+1",
            "1e", ".", "-", "1e400", "-1e400",
        ]),
    ]
    .prop_map(str::to_owned);
    let cell = prop_oneof![
        3 => number,
        // `to_string` of huge values is hundreds of digits; keep the cells short.
        1 => finite_f64().prop_map(|v| v.to_string().chars().take(24).collect::<String>()),
    ];
    let eol = select(vec!["\n", "\n", "\r\n", "\n\n", "\r"]);
    (
        header,
        vec((vec(cell, 5), 0..8usize, eol.clone()), 0..6),
        eol,
    )
        .prop_map(|(header, rows, eol)| {
            let width = header.split(',').count();
            let mut out = header;
            out.push_str(eol);
            for (cells, w, eol) in rows {
                // Mostly the header's width; sometimes ragged.
                let w = if w < 6 {
                    width
                } else {
                    w - 6 + width.saturating_sub(1)
                };
                let cells: Vec<&str> = cells.iter().cycle().take(w).map(String::as_str).collect();
                out.push_str(&cells.join(","));
                out.push_str(eol);
            }
            out
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    /// Arbitrary text never makes `parse_session_csv` panic; a refusal names a (non-empty)
    /// field, and an accepted session has a finite positive rate, ≥ 2 rows and finite values.
    #[test]
    fn csv_arbitrary_text_never_panics(text in "(?s).{0,200}") {
        check_csv_parse(&text)?;
    }

    /// Near-valid CSV (right and wrong columns, numbers of every magnitude including ones whose
    /// time step overflows or whose rate is infinite, junk cells, ragged rows, blank lines)
    /// never panics `parse_session_csv`; refusals name a field and acceptances are valid
    /// sessions (finite positive rate, ≥ 2 rows, finite values).
    #[test]
    fn csv_near_valid_text_never_panics(text in csv_soup()) {
        check_csv_parse(&text)?;
    }

    /// A CSV written from an arbitrary valid session (1-DOF or 2-DOF, columns in any order,
    /// LF or CRLF, padded cells) parses back to exactly those samples, bit for bit, at the rate
    /// 1 / mean step of the written `t`.
    #[test]
    fn csv_written_sessions_parse_back_exactly(
        s in csv_session(),
        shuffle in any::<prop::sample::Index>(),
        crlf in any::<bool>(),
        pad in select(vec!["", " ", "\t"]),
    ) {
        let n_cols = 1 + 2 * s.axes.len();
        // One of the column permutations (all 5! = 120 of the 2-DOF case are reachable).
        let mut order: Vec<usize> = (0..n_cols).collect();
        let mut k = shuffle.index(120);
        for i in (1..n_cols).rev() {
            order.swap(i, k % (i + 1));
            k /= i + 1;
        }
        let text = write_csv(&s, &order, crlf, pad);
        let parsed = parse_session_csv(&text).expect("a written session parses");
        let dt = (s.t[s.t.len() - 1] - s.t[0]) / (s.t.len() - 1) as f64;
        prop_assert_eq!(parsed.sample_rate_hz.to_bits(), (1.0 / dt).to_bits());
        prop_assert_eq!(parsed.axes.len(), s.axes.len());
        for (a, (name, (p, f))) in parsed.axes.iter().zip(s.axes.iter().zip(&s.data)) {
            prop_assert_eq!(&a.name, name);
            prop_assert!(same_bits(&a.position_m, p), "{:?} != {:?}", a.position_m, p);
            prop_assert!(same_bits(&a.force_n, f), "{:?} != {:?}", a.force_n, f);
        }
    }
}
