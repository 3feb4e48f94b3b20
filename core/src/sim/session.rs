//! Session generators: the 1-DOF screwdriving TIL session of chapter 3 and the 2-DOF
//! peg-in-hole session of 4.3, built from the plants, people and sensors of this module and
//! sampled at the control rate (1 kHz) while integrating at a finer step (default 10 kHz).
//!
//! What is modelled, per axis (the 2-DOF axes are decoupled copies, as (4.38) assumes):
//! - the therapist's hand rigidly on the master handle ([`HandOnHandle`]), arm impedance M, B, K
//!   about the zero position, optional delayed voluntary correction and postural sway;
//! - DFR force reflection (3.4): the motor is commanded `K_f ·` (the slave F/T reading), sampled
//!   at the control rate and held (zero-order hold) between samples, through a first-order
//!   amplifier lag (`actuator_bandwidth_hz`, default 200 Hz);
//! - the slave joint tracking the master joint angle under `C_s = K_v + K_p/s` with inertia and
//!   damping (3.5), pushed by the patient (force source plus the patient's arm damping);
//! - sensors: master encoder quantisation, F/T noise and quantisation on both sides.
//!
//! Not modelled: joint friction and stiction, the communication delay, the 1 kHz sampling of
//! the slave's PD controller (it is continuous here), gravity, cross-coupling between axes.

use super::component_rng;
use super::people::VoluntaryCorrection;
use super::people::{Msd, PatientAxis, PosturalSway, PushSchedule, Therapist};
use super::plant::{HandOnHandle, SlaveJoint, SlaveParams};
use super::sensors::{AxisEncoder, ForceSensor};
use crate::error::{LarError, Result, non_negative, positive};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Sensor characteristics shared by the axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// F/T noise, N rms (ATI Gamma-like: 0.05).
    pub force_noise_rms_n: f64,
    /// F/T quantum, N (ATI Gamma-like: 1/40).
    pub force_resolution_n: f64,
    /// Master joint encoder counts per revolution (default: a 4096-line optical encoder decoded
    /// in quadrature, 16384 counts, ≈ 0.1 mm at L_m = 0.267 m; at 4096 counts the 0.4 mm
    /// quantum is a large fraction of the 1–5 mm displacements and dominates the error).
    pub encoder_counts_per_rev: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            force_noise_rms_n: 0.05,
            force_resolution_n: 1.0 / 40.0,
            encoder_counts_per_rev: 16384.0,
        }
    }
}

/// Timing and seed of a session.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SessionConfig {
    pub duration_s: f64,
    /// Output (control) rate, Hz.
    pub sample_rate_hz: f64,
    /// Integration steps per output sample.
    pub substeps: usize,
    pub seed: u64,
    pub sensors: SensorConfig,
}

impl SessionConfig {
    /// `duration_s` at 1 kHz, integrated at 10 kHz, default sensors.
    pub fn new(duration_s: f64, seed: u64) -> Self {
        Self {
            duration_s,
            sample_rate_hz: 1000.0,
            substeps: 10,
            seed,
            sensors: SensorConfig::default(),
        }
    }

    fn validate(&self) -> Result<usize> {
        positive("duration_s", self.duration_s)?;
        positive("sample_rate_hz", self.sample_rate_hz)?;
        if self.duration_s > 3600.0 {
            return Err(LarError::invalid(
                "duration_s",
                format!("must be <= 3600 s, got {}", self.duration_s),
            ));
        }
        if self.substeps == 0 || self.substeps > 1000 {
            return Err(LarError::invalid(
                "substeps",
                format!("must be in 1..=1000, got {}", self.substeps),
            ));
        }
        non_negative("sensors.force_noise_rms_n", self.sensors.force_noise_rms_n)?;
        non_negative(
            "sensors.force_resolution_n",
            self.sensors.force_resolution_n,
        )?;
        positive(
            "sensors.encoder_counts_per_rev",
            self.sensors.encoder_counts_per_rev,
        )?;
        Ok((self.duration_s * self.sample_rate_hz).round() as usize)
    }
}

