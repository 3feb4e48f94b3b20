//! The `sim` driver: a [`RobotDriver`] over the `lar_core::sim::robots` plants with the
//! simulated person attached, so the agent's loop, controllers and safety layer run unchanged
//! against simulated hardware.
//!
//! - Role **master** (hospital side, Quanser): [`OneDofRobot::thesis_master`] (1-DOF) or
//!   [`PlanarMaster::thesis`] at the task zero (2-DOF) with the simulated therapist's hand on the
//!   handle: arm impedance `M ÿ + B ẏ + K y = −f + f_a` about the task zero (3.8), `f_a` the
//!   delayed voluntary correction plus postural sway ([`Therapist`]). The F/T sensor reads `f`,
//!   the force **by the therapist on the handle**.
//! - Role **home** (Motoman slave): [`OneDofRobot::thesis_slave`] (joint 6, stiction 9 N·m) or
//!   [`PlanarSlave::thesis`] at `Q θ_m0`, pushed by the simulated patient: screwdriving pushes
//!   (1-DOF, 20–26 a minute, [`PushSchedule::screwdriving`]) or peg-in-hole (2-DOF: Y wiggle, then
//!   an X push) through the patient's arm damping ([`PatientAxis`]). The F/T sensor reads the
//!   patient's force on the tool.
//!
//! The plant advances to the `now` given to [`RobotDriver::read`] in fixed sub-steps of
//! `1 / plant_rate_hz` (default 10 kHz) under the torque last written (zero-order hold), so a
//! [`crate::rt::SimClock`] runs whole sessions faster than real time. On the real clock a gap
//! longer than [`SimConfig::max_plant_gap_s`] (default 1.2 ms: one period plus wake jitter)
//! is a stall of the host the simulation runs on, and the simulated world freezes with it. Everything is seeded
//! ([`component_rng`] streams), so a run is a pure function of its configuration.
//!
//! The therapist's hand is integrated *with* the handle (its mass added to the mass matrix,
//! `M_h + Jᵀ M_a J`) rather than as an external force: an explicit coupling of a 1.9 kg hand to
//! a 0.7 kg handle diverges. That is why the master sub-step is written here and not delegated
//! to `PlanarMaster::step`.
//!
//! Sensor faults ([`SimFault`]) can be injected over time intervals for the safety tests.
//! `safe_state` zeroes the torque and engages the (simulated) brake: joints are held at rest.
//!
//! Must not own: control laws, safety decisions (the loop's `Cycle` does both).

use std::time::Duration;

use nalgebra::{Matrix2, Vector2};

use lar_core::dynamics::{MasterDynamics, OneDofJoint, SlaveDynamics};
use lar_core::kinematics::{one_dof, planar};
use lar_core::sim::replay::{RecordedForce, force_sensor_seed};
use lar_core::sim::robots::{
    ForceSensor, JointEncoder, OneDofRobot, PlanarMaster, PlanarSlave, StribeckFriction,
};
use lar_core::sim::{
    Msd, PatientAxis, PosturalSway, PushSchedule, Therapist, VoluntaryCorrection, component_rng,
};

use super::{DriverFault, MAX_JOINTS, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use crate::error::AgentError;

/// Which side of the teleoperator this simulated robot is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimRole {
    Master,
    Home,
}

/// A sensor fault injected over `[from, until)` (loop clock time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimFault {
    pub kind: SimFaultKind,
    pub from: Duration,
    pub until: Duration,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimFaultKind {
    /// The F/T reading is NaN.
    NanForce,
    /// The encoder reading of joint 0 is NaN.
    NanAngle,
    /// No new sample arrives (the previous one, with its old time stamp, is held).
    Stale,
    /// `force_n` is added to the F/T reading on every axis the robot has.
    ForceSpike { force_n: f64 },
}

