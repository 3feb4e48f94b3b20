//! Planar 2-DOF kinematics of the master (Quanser rehabilitation robot, (4.5)–(4.6)) and of the
//! slave's effective 2-DOF geometry (Motoman SIA5F joints 1 and 6, (4.7)–(4.8)), the joint
//! mapping `Q` of (4.18), the Jacobian time derivatives needed by the TDE controller (4.43), the
//! static force maps (4.9)–(4.12), and closed-form inverse kinematics.
//!
//! Conventions (section 4.2): `theta_rad = [θ1, θ2]`. For the master, θ1m is measured from the
//! base Y axis to link 1 and θ2m from the base X axis to link 2 (both absolute). For the slave,
//! θ1s is joint 1 and θ2s joint 6 relative to link 1, both zero at the effective home position.
//! Positions are relative to the home position (links perpendicular, link 2 along +X), so
//! `p(0, 0) = 0`.
//!
//! The functions taking `links_m` and `theta_rad` are **pure math on already-validated numbers**
//! (they are called in the 1 kHz loop); validate user data once with [`validate_links`] and
//! [`validate_angles`]. The inverse kinematics and the inverse force/velocity maps validate their
//! inputs and return [`LarError`] naming the field.

use nalgebra::{Matrix2, Vector2};

use crate::error::{LarError, Result, finite, positive};

/// Effective link lengths `[L1, L2]` of both robots in chapter 4: L1m = L1s = 0.254 m
/// (section 4.2, Table A.3) and L2m = L2s = 0.2667 m (section 4.2; Table 3.2 rounds it to 0.267).
pub const THESIS_LINKS_M: [f64; 2] = [0.254, 0.2667];

/// The task zero position of section 4.3 in master Cartesian coordinates: x_m = 0.04 m, y_m = 0.
pub const TASK_ZERO_MASTER_CART_M: [f64; 2] = [0.04, 0.0];

/// The task zero position as section 4.3 states it in master joint angles: θ1m = −9°, θ2m = 0°.
/// With [`THESIS_LINKS_M`] these angles give p_m = (0.0397, −0.0031) m, not exactly
/// (0.04, 0): the thesis's statement is a rounded equivalence. Use
/// [`master_joint_from_cart`] on [`TASK_ZERO_MASTER_CART_M`] for the exact angles
/// (θ1m = −9.065°, θ2m = +0.682°).
pub const TASK_ZERO_MASTER_NOMINAL_RAD: [f64; 2] = [-9.0 * std::f64::consts::PI / 180.0, 0.0];

/// Check that both link lengths are finite and strictly positive; `field` names the pair
/// (e.g. `master.links_m`) and the error names the element (`master.links_m[1]`).
pub fn validate_links(field: &str, links_m: [f64; 2]) -> Result<[f64; 2]> {
    for (i, l) in links_m.iter().enumerate() {
        positive(&format!("{field}[{i}]"), *l)?;
    }
    Ok(links_m)
}

/// Check that every element of a joint vector (angles, velocities, torques) is finite.
pub fn validate_angles(field: &str, theta_rad: [f64; 2]) -> Result<[f64; 2]> {
    for (i, t) in theta_rad.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *t)?;
    }
    Ok(theta_rad)
}

/// Master end-point position relative to home, (4.5):
/// `x = −L1 sin θ1 + L2 cos θ2 − L2`, `y = L1 cos θ1 + L2 sin θ2 − L1`. Pure math.
pub fn master_position_m(links_m: [f64; 2], theta_rad: [f64; 2]) -> Vector2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    Vector2::new(
        -l1 * t1.sin() + l2 * t2.cos() - l2,
        l1 * t1.cos() + l2 * t2.sin() - l1,
    )
}

/// Master Jacobian `J_m = ∂p_m/∂θ_m`, (4.6). Pure math.
pub fn master_jacobian(links_m: [f64; 2], theta_rad: [f64; 2]) -> Matrix2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    Matrix2::new(
        -l1 * t1.cos(),
        -l2 * t2.sin(),
        -l1 * t1.sin(),
        l2 * t2.cos(),
    )
}