/// Everything about one simulated axis except the patient's pushes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisConfig {
    /// Column name of the position (`y`, `x`); the force column is `f` + name.
    pub name: String,
    pub arm: Msd,
    pub voluntary: Option<VoluntaryCorrection>,
    pub sway: PosturalSway,
    /// Cartesian mass of the master handle, kg.
    pub handle_mass_kg: f64,
    /// Master link length (encoder and joint mapping), m.
    pub master_link_m: f64,
    pub slave: SlaveParams,
    /// DFR force-reflection gain `K_f` (3.4).
    pub force_reflection_gain: f64,
    pub patient_damping_n_s_m: f64,
    /// Bandwidth of the master's motor amplifier (first-order lag on the reflected force), Hz.
    /// Makes the commanded force continuous, as a real current loop does.
    pub actuator_bandwidth_hz: f64,
    /// The zero position in the recorded coordinate, m (4.3: x_m = 0.04 m).
    pub zero_m: f64,
}

impl AxisConfig {
    /// The 1-DOF screwdriving axis of chapter 3: Table 3.2 master and slave, K_f = 0.5.
    pub fn screwdriving(arm: Msd, voluntary: Option<VoluntaryCorrection>) -> Self {
        Self {
            name: "y".into(),
            arm,
            voluntary,
            sway: PosturalSway {
                rms_n: 0.1,
                corner_hz: 0.5,
            },
            handle_mass_kg: HandOnHandle::table_3_2_mass_kg(),
            master_link_m: 0.267,
            slave: SlaveParams::table_3_2(),
            force_reflection_gain: 0.5,
            patient_damping_n_s_m: 10.0,
            actuator_bandwidth_hz: 200.0,
            zero_m: 0.0,
        }
    }

    /// The X axis of the 2-DOF peg-in-hole task (4.5.1): K_f = 0.3, slave joint-1 gains
    /// K_p = 4629.50, K_v = 57.87, zero at x_m = 0.04 m. Handle mass α1/L² (4.61, diagonal
    /// only, an approximation).
    pub fn peg_in_hole_x(arm: Msd, voluntary: Option<VoluntaryCorrection>) -> Self {
        Self {
            name: "x".into(),
            handle_mass_kg: 0.0556 / (0.267 * 0.267),
            slave: SlaveParams {
                k_p_n_m_rad: 4629.50,
                k_v_n_m_s_rad: 57.87,
                ..SlaveParams::table_3_2()
            },
            force_reflection_gain: 0.3,
            zero_m: 0.04,
            ..Self::screwdriving(arm, voluntary)
        }
    }

    /// The Y axis of the 2-DOF peg-in-hole task: K_f = 0.3, K_p = 1468.61, K_v = 18.36, handle
    /// mass α3/L².
    pub fn peg_in_hole_y(arm: Msd, voluntary: Option<VoluntaryCorrection>) -> Self {
        Self {
            name: "y".into(),
            handle_mass_kg: 0.0687 / (0.267 * 0.267),
            slave: SlaveParams {
                k_p_n_m_rad: 1468.61,
                k_v_n_m_s_rad: 18.36,
                ..SlaveParams::table_3_2()
            },
            force_reflection_gain: 0.3,
            zero_m: 0.0,
            ..Self::screwdriving(arm, voluntary)
        }
    }
}

/// The recorded signals and the ground truth of one axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisRecord {
    pub name: String,
    /// Encoder reading of the handle position (zero offset included), m.
    pub position_m: Vec<f64>,
    /// Master F/T reading of the force applied by the therapist on the handle, N.
    pub force_n: Vec<f64>,
    pub true_position_m: Vec<f64>,
    pub true_force_n: Vec<f64>,
    pub voluntary_force_n: Vec<f64>,
    /// Force applied by the patient on the slave, N.
    pub patient_force_n: Vec<f64>,
    pub arm: Msd,
    pub voluntary: Option<VoluntaryCorrection>,
    pub push_onsets_s: Vec<f64>,
}