/// The simulated person and plant of one agent.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub role: SimRole,
    /// 1 (chapter 3) or 2 (chapter 4).
    pub n_dof: usize,
    pub seed: u64,
    /// Therapist arm per task axis (1-DOF: `[0]` is the Y axis; 2-DOF: X, Y).
    pub therapist: [Msd; 2],
    /// The therapist's voluntary correction per task axis (1-DOF: `[0]`).
    pub voluntary: [Option<VoluntaryCorrection>; 2],
    pub sway: PosturalSway,
    /// Patient push schedule length (s): pushes are drawn for `[0, session_s]`.
    pub session_s: f64,
    /// Screwdriving push amplitudes (1-DOF) / X insertion amplitudes (2-DOF), N.
    pub push_amplitude_n: (f64, f64),
    /// Time before the first push, s (leaves room for the phase-start handover).
    pub lead_in_s: f64,
    pub patient_damping_n_s_m: f64,
    pub plant_rate_hz: f64,
    pub faults: Vec<SimFault>,
    /// Explicit patient pushes per axis (home role), replacing the drawn task schedule.
    pub pushes: Option<[PushSchedule; 2]>,
    /// A recorded hand force (home role), one sequence per task axis, replacing the pushes:
    /// the patient's force is `f_rec(t) − B_p ẏ` (the prescription preview's drive,
    /// [`lar_core::sim::replay`]).
    pub recorded_force: Option<std::sync::Arc<RecordedForce>>,
    /// The longest stretch of plant time one `read` integrates, s; `None` integrates every gap.
    /// The simulated robot and person run on the agent's host, so a hypervisor preemption of
    /// that host (on this class of VM, 5–50 ms every so often) freezes them too: the plant
    /// integrates at most this much of a longer gap and skips the rest (time jumps, the state
    /// doesn't). Without it a stall turns into open-loop physics under the last torque that a
    /// robot next to a real-time host would never see. The deadline watchdog still counts the
    /// late periods. Default 1.2 ms: one period plus wake jitter.
    pub max_plant_gap_s: Option<f64>,
}

impl SimConfig {
    /// Thesis defaults: Table 3.1 average therapist (both axes), no voluntary correction, 0.1 N
    /// sway at 0.5 Hz; pushes of 3–10 N after 2 s; patient damping 10 N·s/m; 10 kHz plant.
    /// (Pushes of 15 N with 0.1 s rises make the stiction-heavy slave break away faster than the
    /// Appendix E joint-6 acceleration limit of 375 °/s² in TIL, and the supervisor trips.)
    pub fn new(role: SimRole, n_dof: usize, seed: u64, session_s: f64) -> Self {
        Self {
            role,
            n_dof,
            seed,
            therapist: [Msd::table_3_1_average(); 2],
            voluntary: [None; 2],
            sway: PosturalSway {
                rms_n: 0.1,
                corner_hz: 0.5,
            },
            session_s,
            push_amplitude_n: (3.0, 10.0),
            lead_in_s: 2.0,
            patient_damping_n_s_m: 10.0,
            plant_rate_hz: 10_000.0,
            faults: Vec::new(),
            pushes: None,
            recorded_force: None,
            max_plant_gap_s: Some(0.0012),
        }
    }

    fn validate(&self) -> Result<(), AgentError> {
        if !(1..=2).contains(&self.n_dof) {
            return Err(AgentError::config(
                "sim.n_dof",
                format!("must be 1 or 2, got {}", self.n_dof),
            ));
        }
        lar_core::error::positive("sim.session_s", self.session_s)?;
        if let Some(r) = &self.recorded_force
            && r.n_axes() != self.n_dof
        {
            return Err(AgentError::config(
                "sim.recorded_force",
                format!("has {} axes, the robot {}", r.n_axes(), self.n_dof),
            ));
        }
        if let Some(gap) = self.max_plant_gap_s
            && !(gap.is_finite() && gap >= 0.0011)
        {
            return Err(AgentError::config(
                "sim.max_plant_gap_s",
                format!(
                    "must be finite and at least the 1 ms period plus a sub-step (0.0011 s), got {gap}"
                ),
            ));
        }
        lar_core::error::non_negative("sim.lead_in_s", self.lead_in_s)?;
        lar_core::error::non_negative("sim.patient_damping_n_s_m", self.patient_damping_n_s_m)?;
        lar_core::error::non_negative("sim.push_amplitude_n.min", self.push_amplitude_n.0)?;
        lar_core::error::positive("sim.push_amplitude_n.max", self.push_amplitude_n.1)?;
        if self.push_amplitude_n.0 > self.push_amplitude_n.1 {
            return Err(AgentError::config(
                "sim.push_amplitude_n",
                "min exceeds max".to_string(),
            ));
        }
        if !(1000.0..=100_000.0).contains(&self.plant_rate_hz) {
            return Err(AgentError::config(
                "sim.plant_rate_hz",
                format!("must be in 1000..=100000, got {}", self.plant_rate_hz),
            ));
        }
        for (i, a) in self.therapist.iter().enumerate() {
            Msd::arm(a.m_kg, a.b_n_s_m, a.k_n_m)
                .map_err(|e| AgentError::config(format!("sim.therapist[{i}]"), e.to_string()))?;
        }
        Ok(())
    }
}

