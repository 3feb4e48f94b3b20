//! The counterfactual preview of a prescription: a TOOL session on the simulated home robot,
//! run synchronously at 1 kHz, driven by a **recorded hand-force sequence** ([`RecordedForce`],
//! the patient's force from a TIL or TOOL recording) instead of the simulated patient's
//! pushes. What the patient's robot would do with this prescription under that force: the
//! predicted motion, its peaks against the limits, the tracking error and the first trip.
//!
//! It is the home agent's TOOL period, stage for stage (`agent/src/session/stages.rs`), with
//! the same core objects in the same configuration: the law of [`crate::control::tool::tool_law`]
//! ([`TdeSwitch`] + [`TargetModel`], [`ToolLawConfig::DEFAULT`]), the phase-start
//! [`CosineBlend`] of [`HANDOVER_S`], the backward-difference [`JointDifferentiator`], the real
//! [`SafetySupervisor`] with the home robot's limits ([`ToolRobot::home_limits`]) and the
//! default watchdog, and the plant of the agent's simulated home robot (`agent::drivers::sim`):
//! [`OneDofRobot::thesis_slave`] / [`PlanarSlave::thesis`] at the task zero with Karnopp
//! friction, integrated in 10 kHz sub-steps under the held torque, braked in the safe state,
//! read through the Motoman [`JointEncoder`] and the seeded [`ForceSensor::ati_gamma`]. The
//! recorded force (linearly interpolated at the plant's sub-step times, held after its end)
//! is applied to the tool as the patient's force, minus an optional patient-arm damping
//! `B_p ẏ`. `agent/tests/preview_agrees.rs` runs the agent's own `TaskCycle` with its sim
//! driver on the same recorded force and checks that the two agree sample for sample.
//!
//! Owns: the replay loop and its report. Must not touch: the control laws, the limits and the
//! supervisor's rules (it uses them as they are), identification, I/O, wall-clock time.

use std::time::Duration;

use nalgebra::Vector2;
use serde::Serialize;

use crate::control::tool::{ToolLawConfig, ToolRobot, tool_law};
use crate::control::{CosineBlend, HANDOVER_S, JointDifferentiator, Prescription, TdeInput};
use crate::dynamics::SlaveDynamics;
use crate::error::{LarError, Result, non_negative};
use crate::kinematics::task::{Dof, TaskArm};
use crate::safety::{
    ImpedanceBounds, SafetyLimits, SafetySupervisor, SensorSnapshot, SupervisorConfig, TripEvent,
    TripReason,
};
use crate::sim::robots::{ForceSensor, JointEncoder, OneDofRobot, PlanarSlave};

/// The loop period (s) of the replay: the agent's 1 kHz.
pub const PERIOD_S: f64 = 1e-3;
/// The plant's sub-step rate (Hz): the agent's sim driver default.
pub const PLANT_RATE_HZ: f64 = 10_000.0;
/// The sim driver's longest plant gap per read (s); never reached on the replay's exact clock,
/// kept so the arithmetic is the driver's.
const MAX_PLANT_GAP_S: f64 = 0.0012;
/// Default and bounds of [`ReplayConfig::max_points`].
pub const DEFAULT_MAX_POINTS: usize = 2000;
pub const MIN_MAX_POINTS: usize = 2;
/// Longest recording replayed (s); a longer one is cut there ([`ReplayReport::truncated`]).
pub const MAX_DURATION_S: f64 = 1800.0;

/// The seed of the simulated F/T sensor of a sim driver seeded with `seed` (one definition for
/// the agent's sim driver and the replay).
pub fn force_sensor_seed(seed: u64) -> u64 {
    seed.wrapping_mul(31).wrapping_add(7)
}

/// A recorded hand force, one sequence per task axis at `sample_rate_hz`; sample `i` is at
/// `i / sample_rate_hz` s. Force by the patient on the tool (N), the sign of the home F/T
/// sensor (`f<a>_n` of a home upload, `slave_f<a>_n` of a master's TIL upload).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedForce {
    sample_rate_hz: f64,
    force_n: Vec<Vec<f64>>,
}

