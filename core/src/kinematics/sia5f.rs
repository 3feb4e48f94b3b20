//! Yaskawa Motoman SIA5F (7-DOF slave) kinematics of Appendix A: the modified (Craig) DH table
//! (Tables A.1/A.2), forward kinematics from it, the "put down" configuration (q2 = q3 = π/2)
//! in which joints 1, 4 and 6 are parallel, and the closed-form inverse kinematics (A.1)–(A.24)
//! that places the joint-6 axis at a desired (x, y) so that the slave takes the effective 2-DOF
//! geometry of section 4.2 (Table A.3). Also the joint speed/acceleration limits of Appendix E.
//!
//! Lengths are in metres here (the thesis tables use mm). [`Sia5fDimensions::new`] and
//! [`Sia5fDimensions::put_down_ik`] validate their inputs; [`Sia5fDimensions::forward`] is pure
//! math on already-validated numbers.
//!
//! **Deviation noted:** Table A.1 prints d5 = 275 mm, but (A.2) computes l4 from 270 mm, and only
//! 270 mm reproduces Table A.3 (a third-party SIA5 model also has 270 mm from the U to the B
//! axis). [`Sia5fDimensions::THESIS`] therefore uses d5 = 0.270 m; the field is public so the
//! 275 mm reading can be evaluated too (it moves q1 by about 0.02 rad).

use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

use crate::error::{LarError, Result, finite, positive};

const DEG: f64 = PI / 180.0;

/// Velocity limit of the sixth joint set in the robot's safety software, Appendix E: 20 °/s.
pub const JOINT6_SPEED_LIMIT_RAD_S: f64 = 20.0 * DEG;
/// Acceleration limit of the sixth joint, Appendix E: 375 °/s².
pub const JOINT6_ACCEL_LIMIT_RAD_S2: f64 = 375.0 * DEG;
/// Velocity limit of the second joint, Appendix E: 13 °/s. (The text says "second robot joint";
/// in the chapter-4 configuration the actuated joints are 1 and 6, so this may mean the second
/// *effective* joint — the brief of this project reads it as joint 2.)
pub const JOINT2_SPEED_LIMIT_RAD_S: f64 = 13.0 * DEG;
/// Acceleration limit of the second joint, Appendix E: 255 °/s².
pub const JOINT2_ACCEL_LIMIT_RAD_S2: f64 = 255.0 * DEG;

/// One row of a modified (Craig) DH table: frame i from frame i−1 is
/// `RotX(α_{i−1}) · TransX(a_{i−1}) · RotZ(θ_i) · TransZ(d_i)` with `θ_i = q_i + theta_offset_rad`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DhRow {
    pub alpha_prev_rad: f64,
    pub a_prev_m: f64,
    pub d_m: f64,
    pub theta_offset_rad: f64,
}

impl DhRow {
    /// The transform from frame i−1 to frame i at joint value `q_rad`.
    pub fn transform(&self, q_rad: f64) -> Isometry3<f64> {
        Isometry3::rotation(Vector3::x() * self.alpha_prev_rad)
            * Isometry3::translation(self.a_prev_m, 0.0, 0.0)
            * Isometry3::rotation(Vector3::z() * (q_rad + self.theta_offset_rad))
            * Isometry3::translation(0.0, 0.0, self.d_m)
    }
}

/// The non-zero lengths of Table A.1 (metres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sia5fDimensions {
    /// d3: joint 2 (L) to joint 4 (U) along the upper arm (270 mm).
    pub d3_m: f64,
    /// a3: offset of joint 4 (85 mm).
    pub a3_m: f64,
    /// a4: offset of joint 5 (60 mm).
    pub a4_m: f64,
    /// d5: joint 4 to joint 6 along the forearm (see the module note: 270 mm, Table A.1 says 275).
    pub d5_m: f64,
    /// d7: joint 6 to the flange (145 mm).
    pub d7_m: f64,
}

