//! The desired impedance of TOOL, `M_d ÿ + B_d ẏ + K_d y = f_p` ((3.9)/(3.16), (4.42)/(4.48)),
//! and the target-model simulator that predicts, from the measured force, where an ideal
//! impedance-controlled slave would be (the "simulated position" of Figs. 3.8 and 4.12).
//!
//! Parameter *validation* (finite, bounded, passive by Theorem 1, ζ ≥ 0.6) lives in
//! [`crate::safety::validate`]; these types are plain data.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::error::{LarError, Result};

/// 1-DOF desired impedance in the Cartesian Y direction (3.9): mass (kg), damping (N·s/m),
/// stiffness (N/m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Impedance1 {
    pub mass_kg: f64,
    pub damping_n_s_m: f64,
    pub stiffness_n_m: f64,
}

impl Impedance1 {
    /// The reduced desired impedance of (3.29): M_d = 3.89 kg, B_d = 160.14 N·s/m,
    /// K_d = 3467.36 N/m.
    pub const THESIS: Self = Self {
        mass_kg: 3.89,
        damping_n_s_m: 160.14,
        stiffness_n_m: 3467.36,
    };

    /// Damping ratio `ζ = B / (2 √(K M))` (4.49); `+∞` for K = 0 (no oscillation possible).
    pub fn damping_ratio(&self) -> f64 {
        let km = self.stiffness_n_m * self.mass_kg;
        if km > 0.0 {
            self.damping_n_s_m / (2.0 * km.sqrt())
        } else {
            f64::INFINITY
        }
    }
}

/// 2-DOF desired impedance (4.44)/(4.48), matrices **row-major** `[[xx, xy], [yx, yy]]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Impedance2 {
    pub mass_kg: [[f64; 2]; 2],
    pub damping_n_s_m: [[f64; 2]; 2],
    pub stiffness_n_m: [[f64; 2]; 2],
}

fn mat(a: &[[f64; 2]; 2]) -> Matrix2<f64> {
    Matrix2::new(a[0][0], a[0][1], a[1][0], a[1][1])
}

impl Impedance2 {
    /// Diagonal impedance (the form section 4.4.2 reduces to).
    pub fn diagonal(mass_kg: [f64; 2], damping_n_s_m: [f64; 2], stiffness_n_m: [f64; 2]) -> Self {
        let d = |v: [f64; 2]| [[v[0], 0.0], [0.0, v[1]]];
        Self {
            mass_kg: d(mass_kg),
            damping_n_s_m: d(damping_n_s_m),
            stiffness_n_m: d(stiffness_n_m),
        }
    }

    /// The reduction of NOTES.md at the task zero (M_d ≈ (10.3, 3.0), B_d ≈ (226, 49),
    /// K_d ≈ (3400, 390)); the printed (4.67)–(4.69) are not reproducible.
    pub fn notes_reduced() -> Self {
        Self::diagonal([10.3, 3.0], [226.0, 49.0], [3400.0, 390.0])
    }

    pub fn mass(&self) -> Matrix2<f64> {
        mat(&self.mass_kg)
    }
    pub fn damping(&self) -> Matrix2<f64> {
        mat(&self.damping_n_s_m)
    }
    pub fn stiffness(&self) -> Matrix2<f64> {
        mat(&self.stiffness_n_m)
    }

    /// Damping ratios of the diagonal entries (4.49), `+∞` where K·M = 0.
    pub fn damping_ratio(&self) -> [f64; 2] {
        [0, 1].map(|i| {
            Impedance1 {
                mass_kg: self.mass_kg[i][i],
                damping_n_s_m: self.damping_n_s_m[i][i],
                stiffness_n_m: self.stiffness_n_m[i][i],
            }
            .damping_ratio()
        })
    }
}

/// RK4 step of `ẍ = (f − b ẋ − k x) / m` generalised to matrices, force held over `dt`.
fn rk4<F: Fn(&Vector2<f64>, &Vector2<f64>) -> Vector2<f64>>(
    x: &mut Vector2<f64>,
    v: &mut Vector2<f64>,
    dt: f64,
    acc: F,
) {
    let (x0, v0) = (*x, *v);
    let a1 = acc(&x0, &v0);
    let (x2, v2) = (x0 + v0 * (0.5 * dt), v0 + a1 * (0.5 * dt));
    let a2 = acc(&x2, &v2);
    let (x3, v3) = (x0 + v2 * (0.5 * dt), v0 + a2 * (0.5 * dt));
    let a3 = acc(&x3, &v3);
    let (x4, v4) = (x0 + v3 * dt, v0 + a3 * dt);
    let a4 = acc(&x4, &v4);
    *x = x0 + (v0 + v2 * 2.0 + v3 * 2.0 + v4) * (dt / 6.0);
    *v = v0 + (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (dt / 6.0);
}

/// Target-model simulator, 1-DOF: integrates `M_d ÿ + B_d ẏ + K_d (y − y_sd) = f_p` (3.16)
/// with `ẏ_sd = ÿ_sd = 0` from the measured force (RK4, force held over each `dt`).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetModel1 {
    pub impedance: Impedance1,
    pub setpoint_m: f64,
    y_m: f64,
    v_m_s: f64,
}

impl TargetModel1 {
    /// Starts at rest at the set-point. `impedance.mass_kg` must be > 0.
    pub fn new(impedance: Impedance1, setpoint_m: f64) -> Result<Self> {
        if !(impedance.mass_kg.is_finite() && impedance.mass_kg > 0.0) {
            return Err(LarError::invalid(
                "impedance.mass_kg",
                "must be finite and > 0",
            ));
        }
        Ok(Self {
            impedance,
            setpoint_m,
            y_m: setpoint_m,
            v_m_s: 0.0,
        })
    }

