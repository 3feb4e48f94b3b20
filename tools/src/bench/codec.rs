//! `tandem bench-codec`: the stored telemetry block codec (`server::recording::codec`) on the
//! blocks of a finished database. Every block is decoded, re-encoded raw (`TDB1`) and compact
//! (`TDB2`), and the compact bytes decoded again and compared bit for bit with the original
//! values (a mismatch fails the run). Then `repeat` timed passes encode all blocks compactly
//! and `repeat` decode them; the median pass of each is reported as samples (rows of all
//! channels) and values per second. Single-threaded, in this process.
//!
//! Owns the measurement and its report; reads the database only through `server::db`.

use std::time::Instant;

use anyhow::{Context, bail};
use serde::Serialize;
use server::db;
use server::recording::Block;

use crate::cli::BenchCodecArgs;

#[derive(Debug, Clone, Serialize)]
pub struct CodecReport {
    pub database: String,
    pub blocks: usize,
    pub samples: u64,
    pub values: u64,
    /// Block bytes per sample as found in the database (whatever encoding it holds).
    pub stored_bytes_per_sample: f64,
    pub raw_bytes_per_sample: f64,
    pub compact_bytes_per_sample: f64,
    /// `raw / compact`.
    pub ratio: f64,
    pub encode_samples_per_s: f64,
    pub decode_samples_per_s: f64,
    pub decode_values_per_s: f64,
    /// Every block's compact encoding decoded to the original bits.
    pub bit_exact: bool,
}

impl CodecReport {
    pub fn table(&self) -> String {
        format!(
            "bench-codec: {} blocks, {} samples ({} values) from {}\n\
             bytes/sample             stored {:.2}  raw TDB1 {:.2}  compact TDB2 {:.2}  ({:.2}× smaller than raw)\n\
             encode TDB2              {:.1} M samples/s\n\
             decode TDB2              {:.1} M samples/s = {:.1} M values/s\n\
             bit-exact round trip     {}\n",
            self.blocks,
            self.samples,
            self.values,
            self.database,
            self.stored_bytes_per_sample,
            self.raw_bytes_per_sample,
            self.compact_bytes_per_sample,
            self.ratio,
            self.encode_samples_per_s / 1e6,
            self.decode_samples_per_s / 1e6,
            self.decode_values_per_s / 1e6,
            self.bit_exact
        )
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

pub async fn run(args: &BenchCodecArgs) -> anyhow::Result<CodecReport> {
    // `db::connect` creates a missing database: refuse one that is not there instead of
    // leaving an empty file behind.
    let file = args
        .database
        .strip_prefix("sqlite://")
        .or_else(|| args.database.strip_prefix("sqlite:"))
        .map(|rest| rest.split('?').next().unwrap_or(rest))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "--database must be a sqlite:// URL, got {:?}",
                args.database
            )
        })?;
    if !std::path::Path::new(file).is_file() {
        bail!("--database {}: no such database file", args.database);
    }
    let pool = db::connect(&args.database).await?;
    let stored = db::recordings::all_block_data(&pool)
        .await
        .context("reading the blocks")?;
    pool.close().await;
    if stored.is_empty() {
        bail!("{} holds no recording blocks", args.database);
    }
    let mut blocks = Vec::with_capacity(stored.len());
    let (mut samples, mut values, mut stored_bytes, mut raw, mut compact) = (0u64, 0u64, 0, 0, 0);
    let mut encoded = Vec::with_capacity(stored.len());
    for data in &stored {
        let block = Block::decode(data).context("a stored block does not decode")?;
        let n = block.n_samples() as u64;
        samples += n;
        values += n * block.columns.len() as u64;
        stored_bytes += data.len();
        raw += block.encode()?.len();
        let c = block.encode_compact()?;
        compact += c.len();
        let back = Block::decode(&c)?;
        let same = back.first_sample == block.first_sample
            && back.columns.len() == block.columns.len()
            && back
                .columns
                .iter()
                .flatten()
                .zip(block.columns.iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if !same {
            bail!(
                "block at sample {} does not round-trip bit for bit",
                block.first_sample
            );
        }
        encoded.push(c);
        blocks.push(block);
    }
    let repeat = args.repeat as usize;
    let mut encode_s = Vec::with_capacity(repeat);
    let mut decode_s = Vec::with_capacity(repeat);
    let mut sink = 0usize;
    for _ in 0..repeat {
        let t = Instant::now();
        for b in &blocks {
            sink = sink.wrapping_add(b.encode_compact()?.len());
        }
        encode_s.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        for c in &encoded {
            sink = sink.wrapping_add(Block::decode(c)?.n_samples());
        }
        decode_s.push(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(sink);
    let per_sample = |b: usize| b as f64 / samples as f64;
    let (enc, dec) = (median(encode_s), median(decode_s));
    Ok(CodecReport {
        database: args.database.clone(),
        blocks: blocks.len(),
        samples,
        values,
        stored_bytes_per_sample: per_sample(stored_bytes),
        raw_bytes_per_sample: per_sample(raw),
        compact_bytes_per_sample: per_sample(compact),
        ratio: raw as f64 / compact as f64,
        encode_samples_per_s: samples as f64 / enc,
        decode_samples_per_s: samples as f64 / dec,
        decode_values_per_s: values as f64 / dec,
        bit_exact: true,
    })
}