/// The 2-DOF master's task zero (4.3) and the slave's, `Q θ_m0`: core's (the TOOL law's and the
/// preview's).
pub use lar_core::control::tool::{MASTER_ZERO_RAD, slave_zero_rad};

// One plant per driver, built once; boxing would only add an indirection per sub-step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Plant {
    Master1 {
        robot: OneDofRobot,
        /// Handle inertia and viscous friction without the hand.
        joint: OneDofJoint,
        therapist: Therapist,
    },
    Master2 {
        robot: PlanarMaster,
        therapists: [Therapist; 2],
        zero_m: [f64; 2],
        /// Joint acceleration over the last sub-step (PlanarMaster::set_state clears its own).
        accel: [f64; 2],
    },
    Home1 {
        robot: OneDofRobot,
        patient: PatientAxis,
    },
    Home2 {
        robot: PlanarSlave,
        patients: [PatientAxis; 2],
    },
}

/// Counters of a simulated run.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SimStats {
    pub reads: u64,
    pub writes: u64,
    pub safe_states: u64,
    pub substeps: u64,
    /// Plant time skipped over host stalls (see [`SimConfig::max_plant_gap_s`]), s.
    pub frozen_s: f64,
}

/// The simulated robot, person and sensors of one agent.
#[derive(Debug)]
pub struct SimDriver {
    config: SimConfig,
    plant: Plant,
    encoder: JointEncoder,
    force_sensor: ForceSensor,
    h_s: f64,
    /// Plant time (from the first `read`).
    t_plant_s: f64,
    started: bool,
    torque_n_m: [f64; 2],
    braked: bool,
    in_safe: bool,
    last: RobotState,
    last_f_true: [f64; 2],
    prev_q: [f64; 2],
    sequence: u64,
    stats: SimStats,
}

