//! The compact block encoding `TDB2`: the same 24-byte header as `TDB1` (magic `TDB2`), then
//! one zstd frame holding every column, each coded on its own by whichever of four lossless
//! column codes is smallest for it. Decoding gives back every value **bit for bit** (NaN
//! payloads, −0.0 and infinities included). Pure encoding; no SQL, no I/O.
//!
//! Why these codes: a 1 kHz robot stream is mostly (a) clock and sensor channels that are
//! integer multiples of a quantum (the loop clock in ms, encoder counts, a force sensor's
//! 1/40 N), which become small integer differences; (b) constants (a flag channel); (c) slowly
//! changing positions whose consecutive values share sign, exponent and leading mantissa bits;
//! (d) smooth computed trajectories that a linear or quadratic extrapolation predicts to many
//! bits. Codes:
//!
//! | code | column | stored |
//! |---:|---|---|
//! | 1 | every value the same bits | the value |
//! | 2 | every value `k·q` for integers `k` | `q`, the order d ∈ {1, 2}, then the zigzag varints of the d-th differences of `k` |
//! | 3 | anything | the 8 byte planes of `bits(x_i) XOR bits(x_{i−1})` |
//! | 4 | anything | the 8 byte planes of `bits(x_i) XOR bits(2·x_{i−1} − x_{i−2})` |
//! | 5 | anything | the 8 byte planes of `bits(x_i) XOR bits(3·x_{i−1} − 3·x_{i−2} + x_{i−3})` |
//!
//! A quantum is accepted only when `(k as f64) · q` reproduces every value's bits, so the
//! decoder's arithmetic is the encoder's check. Candidates for `q` come from the smallest step
//! between values (and its nearest decimal and reciprocal-integer forms, and one value divided
//! by its count). The encoder picks a code per column by its size before zstd (varint bytes,
//! non-zero plane bytes), then compresses the whole payload once (zstd level
//! [`ZSTD_LEVEL`]): the byte planes put the XOR residues' zero high bytes together, which is
//! where zstd finds its runs. The choice is a function of the values only, so the same block
//! always encodes to the same bytes (a resent batch is recognised by its bytes).

use std::cell::RefCell;

use super::{Block, BlockError, HEADER_LEN, SampleType};

/// Magic of a compact block.
pub const MAGIC: &[u8; 4] = b"TDB2";
/// zstd level of the payload: level 3 (zstd's default) is within 2 % of level 9 on recorded
/// telemetry at a third of its time.
pub const ZSTD_LEVEL: i32 = 3;

const CONST: u8 = 1;
const QUANTUM: u8 = 2;
const XOR_PREVIOUS: u8 = 3;
const XOR_LINEAR: u8 = 4;
const XOR_QUADRATIC: u8 = 5;

/// Bits of −0.0.
const NEG_ZERO: u64 = 0x8000_0000_0000_0000;

/// Largest |k| of a quantum code: integers up to 2^53 are exact in f64.
const MAX_COUNT: f64 = 9_007_199_254_740_992.0;

