//! The task arm over `N` Cartesian axes: one trait, [`TaskArm`], that the control laws
//! ([`crate::control`]), the safety layer and the home agent are generic over, implemented for
//! the thesis's two tasks by [`Dof<1>`] (screwdriving: a single link moving its end point along
//! Y, chapter 3, [`super::one_dof`]) and [`Dof<2>`] (peg-in-hole: the planar master and the
//! effective 2-DOF slave, chapter 4, [`super::planar`]).
//!
//! Generic code names the task by its axis count and asks for the bound:
//! `impl<const N: usize> Foo<N> where Dof<N>: TaskArm<N>`. `N` is both the number of task axes
//! and of joints (square Jacobians, as in both tasks).
//!
//! Owns: the mapping of the per-task kinematics onto `nalgebra` fixed-size types. Must not
//! touch: dynamics, control, I/O.

use nalgebra::{SMatrix, SVector};

use super::{one_dof, planar};
use crate::error::{Result, positive};

/// The task with `N` axes (and `N` joints): `Dof<1>` screwdriving, `Dof<2>` peg-in-hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Dof<const N: usize>;

/// A field name for element `i` of an `N`-vector: the bare name for one element
/// (`tde.link_m`-style), `name[i]` otherwise.
pub fn indexed<const N: usize>(name: &str, i: usize) -> String {
    if N == 1 {
        name.to_owned()
    } else {
        format!("{name}[{i}]")
    }
}

/// A field name for entry `(i, j)` of an `N × N` matrix: the bare name for a 1 × 1 matrix,
/// `name[i][j]` otherwise.
pub fn entry<const N: usize>(name: &str, i: usize, j: usize) -> String {
    if N == 1 {
        name.to_owned()
    } else {
        format!("{name}[{i}][{j}]")
    }
}

