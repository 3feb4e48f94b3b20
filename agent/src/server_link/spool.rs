//! The disk spool of telemetry batches awaiting the server's ack. One file per batch,
//! `s{session:020}-q{seq:020}.tdtf` holding exactly the encoded frame, written once
//! (temporary file, `fsync`, rename, `fsync` of the directory) and deleted only when the
//! server acknowledged it. A per-session counter file `s{session:020}.next` (same atomic
//! write) keeps sequence numbers continuing after every batch was acked and the agent
//! restarted. Batches the server refused for good are moved to `rejected/`.
//!
//! Blocking file I/O: call from `spawn_blocking` (the link does). The index lock is held for
//! map updates only.

use std::collections::{BTreeSet, HashMap};
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use lar_core::protocol::link::TelemetryFrame;

/// Suggested spool limit: 1 GiB (about 12 h of 3 f64 channels at 1 kHz).
pub const DEFAULT_SPOOL_LIMIT_BYTES: u64 = 1 << 30;

/// (session id, batch sequence number).
pub type BatchKey = (i64, u64);

#[derive(Debug, Default)]
struct Index {
    pending: BTreeSet<BatchKey>,
    next_seq: HashMap<i64, u64>,
    bytes: u64,
}

/// A spool directory.
#[derive(Debug)]
pub struct Spool {
    dir: PathBuf,
    limit_bytes: u64,
    index: Mutex<Index>,
}

/// Why a batch was not spooled.
#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    #[error("spool full ({bytes} bytes of {limit})")]
    Full { bytes: u64, limit: u64 },
    #[error("spool I/O: {0}")]
    Io(#[from] io::Error),
    #[error("batch cannot be encoded: {0}")]
    Encode(#[from] lar_core::protocol::WireError),
}

fn batch_name(key: BatchKey) -> String {
    format!("s{:020}-q{:020}.tdtf", key.0, key.1)
}

fn parse_batch_name(name: &str) -> Option<BatchKey> {
    let rest = name.strip_prefix('s')?.strip_suffix(".tdtf")?;
    let (s, q) = rest.split_once("-q")?;
    Some((s.parse().ok()?, q.parse().ok()?))
}

fn parse_counter_name(name: &str) -> Option<i64> {
    name.strip_prefix('s')?.strip_suffix(".next")?.parse().ok()
}

fn sync_dir(dir: &Path) -> io::Result<()> {
    fs::File::open(dir)?.sync_all()
}

/// Write `bytes` to `dir/name` atomically and durably.
fn write_durable(dir: &Path, name: &str, bytes: &[u8]) -> io::Result<()> {
    let tmp = dir.join(format!("{name}.tmp"));
    {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    fs::rename(&tmp, dir.join(name))?;
    sync_dir(dir)
}

impl Spool {
    /// Open (creating) the spool at `dir`, indexing the batches a previous run left.
    pub fn open(dir: impl Into<PathBuf>, limit_bytes: u64) -> io::Result<Self> {
        let dir = dir.into();
        fs::create_dir_all(dir.join("rejected"))?;
        let mut index = Index::default();
        for entry in fs::read_dir(&dir)? {
            let entry = entry?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            if name.ends_with(".tmp") {
                // An interrupted write: never acknowledged, never sent complete.
                fs::remove_file(entry.path())?;
            } else if let Some(key) = parse_batch_name(name) {
                index.bytes += entry.metadata()?.len();
                index.pending.insert(key);
                let next = index.next_seq.entry(key.0).or_insert(0);
                *next = (*next).max(key.1 + 1);
            } else if let Some(session) = parse_counter_name(name) {
                let text = fs::read_to_string(entry.path())?;
                if let Ok(n) = text.trim().parse::<u64>() {
                    let next = index.next_seq.entry(session).or_insert(0);
                    *next = (*next).max(n);
                }
            }
        }
        Ok(Self {
            dir,
            limit_bytes,
            index: Mutex::new(index),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Index> {
        // A panic while holding this lock leaves the index consistent (single-field updates).
        self.index
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The sequence number the next batch of `session_id` gets.
    pub fn next_seq(&self, session_id: i64) -> u64 {
        self.lock().next_seq.get(&session_id).copied().unwrap_or(0)
    }

    /// Give `frame` the session's next sequence number, and write it durably. Returns its key.
    pub fn append(&self, frame: &mut TelemetryFrame) -> Result<BatchKey, SpoolError> {
        let seq = self.next_seq(frame.session_id);
        frame.seq = seq;
        let bytes = frame.encode()?;
        {
            let idx = self.lock();
            if idx.bytes + bytes.len() as u64 > self.limit_bytes {
                return Err(SpoolError::Full {
                    bytes: idx.bytes,
                    limit: self.limit_bytes,
                });
            }
        }
        let key = (frame.session_id, seq);
        write_durable(&self.dir, &batch_name(key), &bytes)?;
        write_durable(
            &self.dir,
            &format!("s{:020}.next", key.0),
            (seq + 1).to_string().as_bytes(),
        )?;
        let mut idx = self.lock();
        idx.pending.insert(key);
        idx.bytes += bytes.len() as u64;
        idx.next_seq.insert(key.0, seq + 1);
        Ok(key)
    }

    /// Spooled batches in (session, seq) order.
    pub fn pending(&self) -> Vec<BatchKey> {
        self.lock().pending.iter().copied().collect()
    }

    /// Up to `n` spooled batches in order, skipping those in `skip`.
    pub fn next_unsent(&self, skip: &BTreeSet<BatchKey>, n: usize) -> Vec<BatchKey> {
        self.lock()
            .pending
            .iter()
            .filter(|k| !skip.contains(k))
            .take(n)
            .copied()
            .collect()
    }

    pub fn len(&self) -> usize {
        self.lock().pending.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lock().pending.is_empty()
    }

    /// Bytes of spooled batches.
    pub fn bytes(&self) -> u64 {
        self.lock().bytes
    }

    /// The encoded frame of a spooled batch.
    pub fn read(&self, key: BatchKey) -> io::Result<Vec<u8>> {
        fs::read(self.dir.join(batch_name(key)))
    }

    fn forget(&self, key: BatchKey, len: u64) -> bool {
        let mut idx = self.lock();
        let had = idx.pending.remove(&key);
        if had {
            idx.bytes = idx.bytes.saturating_sub(len);
        }
        had
    }

    /// The server committed `key`: delete it. `false` if it was not spooled (a repeated ack).
    pub fn ack(&self, key: BatchKey) -> io::Result<bool> {
        let path = self.dir.join(batch_name(key));
        let len = match fs::metadata(&path) {
            Ok(m) => m.len(),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                self.forget(key, 0);
                return Ok(false);
            }
            Err(e) => return Err(e),
        };
        fs::remove_file(&path)?;
        sync_dir(&self.dir)?;
        Ok(self.forget(key, len))
    }

    /// The server refused `key` for good: keep it in `rejected/` for inspection, never resend.
    pub fn reject(&self, key: BatchKey) -> io::Result<bool> {
        let name = batch_name(key);
        let path = self.dir.join(&name);
        let len = match fs::metadata(&path) {
            Ok(m) => m.len(),
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(self.forget(key, 0)),
            Err(e) => return Err(e),
        };
        fs::rename(&path, self.dir.join("rejected").join(name))?;
        sync_dir(&self.dir)?;
        Ok(self.forget(key, len))
    }
}