impl RecordedForce {
    /// Validated: rate finite and > 0 (`record.sample_rate_hz`), 1 or 2 axes
    /// (`record.force_n`), each non-empty and of the same length (`record.force_n[a]`), every
    /// sample finite (`record.force_n[a][i]`).
    pub fn new(sample_rate_hz: f64, force_n: Vec<Vec<f64>>) -> Result<Self> {
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(LarError::invalid(
                "record.sample_rate_hz",
                format!("must be finite and > 0, got {sample_rate_hz}"),
            ));
        }
        if force_n.is_empty() || force_n.len() > 2 {
            return Err(LarError::invalid(
                "record.force_n",
                format!("expected 1 or 2 axes, got {}", force_n.len()),
            ));
        }
        let n = force_n[0].len();
        for (a, axis) in force_n.iter().enumerate() {
            if axis.is_empty() {
                return Err(LarError::invalid(
                    format!("record.force_n[{a}]"),
                    "is empty: no samples to replay",
                ));
            }
            if axis.len() != n {
                return Err(LarError::invalid(
                    format!("record.force_n[{a}]"),
                    format!("has {} samples, axis 0 has {n}", axis.len()),
                ));
            }
            if let Some(i) = axis.iter().position(|f| !f.is_finite()) {
                return Err(LarError::invalid(
                    format!("record.force_n[{a}][{i}]"),
                    format!("must be finite, got {}", axis[i]),
                ));
            }
        }
        Ok(Self {
            sample_rate_hz,
            force_n,
        })
    }

    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }
    pub fn n_axes(&self) -> usize {
        self.force_n.len()
    }
    pub fn n_samples(&self) -> usize {
        self.force_n[0].len()
    }
    /// `n_samples / sample_rate_hz`, s.
    pub fn duration_s(&self) -> f64 {
        self.n_samples() as f64 / self.sample_rate_hz
    }

    /// The force on `axis` at `t_s`: linear between samples, the first sample before 0, the
    /// last one held after the end.
    pub fn force_at(&self, axis: usize, t_s: f64) -> f64 {
        let f = &self.force_n[axis];
        let x = t_s * self.sample_rate_hz;
        if x.is_nan() || x <= 0.0 {
            return f[0];
        }
        let i = x.floor() as usize;
        if i + 1 >= f.len() {
            return f[f.len() - 1];
        }
        let u = x - i as f64;
        f[i] + u * (f[i + 1] - f[i])
    }
}

/// What to replay with; [`ReplayConfig::default`] is the home agent's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayConfig {
    /// The TOOL law's choices ([`ToolLawConfig::DEFAULT`], what the agent runs).
    pub law: ToolLawConfig,
    /// The simulated sensors' seed (the sim driver's `seed`).
    pub seed: u64,
    /// Patient-arm damping on the tool, N·s/m (`f = f_rec − B_p ẏ`); default 0: the recorded
    /// force is applied as it was measured.
    pub patient_damping_n_s_m: f64,
    /// Most points of the decimated traces (≥ 2; default 2000).
    pub max_points: usize,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            law: ToolLawConfig::DEFAULT,
            seed: 1,
            patient_damping_n_s_m: 0.0,
            max_points: DEFAULT_MAX_POINTS,
        }
    }
}

/// One task axis of the decimated traces.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisTrace {
    pub axis: &'static str,
    /// Measured (encoder) end-point position relative to the task zero, m.
    pub position_m: Vec<f64>,
    /// The (shaped) reference the slave tracks, relative to the task zero, m (0 before driving
    /// and after a trip).
    pub reference_m: Vec<f64>,
    /// The F/T sensor's reading of the replayed hand force, N.
    pub force_n: Vec<f64>,
}

