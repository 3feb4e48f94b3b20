//! Sensor models shared by the session generators and the simulated robots: a force/torque
//! transducer axis (Gaussian noise, quantisation to its resolution, saturation at its range), a
//! joint encoder (angle quantised to its resolution), the same encoder read as a Cartesian
//! coordinate `L·sin θ`, and amplifier torque saturation. Deterministic: each stochastic sensor
//! owns its ChaCha stream. No I/O.

use crate::error::{LarError, Result, non_negative, positive};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Incremental joint encoder: the reading is the true angle rounded to a multiple of the
/// resolution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointEncoder {
    pub resolution_rad: f64,
}

impl JointEncoder {
    /// Motoman SIA5F joint (absolute 17-bit motor encoder behind a ~1:8 gear): about
    /// 2π/2²⁰ rad at the joint, i.e. 1.6 µm at 0.267 m.
    pub const MOTOMAN: Self = Self {
        resolution_rad: std::f64::consts::TAU / 1_048_576.0,
    };
    /// Quanser rehabilitation robot: motor encoders of 20 000 counts/rev (×4 quadrature) behind
    /// a capstan reduction taken as 8:1 (an assumption; the thesis gives no figure), about
    /// 3.9e-5 rad at the link (10 µm at 0.267 m).
    pub const QUANSER: Self = Self {
        resolution_rad: std::f64::consts::TAU / 160_000.0,
    };

    /// An encoder of `counts_per_rev` counts per joint revolution. Errors name `field`.
    pub fn from_counts_per_rev(field: &str, counts_per_rev: f64) -> Result<Self> {
        Ok(Self {
            resolution_rad: std::f64::consts::TAU / positive(field, counts_per_rev)?,
        })
    }

    /// Quantised reading of `theta_rad`. Pure math.
    pub fn read(&self, theta_rad: f64) -> f64 {
        (theta_rad / self.resolution_rad).round() * self.resolution_rad
    }

    /// Quantised reading of both joints.
    pub fn read2(&self, theta_rad: [f64; 2]) -> [f64; 2] {
        [self.read(theta_rad[0]), self.read(theta_rad[1])]
    }
}

/// A joint encoder on a link of length `link_m` whose tip moves along the recorded axis: reports
/// the Cartesian coordinate `L·sin θ` of the quantised angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisEncoder {
    pub joint: JointEncoder,
    pub link_m: f64,
}

impl AxisEncoder {
    pub fn new(counts_per_rev: f64, link_m: f64) -> Result<Self> {
        Ok(Self {
            joint: JointEncoder::from_counts_per_rev(
                "sensors.encoder_counts_per_rev",
                counts_per_rev,
            )?,
            link_m: positive("sensors.encoder_link_m", link_m)?,
        })
    }

    /// The Cartesian step of one count near θ = 0, m.
    pub fn resolution_m(&self) -> f64 {
        self.link_m * self.joint.resolution_rad
    }

    /// The reported coordinate for the true coordinate `y_m` (both relative to the joint zero).
    pub fn measure(&self, y_m: f64) -> f64 {
        let theta = (y_m / self.link_m).clamp(-1.0, 1.0).asin();
        self.link_m * self.joint.read(theta).sin()
    }
}

/// Force/torque sensor axis: additive white Gaussian noise, quantisation, saturation at the
/// range. Deterministic under its RNG.
#[derive(Debug, Clone)]
pub struct ForceSensor {
    pub noise_std_n: f64,
    /// Quantum of the reading, N (0 disables quantisation).
    pub resolution_n: f64,
    /// Saturation `|f| ≤ range_n` (may be infinite).
    pub range_n: f64,
    rng: ChaCha8Rng,
}

