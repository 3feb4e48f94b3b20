//! `--record FILE.csv`: a non-RT writer thread that drains the telemetry ring into the CSV
//! `lar identify` reads — `t,y,fy` (1-DOF) or `t,x,y,fx,fy` (2-DOF): `t` the nominal sample
//! time (s, from the first sample), positions relative to the task zero (m), forces from the F/T
//! sensor (N; on the master, the force **by the therapist on the handle**).
//!
//! The hot path only pushes `Copy` samples into the ring; this thread does all formatting and
//! I/O. Rows go to `FILE.csv.partial`; on [`Recorder::finish`] the ring is drained, the file
//! flushed and synced, then renamed to `FILE.csv`, so a reader never sees a partial row or a
//! half-written file. Samples the ring dropped (full) are counted and reported.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use super::Sample;
use crate::error::AgentError;
use crate::rt::buffers::TelemetryRx;

/// What a finished recording wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordSummary {
    pub path: PathBuf,
    pub rows: u64,
    /// Samples the loop could not enqueue (ring full).
    pub dropped: u64,
}

#[derive(Debug)]
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<u64, AgentError>>,
    path: PathBuf,
    partial: PathBuf,
    samples: TelemetryRx<Sample>,
}

fn io_err(path: &Path, e: std::io::Error) -> AgentError {
    AgentError::io_at("record", path.display(), e)
}

fn write_row(out: &mut impl Write, n_dof: usize, t0: f64, s: &Sample) -> std::io::Result<()> {
    let t = s.t_s - t0;
    if n_dof == 1 {
        writeln!(out, "{t:.6},{:.9},{:.6}", s.position_m[0], s.force_n[0])
    } else {
        writeln!(
            out,
            "{t:.6},{:.9},{:.9},{:.6},{:.6}",
            s.position_m[0], s.position_m[1], s.force_n[0], s.force_n[1]
        )
    }
}

impl Recorder {
    /// Start the writer thread on `samples` (the cycle's telemetry ring).
    pub fn start(
        path: &Path,
        n_dof: usize,
        samples: TelemetryRx<Sample>,
    ) -> Result<Self, AgentError> {
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        let file = File::create(&partial).map_err(|e| io_err(&partial, e))?;
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, rx, p2) = (stop.clone(), samples.clone(), partial.clone());
        let thread = std::thread::Builder::new()
            .name("tandem-record".into())
            .spawn(move || -> Result<u64, AgentError> {
                let mut out = BufWriter::with_capacity(1 << 16, file);
                let header = if n_dof == 1 { "t,y,fy" } else { "t,x,y,fx,fy" };
                writeln!(out, "{header}").map_err(|e| io_err(&p2, e))?;
                let mut rows = 0u64;
                let mut t0 = None;
                loop {
                    // Read the flag before draining: after it is seen, one more full drain.
                    let stopping = stop2.load(Ordering::SeqCst);
                    while let Some(s) = rx.pop() {
                        let t0 = *t0.get_or_insert(s.t_s);
                        write_row(&mut out, n_dof, t0, &s).map_err(|e| io_err(&p2, e))?;
                        rows += 1;
                    }
                    if stopping {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                out.flush().map_err(|e| io_err(&p2, e))?;
                let file = out.into_inner().map_err(|e| io_err(&p2, e.into_error()))?;
                file.sync_all().map_err(|e| io_err(&p2, e))?;
                Ok(rows)
            })
            .map_err(AgentError::spawn("record writer"))?;
        Ok(Self {
            stop,
            thread,
            path: path.to_owned(),
            partial,
            samples,
        })
    }

    /// Call after the loop has ended: drain, flush, sync, rename.
    pub fn finish(self) -> Result<RecordSummary, AgentError> {
        self.stop.store(true, Ordering::SeqCst);
        let rows = self
            .thread
            .join()
            .map_err(|_| AgentError::Panicked("record writer"))??;
        std::fs::rename(&self.partial, &self.path).map_err(|e| io_err(&self.path, e))?;
        Ok(RecordSummary {
            path: self.path,
            rows,
            dropped: self.samples.dropped(),
        })
    }
}