/// Time derivative `J̇_m = Σ_k ∂J_m/∂θ_k · θ̇_k` of (4.6), so that `p̈_m = J_m θ̈_m + J̇_m θ̇_m`.
/// Pure math.
pub fn master_jacobian_dot(
    links_m: [f64; 2],
    theta_rad: [f64; 2],
    theta_dot_rad_s: [f64; 2],
) -> Matrix2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    let [w1, w2] = theta_dot_rad_s;
    Matrix2::new(
        l1 * t1.sin() * w1,
        -l2 * t2.cos() * w2,
        -l1 * t1.cos() * w1,
        -l2 * t2.sin() * w2,
    )
}

/// Slave (effective 2-DOF) end-point position relative to home, (4.7):
/// `x = −L1 sin θ1 + L2 cos(θ1+θ2) − L2`, `y = L1 cos θ1 + L2 sin(θ1+θ2) − L1`. Pure math.
pub fn slave_position_m(links_m: [f64; 2], theta_rad: [f64; 2]) -> Vector2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    let t12 = t1 + t2;
    Vector2::new(
        -l1 * t1.sin() + l2 * t12.cos() - l2,
        l1 * t1.cos() + l2 * t12.sin() - l1,
    )
}

/// Slave Jacobian `J_s = ∂p_s/∂θ_s`, (4.8). Pure math.
pub fn slave_jacobian(links_m: [f64; 2], theta_rad: [f64; 2]) -> Matrix2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    let (s12, c12) = (t1 + t2).sin_cos();
    Matrix2::new(
        -l1 * t1.cos() - l2 * s12,
        -l2 * s12,
        -l1 * t1.sin() + l2 * c12,
        l2 * c12,
    )
}

/// Time derivative `J̇_s` of (4.8), the term `J̇_s θ̇_s` of the TDE impedance controller (4.43).
/// Pure math.
pub fn slave_jacobian_dot(
    links_m: [f64; 2],
    theta_rad: [f64; 2],
    theta_dot_rad_s: [f64; 2],
) -> Matrix2<f64> {
    let [l1, l2] = links_m;
    let [t1, t2] = theta_rad;
    let [w1, w2] = theta_dot_rad_s;
    let (s12, c12) = (t1 + t2).sin_cos();
    let w12 = w1 + w2;
    Matrix2::new(
        l1 * t1.sin() * w1 - l2 * c12 * w12,
        -l2 * c12 * w12,
        -l1 * t1.cos() * w1 - l2 * s12 * w12,
        -l2 * s12 * w12,
    )
}

/// The joint mapping `Q` of (4.18), `θ_s,ref = Q θ_m`: θ1s = θ1m and θ2s = θ2m − θ1m (4.4), so
/// that link 2 of both robots makes the same angle with the X axis (4.1). Also maps joint
/// velocities. With equal link lengths `slave_position_m(Q θ_m) = master_position_m(θ_m)`.
pub fn slave_joint_from_master_joint() -> Matrix2<f64> {
    Matrix2::new(1.0, 0.0, -1.0, 1.0)
}

/// `Q θ_m` (4.4): the slave joint reference for master joint angles (or velocities). Pure math.
pub fn slave_angles_from_master_angles(theta_m_rad: [f64; 2]) -> [f64; 2] {
    [theta_m_rad[0], theta_m_rad[1] - theta_m_rad[0]]
}

/// `Q⁻¹ θ_s`: the master joint angles (or velocities) whose slave reference is `theta_s_rad`.
/// Pure math.
pub fn master_angles_from_slave_angles(theta_s_rad: [f64; 2]) -> [f64; 2] {
    [theta_s_rad[0], theta_s_rad[0] + theta_s_rad[1]]
}

/// Joint torques from a Cartesian end-point force, `τ = Jᵀ f` (4.9)–(4.12); `jacobian` is
/// [`master_jacobian`] or [`slave_jacobian`]. Pure math.
pub fn joint_torque_from_cart_force(
    jacobian: &Matrix2<f64>,
    force_n: Vector2<f64>,
) -> Vector2<f64> {
    jacobian.transpose() * force_n
}

