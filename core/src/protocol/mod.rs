//! Wire formats shared by the agent and the server: the 1 kHz UDP datagrams (robot bridge and
//! master↔home teleoperation), the ATI Net F/T RDT records, and (later) the agent↔server
//! websocket messages and telemetry frames. Encoding/decoding, sequence bookkeeping and
//! authentication only: this module does no I/O (no sockets, no clocks, no files) and never
//! allocates on the encode/decode paths, so the agent's 1 kHz loop may call it.
//!
//! - [`bridge`]: agent ↔ robot controller PC (thesis Appendix B/C), little-endian, CRC-32.
//! - [`til`]: master agent ↔ home agent during TIL, little-endian, HMAC-SHA256/128.
//! - [`rdt`]: ATI Net F/T Raw Data Transfer, big-endian (the sensor's own format).
//! - [`seq`]: sequence-number window (loss, reordering, duplicates/replays).
//!
//! Byte tables for every datagram are in `docs/udp.md`. Every malformed datagram is rejected
//! with a [`WireError`] that names the offending field; it converts into
//! [`LarError::Invalid`](crate::LarError) for reporting off the hot path.

pub mod bridge;
pub mod link;
pub mod rdt;
pub mod seq;
pub mod til;

use std::fmt;

use crate::LarError;

/// What is wrong with a datagram (or with a value someone tried to encode).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Problem {
    /// Fewer bytes than the smallest valid datagram.
    Short { need: usize, got: usize },
    /// The length does not match what the header or message kind requires.
    WrongLength { expected: usize, got: usize },
    /// The magic bytes are not this format's.
    BadMagic,
    /// A version this build does not speak.
    UnsupportedVersion { got: u8 },
    /// An enumerated field holds a value with no meaning.
    UnknownValue { got: u64 },
    /// The CRC-32 does not match the bytes.
    BadChecksum,
    /// The message authentication code does not verify under the session key.
    BadMac,
    /// A float is NaN or infinite.
    NotFinite,
    /// A count or index is outside its allowed range.
    OutOfRange { max: u64, got: u64 },
    /// A reserved field or unused slot is not zero.
    NonZero,
    /// The datagram belongs to another session.
    WrongSession,
}

/// A rejected datagram: which field, optionally which element of an array field, and why.
///
/// `Copy` and allocation-free so the 1 kHz loop can count and drop without touching the heap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireError {
    /// Field name as in `docs/udp.md` (e.g. `magic`, `crc32`, `q_rad`).
    pub field: &'static str,
    /// Element index for array fields.
    pub index: Option<u16>,
    pub problem: Problem,
}

impl WireError {
    pub const fn new(field: &'static str, problem: Problem) -> Self {
        Self {
            field,
            index: None,
            problem,
        }
    }

    pub const fn at(field: &'static str, index: usize, problem: Problem) -> Self {
        Self {
            field,
            index: Some(index as u16),
            problem,
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Short { need, got } => {
                write!(f, "datagram too short: need {need} bytes, got {got}")
            }
            Self::WrongLength { expected, got } => {
                write!(f, "wrong length: expected {expected}, got {got}")
            }
            Self::BadMagic => write!(f, "bad magic"),
            Self::UnsupportedVersion { got } => write!(f, "unsupported version {got}"),
            Self::UnknownValue { got } => write!(f, "unknown value {got}"),
            Self::BadChecksum => write!(f, "CRC-32 mismatch"),
            Self::BadMac => write!(f, "MAC does not verify"),
            Self::NotFinite => write!(f, "must be finite"),
            Self::OutOfRange { max, got } => write!(f, "must be <= {max}, got {got}"),
            Self::NonZero => write!(f, "must be 0"),
            Self::WrongSession => write!(f, "belongs to another session"),
        }
    }
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.index {
            Some(i) => write!(f, "`{}[{i}]`: {}", self.field, self.problem),
            None => write!(f, "`{}`: {}", self.field, self.problem),
        }
    }
}

impl std::error::Error for WireError {}

impl From<WireError> for LarError {
    fn from(e: WireError) -> Self {
        let field = match e.index {
            Some(i) => format!("{}[{i}]", e.field),
            None => e.field.to_string(),
        };
        LarError::invalid(field, e.problem.to_string())
    }
}

// Fixed-offset byte access. Callers check lengths first; these are hand-written because they are
// three lines each and keep the codecs free of `unwrap` on `try_into`.
pub(crate) fn arr<const N: usize>(buf: &[u8], off: usize) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(&buf[off..off + N]);
    a
}

pub(crate) fn get_u16_le(buf: &[u8], off: usize) -> u16 {
    u16::from_le_bytes(arr(buf, off))
}