/// The three joint angles the inverse kinematics of Appendix A.2 solves for (rad); the others
/// are q2 = q3 = π/2 (put down) and q5 = q7 = 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PutDownJoints {
    pub q1_rad: f64,
    pub q4_rad: f64,
    pub q6_rad: f64,
}

impl PutDownJoints {
    /// The full joint vector q1..q7 (Table A.3's layout).
    pub fn joint_vector(&self) -> [f64; 7] {
        [
            self.q1_rad,
            FRAC_PI_2,
            FRAC_PI_2,
            self.q4_rad,
            0.0,
            self.q6_rad,
            0.0,
        ]
    }

    /// The full joint vector for the effective slave angles of section 4.2, taking `self` as
    /// the effective home: q1 = q1_home + θ1s, q6 = q6_home + θ2s, the others at home. Pure math.
    pub fn joint_vector_at(&self, theta_s_rad: [f64; 2]) -> [f64; 7] {
        let mut q = self.joint_vector();
        q[0] += theta_s_rad[0];
        q[5] += theta_s_rad[1];
        q
    }

    /// The effective slave angles `[θ1s, θ2s] = [q1 − q1_home, q6 − q6_home]` (section 4.2) of a
    /// joint vector, taking `self` as the effective home. Pure math.
    pub fn effective_angles(&self, q_rad: &[f64; 7]) -> [f64; 2] {
        [q_rad[0] - self.q1_rad, q_rad[5] - self.q6_rad]
    }
}

/// The planar geometry of the put-down robot, (A.1)–(A.7).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PutDownGeometry {
    /// l1: O0 to O4 in the x0-y0 plane (A.1).
    pub l1_m: f64,
    /// l4: O4 to O6 (A.2).
    pub l4_m: f64,
    /// l6: O6 to O7 (A.3).
    pub l6_m: f64,
    /// q10 (A.5), q40 (A.6), q60 (A.7): the planar angles at q1 = q4 = q6 = 0.
    pub q10_rad: f64,
    pub q40_rad: f64,
    pub q60_rad: f64,
}

impl Sia5fDimensions {
    /// Table A.1 with d5 = 270 mm as used by (A.2) (see the module note).
    pub const THESIS: Self = Self {
        d3_m: 0.270,
        a3_m: 0.085,
        a4_m: 0.060,
        d5_m: 0.270,
        d7_m: 0.145,
    };

    /// Validated dimensions (all finite and strictly positive).
    pub fn new(d3_m: f64, a3_m: f64, a4_m: f64, d5_m: f64, d7_m: f64) -> Result<Self> {
        let d = Self {
            d3_m,
            a3_m,
            a4_m,
            d5_m,
            d7_m,
        };
        d.validate()?;
        Ok(d)
    }

    /// The checks of [`Self::new`], for values built directly or deserialised.
    pub fn validate(&self) -> Result<()> {
        positive("sia5f.d3_m", self.d3_m)?;
        positive("sia5f.a3_m", self.a3_m)?;
        positive("sia5f.a4_m", self.a4_m)?;
        positive("sia5f.d5_m", self.d5_m)?;
        positive("sia5f.d7_m", self.d7_m)?;
        Ok(())
    }

    /// The DH table of Table A.2 (Table A.1 is its value at q = 0).
    pub fn dh_table(&self) -> [DhRow; 7] {
        let row = |alpha_prev_rad, a_prev_m, d_m, theta_offset_rad| DhRow {
            alpha_prev_rad,
            a_prev_m,
            d_m,
            theta_offset_rad,
        };
        [
            row(0.0, 0.0, 0.0, 0.0),
            row(FRAC_PI_2, 0.0, 0.0, 0.0),
            row(-FRAC_PI_2, 0.0, self.d3_m, 0.0),
            row(FRAC_PI_2, self.a3_m, 0.0, FRAC_PI_2),
            row(FRAC_PI_2, self.a4_m, self.d5_m, 0.0),
            row(-FRAC_PI_2, 0.0, 0.0, 0.0),
            row(FRAC_PI_2, 0.0, self.d7_m, 0.0),
        ]
    }

