//! How a patient is doing, session by session (issue 13, item 3): the figures of one TOOL
//! session computed from its recording ([`PracticeScan`]) — pushes, tracking error, peak hand
//! force — and the week arithmetic of adherence. The TIL side (identified M, B, K with their
//! intervals) is read as stored.
//!
//! Owns: the figures' definitions. Must not touch: SQL, HTTP.

use lar_core::cases::channels;

use crate::recording::Block;

/// A push starts when the hand force (norm over the task's axes) rises to this (N)…
pub const PUSH_ON_N: f64 = 5.0;
/// …and ends when it falls back to this (hysteresis, so sensor noise is not counted).
pub const PUSH_OFF_N: f64 = 2.0;

/// The columns a TOOL recording's figures need, per task axis.
#[derive(Debug, Clone)]
pub struct Columns {
    pub position: Vec<usize>,
    pub target: Vec<usize>,
    pub force: Vec<usize>,
}

impl Columns {
    /// Find `<a>_m`, `target_<a>_m` and `f<a>_n` for each of `axes` in `names`, or the first
    /// missing channel's name.
    pub fn find(names: &[String], axes: &[String]) -> Result<Self, String> {
        let find = |n: String| names.iter().position(|c| *c == n).ok_or(n);
        let mut out = Self {
            position: Vec::new(),
            target: Vec::new(),
            force: Vec::new(),
        };
        for a in axes {
            out.position.push(find(channels::position(a))?);
            out.target.push(find(channels::target(a))?);
            out.force.push(find(channels::force(a))?);
        }
        Ok(out)
    }
}

/// The figures of one TOOL session's recording.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PracticeFigures {
    /// Samples in the recording.
    pub samples: u64,
    pub pushes: u64,
    /// |position − reference| (norm over the axes) after each loop start's handover, m.
    pub tracking_rms_m: f64,
    pub tracking_max_m: f64,
    /// Largest hand-force norm, N.
    pub peak_force_n: f64,
}

/// One pass over a TOOL recording's blocks, in sequence order.
#[derive(Debug, Clone)]
pub struct PracticeScan {
    columns: Columns,
    handover_samples: u64,
    next_index: Option<u64>,
    segment_start: u64,
    pushing: bool,
    sum_sq: f64,
    n_tracked: u64,
    figures: PracticeFigures,
}

impl PracticeScan {
    /// `handover_samples`: samples after each loop start left out of the tracking error (the
    /// phase-start blend, `lar_core::control::HANDOVER_S` at the recording's rate).
    pub fn new(columns: Columns, handover_samples: u64) -> Self {
        Self {
            columns,
            handover_samples,
            next_index: None,
            segment_start: 0,
            pushing: false,
            sum_sq: 0.0,
            n_tracked: 0,
            figures: PracticeFigures::default(),
        }
    }

    pub fn push_block(&mut self, block: &Block) {
        if self.next_index != Some(block.first_sample) {
            self.segment_start = block.first_sample;
        }
        let n = block.columns.first().map_or(0, Vec::len);
        let col = |c: usize, i: usize| block.columns.get(c).and_then(|v| v.get(i)).copied();
        for i in 0..n {
            let index = block.first_sample + i as u64;
            let mut f2 = 0.0;
            let mut e2 = 0.0;
            for k in 0..self.columns.force.len() {
                let f = col(self.columns.force[k], i).unwrap_or(f64::NAN);
                let e = col(self.columns.position[k], i).unwrap_or(f64::NAN)
                    - col(self.columns.target[k], i).unwrap_or(f64::NAN);
                f2 += f * f;
                e2 += e * e;
            }
            let f = f2.sqrt();
            if f.is_finite() {
                self.figures.peak_force_n = self.figures.peak_force_n.max(f);
                if !self.pushing && f >= PUSH_ON_N {
                    self.pushing = true;
                    self.figures.pushes += 1;
                } else if self.pushing && f <= PUSH_OFF_N {
                    self.pushing = false;
                }
            }
            let e = e2.sqrt();
            if e.is_finite() && index - self.segment_start >= self.handover_samples {
                self.sum_sq += e2;
                self.n_tracked += 1;
                self.figures.tracking_max_m = self.figures.tracking_max_m.max(e);
            }
        }
        self.figures.samples += n as u64;
        self.next_index = Some(block.first_sample + n as u64);
    }

    pub fn finish(mut self) -> PracticeFigures {
        if self.n_tracked > 0 {
            self.figures.tracking_rms_m = (self.sum_sq / self.n_tracked as f64).sqrt();
        }
        self.figures
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::SampleType;

    #[test]
    fn pushes_tracking_and_peak_force_from_a_known_recording() {
        let names: Vec<String> = ["t_s", "y_m", "fy_n", "target_y_m", "shaping"]
            .map(str::to_owned)
            .to_vec();
        let cols = Columns::find(&names, &["y".to_owned()]).expect("channels");
        // 3 s at 1 kHz: three 8 N pushes; the position lags the reference by 0.1 mm, except
        // 0.5 mm during the first 500 samples (the handover, left out).
        let n = 3000;
        let mut block = Block {
            sample_type: SampleType::F64,
            first_sample: 0,
            columns: vec![vec![0.0; n]; 5],
        };
        for i in 0..n {
            let t = i as f64 * 1e-3;
            let phase = t % 1.0;
            block.columns[2][i] = if (0.3..0.6).contains(&phase) {
                8.0
            } else {
                0.5
            };
            block.columns[3][i] = 0.001;
            block.columns[1][i] = if i < 500 { 0.0015 } else { 0.0011 };
        }
        let mut scan = PracticeScan::new(cols, 500);
        scan.push_block(&block);
        let f = scan.finish();
        assert_eq!(f.samples, 3000);
        assert_eq!(f.pushes, 3);
        assert!((f.peak_force_n - 8.0).abs() < 1e-12);
        assert!((f.tracking_max_m - 1e-4).abs() < 1e-12, "{f:?}");
        assert!((f.tracking_rms_m - 1e-4).abs() < 1e-12);
        let missing = Columns::find(&names, &["x".to_owned()]).expect_err("no x");
        assert_eq!(missing, "x_m");
    }
}
