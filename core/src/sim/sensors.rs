//! Sensors: a force/torque transducer axis (Gaussian noise, then quantisation to its resolution)
//! and a joint encoder (quantised angle, reported as the Cartesian coordinate `L sin θ`).

use crate::error::{Result, non_negative, positive};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// One axis of an ATI Gamma-like F/T transducer.
#[derive(Debug, Clone)]
pub struct ForceSensor {
    pub noise_rms_n: f64,
    /// Quantum of the reading, N (0 disables quantisation).
    pub resolution_n: f64,
    rng: ChaCha8Rng,
}

impl ForceSensor {
    pub fn new(noise_rms_n: f64, resolution_n: f64, rng: ChaCha8Rng) -> Result<Self> {
        Ok(Self {
            noise_rms_n: non_negative("sensors.force_noise_rms_n", noise_rms_n)?,
            resolution_n: non_negative("sensors.force_resolution_n", resolution_n)?,
            rng,
        })
    }

    /// A reading of the true force `f_n`.
    pub fn measure(&mut self, f_n: f64) -> f64 {
        let w: f64 = StandardNormal.sample(&mut self.rng);
        let noisy = f_n + self.noise_rms_n * w;
        if self.resolution_n > 0.0 {
            (noisy / self.resolution_n).round() * self.resolution_n
        } else {
            noisy
        }
    }
}

/// A joint encoder on a link of length `link_m` whose tip moves along the recorded axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoder {
    pub counts_per_rev: f64,
    pub link_m: f64,
}

impl Encoder {
    pub fn new(counts_per_rev: f64, link_m: f64) -> Result<Self> {
        Ok(Self {
            counts_per_rev: positive("sensors.encoder_counts_per_rev", counts_per_rev)?,
            link_m: positive("sensors.encoder_link_m", link_m)?,
        })
    }

    /// The Cartesian step of one count near θ = 0, m.
    pub fn resolution_m(&self) -> f64 {
        self.link_m * std::f64::consts::TAU / self.counts_per_rev
    }

    /// The reported coordinate for the true coordinate `y_m` (both relative to the joint zero).
    pub fn measure(&self, y_m: f64) -> f64 {
        let theta = (y_m / self.link_m).clamp(-1.0, 1.0).asin();
        let count = (theta * self.counts_per_rev / std::f64::consts::TAU).round();
        self.link_m * (count * std::f64::consts::TAU / self.counts_per_rev).sin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::component_rng;

    #[test]
    fn force_sensor_noise_has_the_requested_rms_and_quantum() {
        let mut s = ForceSensor::new(0.05, 0.025, component_rng(3, 0)).expect("valid");
        let n = 20_000;
        let readings: Vec<f64> = (0..n).map(|_| s.measure(1.0)).collect();
        for r in &readings {
            let q = r / 0.025;
            assert!((q - q.round()).abs() < 1e-9);
        }
        let mean = readings.iter().sum::<f64>() / n as f64;
        let rms = (readings.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 1.0).abs() < 0.003);
        // Noise 0.05 plus uniform quantisation 0.025/√12.
        let expect = (0.05f64.powi(2) + 0.025f64.powi(2) / 12.0).sqrt();
        assert!((rms - expect).abs() < 0.003, "rms {rms}");
    }

    #[test]
    fn encoder_error_is_within_half_a_count() {
        let e = Encoder::new(4096.0, 0.267).expect("valid");
        for i in 0..1000 {
            let y = -0.02 + 4e-5 * i as f64;
            assert!((e.measure(y) - y).abs() <= 0.5 * e.resolution_m() * 1.001);
        }
    }
}