impl ForceSensor {
    /// ATI Gamma SI-130-10-like: resolution 1/40 N, range ±130 N (Fx, Fy), noise 0.05 N rms.
    pub fn ati_gamma(seed: u64) -> Self {
        Self {
            noise_std_n: 0.05,
            resolution_n: 1.0 / 40.0,
            range_n: 130.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Validated sensor seeded with `seed`. Errors name `force_sensor.*`.
    pub fn new(noise_std_n: f64, resolution_n: f64, range_n: f64, seed: u64) -> Result<Self> {
        Self::with_rng(
            noise_std_n,
            resolution_n,
            range_n,
            ChaCha8Rng::seed_from_u64(seed),
        )
    }

    /// Validated sensor drawing from `rng` (e.g. [`crate::sim::component_rng`]).
    pub fn with_rng(
        noise_std_n: f64,
        resolution_n: f64,
        range_n: f64,
        rng: ChaCha8Rng,
    ) -> Result<Self> {
        non_negative("force_sensor.noise_std_n", noise_std_n)?;
        non_negative("force_sensor.resolution_n", resolution_n)?;
        if range_n.is_nan() || range_n <= 0.0 {
            return Err(LarError::invalid(
                "force_sensor.range_n",
                format!("must be > 0 (infinite allowed), got {range_n}"),
            ));
        }
        Ok(Self {
            noise_std_n,
            resolution_n,
            range_n,
            rng,
        })
    }

    /// One reading of a true force component (N).
    pub fn read(&mut self, force_n: f64) -> f64 {
        let n: f64 = StandardNormal.sample(&mut self.rng);
        let noisy = force_n + self.noise_std_n * n;
        let q = if self.resolution_n > 0.0 {
            (noisy / self.resolution_n).round() * self.resolution_n
        } else {
            noisy
        };
        q.clamp(-self.range_n, self.range_n)
    }

    /// One reading of a planar force (each axis independently noisy).
    pub fn read2(&mut self, force_n: [f64; 2]) -> [f64; 2] {
        let x = self.read(force_n[0]);
        [x, self.read(force_n[1])]
    }
}

/// Amplifier torque saturation `|τ| ≤ max_abs_n_m` (optional in a driver).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TorqueSaturation {
    pub max_abs_n_m: f64,
}

impl TorqueSaturation {
    pub fn apply(&self, torque_n_m: f64) -> f64 {
        torque_n_m.clamp(-self.max_abs_n_m, self.max_abs_n_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::component_rng;

    #[test]
    fn force_sensor_noise_has_the_requested_rms_and_quantum() {
        let mut s =
            ForceSensor::with_rng(0.05, 0.025, f64::INFINITY, component_rng(3, 0)).expect("valid");
        let n = 20_000;
        let readings: Vec<f64> = (0..n).map(|_| s.read(1.0)).collect();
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
    fn axis_encoder_error_is_within_half_a_count() {
        let e = AxisEncoder::new(4096.0, 0.267).expect("valid");
        for i in 0..1000 {
            let y = -0.02 + 4e-5 * i as f64;
            assert!((e.measure(y) - y).abs() <= 0.5 * e.resolution_m() * 1.001);
        }
    }

    #[test]
    fn sensors_quantise_and_are_seeded() {
        let e = JointEncoder::MOTOMAN;
        let r = e.read(0.123456);
        assert!((r - 0.123456).abs() <= 0.5 * e.resolution_rad + 1e-15);
        assert_eq!((r / e.resolution_rad).round() * e.resolution_rad, r);
        let mut a = ForceSensor::ati_gamma(3);
        let mut b = ForceSensor::ati_gamma(3);
        let xs: Vec<f64> = (0..100).map(|_| a.read(5.0)).collect();
        let ys: Vec<f64> = (0..100).map(|_| b.read(5.0)).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f64>() / 100.0;
        assert!((mean - 5.0).abs() < 0.03);
        assert!(
            xs.iter()
                .all(|x| ((x * 40.0).round() - x * 40.0).abs() < 1e-9)
        );
        assert_eq!(a.read(1e4), 130.0);
        assert!(ForceSensor::new(-1.0, 0.0, 1.0, 0).is_err());
        assert_eq!(TorqueSaturation { max_abs_n_m: 2.0 }.apply(-5.0), -2.0);
    }
}