impl SimDriver {
    /// Build the plant and the simulated person. Errors name `sim.*`.
    pub fn new(config: SimConfig) -> Result<Self, AgentError> {
        config.validate()?;
        let h_s = 1.0 / config.plant_rate_hz;
        let seed = config.seed;
        let therapist = |axis: usize| {
            Therapist::new(
                config.therapist[axis],
                config.voluntary[axis],
                config.sway,
                h_s,
                component_rng(seed, 100 + axis as u64),
            )
        };
        let patient = |schedule: PushSchedule| PatientAxis {
            schedule,
            damping_n_s_m: config.patient_damping_n_s_m,
        };
        let mut prev_q = [0.0; 2];
        let (plant, encoder) = match (config.role, config.n_dof) {
            (SimRole::Master, 1) => {
                let joint = OneDofRobot::thesis_master().joint;
                let robot = OneDofRobot::new(
                    "sim.master",
                    joint,
                    StribeckFriction::NONE,
                    one_dof::THESIS_LINK_M,
                    1,
                )?;
                (
                    Plant::Master1 {
                        robot,
                        joint,
                        therapist: therapist(0)?,
                    },
                    JointEncoder::QUANSER,
                )
            }
            (SimRole::Master, _) => {
                let robot = PlanarMaster::new(
                    MasterDynamics::THESIS,
                    planar::THESIS_LINKS_M,
                    MASTER_ZERO_RAD,
                    1,
                )?;
                prev_q = MASTER_ZERO_RAD;
                (
                    Plant::Master2 {
                        zero_m: robot.position_m(),
                        robot,
                        therapists: [therapist(0)?, therapist(1)?],
                        accel: [0.0; 2],
                    },
                    JointEncoder::QUANSER,
                )
            }
            (SimRole::Home, 1) => {
                let s = OneDofRobot::thesis_slave();
                let robot = OneDofRobot::new("sim.slave", s.joint, s.friction, s.link_m, 1)?;
                let mut rng = component_rng(seed, 1);
                let schedule = match &config.pushes {
                    Some(p) => p[0].clone(),
                    None => PushSchedule::screwdriving(
                        config.session_s,
                        config.lead_in_s,
                        config.push_amplitude_n,
                        &mut rng,
                    ),
                };
                (
                    Plant::Home1 {
                        robot,
                        patient: patient(schedule),
                    },
                    JointEncoder::MOTOMAN,
                )
            }
            (SimRole::Home, _) => {
                let s = PlanarSlave::thesis(slave_zero_rad());
                let robot = PlanarSlave::new(
                    SlaveDynamics::THESIS,
                    s.friction,
                    s.links_m,
                    slave_zero_rad(),
                    1,
                )?;
                prev_q = slave_zero_rad();
                let mut rng = component_rng(seed, 2);
                let (xs, ys) = match &config.pushes {
                    Some([x, y]) => (x.clone(), y.clone()),
                    None => PushSchedule::peg_in_hole(
                        config.session_s,
                        config.lead_in_s,
                        config.push_amplitude_n,
                        &mut rng,
                    ),
                };
                (
                    Plant::Home2 {
                        robot,
                        patients: [patient(xs), patient(ys)],
                    },
                    JointEncoder::MOTOMAN,
                )
            }
        };
        let force_sensor = ForceSensor::ati_gamma(force_sensor_seed(seed));
        Ok(Self {
            h_s,
            plant,
            encoder,
            force_sensor,
            t_plant_s: 0.0,
            started: false,
            torque_n_m: [0.0; 2],
            braked: false,
            in_safe: false,
            last: RobotState::default(),
            last_f_true: [0.0; 2],
            prev_q,
            sequence: 0,
            stats: SimStats::default(),
            config,
        })
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn stats(&self) -> SimStats {
        self.stats
    }

    /// Plant time, s.
    pub fn plant_time_s(&self) -> f64 {
        self.t_plant_s
    }

    /// True task-space position relative to the task zero (ground truth for tests), m.
    pub fn true_position_m(&self) -> [f64; 2] {
        match &self.plant {
            Plant::Master1 { robot, .. } | Plant::Home1 { robot, .. } => [robot.position_m(), 0.0],
            Plant::Master2 { robot, zero_m, .. } => {
                let p = robot.position_m();
                [p[0] - zero_m[0], p[1] - zero_m[1]]
            }
            Plant::Home2 { robot, .. } => {
                let p = robot.position_m();
                let p0 = planar::slave_position_m(robot.links_m, slave_zero_rad());
                [p[0] - p0[0], p[1] - p0[1]]
            }
        }
    }

    /// True task-space force of the person at the last sample (before sensor noise), N.
    pub fn true_force_n(&self) -> [f64; 2] {
        self.last_f_true
    }

    /// The patient's push schedule per axis (home role), for tests and reports.
    pub fn push_schedules(&self) -> Vec<PushSchedule> {
        match &self.plant {
            Plant::Home1 { patient, .. } => vec![patient.schedule.clone()],
            Plant::Home2 { patients, .. } => patients.iter().map(|p| p.schedule.clone()).collect(),
            _ => Vec::new(),
        }
    }

    fn fault_active(
        &self,
        now: Duration,
        pred: impl Fn(SimFaultKind) -> bool,
    ) -> Option<SimFaultKind> {
        self.config
            .faults
            .iter()
            .find(|f| now >= f.from && now < f.until && pred(f.kind))
            .map(|f| f.kind)
    }

    /// One plant sub-step of `h` at plant time `t`; returns the true task-space force the
    /// person applies (therapist on the handle / patient on the tool).
    fn substep(&mut self, t: f64) -> [f64; 2] {
        let h = self.h_s;
        let tau = if self.braked {
            [0.0; 2]
        } else {
            self.torque_n_m
        };
        match &mut self.plant {
            Plant::Master1 {
                robot,
                joint,
                therapist,
            } => {
                let arm = therapist.arm;
                let st = robot.state();
                let (th, w) = (st.theta_rad, st.theta_dot_rad_s);
                let l = robot.link_m;
                let j = l * th.cos();
                let y = l * th.sin();
                // (M_m + M_a J²) θ̈ + (B_m + B_a J²) θ̇ = τ + J (M_a L sinθ θ̇² − K_a y + f_a).
                robot.joint.inertia_kg_m2 = joint.inertia_kg_m2 + arm.m_kg * j * j;
                robot.joint.damping_n_m_s_rad = joint.damping_n_m_s_rad + arm.b_n_s_m * j * j;
                let fa = therapist.active_force_n();
                let ext = j * (arm.m_kg * l * th.sin() * w * w - arm.k_n_m * y + fa);
                robot.step(h, tau[0], ext);
                let st = robot.state();
                let (th, w, a) = (st.theta_rad, st.theta_dot_rad_s, st.theta_ddot_rad_s2);
                let (j, y) = (l * th.cos(), l * th.sin());
                let (v, acc) = (j * w, j * a - l * th.sin() * w * w);
                therapist.step(y);
                [
                    -(arm.m_kg * acc + arm.b_n_s_m * v + arm.k_n_m * y) + fa,
                    0.0,
                ]
            }
            Plant::Master2 {
                robot,
                therapists,
                zero_m,
                accel,
            } => {
                let st = robot.state();
                let (th, w) = (st.theta_rad, st.theta_dot_rad_s);
                let links = robot.links_m;
                let jm = planar::master_jacobian(links, th);
                let jd = planar::master_jacobian_dot(links, th, w);
                let wv = Vector2::from(w);
                let p = robot.position_m();
                let v = jm * wv;
                let jdw = jd * wv;
                let ma = Matrix2::from_diagonal(&Vector2::new(
                    therapists[0].arm.m_kg,
                    therapists[1].arm.m_kg,
                ));
                let mut f_hand_ext = Vector2::zeros();
                let mut fa = [0.0; 2];
                for i in 0..2 {
                    let arm = therapists[i].arm;
                    fa[i] = therapists[i].active_force_n();
                    f_hand_ext[i] =
                        -arm.m_kg * jdw[i] - arm.b_n_s_m * v[i] - arm.k_n_m * (p[i] - zero_m[i])
                            + fa[i];
                }
                let tau_total = Vector2::from(tau) + jm.transpose() * f_hand_ext;
                let m = robot.dynamics.mass_matrix(th);
                let Ok(a0) = robot.dynamics.acceleration(th, w, tau_total) else {
                    return [f64::NAN; 2];
                };
                let m_total = m + jm.transpose() * ma * jm;
                let Some(a) = m_total.lu().solve(&(m * Vector2::from(a0))) else {
                    return [f64::NAN; 2];
                };
                let mut w_new = w;
                let mut th_new = th;
                for i in 0..2 {
                    w_new[i] += a[i] * h;
                    th_new[i] += w_new[i] * h;
                }
                robot.set_state(th_new, w_new);
                *accel = [a[0], a[1]];
                // Force by the therapist on the handle at the new state.
                let jm = planar::master_jacobian(links, th_new);
                let jd = planar::master_jacobian_dot(links, th_new, w_new);
                let wv = Vector2::from(w_new);
                let acc = jm * a + jd * wv;
                let v = jm * wv;
                let p = robot.position_m();
                let mut f = [0.0; 2];
                for i in 0..2 {
                    let arm = therapists[i].arm;
                    let y = p[i] - zero_m[i];
                    f[i] = -(arm.m_kg * acc[i] + arm.b_n_s_m * v[i] + arm.k_n_m * y) + fa[i];
                    therapists[i].step(y);
                }
                f
            }
            Plant::Home1 { robot, patient } => {
                let st = robot.state();
                let v = robot.jacobian_m() * st.theta_dot_rad_s;
                let fp = match &self.config.recorded_force {
                    Some(r) => r.force_at(0, t) - patient.damping_n_s_m * v,
                    None => patient.force_on_slave_n(t, v),
                };
                let ext = robot.jacobian_m() * fp;
                robot.step(h, tau[0], ext);
                [fp, 0.0]
            }
            Plant::Home2 { robot, patients } => {
                let st = robot.state();
                let js = robot.jacobian();
                let v = js * Vector2::from(st.theta_dot_rad_s);
                let fp = match &self.config.recorded_force {
                    Some(r) => [
                        r.force_at(0, t) - patients[0].damping_n_s_m * v[0],
                        r.force_at(1, t) - patients[1].damping_n_s_m * v[1],
                    ],
                    None => [
                        patients[0].force_on_slave_n(t, v[0]),
                        patients[1].force_on_slave_n(t, v[1]),
                    ],
                };
                let ext: [f64; 2] = (js.transpose() * Vector2::from(fp)).into();
                robot.step(h, tau, ext);
                fp
            }
        }
    }

    fn hold_braked(&mut self) {
        match &mut self.plant {
            Plant::Master1 { robot, .. } | Plant::Home1 { robot, .. } => {
                let th = robot.state().theta_rad;
                robot.set_state(th, 0.0);
            }
            Plant::Master2 { robot, accel, .. } => {
                let th = robot.state().theta_rad;
                robot.set_state(th, [0.0; 2]);
                *accel = [0.0; 2];
            }
            Plant::Home2 { robot, .. } => {
                let th = robot.state().theta_rad;
                robot.set_state(th, [0.0; 2]);
            }
        }
    }

    fn true_angles(&self) -> [f64; 2] {
        match &self.plant {
            Plant::Master1 { robot, .. } | Plant::Home1 { robot, .. } => {
                [robot.state().theta_rad, 0.0]
            }
            Plant::Master2 { robot, .. } => robot.state().theta_rad,
            Plant::Home2 { robot, .. } => robot.state().theta_rad,
        }
    }

    /// Task-space force → joint torque at the measured angles (1-DOF: `L cos θ · f`; 2-DOF
    /// `Jᵀ f`), for the `tau_nm` field of the state.
    fn joint_torque(&self, q: [f64; 2], f: [f64; 2]) -> [f64; 2] {
        match &self.plant {
            Plant::Master1 { robot, .. } | Plant::Home1 { robot, .. } => [
                one_dof::joint_torque_from_cart_force(robot.link_m, q[0], f[0]),
                0.0,
            ],
            Plant::Master2 { robot, .. } => {
                (planar::master_jacobian(robot.links_m, q).transpose() * Vector2::from(f)).into()
            }
            Plant::Home2 { robot, .. } => {
                (planar::slave_jacobian(robot.links_m, q).transpose() * Vector2::from(f)).into()
            }
        }
    }
}

impl RobotDriver for SimDriver {
    fn max_stall_exposure(&self) -> Option<Duration> {
        self.config
            .max_plant_gap_s
            .map(|g| Duration::from_secs_f64(g.max(0.0)))
    }

