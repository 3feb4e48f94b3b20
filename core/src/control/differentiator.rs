//! Backward-difference joint velocity from (quantised) encoder angles, `θ̇_k = (θ_k − θ_{k−1})/dt`:
//! the velocity the loop feeds to [`super::dfr`] and [`super::tde`]. No filtering on purpose —
//! the TDE needs the undelayed last-interval velocity (its acceleration estimate is the next
//! difference, (3.14)); the safety layer filters its own estimates.

/// Backward-difference differentiator of `N` joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointDifferentiator<const N: usize> {
    prev_rad: Option<[f64; N]>,
}

impl<const N: usize> Default for JointDifferentiator<N> {
    fn default() -> Self {
        Self { prev_rad: None }
    }
}

impl<const N: usize> JointDifferentiator<N> {
    pub fn new() -> Self {
        Self::default()
    }
    /// Velocities (rad/s) over the last `dt_s`; 0 on the first sample after a reset.
    pub fn step(&mut self, dt_s: f64, theta_rad: [f64; N]) -> [f64; N] {
        let v = match self.prev_rad {
            Some(p) if dt_s > 0.0 => std::array::from_fn(|i| (theta_rad[i] - p[i]) / dt_s),
            _ => [0.0; N],
        };
        self.prev_rad = Some(theta_rad);
        v
    }
    pub fn reset(&mut self) {
        self.prev_rad = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_a_ramp() {
        let mut d = JointDifferentiator::new();
        assert_eq!(d.step(1e-3, [0.0, 1.0]), [0.0, 0.0]);
        let v = d.step(1e-3, [0.002, 0.999]);
        assert!((v[0] - 2.0).abs() < 1e-9 && (v[1] + 1.0).abs() < 1e-9);
        d.reset();
        assert_eq!(d.step(1e-3, [5.0, 5.0]), [0.0, 0.0]);
        let mut one = JointDifferentiator::<1>::new();
        one.step(1e-3, [0.0]);
        assert!((one.step(1e-3, [-0.001])[0] + 1.0).abs() < 1e-9);
    }
}