    /// Back to rest at `y_m` (e.g. the measured position when validation starts).
    pub fn reset(&mut self, y_m: f64, v_m_s: f64) {
        self.y_m = y_m;
        self.v_m_s = v_m_s;
    }

    /// Advance by `dt_s` under `force_n`; returns the predicted position (m).
    pub fn step(&mut self, dt_s: f64, force_n: f64) -> f64 {
        let z = self.impedance;
        let mut x = Vector2::new(self.y_m - self.setpoint_m, 0.0);
        let mut v = Vector2::new(self.v_m_s, 0.0);
        rk4(&mut x, &mut v, dt_s, |x, v| {
            Vector2::new(
                (force_n - z.damping_n_s_m * v[0] - z.stiffness_n_m * x[0]) / z.mass_kg,
                0.0,
            )
        });
        self.y_m = x[0] + self.setpoint_m;
        self.v_m_s = v[0];
        self.y_m
    }

    pub fn position_m(&self) -> f64 {
        self.y_m
    }
    pub fn velocity_m_s(&self) -> f64 {
        self.v_m_s
    }
}

/// Target-model simulator, 2-DOF: `M_d p̈ + B_d ṗ + K_d (p − p_sd) = f_p` (4.42).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetModel2 {
    pub impedance: Impedance2,
    pub setpoint_m: [f64; 2],
    mass_inv: Matrix2<f64>,
    p_m: Vector2<f64>,
    v_m_s: Vector2<f64>,
}

impl TargetModel2 {
    /// Starts at rest at the set-point. `M_d` must be invertible.
    pub fn new(impedance: Impedance2, setpoint_m: [f64; 2]) -> Result<Self> {
        let Some(mass_inv) = impedance.mass().try_inverse() else {
            return Err(LarError::invalid("impedance.mass_kg", "must be invertible"));
        };
        Ok(Self {
            impedance,
            setpoint_m,
            mass_inv,
            p_m: Vector2::from(setpoint_m),
            v_m_s: Vector2::zeros(),
        })
    }

    pub fn reset(&mut self, p_m: [f64; 2], v_m_s: [f64; 2]) {
        self.p_m = Vector2::from(p_m);
        self.v_m_s = Vector2::from(v_m_s);
    }

    /// Advance by `dt_s` under `force_n`; returns the predicted position (m).
    pub fn step(&mut self, dt_s: f64, force_n: [f64; 2]) -> [f64; 2] {
        let (b, k, minv) = (
            self.impedance.damping(),
            self.impedance.stiffness(),
            self.mass_inv,
        );
        let f = Vector2::from(force_n);
        let sp = Vector2::from(self.setpoint_m);
        let mut x = self.p_m - sp;
        let mut v = self.v_m_s;
        rk4(&mut x, &mut v, dt_s, |x, v| minv * (f - b * v - k * x));
        self.p_m = x + sp;
        self.v_m_s = v;
        self.p_m.into()
    }

    pub fn position_m(&self) -> [f64; 2] {
        self.p_m.into()
    }

    pub fn velocity_m_s(&self) -> [f64; 2] {
        self.v_m_s.into()
    }

    /// Replace the impedance, keeping the state. Fails (nothing changes) if `M_d` is singular.
    pub fn set_impedance(&mut self, impedance: Impedance2) -> Result<()> {
        let Some(inv) = impedance.mass().try_inverse() else {
            return Err(LarError::invalid("impedance.mass_kg", "must be invertible"));
        };
        self.impedance = impedance;
        self.mass_inv = inv;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_model_settles_at_f_over_k_and_matches_closed_form() {
        let mut t = TargetModel1::new(Impedance1::THESIS, 0.0).expect("valid");
        for _ in 0..2000 {
            t.step(1e-3, 10.0);
        }
        assert!((t.position_m() - 10.0 / 3467.36).abs() < 1e-9);
        // Step response at t = 0.05 s against the underdamped closed form.
        let z = Impedance1::THESIS;
        let mut t = TargetModel1::new(z, 0.0).expect("valid");
        for _ in 0..50 {
            t.step(1e-3, 1.0);
        }
        let wn = (z.stiffness_n_m / z.mass_kg).sqrt();
        let zeta = z.damping_ratio();
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let tt = 0.05;
        let y = 1.0 / z.stiffness_n_m
            * (1.0
                - (-zeta * wn * tt).exp() * ((wd * tt).cos() + zeta * wn / wd * (wd * tt).sin()));
        assert!(
            (t.position_m() - y).abs() < 1e-9,
            "{} vs {y}",
            t.position_m()
        );
    }

    #[test]
    fn diagonal_2dof_target_decouples() {
        let z = Impedance2::notes_reduced();
        let mut t = TargetModel2::new(z, [0.01, -0.02]).expect("valid");
        for _ in 0..3000 {
            t.step(1e-3, [3.4, 3.9]);
        }
        let p = t.position_m();
        assert!((p[0] - (0.01 + 1e-3)).abs() < 1e-8);
        assert!((p[1] - (-0.02 + 1e-2)).abs() < 1e-8);
        assert!((z.damping_ratio()[0] - 226.0 / (2.0 * (3400.0f64 * 10.3).sqrt())).abs() < 1e-12);
    }
}
