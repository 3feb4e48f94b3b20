//! The desired impedance of TOOL, `M_d p̈ + B_d ṗ + K_d (p − p_sd) = f_p` ((3.9)/(3.16),
//! (4.42)/(4.48)), over the task's `N` Cartesian axes, and the target-model simulator that
//! predicts, from the measured force, where an ideal impedance-controlled slave would be (the
//! "simulated position" of Figs. 3.8 and 4.12).
//!
//! Parameter *validation* (finite, bounded, passive by Theorem 1, ζ ≥ 0.6) lives in
//! [`crate::safety::validate`]; these types are plain data.

use nalgebra::{SMatrix, SVector};

use crate::error::{LarError, Result};
use crate::kinematics::task::entry;
use crate::model::Msd;

/// The desired impedance over `N` task axes: mass (kg), damping (N·s/m) and stiffness (N/m)
/// matrices. 1-DOF screwdriving is `Impedance<1>` (the Y axis), 2-DOF peg-in-hole
/// `Impedance<2>` (X, Y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impedance<const N: usize> {
    pub mass_kg: SMatrix<f64, N, N>,
    pub damping_n_s_m: SMatrix<f64, N, N>,
    pub stiffness_n_m: SMatrix<f64, N, N>,
}

impl Impedance<1> {
    /// The reduced desired impedance of (3.29): M_d = 3.89 kg, B_d = 160.14 N·s/m,
    /// K_d = 3467.36 N/m.
    pub const THESIS: Self = Self {
        mass_kg: SMatrix::<f64, 1, 1>::new(3.89),
        damping_n_s_m: SMatrix::<f64, 1, 1>::new(160.14),
        stiffness_n_m: SMatrix::<f64, 1, 1>::new(3467.36),
    };
}

impl Impedance<2> {
    /// The reduction of NOTES.md at the task zero (M_d ≈ (10.3, 3.0), B_d ≈ (226, 49),
    /// K_d ≈ (3400, 390)); the printed (4.67)–(4.69) are not reproducible.
    pub fn notes_reduced() -> Self {
        Self::diagonal([Msd::new(10.3, 226.0, 3400.0), Msd::new(3.0, 49.0, 390.0)])
    }
}

impl<const N: usize> Impedance<N> {
    /// The diagonal impedance with one [`Msd`] per axis (the form section 4.4.2 reduces to).
    pub fn diagonal(axes: [Msd; N]) -> Self {
        Self {
            mass_kg: SMatrix::from_diagonal(&SVector::from(axes.map(|a| a.m_kg))),
            damping_n_s_m: SMatrix::from_diagonal(&SVector::from(axes.map(|a| a.b_n_s_m))),
            stiffness_n_m: SMatrix::from_diagonal(&SVector::from(axes.map(|a| a.k_n_m))),
        }
    }

    /// The diagonal entries of axis `i` (panics if `i ≥ N`).
    pub fn axis(&self, i: usize) -> Msd {
        Msd::new(
            self.mass_kg[(i, i)],
            self.damping_n_s_m[(i, i)],
            self.stiffness_n_m[(i, i)],
        )
    }

    /// The diagonal entries of every axis.
    pub fn axes(&self) -> [Msd; N] {
        std::array::from_fn(|i| self.axis(i))
    }

    /// Damping ratios of the diagonal entries (4.49), `+∞` where K·M = 0.
    pub fn damping_ratio(&self) -> [f64; N] {
        self.axes().map(|a| a.damping_ratio())
    }

    /// `M_d⁻¹`; errors name `impedance.mass_kg` (must be invertible with positive diagonal).
    pub fn mass_inverse(&self) -> Result<SMatrix<f64, N, N>> {
        for i in 0..N {
            let m = self.mass_kg[(i, i)];
            if !(m.is_finite() && m > 0.0) {
                return Err(LarError::invalid(
                    entry::<N>("impedance.mass_kg", i, i),
                    format!("must be finite and > 0, got {m}"),
                ));
            }
        }
        self.mass_kg
            .try_inverse()
            .ok_or_else(|| LarError::invalid("impedance.mass_kg", "must be invertible"))
    }
}

/// RK4 step of `ẍ = (f − B ẋ − K x) / M` (matrix form), force held over `dt`.
fn rk4<const N: usize, F: Fn(&SVector<f64, N>, &SVector<f64, N>) -> SVector<f64, N>>(
    x: &mut SVector<f64, N>,
    v: &mut SVector<f64, N>,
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

/// Target-model simulator: integrates `M_d p̈ + B_d ṗ + K_d (p − p_sd) = f_p` (3.16)/(4.42)
/// with `ṗ_sd = p̈_sd = 0` from the measured force (RK4, force held over each `dt`).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetModel<const N: usize> {
    impedance: Impedance<N>,
    pub setpoint_m: [f64; N],
    mass_inv: SMatrix<f64, N, N>,
    p_m: SVector<f64, N>,
    v_m_s: SVector<f64, N>,
}

