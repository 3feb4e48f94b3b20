//! ATI Net F/T "Raw Data Transfer" (RDT) over UDP port 49152, as documented in ATI's Net F/T
//! installation and operation manual (9620-05-NET FT, section "RDT interface"): an 8-byte
//! big-endian request and 36-byte big-endian records. The thesis's master and slave force
//! sensors (ATI Gamma Net, Appendix B/C) spoke this protocol to the WinCE and Quanser PCs.
//! Pure encode/decode; the socket lives in `agent::drivers::ati_netft`.

use super::{Problem, WireError, arr};
use crate::{LarError, error::positive};

/// The sensor's RDT UDP port.
pub const PORT: u16 = 49152;
/// First two bytes of every request.
pub const REQUEST_HEADER: u16 = 0x1234;
pub const REQUEST_LEN: usize = 8;
pub const RECORD_LEN: usize = 36;

/// RDT commands (the request's `command` field).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RdtCommand {
    StopStreaming = 0x0000,
    /// Stream one record per datagram at the configured RDT rate.
    StartRealtime = 0x0002,
    /// Stream several records per datagram (buffered mode).
    StartBuffered = 0x0003,
    StartMultiUnit = 0x0004,
    ResetThresholdLatch = 0x0041,
    SetSoftwareBias = 0x0042,
}

impl RdtCommand {
    pub fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            0x0000 => Self::StopStreaming,
            0x0002 => Self::StartRealtime,
            0x0003 => Self::StartBuffered,
            0x0004 => Self::StartMultiUnit,
            0x0041 => Self::ResetThresholdLatch,
            0x0042 => Self::SetSoftwareBias,
            _ => return None,
        })
    }
}

/// `0x1234, command u16, sample_count u32` (0 = stream until told to stop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RdtRequest {
    pub command: RdtCommand,
    pub sample_count: u32,
}

impl RdtRequest {
    pub fn encode(&self) -> [u8; REQUEST_LEN] {
        let mut out = [0u8; REQUEST_LEN];
        out[0..2].copy_from_slice(&REQUEST_HEADER.to_be_bytes());
        out[2..4].copy_from_slice(&(self.command as u16).to_be_bytes());
        out[4..8].copy_from_slice(&self.sample_count.to_be_bytes());
        out
    }

    /// Decode a request (what the sensor, or a simulated one, does).
    pub fn decode(buf: &[u8]) -> Result<Self, WireError> {
        if buf.len() != REQUEST_LEN {
            return Err(WireError::new(
                "request",
                Problem::WrongLength {
                    expected: REQUEST_LEN,
                    got: buf.len(),
                },
            ));
        }
        if u16::from_be_bytes(arr(buf, 0)) != REQUEST_HEADER {
            return Err(WireError::new("header", Problem::BadMagic));
        }
        let code = u16::from_be_bytes(arr(buf, 2));
        let Some(command) = RdtCommand::from_code(code) else {
            return Err(WireError::new(
                "command",
                Problem::UnknownValue { got: code as u64 },
            ));
        };
        Ok(Self {
            command,
            sample_count: u32::from_be_bytes(arr(buf, 4)),
        })
    }
}

/// One RDT record: `rdt_sequence, ft_sequence, status` (u32) then Fx, Fy, Fz, Tx, Ty, Tz (i32
/// counts), all big-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RdtRecord {
    /// Counts RDT records sent since streaming started (wraps).
    pub rdt_sequence: u32,
    /// The sensor's internal sample counter (wraps).
    pub ft_sequence: u32,
    /// Sensor status word; non-zero means a fault or threshold event (see the ATI manual).
    pub status: u32,
    pub counts: [i32; 6],
}

impl RdtRecord {
    pub fn encode(&self) -> [u8; RECORD_LEN] {
        let mut out = [0u8; RECORD_LEN];
        out[0..4].copy_from_slice(&self.rdt_sequence.to_be_bytes());
        out[4..8].copy_from_slice(&self.ft_sequence.to_be_bytes());
        out[8..12].copy_from_slice(&self.status.to_be_bytes());
        for (i, c) in self.counts.iter().enumerate() {
            out[12 + 4 * i..16 + 4 * i].copy_from_slice(&c.to_be_bytes());
        }
        out
    }

    /// Decode exactly one 36-byte record.
    pub fn decode(buf: &[u8]) -> Result<Self, WireError> {
        if buf.len() != RECORD_LEN {
            return Err(WireError::new(
                "record",
                Problem::WrongLength {
                    expected: RECORD_LEN,
                    got: buf.len(),
                },
            ));
        }
        let mut counts = [0i32; 6];
        for (i, c) in counts.iter_mut().enumerate() {
            *c = i32::from_be_bytes(arr(buf, 12 + 4 * i));
        }
        Ok(Self {
            rdt_sequence: u32::from_be_bytes(arr(buf, 0)),
            ft_sequence: u32::from_be_bytes(arr(buf, 4)),
            status: u32::from_be_bytes(arr(buf, 8)),
            counts,
        })
    }
}

/// Split a datagram into records (buffered mode packs several per datagram). The length must be
/// a non-zero multiple of [`RECORD_LEN`].
pub fn records(buf: &[u8]) -> Result<impl Iterator<Item = RdtRecord> + '_, WireError> {
    if buf.is_empty() || !buf.len().is_multiple_of(RECORD_LEN) {
        return Err(WireError::new(
            "datagram",
            Problem::WrongLength {
                expected: RECORD_LEN * (buf.len() / RECORD_LEN).max(1),
                got: buf.len(),
            },
        ));
    }
    Ok(buf
        .chunks_exact(RECORD_LEN)
        .filter_map(|c| RdtRecord::decode(c).ok()))
}

