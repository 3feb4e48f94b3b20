//! Plants of the DFR teleoperator (Fig. 3.3): the master handle with the therapist's hand
//! rigidly on it, and one slave joint under the PD position controller `C_s = K_v + K_p/s`.
//! Each integrates its own continuous dynamics with RK4 over `dt`, inputs held (zero-order hold).

use super::people::Msd;
use crate::error::{Result, non_negative, positive};
use serde::{Deserialize, Serialize};

/// One classical RK4 step of the linear 2-state system `ẋ = v, v̇ = accel(x, v)`.
fn rk4(x: f64, v: f64, dt: f64, accel: impl Fn(f64, f64) -> f64) -> (f64, f64) {
    let k1x = v;
    let k1v = accel(x, v);
    let k2x = v + 0.5 * dt * k1v;
    let k2v = accel(x + 0.5 * dt * k1x, k2x);
    let k3x = v + 0.5 * dt * k2v;
    let k3v = accel(x + 0.5 * dt * k2x, k3x);
    let k4x = v + dt * k3v;
    let k4v = accel(x + dt * k3x, k4x);
    (
        x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
        v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
    )
}

/// The master handle (Cartesian effective mass `m_h = M_m / L_m²`, (3.4)) with the therapist's
/// hand on it. The hand moves rigidly with the handle, so the coupled dynamics are
/// `(M + m_h) ÿ = f_r + f_a − B ẏ − K y` with `f_r` the reflected force the motor applies and
/// `f_a` the therapist's active force; the force the therapist applies on the handle is then
/// `f = m_h ÿ − f_r = −(M ÿ + B ẏ + K y) + f_a`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandOnHandle {
    pub handle_mass_kg: f64,
    pub arm: Msd,
    /// Position relative to the zero position, m.
    pub y_m: f64,
    pub v_m_s: f64,
}

impl HandOnHandle {
    pub fn new(handle_mass_kg: f64, arm: Msd) -> Result<Self> {
        Ok(Self {
            handle_mass_kg: positive("master.handle_mass_kg", handle_mass_kg)?,
            arm,
            y_m: 0.0,
            v_m_s: 0.0,
        })
    }

    /// The 1-DOF master of Table 3.2: M_m = 0.052 kg·m² at L_m = 0.267 m.
    pub fn table_3_2_mass_kg() -> f64 {
        0.052 / (0.267 * 0.267)
    }

    fn accel(&self, y: f64, v: f64, reflected_n: f64, active_n: f64) -> f64 {
        (reflected_n + active_n - self.arm.b_n_s_m * v - self.arm.k_n_m * y)
            / (self.arm.m_kg + self.handle_mass_kg)
    }

    /// Acceleration now, m/s².
    pub fn accel_m_s2(&self, reflected_n: f64, active_n: f64) -> f64 {
        self.accel(self.y_m, self.v_m_s, reflected_n, active_n)
    }

    /// The force the therapist applies on the handle now, N (the master F/T reading before
    /// noise).
    pub fn hand_force_n(&self, reflected_n: f64, active_n: f64) -> f64 {
        self.handle_mass_kg * self.accel_m_s2(reflected_n, active_n) - reflected_n
    }

    pub fn step(&mut self, dt_s: f64, reflected_n: f64, active_n: f64) {
        let (y, v) = rk4(self.y_m, self.v_m_s, dt_s, |y, v| {
            self.accel(y, v, reflected_n, active_n)
        });
        self.y_m = y;
        self.v_m_s = v;
    }
}

/// Slave joint parameters (Table 3.2 for the 1-DOF slave).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SlaveParams {
    pub inertia_kg_m2: f64,
    pub damping_n_m_s_rad: f64,
    pub link_m: f64,
    /// `K_p` of `C_s = K_v + K_p/s`, N·m/rad (NOTES: 1285.03).
    pub k_p_n_m_rad: f64,
    /// `K_v` of `C_s`, N·m·s/rad (NOTES: 36.72).
    pub k_v_n_m_s_rad: f64,
}