/// The decimated traces: every `stride`-th period.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayTrace {
    pub stride: usize,
    /// Loop time of each point (the period's deadline), s.
    pub t_s: Vec<f64>,
    pub axes: Vec<AxisTrace>,
}

/// The peak of one quantity against its limit, up to and including the trip's period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// Largest magnitude reached (unit in the field name of [`Peaks`]).
    pub value: f64,
    /// The supervisor's limit for it (on the axis or joint of the peak share).
    pub limit: f64,
    /// Largest `|value| / limit` over the axes or joints (≥ 1 trips).
    pub share: f64,
    /// Axis (displacement) or joint (velocity, acceleration) of the peak share; 0 for the force
    /// (a norm).
    pub index: usize,
    /// When, s.
    pub time_s: f64,
}

impl Peak {
    fn zero(limit: f64) -> Self {
        Self {
            value: 0.0,
            limit,
            share: 0.0,
            index: 0,
            time_s: 0.0,
        }
    }
    fn see(&mut self, value: f64, limit: f64, index: usize, time_s: f64) {
        let share = value.abs() / limit;
        if share.is_finite() && share > self.share {
            *self = Self {
                value: value.abs(),
                limit,
                share,
                index,
                time_s,
            };
        }
    }
}

/// Peaks against the home robot's limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peaks {
    /// End-point displacement from the task zero against the workspace box (per axis).
    pub displacement_m: Peak,
    /// The supervisor's filtered joint-speed estimate against the Appendix E limit.
    pub velocity_rad_s: Peak,
    /// The supervisor's joint-acceleration estimate against the Appendix E limit.
    pub accel_rad_s2: Peak,
    /// Measured hand-force norm against the 20 N limit.
    pub hand_force_n: Peak,
}

/// |measured − reference| over the tracked periods (driving, after the handover, untripped), m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingError {
    pub rms: f64,
    pub max: f64,
}

/// The first trip of the replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayTrip {
    /// The stable reason code (`velocity_limit`, `workspace`, …).
    pub reason: TripReason,
    pub time_s: f64,
    /// Axis or joint, where the reason has one.
    pub index: Option<usize>,
    pub value: Option<f64>,
    pub limit: Option<f64>,
    /// For people: "-0.4012 m against the limit 0.04 m (axis 0)".
    pub detail: String,
}

impl From<TripEvent> for ReplayTrip {
    fn from(e: TripEvent) -> Self {
        let finite = |v: f64| v.is_finite().then_some(v);
        Self {
            reason: e.reason,
            time_s: e.time_s,
            index: e.index,
            value: finite(e.value),
            limit: finite(e.limit),
            detail: e.detail(),
        }
    }
}

/// The outcome of one replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub n_dof: usize,
    /// Replayed loop time, s (the recording's length, cut at [`MAX_DURATION_S`]).
    pub duration_s: f64,
    pub cycles: u64,
    /// The recording was longer than [`MAX_DURATION_S`] and was cut.
    pub truncated: bool,
    pub trace: ReplayTrace,
    pub peaks: Peaks,
    pub tracking_error_m: TrackingError,
    /// Share of the tracked periods whose reference was shaped into the joint envelope.
    pub shaping_share: f64,
    /// The first trip, or `None`: the replay would have run to the end.
    pub trip: Option<ReplayTrip>,
}