/// Cartesian end-point velocity from joint velocities, `ṗ = J θ̇` (4.6), (4.8). Pure math.
pub fn cart_velocity_from_joint_velocity(
    jacobian: &Matrix2<f64>,
    theta_dot_rad_s: Vector2<f64>,
) -> Vector2<f64> {
    jacobian * theta_dot_rad_s
}

/// The smallest |det J| (m²) accepted by the inverse maps; below it the pose is treated as
/// singular (the arm is stretched or folded) and the maps refuse rather than amplify noise.
pub const MIN_JACOBIAN_DET_M2: f64 = 1e-9;

fn inverse_jacobian(jacobian: &Matrix2<f64>) -> Result<Matrix2<f64>> {
    let det = jacobian.determinant();
    if !det.is_finite() || det.abs() < MIN_JACOBIAN_DET_M2 {
        return Err(LarError::infeasible(
            "jacobian",
            format!("singular pose: |det J| = {det:e} m² < {MIN_JACOBIAN_DET_M2:e} m²"),
        ));
    }
    jacobian
        .try_inverse()
        .ok_or_else(|| LarError::infeasible("jacobian", "singular pose: J is not invertible"))
}

/// Cartesian end-point force equivalent to joint torques, `f = J⁻ᵀ τ` (inverse of (4.9)–(4.12)).
/// Fails with `Infeasible("jacobian")` at a singular pose.
pub fn cart_force_from_joint_torque(
    jacobian: &Matrix2<f64>,
    torque_n_m: Vector2<f64>,
) -> Result<Vector2<f64>> {
    Ok(inverse_jacobian(jacobian)?.transpose() * torque_n_m)
}

/// Joint velocities producing a Cartesian end-point velocity, `θ̇ = J⁻¹ ṗ` (used in (4.28)).
/// Fails with `Infeasible("jacobian")` at a singular pose.
pub fn joint_velocity_from_cart_velocity(
    jacobian: &Matrix2<f64>,
    p_dot_m_s: Vector2<f64>,
) -> Result<Vector2<f64>> {
    Ok(inverse_jacobian(jacobian)? * p_dot_m_s)
}