/// Conversion from counts to SI units: the sensor's "counts per force" and "counts per torque"
/// (read from its calibration page; with the N and N·m unit setting these are counts/N and
/// counts/(N·m)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RdtScale {
    counts_per_force: f64,
    counts_per_torque: f64,
}

impl RdtScale {
    pub fn new(counts_per_force: f64, counts_per_torque: f64) -> Result<Self, LarError> {
        Ok(Self {
            counts_per_force: positive("counts_per_force", counts_per_force)?,
            counts_per_torque: positive("counts_per_torque", counts_per_torque)?,
        })
    }

    pub fn counts_per_force(&self) -> f64 {
        self.counts_per_force
    }

    pub fn counts_per_torque(&self) -> f64 {
        self.counts_per_torque
    }

    /// Fx, Fy, Fz (N), Tx, Ty, Tz (N·m) from a record.
    pub fn wrench_from_counts(&self, counts: &[i32; 6]) -> [f64; 6] {
        let mut w = [0.0; 6];
        for i in 0..3 {
            w[i] = counts[i] as f64 / self.counts_per_force;
            w[i + 3] = counts[i + 3] as f64 / self.counts_per_torque;
        }
        w
    }
}

/// Records jumped over between two RDT sequence numbers (wrapping u32 arithmetic); `None` when
/// `next` is not after `prev` (a duplicate or a reordered record, within half the sequence space).
pub fn rdt_gap(prev: u32, next: u32) -> Option<u32> {
    let d = next.wrapping_sub(prev);
    if d == 0 || d > u32::MAX / 2 {
        None
    } else {
        Some(d - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_is_big_endian_as_in_the_manual() {
        let r = RdtRequest {
            command: RdtCommand::StartRealtime,
            sample_count: 0,
        };
        assert_eq!(r.encode(), [0x12, 0x34, 0x00, 0x02, 0, 0, 0, 0]);
        let r = RdtRequest {
            command: RdtCommand::SetSoftwareBias,
            sample_count: 0x0102_0304,
        };
        assert_eq!(r.encode(), [0x12, 0x34, 0x00, 0x42, 1, 2, 3, 4]);
        assert_eq!(RdtRequest::decode(&r.encode()), Ok(r));
    }

    #[test]
    fn malformed_requests_are_named() {
        let good = RdtRequest {
            command: RdtCommand::StopStreaming,
            sample_count: 1,
        }
        .encode();
        assert_eq!(
            RdtRequest::decode(&good[..7]).map_err(|e| e.field),
            Err("request")
        );
        let mut b = good;
        b[0] = 0x43;
        assert_eq!(RdtRequest::decode(&b).map_err(|e| e.field), Err("header"));
        let mut b = good;
        b[3] = 0x99;
        assert_eq!(
            RdtRequest::decode(&b).map_err(|e| e.problem),
            Err(Problem::UnknownValue { got: 0x99 })
        );
    }

    #[test]
    fn record_round_trips_with_negative_counts() {
        let r = RdtRecord {
            rdt_sequence: 0xDEAD_BEEF,
            ft_sequence: 7,
            status: 0x8000_0000,
            counts: [1_000_000, -2_000_000, i32::MIN, i32::MAX, 0, -1],
        };
        let b = r.encode();
        assert_eq!(&b[0..4], &[0xDE, 0xAD, 0xBE, 0xEF]);
        assert_eq!(&b[32..36], &[0xFF; 4]);
        assert_eq!(RdtRecord::decode(&b), Ok(r));
        assert!(RdtRecord::decode(&b[..35]).is_err());
    }

    #[test]
    fn buffered_datagrams_split_into_records() {
        let mut buf = Vec::new();
        for s in 0..3u32 {
            buf.extend_from_slice(
                &RdtRecord {
                    rdt_sequence: s,
                    ft_sequence: 10 * s,
                    status: 0,
                    counts: [s as i32; 6],
                }
                .encode(),
            );
        }
        let seqs: Vec<u32> = records(&buf)
            .expect("3 records")
            .map(|r| r.rdt_sequence)
            .collect();
        assert_eq!(seqs, vec![0, 1, 2]);
        assert!(records(&buf[..40]).is_err());
        assert!(records(&[]).is_err());
    }

    #[test]
    fn counts_convert_with_separate_force_and_torque_scales() {
        let s = RdtScale::new(1_000_000.0, 1_000.0).expect("positive");
        let w = s.wrench_from_counts(&[1_500_000, -500_000, 0, 2_000, -250, 0]);
        assert_eq!(w, [1.5, -0.5, 0.0, 2.0, -0.25, 0.0]);
        assert_eq!(
            RdtScale::new(0.0, 1.0).map_err(|e| e.field().map(str::to_owned)),
            Err(Some("counts_per_force".to_owned()))
        );
        assert!(RdtScale::new(1.0, f64::NAN).is_err());
    }

    #[test]
    fn gaps_wrap_around_the_u32_sequence() {
        assert_eq!(rdt_gap(5, 6), Some(0));
        assert_eq!(rdt_gap(5, 9), Some(3));
        assert_eq!(rdt_gap(u32::MAX, 0), Some(0));
        assert_eq!(rdt_gap(u32::MAX - 1, 1), Some(2));
        assert_eq!(rdt_gap(6, 6), None);
        assert_eq!(rdt_gap(6, 5), None);
    }
}