/// Replay `prescription` on the simulated home robot of its task (1 axis: screwdriving, 2:
/// peg-in-hole) driven by `record`. The prescription is validated with the agent's rule set
/// ([`ImpedanceBounds::THESIS`]); errors name the field (`impedance.*`, `record.*`,
/// `max_points`, `patient_damping_n_s_m`).
pub fn replay(
    prescription: &Prescription,
    record: &RecordedForce,
    config: &ReplayConfig,
) -> Result<ReplayReport> {
    prescription.validate(&ImpedanceBounds::THESIS)?;
    if record.n_axes() != prescription.n_dof() {
        return Err(LarError::invalid(
            "record.force_n",
            format!(
                "has {} axes, the prescription {}",
                record.n_axes(),
                prescription.n_dof()
            ),
        ));
    }
    if config.max_points < MIN_MAX_POINTS {
        return Err(LarError::invalid(
            "max_points",
            format!("must be >= {MIN_MAX_POINTS}, got {}", config.max_points),
        ));
    }
    non_negative("patient_damping_n_s_m", config.patient_damping_n_s_m)?;
    let truncated = record.duration_s() > MAX_DURATION_S;
    let cycles = (record.duration_s().min(MAX_DURATION_S) / PERIOD_S + 1e-9).floor() as u64;
    if cycles == 0 {
        return Err(LarError::invalid(
            "record.force_n",
            format!(
                "is {} s long, shorter than one 1 ms period",
                record.duration_s()
            ),
        ));
    }
    let mut r = match prescription.n_dof() {
        1 => run::<1, OnePlant>(prescription, record, config, cycles)?,
        _ => run::<2, TwoPlant>(prescription, record, config, cycles)?,
    };
    r.truncated = truncated;
    Ok(r)
}

/// The simulated home robot's plant of an `N`-axis task, as the agent's sim driver steps it.
trait HomePlant<const N: usize>: Sized {
    fn new() -> Result<Self>;
    /// One sub-step of `h` at plant time `t` under `tau`; the patient's true task force.
    fn substep(
        &mut self,
        h: f64,
        t: f64,
        tau: [f64; N],
        record: &RecordedForce,
        damping: f64,
    ) -> [f64; N];
    fn hold_braked(&mut self);
    fn angles(&self) -> [f64; N];
    fn read_force(sensor: &mut ForceSensor, f: [f64; N]) -> [f64; N];
}

/// 1-DOF: Motoman joint 6 (`OneDofRobot::thesis_slave`, one sub-step per call).
struct OnePlant(OneDofRobot);

impl HomePlant<1> for OnePlant {
    fn new() -> Result<Self> {
        let s = OneDofRobot::thesis_slave();
        Ok(Self(OneDofRobot::new(
            "sim.slave",
            s.joint,
            s.friction,
            s.link_m,
            1,
        )?))
    }
    fn substep(
        &mut self,
        h: f64,
        t: f64,
        tau: [f64; 1],
        record: &RecordedForce,
        damping: f64,
    ) -> [f64; 1] {
        let robot = &mut self.0;
        let st = robot.state();
        let v = robot.jacobian_m() * st.theta_dot_rad_s;
        let fp = record.force_at(0, t) - damping * v;
        let ext = robot.jacobian_m() * fp;
        robot.step(h, tau[0], ext);
        [fp]
    }
    fn hold_braked(&mut self) {
        let th = self.0.state().theta_rad;
        self.0.set_state(th, 0.0);
    }
    fn angles(&self) -> [f64; 1] {
        [self.0.state().theta_rad]
    }
    fn read_force(sensor: &mut ForceSensor, f: [f64; 1]) -> [f64; 1] {
        [sensor.read(f[0])]
    }
}

/// 2-DOF: the planar slave of (4.65) with stiction on both joints, at the task zero.
struct TwoPlant(PlanarSlave);

impl HomePlant<2> for TwoPlant {
    fn new() -> Result<Self> {
        let zero = <Dof<2> as ToolRobot<2>>::home_zero_rad();
        let s = PlanarSlave::thesis(zero);
        Ok(Self(PlanarSlave::new(
            SlaveDynamics::THESIS,
            s.friction,
            s.links_m,
            zero,
            1,
        )?))
    }
    fn substep(
        &mut self,
        h: f64,
        t: f64,
        tau: [f64; 2],
        record: &RecordedForce,
        damping: f64,
    ) -> [f64; 2] {
        let robot = &mut self.0;
        let st = robot.state();
        let js = robot.jacobian();
        let v = js * Vector2::from(st.theta_dot_rad_s);
        let fp = [
            record.force_at(0, t) - damping * v[0],
            record.force_at(1, t) - damping * v[1],
        ];
        let ext: [f64; 2] = (js.transpose() * Vector2::from(fp)).into();
        robot.step(h, tau, ext);
        fp
    }
    fn hold_braked(&mut self) {
        let th = self.0.state().theta_rad;
        self.0.set_state(th, [0.0; 2]);
    }
    fn angles(&self) -> [f64; 2] {
        self.0.state().theta_rad
    }
    fn read_force(sensor: &mut ForceSensor, f: [f64; 2]) -> [f64; 2] {
        sensor.read2(f)
    }
}