/// Wrap an angle to (−π, π].
fn wrap_rad(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// Shared closed-form IK. Both robots place link 1 at absolute angle φ1 = θ1 + π/2 (from +X) and
/// link 2 at absolute angle φ2 (master: θ2m; slave: θ1s + θ2s), with
/// `p + (L2, L1) = L1 (cos φ1, sin φ1) + L2 (cos φ2, sin φ2)`. Equation (4.5) is *not*
/// separable (x and y each depend on both angles), so this is the standard two-link solution
/// on the branch containing home (φ2 − φ1 = −π/2), i.e. φ2 − φ1 ∈ (−π, 0).
/// Returns `[φ1 − π/2, φ2 − φ1]` (θ1 and the relative angle β).
fn planar_ik(field: &str, links_m: [f64; 2], p_m: [f64; 2]) -> Result<[f64; 2]> {
    let [l1, l2] = validate_links(&format!("{field}.links_m"), links_m)?;
    let [x, y] = validate_angles(&format!("{field}.p_m"), p_m)?;
    let (wx, wy) = (x + l2, y + l1);
    let r2 = wx * wx + wy * wy;
    let (r_min, r_max) = ((l1 - l2).abs(), l1 + l2);
    let r = r2.sqrt();
    // Reach check with a relative margin: at the boundary the pose is singular anyway.
    let tol = 1e-12 * r_max;
    if r > r_max + tol || r < r_min - tol {
        return Err(LarError::infeasible(
            format!("{field}.p_m"),
            format!(
                "out of reach: distance {r:.6} m from the base joint is outside [{r_min:.6}, {r_max:.6}] m"
            ),
        ));
    }
    let cos_beta = ((r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    let beta = -cos_beta.acos();
    let phi1 = wy.atan2(wx) - (l2 * beta.sin()).atan2(l1 + l2 * beta.cos());
    Ok([wrap_rad(phi1 - std::f64::consts::FRAC_PI_2), beta])
}

/// Master inverse kinematics: joint angles `[θ1m, θ2m]` with `master_position_m(θ) = p_m`
/// (inverse of (4.5)), on the elbow branch that contains home. Validates `links_m` (positive)
/// and `p_m` (finite); fails with `Infeasible("master.p_m")` out of reach.
pub fn master_joint_from_cart(links_m: [f64; 2], p_m: [f64; 2]) -> Result<[f64; 2]> {
    let [t1, beta] = planar_ik("master", links_m, p_m)?;
    Ok([t1, wrap_rad(t1 + std::f64::consts::FRAC_PI_2 + beta)])
}

/// Slave inverse kinematics: joint angles `[θ1s, θ2s]` with `slave_position_m(θ) = p_s`
/// (inverse of (4.7)), on the branch that contains home. Validates like
/// [`master_joint_from_cart`]; errors name `slave.*`.
pub fn slave_joint_from_cart(links_m: [f64; 2], p_s: [f64; 2]) -> Result<[f64; 2]> {
    let [t1, beta] = planar_ik("slave", links_m, p_s)?;
    Ok([t1, wrap_rad(beta + std::f64::consts::FRAC_PI_2)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const DEG: f64 = std::f64::consts::PI / 180.0;
    const L: [f64; 2] = THESIS_LINKS_M;

    fn poses() -> Vec<[f64; 2]> {
        let mut v = Vec::new();
        for a in [-40.0, -9.0, 0.0, 7.5, 30.0] {
            for b in [-35.0, 0.0, 9.0, 25.0] {
                v.push([a * DEG, b * DEG]);
            }
        }
        v
    }

    /// Central-difference Jacobian of a position map.
    fn numeric_jacobian(f: impl Fn([f64; 2]) -> Vector2<f64>, t: [f64; 2]) -> Matrix2<f64> {
        let h = 1e-6;
        let mut j = Matrix2::zeros();
        for k in 0..2 {
            let (mut tp, mut tm) = (t, t);
            tp[k] += h;
            tm[k] -= h;
            j.set_column(k, &((f(tp) - f(tm)) / (2.0 * h)));
        }
        j
    }

    #[test]
    fn home_is_origin_for_both_robots() {
        assert_relative_eq!(
            master_position_m(L, [0.0, 0.0]).norm(),
            0.0,
            epsilon = 1e-15
        );
        assert_relative_eq!(slave_position_m(L, [0.0, 0.0]).norm(), 0.0, epsilon = 1e-15);
    }

    #[test]
    fn jacobians_match_finite_differences_of_forward_kinematics() {
        for t in poses() {
            let jm = numeric_jacobian(|q| master_position_m(L, q), t);
            assert_relative_eq!(master_jacobian(L, t), jm, epsilon = 1e-8);
            let js = numeric_jacobian(|q| slave_position_m(L, q), t);
            assert_relative_eq!(slave_jacobian(L, t), js, epsilon = 1e-8);
        }
    }

    #[test]
    fn jacobian_dots_match_finite_differences_along_a_trajectory() {
        let w = [0.7, -1.3];
        let h = 1e-6;
        for t in poses() {
            let at = |dt: f64| [t[0] + w[0] * dt, t[1] + w[1] * dt];
            let num_m = (master_jacobian(L, at(h)) - master_jacobian(L, at(-h))) / (2.0 * h);
            assert_relative_eq!(master_jacobian_dot(L, t, w), num_m, epsilon = 1e-8);
            let num_s = (slave_jacobian(L, at(h)) - slave_jacobian(L, at(-h))) / (2.0 * h);
            assert_relative_eq!(slave_jacobian_dot(L, t, w), num_s, epsilon = 1e-8);
        }
    }

    #[test]
    fn q_maps_master_pose_onto_the_same_slave_end_point() {
        let q = slave_joint_from_master_joint();
        for t in poses() {
            let ts = q * Vector2::from(t);
            let ts_fn = slave_angles_from_master_angles(t);
            assert_relative_eq!(ts, Vector2::from(ts_fn), epsilon = 1e-15);
            assert_relative_eq!(
                slave_position_m(L, ts_fn),
                master_position_m(L, t),
                epsilon = 1e-15
            );
            // J_s Q = J_m: equal Cartesian velocity for Q-mapped joint velocities.
            assert_relative_eq!(
                slave_jacobian(L, ts_fn) * q,
                master_jacobian(L, t),
                epsilon = 1e-15
            );
            assert_relative_eq!(
                Vector2::from(master_angles_from_slave_angles(ts_fn)),
                Vector2::from(t),
                epsilon = 1e-15
            );
        }
    }

    #[test]
    fn ik_round_trips_for_both_robots() {
        for t in poses() {
            let p = master_position_m(L, t);
            let back = master_joint_from_cart(L, [p.x, p.y]).expect("reachable");
            assert_relative_eq!(Vector2::from(back), Vector2::from(t), epsilon = 1e-10);
            let ts = slave_angles_from_master_angles(t);
            let ps = slave_position_m(L, ts);
            let back_s = slave_joint_from_cart(L, [ps.x, ps.y]).expect("reachable");
            assert_relative_eq!(Vector2::from(back_s), Vector2::from(ts), epsilon = 1e-10);
        }
    }

    #[test]
    fn task_zero_position_claim_of_section_4_3() {
        // θ1m = −9°, θ2m = 0° gives x ≈ 0.0397 m but y ≈ −3.1 mm, not 0.
        let p = master_position_m(L, TASK_ZERO_MASTER_NOMINAL_RAD);
        assert_relative_eq!(p.x, 0.254 * (9.0 * DEG).sin(), epsilon = 1e-15);
        assert!((p.x - 0.04).abs() < 3e-4, "x = {}", p.x);
        assert!((p.y + 0.003127).abs() < 1e-6, "y = {}", p.y);
        // The exact joint angles of (0.04, 0) are within a degree of the stated ones.
        let t = master_joint_from_cart(L, TASK_ZERO_MASTER_CART_M).expect("reachable");
        let p = master_position_m(L, t);
        assert_relative_eq!(p, Vector2::new(0.04, 0.0), epsilon = 1e-12);
        assert!((t[0] / DEG + 9.0).abs() < 1.0, "θ1m = {}°", t[0] / DEG);
        assert!((t[1] / DEG).abs() < 1.0, "θ2m = {}°", t[1] / DEG);
    }

    #[test]
    fn force_maps_conserve_power_and_invert() {
        let f = Vector2::new(3.0, -1.5);
        let w = Vector2::new(0.4, 0.9);
        for t in poses() {
            let j = master_jacobian(L, t);
            let tau = joint_torque_from_cart_force(&j, f);
            // Virtual work: fᵀ ṗ = τᵀ θ̇.
            let pdot = cart_velocity_from_joint_velocity(&j, w);
            assert_relative_eq!(f.dot(&pdot), tau.dot(&w), epsilon = 1e-14);
            let f_back = cart_force_from_joint_torque(&j, tau).expect("regular");
            assert_relative_eq!(f_back, f, epsilon = 1e-10);
            let w_back = joint_velocity_from_cart_velocity(&j, pdot).expect("regular");
            assert_relative_eq!(w_back, w, epsilon = 1e-10);
        }
    }

    #[test]
    fn singular_and_out_of_reach_poses_are_refused() {
        // Master links parallel (θ2m = θ1m + 90°): J_m is singular.
        let j = master_jacobian(L, [0.1, 0.1 + std::f64::consts::FRAC_PI_2]);
        let e = cart_force_from_joint_torque(&j, Vector2::new(1.0, 0.0)).expect_err("singular");
        assert_eq!(e.field(), Some("jacobian"));
        let e = master_joint_from_cart(L, [2.0, 0.0]).expect_err("too far");
        assert_eq!(e.field(), Some("master.p_m"));
        let e = slave_joint_from_cart([0.254, -1.0], [0.0, 0.0]).expect_err("bad link");
        assert_eq!(e.field(), Some("slave.links_m[1]"));
        let e = master_joint_from_cart(L, [f64::NAN, 0.0]).expect_err("nan");
        assert_eq!(e.field(), Some("master.p_m[0]"));
        assert!(validate_angles("theta", [0.0, f64::INFINITY]).is_err());
    }
}
