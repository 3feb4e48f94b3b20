//! The telemetry block encoding stored in `recording_blocks.data`: about one second of 1 kHz
//! samples per row instead of a row per sample. Pure encoding; no SQL, no I/O.
//!
//! Layout (all little-endian):
//!
//! | offset | size | field                                                     |
//! |-------:|-----:|-----------------------------------------------------------|
//! | 0      | 4    | magic `TDB1`                                              |
//! | 4      | 1    | sample type: 1 = f32, 2 = f64                             |
//! | 5      | 1    | reserved, 0                                               |
//! | 6      | 2    | `n_channels` (u16, ≥ 1)                                   |
//! | 8      | 4    | `n_samples` (u32, ≥ 1)                                    |
//! | 12     | 4    | reserved, 0                                               |
//! | 16     | 8    | `first_sample` (u64): index of the block's first sample   |
//! | 24     | …    | `n_channels` columns of `n_samples` values each           |
//!
//! Columns are stored one after another (column-major) so a channel decodes as one contiguous
//! slice; the channel names and the sample rate live in the `recordings` row of the session.
//!
//! That is `TDB1`, the raw layout. The server stores `TDB2` ([`codec`], [`Block::encode_compact`]):
//! the same header with magic `TDB2`, then the columns losslessly compressed. [`Block::decode`]
//! reads both, so recordings stored before the codec stay readable.

pub mod codec;

use thiserror::Error;

const MAGIC: &[u8; 4] = b"TDB1";
/// Size of the fixed header in bytes.
pub const HEADER_LEN: usize = 24;

/// Precision of the stored samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleType {
    F32 = 1,
    F64 = 2,
}