    /// Forward kinematics: the poses of frames 1..7 in the base frame 0 (index 0 is frame 1).
    /// Pure math.
    pub fn forward(&self, q_rad: [f64; 7]) -> [Isometry3<f64>; 7] {
        let table = self.dh_table();
        let mut frames = [Isometry3::identity(); 7];
        let mut t = Isometry3::identity();
        for i in 0..7 {
            t *= table[i].transform(q_rad[i]);
            frames[i] = t;
        }
        frames
    }

    /// The planar geometry (A.1)–(A.7) of the put-down robot.
    pub fn put_down_geometry(&self) -> PutDownGeometry {
        let l1 = self.d3_m.hypot(self.a3_m);
        let l4 = self.a4_m.hypot(self.d5_m);
        let q10 = (self.a3_m / l1).acos();
        let q40 = -(self.a4_m / l4).acos() + (FRAC_PI_2 - q10);
        PutDownGeometry {
            l1_m: l1,
            l4_m: l4,
            l6_m: self.d7_m,
            q10_rad: q10,
            q40_rad: q40,
            q60_rad: -q10 - q40,
        }
    }

    /// Inverse kinematics (A.8)–(A.24): q1, q4, q6 placing the joint-6 origin O6 at `xy_m` in the
    /// (x, y) frame of A.2 (x0-y0 rotated 90° counter-clockwise: x = y0, y = −x0), with link 6
    /// perpendicular to y0 (A.24). `|xy_m|` is the effective link length L1s of section 4.2.
    /// Uses the elbow branch s4 < 0 of (A.12). Fails with `Infeasible("sia5f.xy_m")` if the
    /// point is out of reach of the l1-l4 pair.
    pub fn put_down_ik(&self, xy_m: [f64; 2]) -> Result<PutDownJoints> {
        self.validate()?;
        let [x, y] = xy_m;
        finite("sia5f.xy_m[0]", x)?;
        finite("sia5f.xy_m[1]", y)?;
        let g = self.put_down_geometry();
        let (l1, l4) = (g.l1_m, g.l4_m);
        let c4 = (x * x + y * y - l1 * l1 - l4 * l4) / (2.0 * l1 * l4); // (A.11)
        if !(-1.0..=1.0).contains(&c4) {
            return Err(LarError::infeasible(
                "sia5f.xy_m",
                format!(
                    "out of reach: distance {:.4} m is outside [{:.4}, {:.4}] m",
                    x.hypot(y),
                    (l1 - l4).abs(),
                    l1 + l4
                ),
            ));
        }
        let s4 = -(1.0 - c4 * c4).sqrt(); // (A.12)
        let q4 = s4.atan2(c4) - g.q40_rad; // (A.13)
        let q1 = y.atan2(x) - (l4 * s4).atan2(l1 + l4 * c4) - g.q10_rad; // (A.23)
        let q6 = -FRAC_PI_2 - q1 - q4; // (A.24)
        Ok(PutDownJoints {
            q1_rad: q1,
            q4_rad: q4,
            q6_rad: q6,
        })
    }

    /// The effective home of section 4.2: O6 at (L1s, 0) (Table A.3 for L1s = 0.254 m).
    pub fn effective_home(&self, l1s_m: f64) -> Result<PutDownJoints> {
        positive("sia5f.l1s_m", l1s_m)?;
        self.put_down_ik([l1s_m, 0.0])
    }

