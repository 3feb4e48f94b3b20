//! Backward-difference joint velocity from (quantised) encoder angles, `θ̇_k = (θ_k − θ_{k−1})/dt`:
//! the velocity the loop feeds to [`super::dfr`] and [`super::tde`]. No filtering on purpose —
//! the TDE needs the undelayed last-interval velocity (its acceleration estimate is the next
//! difference, (3.14)); the safety layer filters its own estimates.

/// 1-DOF backward-difference differentiator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointDifferentiator1 {
    prev_rad: Option<f64>,
}

impl JointDifferentiator1 {
    pub fn new() -> Self {
        Self::default()
    }
    /// Velocity (rad/s) over the last `dt_s`; 0 on the first sample after a reset.
    pub fn step(&mut self, dt_s: f64, theta_rad: f64) -> f64 {
        let v = match self.prev_rad {
            Some(p) if dt_s > 0.0 => (theta_rad - p) / dt_s,
            _ => 0.0,
        };
        self.prev_rad = Some(theta_rad);
        v
    }
    pub fn reset(&mut self) {
        self.prev_rad = None;
    }
}

/// 2-DOF backward-difference differentiator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointDifferentiator2 {
    joints: [JointDifferentiator1; 2],
}

impl JointDifferentiator2 {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn step(&mut self, dt_s: f64, theta_rad: [f64; 2]) -> [f64; 2] {
        let v0 = self.joints[0].step(dt_s, theta_rad[0]);
        [v0, self.joints[1].step(dt_s, theta_rad[1])]
    }
    pub fn reset(&mut self) {
        self.joints.iter_mut().for_each(JointDifferentiator1::reset);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_a_ramp() {
        let mut d = JointDifferentiator2::new();
        assert_eq!(d.step(1e-3, [0.0, 1.0]), [0.0, 0.0]);
        let v = d.step(1e-3, [0.002, 0.999]);
        assert!((v[0] - 2.0).abs() < 1e-9 && (v[1] + 1.0).abs() < 1e-9);
        d.reset();
        assert_eq!(d.step(1e-3, [5.0, 5.0]), [0.0, 0.0]);
    }
}