    fn name(&self) -> &'static str {
        "sim"
    }

    fn n_joints(&self) -> usize {
        self.config.n_dof
    }

    fn read(&mut self, now: Duration, state: &mut RobotState) -> Result<ReadStatus, DriverFault> {
        self.stats.reads += 1;
        let now_s = now.as_secs_f64();
        if !self.started {
            self.started = true;
            self.t_plant_s = now_s;
        }
        if let Some(gap) = self.config.max_plant_gap_s
            && now_s - self.t_plant_s > gap
        {
            // The host stalled: the simulated world was frozen with it (see `max_plant_gap_s`).
            self.stats.frozen_s += now_s - self.t_plant_s - gap;
            self.t_plant_s = now_s - gap;
        }
        let plant_from_s = self.t_plant_s;
        let mut f_true = [0.0; 2];
        let mut stepped = false;
        while self.t_plant_s + 0.5 * self.h_s <= now_s {
            f_true = self.substep(self.t_plant_s);
            if self.braked {
                self.hold_braked();
            }
            self.t_plant_s += self.h_s;
            self.stats.substeps += 1;
            stepped = true;
        }
        if !stepped {
            // No plant time elapsed: the person's force at the current state.
            f_true = match (&self.plant, &self.config.recorded_force) {
                (Plant::Home1 { .. }, Some(r)) => [r.force_at(0, now_s), 0.0],
                (Plant::Home2 { .. }, Some(r)) => [r.force_at(0, now_s), r.force_at(1, now_s)],
                (Plant::Home1 { patient, .. }, None) => [patient.schedule.force_n(now_s), 0.0],
                (Plant::Home2 { patients, .. }, None) => [
                    patients[0].schedule.force_n(now_s),
                    patients[1].schedule.force_n(now_s),
                ],
                _ => self.last_f_true,
            };
        }
        if self
            .fault_active(now, |k| k == SimFaultKind::Stale)
            .is_some()
            && self.sequence > 0
        {
            *state = self.last;
            return Ok(ReadStatus::Held);
        }
        let n = self.config.n_dof;
        let th = self.true_angles();
        let mut q = [
            self.encoder.read(th[0]),
            if n == 2 {
                self.encoder.read(th[1])
            } else {
                0.0
            },
        ];
        let mut f = if n == 2 {
            self.force_sensor.read2(f_true)
        } else {
            [self.force_sensor.read(f_true[0]), 0.0]
        };
        if let Some(SimFaultKind::ForceSpike { force_n }) =
            self.fault_active(now, |k| matches!(k, SimFaultKind::ForceSpike { .. }))
        {
            for fi in f.iter_mut().take(n) {
                *fi += force_n;
            }
        }
        if self
            .fault_active(now, |k| k == SimFaultKind::NanForce)
            .is_some()
        {
            f = [f64::NAN; 2];
        }
        if self
            .fault_active(now, |k| k == SimFaultKind::NanAngle)
            .is_some()
        {
            q[0] = f64::NAN;
        }
        let dt = if self.sequence == 0 {
            1e-3
        } else {
            (now.saturating_sub(self.last.received_at))
                .as_secs_f64()
                .max(1e-6)
        };
        let tau = self.joint_torque(q, f);
        let mut s = RobotState {
            n_joints: n,
            sequence: self.sequence + 1,
            received_at: now,
            // The plant time this sample's motion spans (less than the wall-clock gap when
            // the host stalled and the world froze).
            sample_interval_s: (self.sequence > 0).then_some(self.t_plant_s - plant_from_s),
            has_wrench: true,
            controller_safe: self.in_safe,
            ..RobotState::default()
        };
        for i in 0..n.min(MAX_JOINTS) {
            s.q_rad[i] = q[i];
            s.dq_rad_s[i] = if self.sequence == 0 {
                0.0
            } else {
                (q[i] - self.prev_q[i]) / dt
            };
            s.tau_nm[i] = tau[i];
        }
        // Task-space force: 1-DOF on the Y axis (wrench[1]); 2-DOF on X, Y.
        if n == 1 {
            s.wrench[1] = f[0];
        } else {
            s.wrench[0] = f[0];
            s.wrench[1] = f[1];
        }
        self.prev_q = q;
        self.sequence += 1;
        self.last = s;
        self.last_f_true = f_true;
        *state = s;
        Ok(ReadStatus::Fresh)
    }

