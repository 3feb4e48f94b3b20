//! 1-DOF kinematics of chapter 3 (3.1)–(3.3): a single link of length `L` rotating by θ, the
//! end point moving along Y. Used for both the master (L_m) and the slave (L_s).
//!
//! [`position_m`], [`velocity_m_s`], [`jacobian`] and [`joint_torque_from_cart_force`] are
//! **pure math on already-validated numbers** (validate `link_m` once with
//! [`crate::error::positive`]); [`joint_from_position`] and [`cart_force_from_joint_torque`]
//! validate their inputs and return [`LarError`] naming the field.

use crate::error::{LarError, Result, finite, positive};

/// Link length of both 1-DOF robots, Table 3.2: L_m = L_s = 0.267 m.
pub const THESIS_LINK_M: f64 = 0.267;

/// End-point position `y = L sin θ` (3.1). Pure math.
pub fn position_m(link_m: f64, theta_rad: f64) -> f64 {
    link_m * theta_rad.sin()
}

/// Jacobian `J = L cos θ` (3.2), `ẏ = J θ̇`. Pure math. Chapter 3's analysis uses the
/// small-angle value `J ≈ L` (see [`jacobian_small_angle`]).
pub fn jacobian(link_m: f64, theta_rad: f64) -> f64 {
    link_m * theta_rad.cos()
}

/// The small-angle Jacobian `J ≈ L` of section 3.2.4 (cos θ ≈ 1; worst error 3 % within 10°).
pub fn jacobian_small_angle(link_m: f64) -> f64 {
    link_m
}

/// End-point velocity `ẏ = L cos θ · θ̇` (3.2). Pure math.
pub fn velocity_m_s(link_m: f64, theta_rad: f64, theta_dot_rad_s: f64) -> f64 {
    jacobian(link_m, theta_rad) * theta_dot_rad_s
}

/// Joint torque from an end-point force along Y, `τ = J f` (3.3). Pure math.
pub fn joint_torque_from_cart_force(link_m: f64, theta_rad: f64, force_n: f64) -> f64 {
    jacobian(link_m, theta_rad) * force_n
}

/// End-point force equivalent to a joint torque, `f = τ / J` (inverse of (3.3)).
/// Fails at |cos θ| < 1e-9 (the link along Y cannot exert a Y force).
pub fn cart_force_from_joint_torque(link_m: f64, theta_rad: f64, torque_n_m: f64) -> Result<f64> {
    positive("link_m", link_m)?;
    finite("theta_rad", theta_rad)?;
    finite("torque_n_m", torque_n_m)?;
    let j = jacobian(link_m, theta_rad);
    if j.abs() < 1e-9 * link_m {
        return Err(LarError::infeasible(
            "theta_rad",
            format!(
                "singular pose: cos θ = {:e} (θ = {theta_rad} rad)",
                theta_rad.cos()
            ),
        ));
    }
    Ok(torque_n_m / j)
}

/// Joint angle for an end-point position, `θ = asin(y / L)` ∈ [−π/2, π/2] (inverse of (3.1)).
pub fn joint_from_position(link_m: f64, y_m: f64) -> Result<f64> {
    positive("link_m", link_m)?;
    finite("y_m", y_m)?;
    if y_m.abs() > link_m {
        return Err(LarError::infeasible(
            "y_m",
            format!("out of reach: |y| = {} m > L = {link_m} m", y_m.abs()),
        ));
    }
    Ok((y_m / link_m).asin())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn jacobian_is_the_derivative_of_position() {
        let h = 1e-6;
        for t in [-0.5, -0.17, 0.0, 0.1, 1.2] {
            let num =
                (position_m(THESIS_LINK_M, t + h) - position_m(THESIS_LINK_M, t - h)) / (2.0 * h);
            assert_relative_eq!(jacobian(THESIS_LINK_M, t), num, epsilon = 1e-9);
            assert_relative_eq!(
                velocity_m_s(THESIS_LINK_M, t, 2.0),
                2.0 * num,
                epsilon = 1e-8
            );
        }
    }

    #[test]
    fn small_angle_jacobian_error_is_within_three_percent_at_ten_degrees() {
        let t = 10f64.to_radians();
        let err = (jacobian_small_angle(THESIS_LINK_M) - jacobian(THESIS_LINK_M, t)).abs()
            / jacobian(THESIS_LINK_M, t);
        assert!(err < 0.016, "relative error {err}");
    }

    #[test]
    fn torque_and_force_maps_invert_and_conserve_power() {
        let (t, f, w) = (0.12, 4.0, 0.3);
        let tau = joint_torque_from_cart_force(THESIS_LINK_M, t, f);
        assert_relative_eq!(
            tau * w,
            f * velocity_m_s(THESIS_LINK_M, t, w),
            epsilon = 1e-15
        );
        let back = cart_force_from_joint_torque(THESIS_LINK_M, t, tau).expect("regular");
        assert_relative_eq!(back, f, epsilon = 1e-12);
        let e = cart_force_from_joint_torque(THESIS_LINK_M, std::f64::consts::FRAC_PI_2, 1.0)
            .expect_err("singular");
        assert_eq!(e.field(), Some("theta_rad"));
    }

    #[test]
    fn inverse_position_round_trips_and_validates() {
        let t = joint_from_position(THESIS_LINK_M, position_m(THESIS_LINK_M, -0.15)).expect("ok");
        assert_relative_eq!(t, -0.15, epsilon = 1e-14);
        assert_eq!(
            joint_from_position(0.0, 0.0).expect_err("bad").field(),
            Some("link_m")
        );
        assert_eq!(
            joint_from_position(0.267, 0.3).expect_err("far").field(),
            Some("y_m")
        );
    }
}
