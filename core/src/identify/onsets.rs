//! Absorbed energy (3.7, 4.34–4.35) and perturbation onsets from its rising edges (3.3).

use crate::error::{Result, non_negative, positive};
use serde::{Deserialize, Serialize};

/// Power absorbed by the therapist's arm, `−f ẏ` (the integrand of 3.7), W. `f_n` is the force
/// applied by the therapist on the handle, `v_m_s` the handle velocity.
pub fn absorbed_power_w(f_n: &[f64], v_m_s: &[f64]) -> Vec<f64> {
    let mut out = Vec::new();
    absorbed_power_into(f_n, v_m_s, &mut out);
    out
}

/// [`absorbed_power_w`] appended to `out`.
pub(crate) fn absorbed_power_into(f_n: &[f64], v_m_s: &[f64], out: &mut Vec<f64>) {
    out.extend(f_n.iter().zip(v_m_s).map(|(f, v)| -f * v));
}

/// Absorbed energy `E(t_i) = Σ_{j≤i} −f_j ẏ_j / f_s` (3.7 as a running rectangle sum, the
/// same discretisation as the peer's `cumsum(power) / fs`), J.
pub fn absorbed_energy_j(power_w: &[f64], sample_rate_hz: f64) -> Vec<f64> {
    let mut out = Vec::new();
    absorbed_energy_into(power_w, sample_rate_hz, &mut out);
    out
}

/// [`absorbed_energy_j`] appended to `out`.
fn absorbed_energy_into(power_w: &[f64], sample_rate_hz: f64, out: &mut Vec<f64>) {
    let mut acc = 0.0;
    out.extend(power_w.iter().map(|p| {
        acc += p / sample_rate_hz;
        acc
    }));
}

/// The onset rule. An onset is a sample `i` (of the *filtered* signals) where
/// 1. the absorbed power turns positive: `P[i] > 0 ≥ P[i−1]` (Ė of 3.7 becomes positive);
/// 2. the energy keeps rising for `settle_s`: `P[j] ≥ 0` for `j ∈ (i, i + settle]`;
/// 3. the energy rises by at least `min_rise_j` within `look_ahead_s`:
///    `E[i + look] − E[i] ≥ min_rise_j` (this, on 5 Hz filtered signals, is what rejects the
///    ripple of sensor noise and postural sway: a ripple absorbs micro-joules);
/// 4. it is at least `refractory_s` after the previous onset (a push is one perturbation, and
///    3.3 bounds T_w by 1 s, the time the next perturbation may come).
///
/// Samples are scanned in order; `i` must leave `look` samples after it. The defaults
/// (2 mJ, 300 ms, 50 ms, 0.9 s) are those of the peer implementation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OnsetRule {
    pub min_rise_j: f64,
    pub look_ahead_s: f64,
    pub settle_s: f64,
    pub refractory_s: f64,
}

impl Default for OnsetRule {
    fn default() -> Self {
        Self {
            min_rise_j: 0.002,
            look_ahead_s: 0.3,
            settle_s: 0.05,
            refractory_s: 0.9,
        }
    }
}

impl OnsetRule {
    fn validate(&self) -> Result<()> {
        non_negative("onset.min_rise_j", self.min_rise_j)?;
        positive("onset.look_ahead_s", self.look_ahead_s)?;
        non_negative("onset.settle_s", self.settle_s)?;
        non_negative("onset.refractory_s", self.refractory_s)?;
        Ok(())
    }

    /// Onset sample indices for the absorbed power `power_w` at `sample_rate_hz`.
    pub fn detect(&self, power_w: &[f64], sample_rate_hz: f64) -> Result<Vec<usize>> {
        self.validate()?;
        positive("sample_rate_hz", sample_rate_hz)?;
        let mut energy = super::scratch::take(power_w.len());
        absorbed_energy_into(power_w, sample_rate_hz, &mut energy);
        let n = energy.len();
        let look = (self.look_ahead_s * sample_rate_hz) as usize;
        let settle = (self.settle_s * sample_rate_hz) as usize;
        let skip = ((self.refractory_s * sample_rate_hz) as usize).max(1);
        let mut out = Vec::new();
        let mut i = 1;
        while i + look < n {
            if power_w[i] > 0.0 && power_w[i - 1] <= 0.0 {
                let end = (i + settle).min(n);
                let rising = power_w[i + 1..end].iter().all(|&p| p >= 0.0);
                if rising && energy[i + look] - energy[i] >= self.min_rise_j {
                    out.push(i);
                    i += skip;
                    continue;
                }
            }
            i += 1;
        }
        super::scratch::give(energy);
        Ok(out)
    }
}