/// A simulated session at `sample_rate_hz`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulatedSession {
    pub sample_rate_hz: f64,
    pub t_s: Vec<f64>,
    pub axes: Vec<AxisRecord>,
}

impl SimulatedSession {
    pub fn axis(&self, name: &str) -> Option<&AxisRecord> {
        self.axes.iter().find(|a| a.name == name)
    }

    /// The session as the CSV the CLI reads: `t,<positions…>,<f+names…>`, SI units, 6
    /// significant digits (t with 6 decimals).
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(self.t_s.len() * (12 + 22 * self.axes.len()));
        out.push('t');
        for a in &self.axes {
            out.push(',');
            out.push_str(&a.name);
        }
        for a in &self.axes {
            out.push_str(",f");
            out.push_str(&a.name);
        }
        out.push('\n');
        for (i, t) in self.t_s.iter().enumerate() {
            let _ = write!(out, "{t:.6}");
            for a in &self.axes {
                out.push(',');
                out.push_str(&fmt_significant(a.position_m[i], 6));
            }
            for a in &self.axes {
                out.push(',');
                out.push_str(&fmt_significant(a.force_n[i], 6));
            }
            out.push('\n');
        }
        out
    }
}

/// `x` with `digits` significant digits in plain decimal notation, trailing zeros trimmed.
fn fmt_significant(x: f64, digits: usize) -> String {
    if x == 0.0 || !x.is_finite() {
        return if x.is_finite() {
            "0".into()
        } else {
            x.to_string()
        };
    }
    let magnitude = x.abs().log10().floor() as i64;
    let decimals = (digits as i64 - 1 - magnitude).clamp(0, 15) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" { "0".into() } else { s.into() }
    } else {
        s
    }
}

/// Simulate independent axes, each with its own pushes, under one seed.
pub fn simulate_axes(
    cfg: &SessionConfig,
    axes: &[(AxisConfig, PushSchedule)],
) -> Result<SimulatedSession> {
    let n = cfg.validate()?;
    let dt_sample = 1.0 / cfg.sample_rate_hz;
    let dt = dt_sample / cfg.substeps as f64;
    let t_s: Vec<f64> = (0..n).map(|k| k as f64 * dt_sample).collect();
    let mut records = Vec::with_capacity(axes.len());
    for (index, (axis, schedule)) in axes.iter().enumerate() {
        let stream = 16 * (index as u64 + 1);
        let mut therapist = Therapist::new(
            axis.arm,
            axis.voluntary,
            axis.sway,
            dt,
            component_rng(cfg.seed, stream),
        )?;
        let mut hand = HandOnHandle::new(axis.handle_mass_kg, axis.arm)?;
        let mut slave = SlaveJoint::new(axis.slave)?;
        let s = cfg.sensors;
        let mut master_ft = ForceSensor::with_rng(
            s.force_noise_rms_n,
            s.force_resolution_n,
            f64::INFINITY,
            component_rng(cfg.seed, stream + 1),
        )?;
        let mut slave_ft = ForceSensor::with_rng(
            s.force_noise_rms_n,
            s.force_resolution_n,
            f64::INFINITY,
            component_rng(cfg.seed, stream + 2),
        )?;
        let encoder = AxisEncoder::new(s.encoder_counts_per_rev, axis.master_link_m)?;
        let patient = PatientAxis {
            schedule: schedule.clone(),
            damping_n_s_m: axis.patient_damping_n_s_m,
        };
        let mut rec = AxisRecord {
            name: axis.name.clone(),
            position_m: Vec::with_capacity(n),
            force_n: Vec::with_capacity(n),
            true_position_m: Vec::with_capacity(n),
            true_force_n: Vec::with_capacity(n),
            voluntary_force_n: Vec::with_capacity(n),
            patient_force_n: Vec::with_capacity(n),
            arm: axis.arm,
            voluntary: axis.voluntary,
            push_onsets_s: schedule.onsets_s(),
        };
        let link = axis.master_link_m;
        positive("actuator_bandwidth_hz", axis.actuator_bandwidth_hz)?;
        let lag = (-dt * std::f64::consts::TAU * axis.actuator_bandwidth_hz).exp();
        // Commanded (held each cycle) and applied (after the amplifier lag) reflected force.
        let mut command_n: f64;
        let mut reflected_n = 0.0;
        for &t in &t_s {
            let active = therapist.active_force_n();
            let f_true = hand.hand_force_n(reflected_n, active);
            let fp = patient.force_on_slave_n(t, slave.v_m_s());
            rec.position_m.push(axis.zero_m + encoder.measure(hand.y_m));
            rec.force_n.push(master_ft.read(f_true));
            rec.true_position_m.push(axis.zero_m + hand.y_m);
            rec.true_force_n.push(f_true);
            rec.voluntary_force_n.push(therapist.voluntary_force_n());
            rec.patient_force_n.push(fp);
            // The control cycle: read the slave F/T, command the reflected force (held 1 cycle).
            command_n = axis.force_reflection_gain * slave_ft.read(fp);
            for sub in 0..cfg.substeps {
                let ts = t + sub as f64 * dt;
                let theta_m = (hand.y_m / link).clamp(-1.0, 1.0).asin();
                let omega_m = hand.v_m_s / (link * theta_m.cos());
                let fp = patient.force_on_slave_n(ts, slave.v_m_s());
                let active = therapist.active_force_n();
                slave.step(dt, theta_m, omega_m, fp);
                hand.step(dt, reflected_n, active);
                therapist.step(hand.y_m);
                reflected_n = command_n + (reflected_n - command_n) * lag;
            }
            if !(hand.y_m.is_finite() && slave.theta_rad.is_finite()) {
                return Err(LarError::Solver(format!(
                    "axis {}: simulation diverged at t = {t} s",
                    axis.name
                )));
            }
        }
        records.push(rec);
    }
    Ok(SimulatedSession {
        sample_rate_hz: cfg.sample_rate_hz,
        t_s,
        axes: records,
    })
}

