//! Limits the supervisor enforces. Defaults: hand force 20 N; joint speed and acceleration of
//! Appendix E (SIA5F joint 6: 20 °/s, 375 °/s²; "second" joint: 13 °/s, 255 °/s²); joint ranges
//! and workspace boxes around the task zero; torque clamps (configurable, not from the thesis).

use crate::error::{LarError, Result, finite, positive};
use crate::kinematics::sia5f;

/// Hand (end-point) force limit default (N).
pub const DEFAULT_HAND_FORCE_N: f64 = 20.0;

/// Per-joint limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    pub velocity_rad_s: f64,
    pub accel_rad_s2: f64,
    /// Motor torque clamp |τ| ≤ this (N·m); saturation, not a trip.
    pub torque_n_m: f64,
    pub min_rad: f64,
    pub max_rad: f64,
}

/// Everything the supervisor checks against, for an `N`-joint robot whose task space also has
/// `N` axes (1-DOF: Y; 2-DOF: X, Y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits<const N: usize> {
    pub joints: [JointLimit; N],
    /// Limit on the Euclidean norm of the measured hand force (N).
    pub hand_force_n: f64,
    /// Workspace box of the end point (m, same frame as the snapshot's `cart_position_m`).
    pub workspace_min_m: [f64; N],
    pub workspace_max_m: [f64; N],
}

/// SIA5F joint 6 (the chapter-3 slave joint and the chapter-4 effective joint 2).
pub const MOTOMAN_JOINT6: JointLimit = JointLimit {
    velocity_rad_s: sia5f::JOINT6_SPEED_LIMIT_RAD_S,
    accel_rad_s2: sia5f::JOINT6_ACCEL_LIMIT_RAD_S2,
    torque_n_m: 30.0,
    min_rad: -0.35,
    max_rad: 0.35,
};

/// The chapter-4 effective joint 1 (SIA5F joint 1), with the Appendix E limits of the "second
/// robot joint" (13 °/s, 255 °/s²) — see [`sia5f::JOINT2_SPEED_LIMIT_RAD_S`] for the reading.
pub const MOTOMAN_EFFECTIVE_JOINT1: JointLimit = JointLimit {
    velocity_rad_s: sia5f::JOINT2_SPEED_LIMIT_RAD_S,
    accel_rad_s2: sia5f::JOINT2_ACCEL_LIMIT_RAD_S2,
    torque_n_m: 80.0,
    min_rad: -0.6,
    max_rad: 0.4,
};

impl SafetyLimits<1> {
    /// Chapter-3 slave: joint 6, ±0.35 rad (20°, twice the small-angle range of 3.2.4),
    /// end point Y within ±40 mm of home, 20 N.
    pub fn motoman_1dof() -> Self {
        Self {
            joints: [MOTOMAN_JOINT6],
            hand_force_n: DEFAULT_HAND_FORCE_N,
            workspace_min_m: [-0.04],
            workspace_max_m: [0.04],
        }
    }
}

impl SafetyLimits<2> {
    /// Chapter-4 slave: effective joints 1 and 6, end point within ±60 mm of `centre_m` (the
    /// task zero), 20 N.
    pub fn motoman_2dof(centre_m: [f64; 2]) -> Self {
        Self {
            joints: [MOTOMAN_EFFECTIVE_JOINT1, MOTOMAN_JOINT6],
            hand_force_n: DEFAULT_HAND_FORCE_N,
            workspace_min_m: [centre_m[0] - 0.06, centre_m[1] - 0.06],
            workspace_max_m: [centre_m[0] + 0.06, centre_m[1] + 0.06],
        }
    }
}

impl<const N: usize> SafetyLimits<N> {
    /// All finite, rates and clamps > 0, ranges and boxes non-empty. Errors name
    /// `limits.<field>`.
    pub fn validate(&self) -> Result<()> {
        positive("limits.hand_force_n", self.hand_force_n)?;
        for (i, j) in self.joints.iter().enumerate() {
            positive(
                &format!("limits.joints[{i}].velocity_rad_s"),
                j.velocity_rad_s,
            )?;
            positive(&format!("limits.joints[{i}].accel_rad_s2"), j.accel_rad_s2)?;
            positive(&format!("limits.joints[{i}].torque_n_m"), j.torque_n_m)?;
            finite(&format!("limits.joints[{i}].min_rad"), j.min_rad)?;
            finite(&format!("limits.joints[{i}].max_rad"), j.max_rad)?;
            if j.min_rad >= j.max_rad {
                return Err(LarError::invalid(
                    format!("limits.joints[{i}].max_rad"),
                    format!("must be > min_rad = {}, got {}", j.min_rad, j.max_rad),
                ));
            }
        }
        for a in 0..N {
            finite(
                &format!("limits.workspace_min_m[{a}]"),
                self.workspace_min_m[a],
            )?;
            finite(
                &format!("limits.workspace_max_m[{a}]"),
                self.workspace_max_m[a],
            )?;
            if self.workspace_min_m[a] >= self.workspace_max_m[a] {
                return Err(LarError::invalid(
                    format!("limits.workspace_max_m[{a}]"),
                    format!(
                        "must be > workspace_min_m[{a}] = {}, got {}",
                        self.workspace_min_m[a], self.workspace_max_m[a]
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Clamp each joint torque to its limit; returns the clamped torque and whether any
    /// element was clamped. Pure math (non-finite input is the supervisor's business).
    pub fn clamp_torque(&self, torque_n_m: [f64; N]) -> ([f64; N], bool) {
        let mut out = torque_n_m;
        let mut clamped = false;
        for i in 0..N {
            let l = self.joints[i].torque_n_m;
            let c = torque_n_m[i].clamp(-l, l);
            clamped |= c != torque_n_m[i];
            out[i] = c;
        }
        (out, clamped)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_appendix_e_and_valid() {
        let l = SafetyLimits::motoman_1dof();
        l.validate().expect("valid");
        assert!((l.joints[0].velocity_rad_s - 20f64.to_radians()).abs() < 1e-12);
        assert!((l.joints[0].accel_rad_s2 - 375f64.to_radians()).abs() < 1e-12);
        let l2 = SafetyLimits::motoman_2dof([0.0, 0.0]);
        l2.validate().expect("valid");
        assert!((l2.joints[0].velocity_rad_s - 13f64.to_radians()).abs() < 1e-12);
        assert!((l2.joints[0].accel_rad_s2 - 255f64.to_radians()).abs() < 1e-12);
        let (t, c) = l2.clamp_torque([100.0, -1.0]);
        assert!(c && t == [80.0, -1.0]);
        let mut bad = l2;
        bad.workspace_max_m[1] = -1.0;
        assert_eq!(
            bad.validate().expect_err("empty box").field(),
            Some("limits.workspace_max_m[1]")
        );
    }
}