impl<const N: usize> TargetModel<N> {
    /// Starts at rest at the set-point. `M_d` must be invertible (errors name
    /// `impedance.mass_kg`).
    pub fn new(impedance: Impedance<N>, setpoint_m: [f64; N]) -> Result<Self> {
        let mass_inv = impedance.mass_inverse()?;
        Ok(Self {
            impedance,
            setpoint_m,
            mass_inv,
            p_m: SVector::from(setpoint_m),
            v_m_s: SVector::zeros(),
        })
    }

    pub fn impedance(&self) -> &Impedance<N> {
        &self.impedance
    }

    /// Back to `p_m`, `v_m_s` (e.g. the measured state when validation starts).
    pub fn reset(&mut self, p_m: [f64; N], v_m_s: [f64; N]) {
        self.p_m = SVector::from(p_m);
        self.v_m_s = SVector::from(v_m_s);
    }

    /// Advance by `dt_s` under `force_n`; returns the predicted position (m).
    pub fn step(&mut self, dt_s: f64, force_n: [f64; N]) -> [f64; N] {
        let (b, k, minv) = (
            self.impedance.damping_n_s_m,
            self.impedance.stiffness_n_m,
            self.mass_inv,
        );
        let f = SVector::from(force_n);
        let sp = SVector::from(self.setpoint_m);
        let mut x = self.p_m - sp;
        let mut v = self.v_m_s;
        rk4(&mut x, &mut v, dt_s, |x, v| minv * (f - b * v - k * x));
        self.p_m = x + sp;
        self.v_m_s = v;
        self.p_m.into()
    }

    pub fn position_m(&self) -> [f64; N] {
        self.p_m.into()
    }

    pub fn velocity_m_s(&self) -> [f64; N] {
        self.v_m_s.into()
    }

    /// Replace the impedance, keeping the state. Fails (nothing changes) if `M_d` is singular.
    pub fn set_impedance(&mut self, impedance: Impedance<N>) -> Result<()> {
        self.mass_inv = impedance.mass_inverse()?;
        self.impedance = impedance;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_model_settles_at_f_over_k_and_matches_closed_form() {
        let mut t = TargetModel::new(Impedance::THESIS, [0.0]).expect("valid");
        for _ in 0..2000 {
            t.step(1e-3, [10.0]);
        }
        assert!((t.position_m()[0] - 10.0 / 3467.36).abs() < 1e-9);
        // Step response at t = 0.05 s against the underdamped closed form.
        let z = Impedance::THESIS.axis(0);
        let mut t = TargetModel::new(Impedance::THESIS, [0.0]).expect("valid");
        for _ in 0..50 {
            t.step(1e-3, [1.0]);
        }
        let wn = (z.k_n_m / z.m_kg).sqrt();
        let zeta = z.damping_ratio();
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let tt = 0.05;
        let y = 1.0 / z.k_n_m
            * (1.0
                - (-zeta * wn * tt).exp() * ((wd * tt).cos() + zeta * wn / wd * (wd * tt).sin()));
        assert!(
            (t.position_m()[0] - y).abs() < 1e-9,
            "{:?} vs {y}",
            t.position_m()
        );
    }

    #[test]
    fn diagonal_2dof_target_decouples() {
        let z = Impedance::notes_reduced();
        let mut t = TargetModel::new(z, [0.01, -0.02]).expect("valid");
        for _ in 0..3000 {
            t.step(1e-3, [3.4, 3.9]);
        }
        let p = t.position_m();
        assert!((p[0] - (0.01 + 1e-3)).abs() < 1e-8);
        assert!((p[1] - (-0.02 + 1e-2)).abs() < 1e-8);
        assert!((z.damping_ratio()[0] - 226.0 / (2.0 * (3400.0f64 * 10.3).sqrt())).abs() < 1e-12);
        assert_eq!(z.axis(1), Msd::new(3.0, 49.0, 390.0));
    }

    #[test]
    fn a_singular_or_non_positive_mass_is_refused_naming_the_entry() {
        let mut z = Impedance::notes_reduced();
        z.mass_kg[(1, 1)] = 0.0;
        let e = TargetModel::new(z, [0.0; 2]).expect_err("m_yy = 0");
        assert_eq!(e.field(), Some("impedance.mass_kg[1][1]"));
        let one = Impedance::diagonal([Msd::new(-1.0, 1.0, 1.0)]);
        let e = TargetModel::new(one, [0.0]).expect_err("m < 0");
        assert_eq!(e.field(), Some("impedance.mass_kg"));
        let mut t = TargetModel::new(Impedance::notes_reduced(), [0.0; 2]).expect("valid");
        assert!(t.set_impedance(z).is_err());
        assert_eq!(*t.impedance(), Impedance::notes_reduced());
    }
}
