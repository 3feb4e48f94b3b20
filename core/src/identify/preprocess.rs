//! Preprocessing of 3.3 / 4.3: Savitzky-Golay smoothing (order 6, 101 samples), zero-phase
//! Butterworth low-pass (order 5, 5 Hz), then central differences for velocity and acceleration.

use super::scratch;
use crate::error::{LarError, Result};
use crate::signal::{Butterworth, SavitzkyGolay, gradient_into};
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

    /// Keep the buffers for the next identification on this thread (see [`scratch`]).
    pub(crate) fn recycle(self) {
        for v in [self.p_m, self.v_m_s, self.a_m_s2, self.f_n] {
            scratch::give(v);
        }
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
        // The two channels are independent: each smoothed and low-passed on its own thread of
        // rayon's pool (the Butterworth passes of one channel already fill the SIMD lanes).
        // The buffers are taken here, on the calling thread, so that they return to its
        // scratch whichever thread filled them. The position's error is reported first.
        // The smoothing writes between the low-pass's margins, which filters in place.
        let (n, pad) = (p_m.len(), bw.padlen());
        let channel = |x: &[f64], mut buf: Vec<f64>, field| {
            buf.resize(n + 2 * pad, 0.0);
            sg.apply_into(x, &mut buf[pad..pad + n])
                .and_then(|()| bw.filtfilt_between_margins(&mut buf))
                .map_err(rename(field))
                .map(|()| buf)
        };
        let (p_buf, f_buf) = (scratch::take(n + 2 * pad), scratch::take(n + 2 * pad));
        let (p, f) = rayon::join(
            || channel(p_m, p_buf, "position"),
            || channel(f_n, f_buf, "force"),
        );
        let (p, f) = (p?, f?);
        let dt_s = 1.0 / sample_rate_hz;
        let (mut v, mut a) = (scratch::take(n), scratch::take(n));
        v.resize(n, 0.0);
        gradient_into(&p, dt_s, &mut v);
        a.resize(n, 0.0);
        gradient_into(&v, dt_s, &mut a);
        Ok(Kinematics {
            sample_rate_hz,
            p_m: p,
            v_m_s: v,
            a_m_s2: a,
            f_n: f,
        })
    }
}