    /// The slave end point of the effective 2-DOF model computed through the DH forward
    /// kinematics: the point `l2s_m` beyond O6 along link 6, at effective angles `theta_s_rad`
    /// about `home`, in the frame of (4.7) (X along link 6 at home, Y along O0→O6 at home, so
    /// X = −y and Y = x of the A.2 frame) relative to its home value. For `home` from
    /// [`Self::effective_home`] this equals
    /// [`crate::kinematics::slave_position_m`]`([L1s, l2s_m], theta_s_rad)`. Pure math.
    pub fn effective_slave_position_m(
        &self,
        home: &PutDownJoints,
        l2s_m: f64,
        theta_s_rad: [f64; 2],
    ) -> Vector2<f64> {
        let end = |q: [f64; 7]| {
            let frames = self.forward(q);
            let o6 = frames[5].transform_point(&Point3::origin());
            let o7 = frames[6].transform_point(&Point3::origin());
            let p = o6 + (o7 - o6).normalize() * l2s_m;
            // Base frame 0 → A.2 frame (x = y0, y = −x0) → (4.7) frame (X = −y = x0, Y = x = y0).
            Vector2::new(p.x, p.y)
        };
        end(home.joint_vector_at(theta_s_rad)) - end(home.joint_vector())
    }

    /// Where forward kinematics puts O6 (the joint-6 origin) and the unit direction of link 6
    /// (O6 → O7) in the (x, y) frame of A.2, for put-down joints. Pure math; used to verify
    /// [`Self::put_down_ik`] and by simulators.
    pub fn put_down_o6_xy(&self, joints: &PutDownJoints) -> ([f64; 2], [f64; 2]) {
        let frames = self.forward(joints.joint_vector());
        let o6 = frames[5].transform_point(&Point3::origin());
        let o7 = frames[6].transform_point(&Point3::origin());
        let d = (o7 - o6).normalize();
        // (x, y) = (y0, −x0).
        ([o6.y, -o6.x], [d.y, -d.x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const D: Sia5fDimensions = Sia5fDimensions::THESIS;

    #[test]
    fn geometry_reproduces_a1_to_a7() {
        let g = D.put_down_geometry();
        assert_relative_eq!(g.l1_m * 1e3, 283.06, epsilon = 0.005); // (A.1)
        assert_relative_eq!(g.l4_m * 1e3, 276.59, epsilon = 0.005); // (A.2)
        assert_relative_eq!(g.l6_m * 1e3, 145.0); // (A.3)
        assert_relative_eq!(g.q10_rad, 1.27, epsilon = 0.005); // (A.5)
        assert_relative_eq!(g.q40_rad, -1.05, epsilon = 0.005); // (A.6)
        assert_relative_eq!(g.q60_rad, -0.22, epsilon = 0.005); // (A.7)
    }

    #[test]
    fn table_a3_is_reproduced() {
        let j = D.effective_home(0.254).expect("reachable");
        // NOTES.md values (−1.1527, −0.1887, −0.2294) and thesis Table A.3 (−1.1525, −0.1887,
        // −0.2296); the full-precision evaluation is −1.15255, −0.18869, −0.22956.
        for (got, notes, thesis) in [
            (j.q4_rad, -1.1527, -1.1525),
            (j.q1_rad, -0.1887, -0.1887),
            (j.q6_rad, -0.2294, -0.2296),
        ] {
            assert!((got - notes).abs() < 1e-3, "{got} vs NOTES {notes}");
            assert!((got - thesis).abs() < 1e-3, "{got} vs thesis {thesis}");
        }
        assert_relative_eq!(j.q4_rad, -1.152_547, epsilon = 1e-6);
        assert_relative_eq!(j.q1_rad, -0.188_690, epsilon = 1e-6);
        assert_relative_eq!(j.q6_rad, -0.229_560, epsilon = 1e-6);
    }

    #[test]
    fn put_down_makes_joints_1_4_6_parallel_and_the_arm_planar() {
        let j = D.effective_home(0.254).expect("reachable");
        let frames = D.forward(j.joint_vector());
        for i in [0usize, 3, 5] {
            let z = frames[i] * Vector3::z();
            assert_relative_eq!(z, Vector3::z(), epsilon = 1e-12);
        }
        for f in &frames {
            assert_relative_eq!(f.translation.vector.z, 0.0, epsilon = 1e-12);
        }
        // At q1 = q4 = q6 = 0 the planar angles are q10, q10 + q40 and 0 (A.5)–(A.7).
        let zero = PutDownJoints {
            q1_rad: 0.0,
            q4_rad: 0.0,
            q6_rad: 0.0,
        };
        let frames = D.forward(zero.joint_vector());
        let o4 = frames[3].translation.vector;
        let g = D.put_down_geometry();
        assert_relative_eq!((-o4.x).atan2(o4.y), g.q10_rad, epsilon = 1e-12);
        let (_, dir6) = D.put_down_o6_xy(&zero);
        assert_relative_eq!(dir6[1].atan2(dir6[0]), 0.0, epsilon = 1e-12);
    }

    #[test]
    fn forward_kinematics_confirms_the_inverse_kinematics() {
        for xy in [[0.254, 0.0], [0.30, 0.05], [0.20, -0.10], [0.40, 0.15]] {
            let j = D.put_down_ik(xy).expect("reachable");
            let (o6, dir6) = D.put_down_o6_xy(&j);
            assert_relative_eq!(o6[0], xy[0], epsilon = 1e-12);
            assert_relative_eq!(o6[1], xy[1], epsilon = 1e-12);
            // (A.24): link 6 perpendicular to y0, i.e. along −y of the A.2 frame.
            assert_relative_eq!(dir6[0], 0.0, epsilon = 1e-12);
            assert_relative_eq!(dir6[1], -1.0, epsilon = 1e-12);
        }
        // The same holds with Table A.1's d5 = 275 mm (different angles, same construction).
        let d275 = Sia5fDimensions { d5_m: 0.275, ..D };
        let j = d275.effective_home(0.254).expect("reachable");
        let (o6, _) = d275.put_down_o6_xy(&j);
        assert_relative_eq!(o6[0], 0.254, epsilon = 1e-12);
        assert!((j.q1_rad - (-0.1887)).abs() > 0.01);
    }

    #[test]
    fn joints_1_and_6_realise_the_effective_slave_model_4_7() {
        let home = D.effective_home(0.254).expect("reachable");
        let (o6, _) = D.put_down_o6_xy(&home);
        let links = [o6[0].hypot(o6[1]), 0.2667];
        assert_relative_eq!(links[0], 0.254, epsilon = 1e-12);
        for theta in [[0.0, 0.0], [-0.157, 0.157], [0.3, -0.2], [-0.5, 0.8]] {
            let via_dh = D.effective_slave_position_m(&home, links[1], theta);
            let model = crate::kinematics::slave_position_m(links, theta);
            assert_relative_eq!(via_dh, model, epsilon = 1e-12);
            let q = home.joint_vector_at(theta);
            let back = home.effective_angles(&q);
            assert_relative_eq!(back[0], theta[0], epsilon = 1e-15);
            assert_relative_eq!(back[1], theta[1], epsilon = 1e-15);
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert_eq!(
            D.put_down_ik([1.0, 0.0]).expect_err("far").field(),
            Some("sia5f.xy_m")
        );
        assert_eq!(
            D.put_down_ik([f64::NAN, 0.0]).expect_err("nan").field(),
            Some("sia5f.xy_m[0]")
        );
        assert_eq!(
            Sia5fDimensions::new(0.27, 0.085, 0.06, -0.27, 0.145)
                .expect_err("neg")
                .field(),
            Some("sia5f.d5_m")
        );
        assert_eq!(
            D.effective_home(0.0).expect_err("zero").field(),
            Some("sia5f.l1s_m")
        );
    }

    #[test]
    fn appendix_e_limits_in_si() {
        assert_relative_eq!(JOINT6_SPEED_LIMIT_RAD_S, 0.349_066, epsilon = 1e-6);
        assert_relative_eq!(JOINT6_ACCEL_LIMIT_RAD_S2, 6.544_985, epsilon = 1e-6);
        assert_relative_eq!(JOINT2_SPEED_LIMIT_RAD_S, 0.226_893, epsilon = 1e-6);
        assert_relative_eq!(JOINT2_ACCEL_LIMIT_RAD_S2, 4.450_590, epsilon = 1e-6);
    }
}