    fn write(&mut self, _now: Duration, command: &TorqueCommand) -> Result<(), DriverFault> {
        if command.n_joints != self.config.n_dof {
            return Err(DriverFault::Rejected { field: "n_joints" });
        }
        let n = self.config.n_dof;
        if command.tau_nm[..n].iter().any(|t| !t.is_finite()) {
            return Err(DriverFault::Rejected { field: "tau_nm" });
        }
        self.stats.writes += 1;
        self.braked = false;
        self.in_safe = false;
        self.torque_n_m = [
            command.tau_nm[0],
            if n == 2 { command.tau_nm[1] } else { 0.0 },
        ];
        Ok(())
    }

    fn safe_state(&mut self, _now: Duration) -> Result<(), DriverFault> {
        if !self.in_safe {
            self.stats.safe_states += 1;
        }
        self.in_safe = true;
        self.torque_n_m = [0.0; 2];
        // The Quanser master has no brakes: zero torque only. The Motoman holds its joints.
        self.braked = self.config.role == SimRole::Home;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet(role: SimRole, n: usize) -> SimConfig {
        let mut c = SimConfig::new(role, n, 3, 10.0);
        c.sway.rms_n = 0.0;
        c
    }

    /// Hold `torque` for `seconds` of loop time from the driver's current plant time.
    fn settle(d: &mut SimDriver, torque: [f64; 2], seconds: f64) -> RobotState {
        let start_ms = if d.started {
            (d.plant_time_s() * 1000.0).round() as u64
        } else {
            0
        };
        let mut s = RobotState::default();
        let mut cmd = TorqueCommand {
            n_joints: d.n_joints(),
            ..TorqueCommand::default()
        };
        cmd.tau_nm[..2].copy_from_slice(&torque[..2]);
        cmd.tau_nm[1] = if d.n_joints() == 2 { torque[1] } else { 0.0 };
        for k in 1..=(seconds * 1000.0) as u64 {
            let now = Duration::from_millis(start_ms + k);
            d.read(now, &mut s).expect("read");
            d.write(now, &cmd).expect("write");
        }
        s
    }

    #[test]
    fn a_host_stall_freezes_the_simulated_world() {
        let mut frozen = SimDriver::new(quiet(SimRole::Master, 1)).expect("sim");
        let mut open_loop = SimDriver::new(SimConfig {
            max_plant_gap_s: None,
            ..quiet(SimRole::Master, 1)
        })
        .expect("sim");
        let mut s = RobotState::default();
        for d in [&mut frozen, &mut open_loop] {
            d.read(Duration::from_millis(0), &mut s).expect("read");
            let mut cmd = TorqueCommand {
                n_joints: 1,
                ..TorqueCommand::default()
            };
            cmd.tau_nm[0] = 0.5;
            d.write(Duration::from_millis(0), &cmd).expect("write");
            // A 20 ms stall of the loop.
            d.read(Duration::from_millis(20), &mut s).expect("read");
        }
        // Frozen: 1.2 ms of plant time integrated (12 sub-steps at 10 kHz), 18.8 ms skipped.
        assert_eq!(frozen.stats.substeps, 12);
        assert!(
            (frozen.stats.frozen_s - 0.0188).abs() < 1e-9,
            "{:?}",
            frozen.stats
        );
        assert!((frozen.plant_time_s() - 0.020).abs() < 1e-9);
        // Open loop: the whole gap under the held torque, so the handle moved much further.
        assert_eq!(open_loop.stats.substeps, 200);
        assert!(open_loop.true_position_m()[0].abs() > 10.0 * frozen.true_position_m()[0].abs());
        // Bad configuration names the field.
        let Err(e) = SimDriver::new(SimConfig {
            max_plant_gap_s: Some(0.0005),
            ..quiet(SimRole::Master, 1)
        }) else {
            panic!("accepted a gap shorter than the period");
        };
        assert!(e.to_string().contains("sim.max_plant_gap_s"), "{e}");
    }

    #[test]
    fn master_hand_is_a_spring_about_the_zero_position() {
        // Static balance: τ + J f = 0 and f = −K y, so y = τ / (J K) and f = −τ / J.
        let mut d = SimDriver::new(quiet(SimRole::Master, 1)).expect("sim");
        let s = settle(&mut d, [0.5, 0.0], 3.0);
        let k = Msd::table_3_1_average().k_n_m;
        let j = one_dof::THESIS_LINK_M;
        let y = d.true_position_m()[0];
        assert!((y - 0.5 / (j * k)).abs() < 0.02 * y, "y = {y}");
        assert!((d.true_force_n()[0] + 0.5 / j).abs() < 1e-3);
        assert!((s.wrench[1] + 0.5 / j).abs() < 0.25, "f = {}", s.wrench[1]);
        // Released, the hand returns the handle to zero.
        settle(&mut d, [0.0, 0.0], 2.0);
        assert!(
            d.true_position_m()[0].abs() < 1e-5,
            "{:?}",
            d.true_position_m()
        );
        assert!(
            (d.plant_time_s() - 5.0).abs() < 1e-6,
            "{}",
            d.plant_time_s()
        );
    }

    #[test]
    fn master_2dof_hand_holds_the_task_zero_on_both_axes() {
        let mut d = SimDriver::new(quiet(SimRole::Master, 2)).expect("sim");
        let s = settle(&mut d, [0.3, -0.2], 3.0);
        // τ = −J_mᵀ f at rest: the force sensor reads the hand's reaction.
        let jm = planar::master_jacobian(planar::THESIS_LINKS_M, [s.q_rad[0], s.q_rad[1]]);
        let f = d.true_force_n();
        let tau = -(jm.transpose() * Vector2::new(f[0], f[1]));
        assert!(
            (tau[0] - 0.3).abs() < 1e-3 && (tau[1] + 0.2).abs() < 1e-3,
            "{tau:?}"
        );
        // The sensor reading is that force plus 0.05 N rms noise.
        assert!((s.wrench[0] - f[0]).abs() < 0.25 && (s.wrench[1] - f[1]).abs() < 0.25);
        settle(&mut d, [0.0, 0.0], 2.0);
        let p = d.true_position_m();
        assert!(p[0].hypot(p[1]) < 2e-5, "{p:?}");
    }

    #[test]
    fn home_reads_the_patient_push_and_the_brake_holds() {
        let mut d = SimDriver::new(quiet(SimRole::Home, 1)).expect("sim");
        let push = d.push_schedules()[0].pushes[0];
        let mut s = RobotState::default();
        let t_peak = push.onset_s + push.rise_s + 0.5 * push.hold_s;
        let k = (t_peak * 1000.0) as u64;
        for i in 1..=k {
            d.read(Duration::from_millis(i), &mut s).expect("read");
            d.safe_state(Duration::from_millis(i)).expect("safe");
        }
        assert!(
            (s.wrench[1] - push.amplitude_n).abs() < 0.3,
            "{} vs {}",
            s.wrench[1],
            push.amplitude_n
        );
        // Braked: the push does not move the joint.
        assert_eq!(d.true_position_m()[0], 0.0);
    }

    #[test]
    fn same_seed_same_run() {
        let run = || {
            let mut d = SimDriver::new(SimConfig::new(SimRole::Master, 1, 5, 3.0)).expect("sim");
            let s = settle(&mut d, [0.1, 0.0], 1.0);
            (s.q_rad[0], s.wrench[1])
        };
        assert_eq!(run(), run());
    }
}