fn minus<const N: usize>(a: [f64; N], b: [f64; N]) -> [f64; N] {
    std::array::from_fn(|i| a[i] - b[i])
}

fn norm<const N: usize>(a: [f64; N]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The replay loop: the agent's TOOL stages (read, control, supervise, command, record) on
/// the exact 1 kHz clock of a simulated run (period `k` wakes at `(k + 1)` ms).
fn run<const N: usize, P: HomePlant<N>>(
    prescription: &Prescription,
    record: &RecordedForce,
    config: &ReplayConfig,
    cycles: u64,
) -> Result<ReplayReport>
where
    Dof<N>: ToolRobot<N>,
{
    let z = prescription.impedance::<N>()?;
    let (mut sw, mut target) = tool_law::<N>(z, &config.law)?;
    let limits: SafetyLimits<N> = Dof::<N>::home_limits();
    let mut supervisor = SafetySupervisor::new(SupervisorConfig::with_limits(limits))?;
    let mut blend = CosineBlend::new(HANDOVER_S)?;
    let mut diff = JointDifferentiator::<N>::new();
    let links = Dof::<N>::THESIS_LINKS_M;
    let zero_m = Dof::<N>::slave_position_m(links, Dof::<N>::home_zero_rad());
    let half_width: [f64; N] = std::array::from_fn(|a| {
        (limits.workspace_max_m[a] - zero_m[a]).min(zero_m[a] - limits.workspace_min_m[a])
    });

    // The sim driver's state.
    let mut plant = P::new()?;
    let encoder = JointEncoder::MOTOMAN;
    let mut sensor = ForceSensor::ati_gamma(force_sensor_seed(config.seed));
    let h_s = 1.0 / PLANT_RATE_HZ;
    let mut t_plant_s = 0.0;
    let mut started = false;
    let mut torque = [0.0; N];
    let mut braked = false;

    // The cycle's state.
    let period = Duration::from_millis(1);
    let dt = period.as_secs_f64();
    let mut driving = false;

    let stride = (cycles as usize).div_ceil(config.max_points).max(1);
    let mut trace = ReplayTrace {
        stride,
        t_s: Vec::new(),
        axes: Dof::<N>::AXES
            .iter()
            .map(|a| AxisTrace {
                axis: a,
                position_m: Vec::new(),
                reference_m: Vec::new(),
                force_n: Vec::new(),
            })
            .collect(),
    };
    let mut peaks = Peaks {
        displacement_m: Peak::zero(half_width[0]),
        velocity_rad_s: Peak::zero(limits.joints[0].velocity_rad_s),
        accel_rad_s2: Peak::zero(limits.joints[0].accel_rad_s2),
        hand_force_n: Peak::zero(limits.hand_force_n),
    };
    let (mut err_max, mut err_sum_sq, mut tracked, mut shaped) = (0.0f64, 0.0f64, 0u64, 0u64);
    let mut trip: Option<TripEvent> = None;

    for k in 0..cycles {
        let now = period * u32::try_from(k + 1).unwrap_or(u32::MAX);
        let now_s = now.as_secs_f64();

        // Read (the sim driver's `read`).
        if !started {
            started = true;
            t_plant_s = now_s;
        }
        if now_s - t_plant_s > MAX_PLANT_GAP_S {
            t_plant_s = now_s - MAX_PLANT_GAP_S;
        }
        let plant_from_s = t_plant_s;
        let mut f_true = [0.0; N];
        let mut stepped = false;
        while t_plant_s + 0.5 * h_s <= now_s {
            let tau = if braked { [0.0; N] } else { torque };
            f_true = plant.substep(h_s, t_plant_s, tau, record, config.patient_damping_n_s_m);
            if braked {
                plant.hold_braked();
            }
            t_plant_s += h_s;
            stepped = true;
        }
        if !stepped {
            f_true = std::array::from_fn(|a| record.force_at(a, now_s));
        }
        let th = plant.angles();
        let q: [f64; N] = std::array::from_fn(|i| encoder.read(th[i]));
        let force = P::read_force(&mut sensor, f_true);
        let sample_interval_s = (k > 0).then_some(t_plant_s - plant_from_s);
        let w = diff.step(dt, q);
        let cart = Dof::<N>::slave_position_m(links, q);
        let rel: [f64; N] = (cart - zero_m).into();
        let cart: [f64; N] = cart.into();

        // Control.
        let mut out_torque = [0.0; N];
        let mut target_m = [0.0; N];
        let mut shaping = false;
        if !driving && !supervisor.is_tripped() {
            driving = true;
            blend.start();
            sw.restart();
            let p0 = target.setpoint_m;
            target.reset(std::array::from_fn(|i| rel[i] + p0[i]), [0.0; N]);
        }
        if driving {
            out_torque = sw.step(
                dt,
                TdeInput {
                    theta_rad: q,
                    theta_dot_rad_s: w,
                    force_n: force,
                },
            );
            let p0 = target.setpoint_m;
            let model_m = minus(target.step(dt, sw.active().filtered_force_n()), p0);
            target_m = sw
                .active()
                .reference_position_m()
                .map_or(model_m, |r| minus(r, p0));
            shaping = sw.active().reference_shaped();
            if blend.is_active() {
                out_torque = blend.step_joints(dt, [0.0; N], out_torque);
            }
        }

        // Supervise.
        let snap = SensorSnapshot {
            now_s,
            encoder_time_s: now_s,
            force_time_s: now_s,
            theta_rad: q,
            force_n: force,
            cart_position_m: cart,
            peer_last_heard_s: None,
            missed_deadlines: 0,
            estop_local: false,
            estop_remote: false,
        };
        let sample_dt_s = sample_interval_s
            .filter(|d| d.is_finite() && *d > 0.0)
            .unwrap_or(dt);
        let was_tripped = supervisor.is_tripped();
        let v = supervisor.step(&snap, out_torque, sample_dt_s);
        if let Some(e) = v.new_trip {
            trip.get_or_insert(e);
        }

        // Command (the driver's `write` / `safe_state`).
        let hold = v.tripped || v.brake || !driving;
        if v.tripped {
            driving = false;
        }
        braked = hold || v.torque_n_m.iter().any(|t| !t.is_finite());
        let applied = if braked { [0.0; N] } else { v.torque_n_m };
        torque = applied;
        sw.set_applied_torque(applied);

        // Record.
        if !was_tripped {
            for a in 0..N {
                peaks.displacement_m.see(rel[a], half_width[a], a, now_s);
            }
            peaks
                .hand_force_n
                .see(norm(force), limits.hand_force_n, 0, now_s);
            if driving || v.new_trip.is_some() {
                let (vel, acc) = (supervisor.velocity_rad_s(), supervisor.accel_rad_s2());
                for i in 0..N {
                    let j = limits.joints[i];
                    peaks.velocity_rad_s.see(vel[i], j.velocity_rad_s, i, now_s);
                    peaks.accel_rad_s2.see(acc[i], j.accel_rad_s2, i, now_s);
                }
            }
        }
        if driving && !v.tripped && !blend.is_active() {
            let e = norm(minus(rel, target_m));
            err_max = err_max.max(e);
            err_sum_sq += e * e;
            tracked += 1;
            shaped += u64::from(shaping);
        }
        if (k as usize).is_multiple_of(stride) {
            trace.t_s.push(now_s);
            for a in 0..N {
                let ax = &mut trace.axes[a];
                ax.position_m.push(rel[a]);
                ax.reference_m.push(target_m[a]);
                ax.force_n.push(force[a]);
            }
        }
    }
    Ok(ReplayReport {
        n_dof: N,
        duration_s: cycles as f64 * PERIOD_S,
        cycles,
        truncated: false,
        trace,
        peaks,
        tracking_error_m: TrackingError {
            rms: if tracked == 0 {
                0.0
            } else {
                (err_sum_sq / tracked as f64).sqrt()
            },
            max: err_max,
        },
        shaping_share: if tracked == 0 {
            0.0
        } else {
            shaped as f64 / tracked as f64
        },
        trip: trip.map(ReplayTrip::from),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Screwdriving-like pushes: `amplitude_n` from 2 s to 4 s and 6 s to 8 s (cosine rises of
    /// 0.3 s), 10 s at 1 kHz.
    fn pushes(amplitude_n: f64) -> RecordedForce {
        let push = |t: f64, on: f64| {
            let s = t - on;
            let smooth = |u: f64| 0.5 * (1.0 - (std::f64::consts::PI * u.clamp(0.0, 1.0)).cos());
            if s <= 0.0 {
                0.0
            } else if s < 0.3 {
                amplitude_n * smooth(s / 0.3)
            } else if s < 1.7 {
                amplitude_n
            } else {
                amplitude_n * (1.0 - smooth((s - 1.7) / 0.3))
            }
        };
        let f = (0..10_000)
            .map(|i| {
                let t = i as f64 * 1e-3;
                push(t, 2.0) + push(t, 6.0)
            })
            .collect();
        RecordedForce::new(1000.0, vec![f]).expect("valid record")
    }

    fn one(m: f64, b: f64, k: f64) -> Prescription {
        Prescription::from_axes(&[[m, b, k]]).expect("one axis")
    }

    #[test]
    fn the_thesis_impedance_replays_10_n_pushes_without_a_trip() {
        let r = replay(
            &one(3.89, 160.14, 3467.36),
            &pushes(10.0),
            &ReplayConfig::default(),
        )
        .expect("replays");
        assert!(r.trip.is_none(), "{:?}", r.trip);
        assert_eq!(r.cycles, 10_000);
        // 10 N on K = 3467 N/m: about 2.9 mm.
        let d = r.peaks.displacement_m.value;
        assert!((2.3e-3..3.3e-3).contains(&d), "displacement {d}");
        assert!((r.peaks.displacement_m.limit - 0.04).abs() < 1e-12);
        assert!(r.peaks.hand_force_n.value > 9.5 && r.peaks.hand_force_n.share < 0.6);
        assert!(r.peaks.velocity_rad_s.share < 1.0 && r.peaks.accel_rad_s2.share < 1.0);
        assert!(r.tracking_error_m.max < 0.3e-3, "{:?}", r.tracking_error_m);
        assert!(r.tracking_error_m.rms <= r.tracking_error_m.max);
        assert!(r.trace.t_s.len() <= DEFAULT_MAX_POINTS && r.trace.t_s.len() >= 1000);
        assert_eq!(r.trace.axes[0].position_m.len(), r.trace.t_s.len());
        // Deterministic.
        let again = replay(
            &one(3.89, 160.14, 3467.36),
            &pushes(10.0),
            &ReplayConfig::default(),
        )
        .expect("replays");
        assert_eq!(r, again);
    }

    #[test]
    fn a_soft_prescription_leaves_the_workspace_and_trips() {
        // 10 N on K = 200 N/m asks for 50 mm: the ±40 mm workspace trips.
        let r = replay(
            &one(1.0, 30.0, 200.0),
            &pushes(10.0),
            &ReplayConfig::default(),
        )
        .expect("replays");
        let trip = r.trip.expect("trips");
        assert_eq!(trip.reason, TripReason::Workspace, "{trip:?}");
        assert!(trip.time_s > 2.0 && trip.time_s < 4.0, "{trip:?}");
        assert!(r.peaks.displacement_m.share >= 1.0, "{:?}", r.peaks);
        assert!(trip.detail.contains("against the limit"), "{}", trip.detail);
    }

    #[test]
    fn bad_input_names_the_field() {
        let e = RecordedForce::new(1000.0, vec![vec![0.0, f64::NAN, 1.0]]).expect_err("NaN");
        assert_eq!(e.field(), Some("record.force_n[0][1]"));
        let e = RecordedForce::new(1000.0, vec![vec![]]).expect_err("empty");
        assert_eq!(e.field(), Some("record.force_n[0]"));
        let e = RecordedForce::new(1000.0, vec![]).expect_err("no axes");
        assert_eq!(e.field(), Some("record.force_n"));
        let e = RecordedForce::new(0.0, vec![vec![1.0]]).expect_err("rate");
        assert_eq!(e.field(), Some("record.sample_rate_hz"));
        let e = RecordedForce::new(1000.0, vec![vec![1.0], vec![1.0, 2.0]]).expect_err("ragged");
        assert_eq!(e.field(), Some("record.force_n[1]"));
        let short = RecordedForce::new(1000.0, vec![vec![0.0; 100]]).expect("valid");
        let two = Prescription::from_axes(&[[3.89, 160.14, 3467.36], [3.89, 160.14, 3467.36]])
            .expect("two axes");
        let e = replay(&two, &short, &ReplayConfig::default()).expect_err("axes");
        assert_eq!(e.field(), Some("record.force_n"));
        let e = replay(&one(1.0, 1.0, 3000.0), &short, &ReplayConfig::default())
            .expect_err("ζ below 0.6");
        assert!(e.field().is_some_and(|f| f.starts_with("impedance")), "{e}");
        let cfg = ReplayConfig {
            max_points: 1,
            ..ReplayConfig::default()
        };
        let e = replay(&one(3.89, 160.14, 3467.36), &short, &cfg).expect_err("max_points");
        assert_eq!(e.field(), Some("max_points"));
        let tiny = RecordedForce::new(1000.0, vec![vec![0.0]]).expect("one sample");
        let r = replay(&one(3.89, 160.14, 3467.36), &tiny, &ReplayConfig::default())
            .expect("one period");
        assert_eq!(r.cycles, 1);
    }

    #[test]
    fn the_interpolation_holds_the_ends() {
        let r = RecordedForce::new(10.0, vec![vec![0.0, 1.0, 3.0]]).expect("valid");
        assert_eq!(r.force_at(0, -1.0), 0.0);
        assert!((r.force_at(0, 0.05) - 0.5).abs() < 1e-12);
        assert!((r.force_at(0, 0.15) - 2.0).abs() < 1e-12);
        assert_eq!(r.force_at(0, 5.0), 3.0);
        assert!((r.duration_s() - 0.3).abs() < 1e-12);
    }

    #[test]
    fn the_2dof_notes_impedance_replays_on_the_planar_slave() {
        let f: Vec<f64> = (0..5000)
            .map(|i| if i > 1500 { 5.0 } else { 0.0 })
            .collect();
        let rec = RecordedForce::new(1000.0, vec![f.clone(), f]).expect("valid");
        let p = Prescription::from_axes(&[[10.35, 226.0, 3419.0], [2.98, 49.05, 386.0]])
            .expect("two axes");
        let r = replay(&p, &rec, &ReplayConfig::default()).expect("replays");
        assert_eq!(r.n_dof, 2);
        assert_eq!(r.trace.axes.len(), 2);
        // 5 N on K_y = 386 N/m: about 13 mm along Y.
        assert!(r.trip.is_none(), "{:?}", r.trip);
        let y = r.trace.axes[1].position_m.last().copied().unwrap_or(0.0);
        assert!((0.008..0.016).contains(&y), "y = {y}");
    }
}
