//! Linear joint-space impedance `Z(s) = M s + B + K/s` (torque from joint velocity), the form of
//! the linearised robot models (4.64) and (4.66) used by the hybrid matrices (4.30)–(4.33).

use nalgebra::Matrix2;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

use crate::error::{LarError, Result, finite};
use crate::poly::{Poly, Rational};

/// `Z(s) = mass · s + damping + stiffness / s`, 2×2, mapping joint velocities (rad/s) to joint
/// torques (N·m). `stiffness` is zero for both thesis models (see [`super::slave`] on (4.65)).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearImpedance {
    /// kg·m² (N·m·s²/rad).
    pub mass: Matrix2<f64>,
    /// N·m·s/rad.
    pub damping: Matrix2<f64>,
    /// N·m/rad.
    pub stiffness: Matrix2<f64>,
}

impl LinearImpedance {
    /// A validated impedance: every entry finite (`field.mass[i][j]` etc. named otherwise).
    pub fn new(
        field: &str,
        mass: Matrix2<f64>,
        damping: Matrix2<f64>,
        stiffness: Matrix2<f64>,
    ) -> Result<Self> {
        for (name, m) in [
            ("mass", &mass),
            ("damping", &damping),
            ("stiffness", &stiffness),
        ] {
            for i in 0..2 {
                for j in 0..2 {
                    finite(&format!("{field}.{name}[{i}][{j}]"), m[(i, j)])?;
                }
            }
        }
        Ok(Self {
            mass,
            damping,
            stiffness,
        })
    }

    /// A diagonal impedance from per-axis `[m, b, k]` (the decoupled form (4.38)). Pure math.
    pub fn diagonal(xx: [f64; 3], yy: [f64; 3]) -> Self {
        Self {
            mass: Matrix2::new(xx[0], 0.0, 0.0, yy[0]),
            damping: Matrix2::new(xx[1], 0.0, 0.0, yy[1]),
            stiffness: Matrix2::new(xx[2], 0.0, 0.0, yy[2]),
        }
    }

    /// Check every entry is finite, naming `field.mass[i][j]` etc. otherwise.
    pub fn validate(&self, field: &str) -> Result<()> {
        Self::new(field, self.mass, self.damping, self.stiffness).map(|_| ())
    }

    /// `Z(s)` at a complex frequency `s`. Pure math; at `s = 0` a non-zero stiffness gives
    /// non-finite entries (use [`Self::at_omega`] for checked evaluation on the jω axis).
    pub fn eval(&self, s: Complex64) -> Matrix2<Complex64> {
        let k_over_s = |k: f64| {
            if k == 0.0 {
                Complex64::new(0.0, 0.0)
            } else {
                k / s
            }
        };
        Matrix2::from_fn(|i, j| {
            self.mass[(i, j)] * s + self.damping[(i, j)] + k_over_s(self.stiffness[(i, j)])
        })
    }

    /// `Z(jω)` with ω in rad/s (convert from Hz with 2π yourself: the thesis sweeps in Hz).
    /// ω must be finite, and > 0 when the stiffness is non-zero.
    pub fn at_omega(&self, omega_rad_s: f64) -> Result<Matrix2<Complex64>> {
        finite("omega_rad_s", omega_rad_s)?;
        if omega_rad_s == 0.0 && self.stiffness.iter().any(|k| *k != 0.0) {
            return Err(LarError::invalid(
                "omega_rad_s",
                "must be non-zero when the impedance has a stiffness term",
            ));
        }
        Ok(self.eval(Complex64::new(0.0, omega_rad_s)))
    }

    /// Entry (i, j) as a rational function of s: `m s + b` (or `(m s² + b s + k)/s` when the
    /// stiffness entry is non-zero), for symbolic use in the hybrid matrices. `i, j < 2`.
    pub fn entry_rational(&self, i: usize, j: usize) -> Rational {
        let (m, b, k) = (
            self.mass[(i, j)],
            self.damping[(i, j)],
            self.stiffness[(i, j)],
        );
        if k == 0.0 {
            Rational::from_poly(Poly::new(vec![b, m]))
        } else {
            Rational::msd_impedance(m, b, k)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn evaluation_on_the_jw_axis_matches_the_definition() {
        let z = LinearImpedance::new(
            "z",
            Matrix2::new(1.0, 0.1, 0.1, 2.0),
            Matrix2::new(3.0, 0.0, 0.0, 4.0),
            Matrix2::new(5.0, 0.0, 0.0, 0.0),
        )
        .expect("finite");
        let w = 2.5;
        let v = z.at_omega(w).expect("ok");
        assert_relative_eq!(v[(0, 0)].re, 3.0);
        assert_relative_eq!(v[(0, 0)].im, 1.0 * w - 5.0 / w, epsilon = 1e-14);
        assert_relative_eq!(v[(0, 1)].im, 0.1 * w, epsilon = 1e-14);
        assert_relative_eq!(v[(1, 1)].im, 2.0 * w, epsilon = 1e-14);
        for i in 0..2 {
            for j in 0..2 {
                let r = z.entry_rational(i, j).eval_jw(w);
                assert_relative_eq!(r.re, v[(i, j)].re, epsilon = 1e-12);
                assert_relative_eq!(r.im, v[(i, j)].im, epsilon = 1e-12);
            }
        }
        assert_eq!(
            z.at_omega(0.0).expect_err("k/0").field(),
            Some("omega_rad_s")
        );
    }

    #[test]
    fn serde_round_trip() {
        let z = crate::dynamics::thesis_z_s_4_66();
        let text = serde_json::to_string(&z).expect("serialise");
        let back: LinearImpedance = serde_json::from_str(&text).expect("deserialise");
        assert_eq!(back, z);
    }

    #[test]
    fn non_finite_entries_are_named() {
        let e = LinearImpedance::new(
            "z_s",
            Matrix2::identity(),
            Matrix2::new(1.0, f64::NAN, 0.0, 1.0),
            Matrix2::zeros(),
        )
        .expect_err("nan");
        assert_eq!(e.field(), Some("z_s.damping[0][1]"));
    }
}