pub(crate) fn get_u32_le(buf: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(arr(buf, off))
}

pub(crate) fn get_u64_le(buf: &[u8], off: usize) -> u64 {
    u64::from_le_bytes(arr(buf, off))
}

pub(crate) fn get_f64_le(buf: &[u8], off: usize) -> f64 {
    f64::from_le_bytes(arr(buf, off))
}

pub(crate) fn put(buf: &mut [u8], off: usize, bytes: &[u8]) {
    buf[off..off + bytes.len()].copy_from_slice(bytes);
}

/// Read `N` little-endian f64 starting at `off`, rejecting non-finite values by field name.
pub(crate) fn get_finite_f64s<const N: usize>(
    buf: &[u8],
    off: usize,
    field: &'static str,
) -> Result<[f64; N], WireError> {
    let mut out = [0.0; N];
    for (i, v) in out.iter_mut().enumerate() {
        let x = get_f64_le(buf, off + 8 * i);
        if !x.is_finite() {
            return Err(WireError::at(field, i, Problem::NotFinite));
        }
        *v = x;
    }
    Ok(out)
}

pub(crate) fn put_f64s(buf: &mut [u8], off: usize, values: &[f64]) {
    for (i, v) in values.iter().enumerate() {
        put(buf, off + 8 * i, &v.to_le_bytes());
    }
}

/// At least `need` bytes where there are `got`; the error names `field`.
pub(crate) fn at_least(field: &'static str, need: usize, got: usize) -> Result<(), WireError> {
    if got < need {
        return Err(WireError::new(field, Problem::Short { need, got }));
    }
    Ok(())
}

/// Exactly `expected` (bytes, items) where there are `got`; the error names `field`.
pub(crate) fn exactly(field: &'static str, expected: usize, got: usize) -> Result<(), WireError> {
    if got != expected {
        return Err(WireError::new(
            field,
            Problem::WrongLength { expected, got },
        ));
    }
    Ok(())
}

/// The 4-byte magic and the version byte that open each of our datagrams and frames. Callers
/// check the whole message's minimum length first (naming their own field); a buffer shorter
/// than these 5 bytes is refused here as well rather than indexed out of range.
pub(crate) fn check_magic_version(
    buf: &[u8],
    magic: &[u8; 4],
    version: u8,
) -> Result<(), WireError> {
    let Some((head, &[got_version, ..])) = buf.split_first_chunk::<4>() else {
        return Err(WireError::new(
            "header",
            Problem::Short {
                need: 5,
                got: buf.len(),
            },
        ));
    };
    if head != magic {
        return Err(WireError::new("magic", Problem::BadMagic));
    }
    if got_version != version {
        return Err(WireError::new(
            "version",
            Problem::UnsupportedVersion { got: got_version },
        ));
    }
    Ok(())
}

/// Joint arrays before encoding: each finite, and zero past the first `used` joints, an error
/// naming the first field that is not.
pub(crate) fn check_joint_arrays(
    arrays: &[(&[f64], &'static str)],
    used: usize,
) -> Result<(), WireError> {
    for &(values, field) in arrays {
        check_finite(values, field)?;
        check_unused_zero(values, used, field)?;
    }
    Ok(())
}

/// Reject non-finite values before encoding, naming the field.
pub(crate) fn check_finite(values: &[f64], field: &'static str) -> Result<(), WireError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(WireError::at(field, i, Problem::NotFinite)),
        None => Ok(()),
    }
}

/// Slots at index ≥ `used` must be exactly zero (so one datagram has one meaning).
pub(crate) fn check_unused_zero(
    values: &[f64],
    used: usize,
    field: &'static str,
) -> Result<(), WireError> {
    match values.iter().skip(used).position(|v| *v != 0.0) {
        Some(i) => Err(WireError::at(field, used + i, Problem::NonZero)),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magic_and_version_are_checked_without_indexing_past_the_buffer() {
        let magic = *b"TEST";
        assert_eq!(check_magic_version(b"TEST\x02rest", &magic, 2), Ok(()));
        let short = check_magic_version(b"TES", &magic, 2).unwrap_err();
        assert_eq!(short.field, "header");
        assert_eq!(short.problem, Problem::Short { need: 5, got: 3 });
        let no_version = check_magic_version(b"TEST", &magic, 2).unwrap_err();
        assert_eq!(no_version.problem, Problem::Short { need: 5, got: 4 });
        let bad = check_magic_version(b"TEXT\x02", &magic, 2).unwrap_err();
        assert_eq!(bad.field, "magic");
        let version = check_magic_version(b"TEST\x03", &magic, 2).unwrap_err();
        assert_eq!(
            version,
            WireError::new("version", Problem::UnsupportedVersion { got: 3 })
        );
    }
}