thread_local! {
    static COMPRESSOR: RefCell<Option<zstd::bulk::Compressor<'static>>> = const { RefCell::new(None) };
    static DECOMPRESSOR: RefCell<Option<(zstd::bulk::Decompressor<'static>, Vec<u8>)>> = const { RefCell::new(None) };
}

/// Encode `block` as `TDB2` (f32 blocks: each value rounded to the nearest f32 first, as
/// `TDB1` does).
pub fn encode(block: &Block) -> Result<Vec<u8>, BlockError> {
    let (nc, ns) = block.checked_shape()?;
    let mut payload = Vec::new();
    let mut rounded = Vec::new();
    for col in &block.columns {
        let values: &[f64] = match block.sample_type {
            SampleType::F64 => col,
            SampleType::F32 => {
                rounded.clear();
                rounded.extend(col.iter().map(|&v| f64::from(v as f32)));
                &rounded
            }
        };
        encode_column(values, &mut payload);
    }
    let compressed = COMPRESSOR.with(|c| {
        let mut c = c.borrow_mut();
        if c.is_none() {
            *c = Some(zstd::bulk::Compressor::new(ZSTD_LEVEL).map_err(|_| BlockError::Codec)?);
        }
        let Some(c) = c.as_mut() else {
            return Err(BlockError::Codec);
        };
        c.compress(&payload).map_err(|_| BlockError::Codec)
    })?;
    let mut out = Vec::with_capacity(HEADER_LEN + compressed.len());
    super::write_header(
        &mut out,
        MAGIC,
        block.sample_type,
        nc,
        ns,
        block.first_sample,
    );
    out.extend_from_slice(&compressed);
    Ok(out)
}

/// Decode the body of a `TDB2` block (after the header) into `n_channels` columns.
pub(super) fn decode_body(
    body: &[u8],
    n_channels: usize,
    n_samples: usize,
) -> Result<Vec<Vec<f64>>, BlockError> {
    // The largest payload the encoder writes for this shape (code 3 or 4 everywhere, plus
    // the code bytes), so a corrupt frame cannot make us allocate more.
    let capacity = n_channels * (n_samples * 8 + 1);
    DECOMPRESSOR.with(|d| {
        let mut d = d.borrow_mut();
        if d.is_none() {
            let decompressor = zstd::bulk::Decompressor::new().map_err(|_| BlockError::Codec)?;
            *d = Some((decompressor, Vec::new()));
        }
        let Some((decompressor, payload)) = d.as_mut() else {
            return Err(BlockError::Codec);
        };
        // The payload buffer is reused from block to block (it is read only here).
        payload.clear();
        payload.reserve(capacity);
        decompressor
            .decompress_to_buffer(body, payload)
            .map_err(|_| BlockError::Corrupt("zstd frame"))?;
        let mut r = Reader {
            bytes: payload,
            at: 0,
        };
        let mut columns = Vec::with_capacity(n_channels);
        for _ in 0..n_channels {
            columns.push(decode_column(&mut r, n_samples)?);
        }
        if r.at != payload.len() {
            return Err(BlockError::Corrupt("trailing payload bytes"));
        }
        Ok(columns)
    })
}

fn encode_column(x: &[f64], out: &mut Vec<u8>) {
    let Some(&first) = x.first() else {
        return;
    };
    if x.iter().all(|v| v.to_bits() == first.to_bits()) {
        out.push(CONST);
        out.extend_from_slice(&first.to_le_bytes());
        return;
    }
    let mut best: Option<(usize, Vec<u8>)> = None;
    if let Some(q) = quantum(x) {
        for order in [1u8, 2] {
            let mut code = vec![QUANTUM];
            code.extend_from_slice(&q.to_le_bytes());
            code.push(order);
            negative_zeros(x, &mut code);
            quantum_varints(x, q, order, &mut code);
            // Non-zero bytes, as for the planes below: runs of zero bytes cost zstd nearly
            // nothing whichever code they are in.
            let size = code.iter().filter(|b| **b != 0).count();
            if best.as_ref().is_none_or(|(s, _)| size < *s) {
                best = Some((size, code));
            }
        }
    }
    for code_id in [XOR_PREVIOUS, XOR_LINEAR, XOR_QUADRATIC] {
        let mut residues = Vec::with_capacity(x.len());
        for (i, v) in x.iter().enumerate() {
            residues.push(v.to_bits() ^ predict(code_id, x, i).to_bits());
        }
        // Non-zero bytes: what zstd cannot squeeze out of the planes.
        let size = 1 + residues
            .iter()
            .map(|r| r.to_le_bytes().iter().filter(|b| **b != 0).count())
            .sum::<usize>();
        if best.as_ref().is_none_or(|(s, _)| size < *s) {
            let mut code = Vec::with_capacity(1 + 8 * x.len());
            code.push(code_id);
            for plane in 0..8 {
                code.extend(residues.iter().map(|r| (r >> (8 * plane)) as u8));
            }
            best = Some((size, code));
        }
    }
    if let Some((_, code)) = best {
        out.extend_from_slice(&code);
    }
}

/// The prediction of `x[i]` from the values before it (the decoder has them already).
fn predict(code: u8, x: &[f64], i: usize) -> f64 {
    match (code, i) {
        (_, 0) => 0.0,
        (XOR_PREVIOUS, _) | (_, 1) => x[i - 1],
        (XOR_LINEAR, _) | (_, 2) => 2.0 * x[i - 1] - x[i - 2],
        _ => quadratic(x[i - 1], x[i - 2], x[i - 3]),
    }
}

/// `3·x1 − 3·x2 + x3` grouped so that only one multiply and one add wait for the newest value
/// `x1` (decoding is a chain through it).
#[inline]
fn quadratic(x1: f64, x2: f64, x3: f64) -> f64 {
    3.0 * x1 + (x3 - 3.0 * x2)
}

/// A quantum `q > 0` with every value exactly `(k as f64) · q`, if one of the candidates is.
fn quantum(x: &[f64]) -> Option<f64> {
    let mut step = f64::INFINITY;
    let mut largest = 0.0f64;
    for (i, v) in x.iter().enumerate() {
        if !v.is_finite() {
            return None;
        }
        let a = v.abs();
        if a > 0.0 {
            step = step.min(a);
            largest = largest.max(a);
        }
        if i > 0 {
            let d = (v - x[i - 1]).abs();
            if d > 0.0 {
                step = step.min(d);
            }
        }
    }
    if !step.is_finite() || step == 0.0 {
        return None;
    }
    let decimal: Option<f64> = format!("{step:.9e}").parse().ok();
    let reciprocal = 1.0 / (1.0 / step).round();
    let by_count = largest / (largest / step).round();
    [Some(step), decimal, Some(reciprocal), Some(by_count)]
        .into_iter()
        .flatten()
        .filter(|q| q.is_finite() && *q > 0.0)
        .find(|&q| {
            x.iter().all(|&v| {
                let k = (v / q).round();
                // −0.0 (a reading rounded to zero from below) is kept in the sign bitmap.
                k.abs() <= MAX_COUNT
                    && (((k as i64) as f64 * q).to_bits() == v.to_bits() || v.to_bits() == NEG_ZERO)
            })
        })
}

/// A flag byte, then (flag 1) a bitmap of the values that are −0.0, which `0 · q` is not.
fn negative_zeros(x: &[f64], out: &mut Vec<u8>) {
    if !x.iter().any(|v| v.to_bits() == NEG_ZERO) {
        out.push(0);
        return;
    }
    out.push(1);
    for chunk in x.chunks(8) {
        let mut byte = 0u8;
        for (bit, v) in chunk.iter().enumerate() {
            if v.to_bits() == NEG_ZERO {
                byte |= 1 << bit;
            }
        }
        out.push(byte);
    }
}

fn quantum_varints(x: &[f64], q: f64, order: u8, out: &mut Vec<u8>) {
    let (mut prev, mut prev_diff) = (0i64, 0i64);
    for &v in x {
        let k = (v / q).round() as i64;
        let diff = k.wrapping_sub(prev);
        let value = if order == 1 {
            diff
        } else {
            diff.wrapping_sub(prev_diff)
        };
        put_varint(out, zigzag(value));
        prev = k;
        prev_diff = diff;
    }
}

fn decode_column(r: &mut Reader<'_>, n: usize) -> Result<Vec<f64>, BlockError> {
    let code = r.byte()?;
    let mut x = Vec::with_capacity(n);
    match code {
        CONST => {
            let v = r.f64()?;
            x.resize(n, v);
        }
        QUANTUM => {
            let q = r.f64()?;
            let order = r.byte()?;
            if !(order == 1 || order == 2) {
                return Err(BlockError::Corrupt("quantum code order"));
            }
            let signs = match r.byte()? {
                0 => None,
                1 => Some(r.take(n.div_ceil(8))?),
                _ => return Err(BlockError::Corrupt("quantum code sign flag")),
            };
            // Counts first (one-byte varints inline), then the values in a second loop: the
            // integer chain and the float conversions do not wait on each other.
            let mut counts = Vec::with_capacity(n);
            let (mut k, mut diff) = (0i64, 0i64);
            for _ in 0..n {
                let u = match r.bytes.get(r.at) {
                    Some(&b) if b < 0x80 => {
                        r.at += 1;
                        u64::from(b)
                    }
                    _ => r.varint()?,
                };
                let value = unzigzag(u);
                diff = if order == 1 {
                    value
                } else {
                    diff.wrapping_add(value)
                };
                k = k.wrapping_add(diff);
                counts.push(k);
            }
            x.extend(counts.iter().map(|&k| k as f64 * q));
            if let Some(signs) = signs {
                for (i, v) in x.iter_mut().enumerate() {
                    if signs[i / 8] & (1 << (i % 8)) != 0 {
                        *v = -0.0;
                    }
                }
            }
        }
        XOR_PREVIOUS | XOR_LINEAR | XOR_QUADRATIC => {
            let planes = r.take(8 * n)?;
            // The residues are gathered into `x` itself (as bits) and replaced in place by the
            // values: one allocation per column.
            x.resize(n, 0.0);
            for (plane, bytes) in planes.chunks_exact(n).enumerate() {
                for (v, b) in x.iter_mut().zip(bytes) {
                    *v = f64::from_bits(v.to_bits() | (u64::from(*b) << (8 * plane)));
                }
            }
            // The first values use the shorter predictions, exactly as `predict`; then one
            // loop per code (the prediction's branches out of the hot loop), the previous
            // values carried in locals.
            let head = n.min(3);
            for i in 0..head {
                let residue = x[i].to_bits();
                x[i] = f64::from_bits(residue ^ predict(code, &x, i).to_bits());
            }
            if n > head {
                let (mut x1, mut x2, mut x3) = (x[head - 1], x[head - 2], x[head - 3]);
                let tail = &mut x[head..];
                match code {
                    XOR_PREVIOUS => {
                        for v in tail {
                            x1 = f64::from_bits(v.to_bits() ^ x1.to_bits());
                            *v = x1;
                        }
                    }
                    XOR_LINEAR => {
                        for v in tail {
                            let next = f64::from_bits(v.to_bits() ^ (2.0 * x1 - x2).to_bits());
                            (x2, x1) = (x1, next);
                            *v = next;
                        }
                    }
                    _ => {
                        for v in tail {
                            let next =
                                f64::from_bits(v.to_bits() ^ quadratic(x1, x2, x3).to_bits());
                            (x3, x2, x1) = (x2, x1, next);
                            *v = next;
                        }
                    }
                }
            }
        }
        _ => return Err(BlockError::Corrupt("unknown column code")),
    }
    Ok(x)
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(u: u64) -> i64 {
    ((u >> 1) as i64) ^ -((u & 1) as i64)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], BlockError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or(BlockError::Corrupt("truncated payload"))?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn byte(&mut self) -> Result<u8, BlockError> {
        Ok(self.take(1)?[0])
    }

    fn f64(&mut self) -> Result<f64, BlockError> {
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8)?);
        Ok(f64::from_le_bytes(b))
    }

    fn varint(&mut self) -> Result<u64, BlockError> {
        let rest = self.bytes.get(self.at..).unwrap_or_default();
        let mut v = 0u64;
        for (i, &b) in rest.iter().take(10).enumerate() {
            v |= u64::from(b & 0x7f) << (7 * i);
            if b & 0x80 == 0 {
                self.at += i + 1;
                return Ok(v);
            }
        }
        Err(if rest.len() < 10 {
            BlockError::Corrupt("truncated payload")
        } else {
            BlockError::Corrupt("varint longer than 64 bits")
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn round_trip(block: &Block) -> Block {
        let bytes = encode(block).expect("encodes");
        Block::decode(&bytes).expect("decodes")
    }

    fn same_bits(a: &Block, b: &Block) -> bool {
        a.first_sample == b.first_sample
            && a.sample_type == b.sample_type
            && a.columns.len() == b.columns.len()
            && a.columns.iter().zip(&b.columns).all(|(x, y)| {
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
            })
    }

    /// Columns like a home agent's: loop clock, quantised encoder position through a sine,
    /// 1/40 N force, a smooth target, a constant flag.
    fn robot_block(first: u64, n: usize) -> Block {
        let q_rad = std::f64::consts::TAU / 1_048_576.0;
        let mut cols = vec![Vec::new(); 5];
        for i in 0..n {
            let t = (first as usize + i) as f64 * 0.001;
            let theta = 0.004 * (3.0 * t).sin();
            cols[0].push(t);
            cols[1].push(0.4 * ((theta / q_rad).round() * q_rad).sin());
            cols[2].push((2.0 * (5.0 * t).sin() / 0.025).round() * 0.025);
            cols[3].push(0.0016 * (3.0 * t).sin());
            cols[4].push(0.0);
        }
        Block {
            sample_type: SampleType::F64,
            first_sample: first,
            columns: cols,
        }
    }

    #[test]
    fn robot_columns_round_trip_exactly_and_pick_the_expected_codes() {
        let block = robot_block(12_000, 100);
        assert!(same_bits(&block, &round_trip(&block)));
        let mut payload = Vec::new();
        encode_column(&block.columns[2], &mut payload);
        assert_eq!(payload[0], QUANTUM, "the force is a multiple of 1/40 N");
        assert_eq!(
            f64::from_le_bytes(payload[1..9].try_into().expect("8 bytes")),
            0.025
        );
        payload.clear();
        encode_column(&block.columns[4], &mut payload);
        assert_eq!(payload, [&[CONST][..], &0.0f64.to_le_bytes()].concat());
        let raw = block.encode().expect("TDB1").len();
        let compact = encode(&block).expect("TDB2").len();
        assert!(compact * 3 < raw, "{compact} bytes against {raw}");
    }

    #[test]
    fn special_values_round_trip_bit_for_bit() {
        let odd_nan = f64::from_bits(0x7ff8_dead_beef_0001);
        let block = Block {
            sample_type: SampleType::F64,
            first_sample: 7,
            columns: vec![
                vec![-0.0, 0.0, -0.0, 0.0],
                vec![f64::NAN, odd_nan, f64::INFINITY, f64::NEG_INFINITY],
                vec![f64::MIN_POSITIVE / 4.0, -f64::MAX, f64::MAX, 1e-310],
                vec![0.025, -0.0, 0.05, 0.0],
                vec![-0.0, -0.025, 0.0, -0.0],
                vec![odd_nan; 4],
            ],
        };
        assert!(same_bits(&block, &round_trip(&block)));
    }

    #[test]
    fn f32_blocks_keep_their_rounding_and_type() {
        let mut block = robot_block(0, 50);
        block.sample_type = SampleType::F32;
        let back = round_trip(&block);
        assert_eq!(back.sample_type, SampleType::F32);
        for (a, b) in block
            .columns
            .iter()
            .flatten()
            .zip(back.columns.iter().flatten())
        {
            assert_eq!(f64::from(*a as f32).to_bits(), b.to_bits());
        }
    }

    #[test]
    fn the_same_block_always_encodes_to_the_same_bytes() {
        let block = robot_block(500, 100);
        assert_eq!(encode(&block).expect("a"), encode(&block).expect("b"));
    }

    #[test]
    fn corrupt_blocks_are_refused_not_decoded() {
        let bytes = encode(&robot_block(0, 100)).expect("encodes");
        for cut in [HEADER_LEN, HEADER_LEN + 3, bytes.len() - 1] {
            assert!(Block::decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0x55;
        assert!(Block::decode(&flipped).is_err());
        // The header's shape must match the payload.
        let mut wrong_shape = bytes;
        wrong_shape[8] = 99;
        assert!(Block::decode(&wrong_shape).is_err());
    }

    proptest! {
        #[test]
        fn any_f64_columns_round_trip_bit_for_bit(
            bits in proptest::collection::vec(proptest::collection::vec(any::<u64>(), 40), 1..5),
            first in any::<u64>(),
        ) {
            let block = Block {
                sample_type: SampleType::F64,
                first_sample: first,
                columns: bits.iter().map(|c| c.iter().map(|b| f64::from_bits(*b)).collect()).collect(),
            };
            prop_assert!(same_bits(&block, &round_trip(&block)));
        }

        #[test]
        fn quantised_and_smooth_columns_round_trip_bit_for_bit(
            counts in proptest::collection::vec(-100_000i64..100_000, 1..300),
            q in prop_oneof![Just(0.001), Just(0.025), Just(std::f64::consts::TAU / 1_048_576.0), 1e-9f64..10.0],
            a in -1.0f64..1.0,
            w in 0.0f64..50.0,
        ) {
            let n = counts.len();
            let block = Block {
                sample_type: SampleType::F64,
                first_sample: 0,
                columns: vec![
                    counts.iter().map(|&k| k as f64 * q).collect(),
                    (0..n).map(|i| a * (w * i as f64 * 1e-3).sin()).collect(),
                    (0..n).map(|i| (counts[i] as f64 * q).sin()).collect(),
                ],
            };
            prop_assert!(same_bits(&block, &round_trip(&block)));
        }
    }
}