impl SlaveParams {
    /// Table 3.2 read as NOTES prescribes: M_s=0.072, B_s=7.92, L_s=0.267, K_v=36.72,
    /// K_p=1285.03.
    pub fn table_3_2() -> Self {
        Self {
            inertia_kg_m2: 0.072,
            damping_n_m_s_rad: 7.92,
            link_m: 0.267,
            k_p_n_m_rad: 1285.03,
            k_v_n_m_s_rad: 36.72,
        }
    }

    pub fn validate(&self) -> Result<()> {
        positive("slave.inertia_kg_m2", self.inertia_kg_m2)?;
        non_negative("slave.damping_n_m_s_rad", self.damping_n_m_s_rad)?;
        positive("slave.link_m", self.link_m)?;
        non_negative("slave.k_p_n_m_rad", self.k_p_n_m_rad)?;
        non_negative("slave.k_v_n_m_s_rad", self.k_v_n_m_s_rad)?;
        Ok(())
    }
}

/// One slave joint, `M_s θ̈ + B_s θ̇ = K_v(θ̇_r − θ̇) + K_p(θ_r − θ) + L_s cos θ · f_p` (3.5):
/// it tracks the master's joint angle `θ_r = asin(y_m / L)` under the PD controller, computed
/// continuously (the 1 kHz sampling of the real controller is not modelled), and is pushed by
/// the patient force `f_p` at its end-effector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlaveJoint {
    pub params: SlaveParams,
    pub theta_rad: f64,
    pub omega_rad_s: f64,
}

impl SlaveJoint {
    pub fn new(params: SlaveParams) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params,
            theta_rad: 0.0,
            omega_rad_s: 0.0,
        })
    }

    /// End-effector position along the axis, `y = L sin θ` (3.1), m.
    pub fn y_m(&self) -> f64 {
        self.params.link_m * self.theta_rad.sin()
    }

    /// End-effector velocity `ẏ = L cos θ · θ̇` (3.2), m/s.
    pub fn v_m_s(&self) -> f64 {
        self.params.link_m * self.theta_rad.cos() * self.omega_rad_s
    }

    /// Advance by `dt_s` towards the reference joint angle and rate, with the patient force
    /// `patient_n` (held over the step).
    pub fn step(&mut self, dt_s: f64, theta_ref_rad: f64, omega_ref_rad_s: f64, patient_n: f64) {
        let p = self.params;
        let (theta, omega) = rk4(self.theta_rad, self.omega_rad_s, dt_s, |q, w| {
            let tau = p.k_v_n_m_s_rad * (omega_ref_rad_s - w)
                + p.k_p_n_m_rad * (theta_ref_rad - q)
                + p.link_m * q.cos() * patient_n
                - p.damping_n_m_s_rad * w;
            tau / p.inertia_kg_m2
        });
        self.theta_rad = theta;
        self.omega_rad_s = omega;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_on_handle_settles_at_the_static_deflection() {
        let arm = Msd::table_3_1_average();
        let mut h = HandOnHandle::new(HandOnHandle::table_3_2_mass_kg(), arm).expect("valid");
        for _ in 0..50_000 {
            h.step(1e-4, 5.0, 0.0);
        }
        assert!((h.y_m - 5.0 / arm.k_n_m).abs() < 1e-7, "y = {}", h.y_m);
        // At rest the therapist holds the reflected force: f = −f_r.
        assert!((h.hand_force_n(5.0, 0.0) + 5.0).abs() < 1e-4);
    }

    #[test]
    fn hand_force_satisfies_the_arm_equation() {
        let arm = Msd::table_3_1_average();
        let mut h = HandOnHandle::new(0.73, arm).expect("valid");
        for _ in 0..300 {
            h.step(1e-4, 8.0, 0.5);
        }
        let a = h.accel_m_s2(8.0, 0.5);
        let f = h.hand_force_n(8.0, 0.5);
        let lhs = arm.m_kg * a + arm.b_n_s_m * h.v_m_s + arm.k_n_m * h.y_m;
        assert!((lhs - (-f + 0.5)).abs() < 1e-9);
    }

    #[test]
    fn slave_tracks_a_static_reference() {
        let mut s = SlaveJoint::new(SlaveParams::table_3_2()).expect("valid");
        for _ in 0..50_000 {
            s.step(1e-4, 0.02, 0.0, 0.0);
        }
        assert!((s.theta_rad - 0.02).abs() < 1e-6);
    }
}
