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
        // The two channels' smoothing is independent: in parallel on rayon's pool. The
        // Butterworth recursions are latency-bound, so both channels are stepped in lockstep on
        // one thread instead, which overlaps their dependency chains (faster than one channel
        // per thread). Both bit-identical to one channel after the other; the position's error
        // is reported first either way.
        let (p_sg, f_sg) = rayon::join(
            || sg.apply(p_m).map_err(rename("position")),
            || sg.apply(f_n).map_err(rename("force")),
        );
        let (p_sg, f_sg) = (p_sg?, f_sg?);
        let [p, f] = bw
            .filtfilt_many([&p_sg, &f_sg])
            .map_err(|e| match e.field() {
                Some("x[1]") => rename("force")(e),
                _ => rename("position")(e),
            })?;
        drop((p_sg, f_sg));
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