/// The 1-DOF screwdriving TIL session (3.5.1): 20–26 pushes a minute of `amplitude_n` on the
/// slave (default use: (3, 15) N), first push after 2 s.
pub fn simulate_screwdriving(
    cfg: &SessionConfig,
    axis: &AxisConfig,
    amplitude_n: (f64, f64),
) -> Result<SimulatedSession> {
    cfg.validate()?;
    check_amplitude(amplitude_n)?;
    let mut rng = component_rng(cfg.seed, 1);
    let schedule = PushSchedule::screwdriving(cfg.duration_s, 2.0, amplitude_n, &mut rng);
    simulate_axes(cfg, &[(axis.clone(), schedule)])
}

fn check_amplitude(amplitude_n: (f64, f64)) -> Result<()> {
    non_negative("amplitude_n.min", amplitude_n.0)?;
    positive("amplitude_n.max", amplitude_n.1)?;
    if amplitude_n.0 > amplitude_n.1 {
        return Err(LarError::invalid(
            "amplitude_n",
            format!("min {} exceeds max {}", amplitude_n.0, amplitude_n.1),
        ));
    }
    Ok(())
}

/// The 2-DOF peg-in-hole session (4.3): one repetition every 5–7 s; each starts with a Y wiggle
/// for alignment (2–4 alternating lateral pulses of 1.5–4 N, 80–150 ms rises) followed, once
/// aligned, by an X insertion push of `x_amplitude_n` (150–400 ms rise, 0.6–1.2 s hold).
pub fn simulate_peg_in_hole(
    cfg: &SessionConfig,
    x_axis: &AxisConfig,
    y_axis: &AxisConfig,
    x_amplitude_n: (f64, f64),
) -> Result<SimulatedSession> {
    cfg.validate()?;
    check_amplitude(x_amplitude_n)?;
    let mut rng = component_rng(cfg.seed, 2);
    let (xs, ys) = PushSchedule::peg_in_hole(cfg.duration_s, 1.5, x_amplitude_n, &mut rng);
    simulate_axes(cfg, &[(x_axis.clone(), xs), (y_axis.clone(), ys)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_is_deterministic_under_a_seed() {
        let cfg = SessionConfig::new(5.0, 7);
        let axis = AxisConfig::screwdriving(Msd::table_3_1_average(), None);
        let a = simulate_screwdriving(&cfg, &axis, (3.0, 15.0)).expect("simulates");
        let b = simulate_screwdriving(&cfg, &axis, (3.0, 15.0)).expect("simulates");
        assert_eq!(a, b);
        let c = simulate_screwdriving(&SessionConfig::new(5.0, 8), &axis, (3.0, 15.0))
            .expect("simulates");
        assert_ne!(a.axes[0].force_n, c.axes[0].force_n);
    }

    #[test]
    fn recorded_force_obeys_the_arm_equation_and_energy_is_absorbed() {
        // Noise-free sensors: the true signals satisfy M ÿ + B ẏ + K y = −f + f_vol (3.8), and
        // the arm absorbs energy over the session (3.7), as in Fig. 3.4(a).
        let mut cfg = SessionConfig::new(12.0, 3);
        cfg.sensors.force_noise_rms_n = 0.0;
        cfg.sensors.force_resolution_n = 0.0;
        let arm = Msd::table_3_1_average();
        let mut axis = AxisConfig::screwdriving(arm, None);
        axis.sway.rms_n = 0.0;
        let s = simulate_screwdriving(&cfg, &axis, (3.0, 15.0)).expect("simulates");
        let a = &s.axes[0];
        let dt = 1.0 / s.sample_rate_hz;
        let y = &a.true_position_m;
        let mut worst: f64 = 0.0;
        let mut energy_j = 0.0;
        for i in 1..y.len() - 1 {
            let v = (y[i + 1] - y[i - 1]) / (2.0 * dt);
            let acc = (y[i + 1] - 2.0 * y[i] + y[i - 1]) / (dt * dt);
            let lhs = arm.m_kg * acc + arm.b_n_s_m * v + arm.k_n_m * y[i];
            worst = worst.max((lhs + a.true_force_n[i]).abs());
            energy_j += -a.true_force_n[i] * v * dt;
        }
        // The reflected force jumps every ms, so the central-difference acceleration is only
        // approximate; the residual must still be tiny relative to the forces (several N).
        assert!(worst < 0.2, "worst residual {worst} N");
        assert!(energy_j > 0.0, "energy {energy_j} J");
        let peak = a.force_n.iter().fold(0.0f64, |m, f| m.max(f.abs()));
        assert!(peak > 1.0 && peak < 10.0, "peak therapist force {peak} N");
    }

    #[test]
    fn csv_has_the_documented_header_and_rows() {
        let cfg = SessionConfig::new(8.0, 1);
        let x = AxisConfig::peg_in_hole_x(Msd::arm(3.379, 25.15, 980.552).expect("ok"), None);
        let y = AxisConfig::peg_in_hole_y(Msd::arm(0.518, 12.96, 112.617).expect("ok"), None);
        let s = simulate_peg_in_hole(&cfg, &x, &y, (5.0, 15.0)).expect("simulates");
        let csv = s.to_csv();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some("t,x,y,fx,fy"));
        assert_eq!(csv.lines().count(), 8001);
        let row: Vec<f64> = lines
            .nth(1)
            .expect("row")
            .split(',')
            .map(|v| v.parse().expect("number"))
            .collect();
        assert_eq!(row.len(), 5);
        assert!((row[0] - 0.001).abs() < 1e-12);
        assert!((row[1] - 0.04).abs() < 1e-3);
    }

    #[test]
    fn significant_digits() {
        assert_eq!(fmt_significant(0.00123456789, 6), "0.00123457");
        assert_eq!(fmt_significant(-12.5, 6), "-12.5");
        assert_eq!(fmt_significant(0.0, 6), "0");
        assert_eq!(fmt_significant(123456.7, 6), "123457");
    }
}
