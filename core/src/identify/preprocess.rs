//! Preprocessing of 3.3 / 4.3: Savitzky-Golay smoothing (order 6, 101 samples), zero-phase
//! Butterworth low-pass (order 5, 5 Hz), then central differences for velocity and acceleration.

use crate::error::{LarError, Result};
use crate::signal::{Butterworth, SavitzkyGolay, gradient};
use serde::{Deserialize, Serialize};

/// The filter settings; [`Default`] is the thesis's (3.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Preprocess {
    pub savgol_window: usize,
    pub savgol_order: usize,
    pub butter_order: usize,
    pub cutoff_hz: f64,
}

impl Default for Preprocess {
    fn default() -> Self {
        Self {
            savgol_window: 101,
            savgol_order: 6,
            butter_order: 5,
            cutoff_hz: 5.0,
        }
    }
}

/// Filtered position, velocity, acceleration and force of one axis, at `sample_rate_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    pub sample_rate_hz: f64,
    pub p_m: Vec<f64>,
    pub v_m_s: Vec<f64>,
    pub a_m_s2: Vec<f64>,
    /// Force applied by the therapist on the handle, filtered, N.
    pub f_n: Vec<f64>,
}

impl Kinematics {
    pub fn len(&self) -> usize {
        self.p_m.len()
    }

    pub fn is_empty(&self) -> bool {
        self.p_m.is_empty()
    }
}

impl Preprocess {
    /// Filter position `p_m` and force `f_n` identically (so any linear relation between them
    /// survives) and differentiate the position twice (np.gradient).
    pub fn apply(&self, p_m: &[f64], f_n: &[f64], sample_rate_hz: f64) -> Result<Kinematics> {
        crate::error::positive("sample_rate_hz", sample_rate_hz)?;
        if p_m.len() != f_n.len() {
            return Err(LarError::invalid(
                "force",
                format!("has {} samples, position has {}", f_n.len(), p_m.len()),
            ));
        }
        let sg = SavitzkyGolay::new(self.savgol_window, self.savgol_order)?;
        let bw = Butterworth::lowpass(self.butter_order, self.cutoff_hz, sample_rate_hz)?;
        let rename = |field: &'static str| {
            move |e: LarError| match e {
                LarError::Invalid { reason, .. } => LarError::invalid(field, reason),
                other => other,
            }
        };
        let one = |x: &[f64], field: &'static str| -> Result<Vec<f64>> {
            let smoothed = sg.apply(x).map_err(rename(field))?;
            bw.filtfilt(&smoothed).map_err(rename(field))
        };
        // The two channels are independent: filtered in parallel on rayon's pool (bit-identical
        // to one after the other; the position's error is reported first either way).
        let (p, f) = rayon::join(|| one(p_m, "position"), || one(f_n, "force"));
        let (p, f) = (p?, f?);
        let dt_s = 1.0 / sample_rate_hz;
        let v = gradient(&p, dt_s);
        let a = gradient(&v, dt_s);
        Ok(Kinematics {
            sample_rate_hz,
            p_m: p,
            v_m_s: v,
            a_m_s2: a,
            f_n: f,
        })
    }
}