impl SampleType {
    fn width(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

/// A decoded block: `columns[c][i]` is sample `first_sample + i` of channel `c`.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub sample_type: SampleType,
    pub first_sample: u64,
    pub columns: Vec<Vec<f64>>,
}

#[derive(Debug, Error, PartialEq, Eq)]
pub enum BlockError {
    #[error("block has no channels or no samples")]
    Empty,
    #[error("channel {channel} has {got} samples, expected {expected}")]
    Ragged {
        channel: usize,
        got: usize,
        expected: usize,
    },
    #[error("too many channels ({0}) or samples ({1})")]
    TooLarge(usize, usize),
    #[error("block is truncated or has trailing bytes (expected {expected} bytes, got {got})")]
    Length { expected: usize, got: usize },
    #[error("not a TDB1 or TDB2 block")]
    Magic,
    #[error("unknown sample type {0}")]
    SampleType(u8),
    #[error("corrupt TDB2 block: {0}")]
    Corrupt(&'static str),
    #[error("the block codec (zstd) failed")]
    Codec,
}

/// Write the 24-byte header.
fn write_header(
    out: &mut Vec<u8>,
    magic: &[u8; 4],
    sample_type: SampleType,
    n_channels: u16,
    n_samples: u32,
    first_sample: u64,
) {
    out.extend_from_slice(magic);
    out.push(sample_type as u8);
    out.push(0);
    out.extend_from_slice(&n_channels.to_le_bytes());
    out.extend_from_slice(&n_samples.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&first_sample.to_le_bytes());
}

impl Block {
    pub fn n_samples(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// The shape as stored in the header, checked: at least one channel and one sample, every
    /// column as long as the first.
    fn checked_shape(&self) -> Result<(u16, u32), BlockError> {
        let n_channels = self.columns.len();
        let n_samples = self.n_samples();
        if n_channels == 0 || n_samples == 0 {
            return Err(BlockError::Empty);
        }
        for (channel, col) in self.columns.iter().enumerate() {
            if col.len() != n_samples {
                return Err(BlockError::Ragged {
                    channel,
                    got: col.len(),
                    expected: n_samples,
                });
            }
        }
        let (Ok(nc), Ok(ns)) = (u16::try_from(n_channels), u32::try_from(n_samples)) else {
            return Err(BlockError::TooLarge(n_channels, n_samples));
        };
        Ok((nc, ns))
    }

    /// Encode as `TDB2`, the compact lossless encoding the server stores ([`codec`]).
    pub fn encode_compact(&self) -> Result<Vec<u8>, BlockError> {
        codec::encode(self)
    }

    /// Encode as `TDB1` (raw); f32 blocks round each value to the nearest f32.
    pub fn encode(&self) -> Result<Vec<u8>, BlockError> {
        let (nc, ns) = self.checked_shape()?;
        let (n_channels, n_samples) = (usize::from(nc), ns as usize);
        let width = self.sample_type.width();
        let mut out = Vec::with_capacity(HEADER_LEN + n_channels * n_samples * width);
        write_header(&mut out, MAGIC, self.sample_type, nc, ns, self.first_sample);
        for col in &self.columns {
            for &v in col {
                match self.sample_type {
                    SampleType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
                    SampleType::F64 => out.extend_from_slice(&v.to_le_bytes()),
                }
            }
        }
        Ok(out)
    }

    /// Decode, refusing anything that is not exactly one well-formed block.
    pub fn decode(bytes: &[u8]) -> Result<Self, BlockError> {
        let Some(header) = bytes.get(..HEADER_LEN) else {
            return Err(BlockError::Length {
                expected: HEADER_LEN,
                got: bytes.len(),
            });
        };
        let compact = match &header[..4] {
            m if m == MAGIC => false,
            m if m == codec::MAGIC => true,
            _ => return Err(BlockError::Magic),
        };
        let sample_type = match header[4] {
            1 => SampleType::F32,
            2 => SampleType::F64,
            other => return Err(BlockError::SampleType(other)),
        };
        let n_channels = usize::from(u16::from_le_bytes([header[6], header[7]]));
        let n_samples = u32::from_le_bytes([header[8], header[9], header[10], header[11]]) as usize;
        let mut first = [0u8; 8];
        first.copy_from_slice(&header[16..24]);
        let first_sample = u64::from_le_bytes(first);
        if n_channels == 0 || n_samples == 0 {
            return Err(BlockError::Empty);
        }
        if compact {
            return Ok(Self {
                sample_type,
                first_sample,
                columns: codec::decode_body(&bytes[HEADER_LEN..], n_channels, n_samples)?,
            });
        }
        let width = sample_type.width();
        let expected = HEADER_LEN + n_channels * n_samples * width;
        if bytes.len() != expected {
            return Err(BlockError::Length {
                expected,
                got: bytes.len(),
            });
        }
        let body = &bytes[HEADER_LEN..];
        let columns = body
            .chunks_exact(n_samples * width)
            .map(|col| {
                col.chunks_exact(width)
                    .map(|v| match sample_type {
                        SampleType::F32 => f64::from(f32::from_le_bytes([v[0], v[1], v[2], v[3]])),
                        SampleType::F64 => {
                            let mut b = [0u8; 8];
                            b.copy_from_slice(v);
                            f64::from_le_bytes(b)
                        }
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            sample_type,
            first_sample,
            columns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_second(sample_type: SampleType) -> Block {
        let n = 1000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let x: Vec<f64> = t
            .iter()
            .map(|t| 0.01 * (2.0 * std::f64::consts::PI * t).sin())
            .collect();
        Block {
            sample_type,
            first_sample: 5000,
            columns: vec![t, x],
        }
    }

    #[test]
    fn f64_round_trip_is_exact_and_compact() {
        let block = one_second(SampleType::F64);
        let bytes = block.encode().expect("encodes");
        assert_eq!(bytes.len(), HEADER_LEN + 2 * 1000 * 8);
        assert_eq!(Block::decode(&bytes).expect("decodes"), block);
    }

    #[test]
    fn f32_round_trip_is_within_f32_precision() {
        let block = one_second(SampleType::F32);
        let bytes = block.encode().expect("encodes");
        assert_eq!(bytes.len(), HEADER_LEN + 2 * 1000 * 4);
        let back = Block::decode(&bytes).expect("decodes");
        assert_eq!(back.first_sample, 5000);
        for (a, b) in block
            .columns
            .iter()
            .flatten()
            .zip(back.columns.iter().flatten())
        {
            assert!((a - b).abs() <= a.abs() * f64::from(f32::EPSILON));
        }
    }

    #[test]
    fn malformed_blocks_are_refused() {
        let bytes = one_second(SampleType::F64).encode().expect("encodes");
        assert!(matches!(
            Block::decode(&bytes[..bytes.len() - 1]),
            Err(BlockError::Length { .. })
        ));
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert_eq!(Block::decode(&bad), Err(BlockError::Magic));
        let mut bad = bytes;
        bad[4] = 9;
        assert_eq!(Block::decode(&bad), Err(BlockError::SampleType(9)));
        let ragged = Block {
            sample_type: SampleType::F64,
            first_sample: 0,
            columns: vec![vec![1.0, 2.0], vec![1.0]],
        };
        assert!(matches!(
            ragged.encode(),
            Err(BlockError::Ragged { channel: 1, .. })
        ));
    }
}