/// The kinematics of the robots of an `N`-axis task. Pure math on validated numbers (called in
/// the 1 kHz loop); validate link lengths once with [`TaskArm::validate_links`].
pub trait TaskArm<const N: usize> {
    /// The thesis's link lengths of both robots (m).
    const THESIS_LINKS_M: [f64; N];
    /// The task's Cartesian axis names, in order (`["y"]`, `["x", "y"]`).
    const AXES: [&'static str; N];

    /// Every link finite and > 0; errors name `field` (or `field[i]`).
    fn validate_links(field: &str, links_m: [f64; N]) -> Result<[f64; N]> {
        for (i, l) in links_m.iter().enumerate() {
            positive(&indexed::<N>(field, i), *l)?;
        }
        Ok(links_m)
    }

    /// The master's end point relative to its joint zero (m).
    fn master_position_m(links_m: [f64; N], theta_rad: [f64; N]) -> SVector<f64, N>;
    /// `J_m = ∂p_m/∂θ_m`.
    fn master_jacobian(links_m: [f64; N], theta_rad: [f64; N]) -> SMatrix<f64, N, N>;
    /// The slave's (home robot's) end point relative to its joint zero (m).
    fn slave_position_m(links_m: [f64; N], theta_rad: [f64; N]) -> SVector<f64, N>;
    /// `J_s = ∂p_s/∂θ_s`.
    fn slave_jacobian(links_m: [f64; N], theta_rad: [f64; N]) -> SMatrix<f64, N, N>;
    /// `J̇_s`, for the `J̇_s θ̇_s` term of the TDE law.
    fn slave_jacobian_dot(
        links_m: [f64; N],
        theta_rad: [f64; N],
        theta_dot_rad_s: [f64; N],
    ) -> SMatrix<f64, N, N>;
    /// The slave's joint reference for master joint angles or velocities, `Q θ_m` (4.4);
    /// the identity in 1-DOF.
    fn slave_angles_from_master_angles(theta_m_rad: [f64; N]) -> [f64; N];
    /// Whether `jacobian` is too close to singular to invert without amplifying noise.
    fn singular(links_m: [f64; N], jacobian: &SMatrix<f64, N, N>) -> bool;
}

impl TaskArm<1> for Dof<1> {
    const THESIS_LINKS_M: [f64; 1] = [one_dof::THESIS_LINK_M];
    const AXES: [&'static str; 1] = ["y"];

    fn master_position_m(links_m: [f64; 1], theta_rad: [f64; 1]) -> SVector<f64, 1> {
        SVector::from([one_dof::position_m(links_m[0], theta_rad[0])])
    }
    fn master_jacobian(links_m: [f64; 1], theta_rad: [f64; 1]) -> SMatrix<f64, 1, 1> {
        SMatrix::from_element(one_dof::jacobian(links_m[0], theta_rad[0]))
    }
    fn slave_position_m(links_m: [f64; 1], theta_rad: [f64; 1]) -> SVector<f64, 1> {
        Self::master_position_m(links_m, theta_rad)
    }
    fn slave_jacobian(links_m: [f64; 1], theta_rad: [f64; 1]) -> SMatrix<f64, 1, 1> {
        Self::master_jacobian(links_m, theta_rad)
    }
    fn slave_jacobian_dot(
        links_m: [f64; 1],
        theta_rad: [f64; 1],
        theta_dot_rad_s: [f64; 1],
    ) -> SMatrix<f64, 1, 1> {
        SMatrix::from_element(-links_m[0] * theta_rad[0].sin() * theta_dot_rad_s[0])
    }
    fn slave_angles_from_master_angles(theta_m_rad: [f64; 1]) -> [f64; 1] {
        theta_m_rad
    }
    fn singular(links_m: [f64; 1], jacobian: &SMatrix<f64, 1, 1>) -> bool {
        let j = jacobian[0].abs();
        j.is_nan() || j < 1e-6 * links_m[0]
    }
}

impl TaskArm<2> for Dof<2> {
    const THESIS_LINKS_M: [f64; 2] = planar::THESIS_LINKS_M;
    const AXES: [&'static str; 2] = ["x", "y"];

    fn master_position_m(links_m: [f64; 2], theta_rad: [f64; 2]) -> SVector<f64, 2> {
        planar::master_position_m(links_m, theta_rad)
    }
    fn master_jacobian(links_m: [f64; 2], theta_rad: [f64; 2]) -> SMatrix<f64, 2, 2> {
        planar::master_jacobian(links_m, theta_rad)
    }
    fn slave_position_m(links_m: [f64; 2], theta_rad: [f64; 2]) -> SVector<f64, 2> {
        planar::slave_position_m(links_m, theta_rad)
    }
    fn slave_jacobian(links_m: [f64; 2], theta_rad: [f64; 2]) -> SMatrix<f64, 2, 2> {
        planar::slave_jacobian(links_m, theta_rad)
    }
    fn slave_jacobian_dot(
        links_m: [f64; 2],
        theta_rad: [f64; 2],
        theta_dot_rad_s: [f64; 2],
    ) -> SMatrix<f64, 2, 2> {
        planar::slave_jacobian_dot(links_m, theta_rad, theta_dot_rad_s)
    }
    fn slave_angles_from_master_angles(theta_m_rad: [f64; 2]) -> [f64; 2] {
        planar::slave_angles_from_master_angles(theta_m_rad)
    }
    fn singular(_links_m: [f64; 2], jacobian: &SMatrix<f64, 2, 2>) -> bool {
        let det = jacobian.determinant().abs();
        det.is_nan() || det < planar::MIN_JACOBIAN_DET_M2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numeric_jacobian<const N: usize>(
        f: impl Fn([f64; N]) -> SVector<f64, N>,
        q: [f64; N],
    ) -> SMatrix<f64, N, N> {
        let h = 1e-7;
        SMatrix::from_fn(|i, j| {
            let (mut a, mut b) = (q, q);
            a[j] += h;
            b[j] -= h;
            (f(a)[i] - f(b)[i]) / (2.0 * h)
        })
    }

    fn check<const N: usize>(q: [f64; N], qd: [f64; N])
    where
        Dof<N>: TaskArm<N>,
    {
        let l = <Dof<N> as TaskArm<N>>::THESIS_LINKS_M;
        for (j, p) in [
            (
                Dof::<N>::slave_jacobian(l, q),
                numeric_jacobian(|x| Dof::<N>::slave_position_m(l, x), q),
            ),
            (
                Dof::<N>::master_jacobian(l, q),
                numeric_jacobian(|x| Dof::<N>::master_position_m(l, x), q),
            ),
        ] {
            assert!((j - p).abs().max() < 1e-6, "{j} vs {p}");
        }
        // J̇ = d/dt J(q + q̇ t) at t = 0.
        let h = 1e-7;
        let (mut a, mut b) = (q, q);
        for i in 0..N {
            a[i] += qd[i] * h;
            b[i] -= qd[i] * h;
        }
        let num = (Dof::<N>::slave_jacobian(l, a) - Dof::<N>::slave_jacobian(l, b)) / (2.0 * h);
        let jd = Dof::<N>::slave_jacobian_dot(l, q, qd);
        assert!((jd - num).abs().max() < 1e-6, "{jd} vs {num}");
    }

    #[test]
    fn jacobians_are_the_derivatives_of_the_positions() {
        check::<1>([0.1], [0.7]);
        check::<1>([-0.4], [-1.1]);
        check::<2>([-0.157, 0.157], [0.3, -0.5]);
        check::<2>([0.2, -0.4], [-0.2, 0.9]);
    }

    #[test]
    fn singular_poses_and_field_names() {
        let l1 = Dof::<1>::THESIS_LINKS_M;
        assert!(Dof::<1>::singular(
            l1,
            &Dof::<1>::slave_jacobian(l1, [std::f64::consts::FRAC_PI_2])
        ));
        assert!(!Dof::<1>::singular(
            l1,
            &Dof::<1>::slave_jacobian(l1, [0.0])
        ));
        let l2 = Dof::<2>::THESIS_LINKS_M;
        // θ2 = 0 with θ1 = π/2 − … : stretched slave (link 2 along link 1) is singular.
        assert!(Dof::<2>::singular(l2, &SMatrix::<f64, 2, 2>::zeros()));
        assert!(!Dof::<2>::singular(
            l2,
            &Dof::<2>::slave_jacobian(l2, [-0.157, 0.157])
        ));
        assert_eq!(indexed::<1>("tde.links_m", 0), "tde.links_m");
        assert_eq!(indexed::<2>("tde.links_m", 1), "tde.links_m[1]");
        assert_eq!(
            entry::<2>("impedance.mass_kg", 0, 1),
            "impedance.mass_kg[0][1]"
        );
        let e = Dof::<2>::validate_links("dfr.master_links_m", [0.2, 0.0]).expect_err("0");
        assert_eq!(e.field(), Some("dfr.master_links_m[1]"));
    }
}
