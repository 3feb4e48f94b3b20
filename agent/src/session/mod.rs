//! `agent run`: the [`Cycle`] that drives one robot at 1 kHz, and everything that surrounds it
//! off the hot path (construction, validation, event printing, recording).
//!
//! Per tick, [`AgentCycle::step`] runs its stages (`stages.rs`, each a method with plain-value
//! inputs and outputs):
//! 1. `take_command` — the newest reset or prescription from the async side;
//! 2. `read` — the driver (angles, task-space force) and the e-stop levels (local button, the
//!    server's e-stop);
//! 3. `poll_peer` — the TIL link (TIL mode): the peer's newest packet, its link state;
//! 4. `control` — **master**: DFR force reflection `τ_m = J_mᵀ K_f f_s` (3.4/4.25) of the
//!    slave force reconstructed from the peer's joint torques (`f_s = J_s⁻ᵀ τ_s`); **home, TIL**:
//!    DFR PD tracking of the peer's master angles (3.5/4.26); **home, TOOL**: TDE impedance
//!    control (3.22/4.43) through a [`TdeSwitch`] (blended on parameter change);
//!    at a phase start (first drive, or after a reset) the output is cosine-blended from zero
//!    ([`CosineBlend`], 0.5 s);
//! 5. `supervise` — the [`SafetySupervisor`] (last word: zero torque + brake, latched until
//!    reset), then a pending reset;
//! 6. `command` — write the torque (or command the driver's safe state);
//! 7. `tell_peer` — our state to the peer (flags: `SAFE_STATE` when *this* side tripped for a
//!    local reason, `HOLDING` otherwise when not driving);
//! 8. `record` — a [`Sample`] into the telemetry ring and the running figures.
//!
//! Nothing in `step` allocates, locks, logs or blocks. Deadline misses: the loop measures them
//! (`Tick::skipped`, run with [`crate::rt::WatchdogAction::Delegate`]), the cycle counts the
//! periods the robot lived through ([`Cycle::robot_misses`]) and the supervisor's watchdog — the
//! one deadline rule, [`AgentConfig::watchdog`] — trips on 5 in a row or more than 25 a second
//! ([`TripReason::DeadlineMissed`]/[`TripReason::DeadlineMissRate`]).
//!
//! E-stops: the local e-stop is a level input ([`AgentHandle::press_estop`]); a remote e-stop is
//! a peer packet flagged `SAFE_STATE`. Both trip in the same cycle and latch until
//! [`AgentHandle::reset`], which the supervisor refuses while either is still pressed. A side
//! tripped by its peer does not echo `SAFE_STATE` back (else neither could ever reset).
//!
//! Owns: the wiring of driver, link, controllers and supervisor. Must not own: control laws,
//! limits (`lar_core`), the loop timing (`crate::rt`), sockets beyond the TIL endpoint.

pub mod prescription;
pub mod recorder;
pub mod run;
pub mod server_mode;
mod stages;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::SVector;

use lar_core::LarError;
use lar_core::control::tool::{ToolLawConfig, ToolRobot, tool_law};
use lar_core::control::{
    CosineBlend, Dfr, DfrGains, ErrorDynamics, Estimation, JointDifferentiator, TargetModel,
    TdeSwitch,
};
use lar_core::kinematics::{Dof, TaskArm, planar};
use lar_core::protocol::til::{self, Role};
use lar_core::safety::{
    ImpedanceBounds, JointLimit, SafetyLimits, SafetySupervisor, SupervisorConfig, TripEvent,
    TripReason,
};

use crate::drivers::sim::{MASTER_ZERO_RAD, slave_zero_rad};
use crate::drivers::{RobotDriver, RobotState};
use crate::error::AgentError;
use crate::rt::buffers::{CommandRx, CommandTx, TelemetryRx, TelemetryTx, command_slot, telemetry};
use crate::rt::{Cycle, CycleOutcome, Tick};
use crate::teleop_link::{TilEndpoint, TilStats};

pub use prescription::Prescription;

/// TIL teleoperation or TOOL replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Til,
    Tool,
}

/// Phase-start / parameter-change handover duration (s): core's, which the server's TOOL
/// validation also leaves out.
pub use lar_core::control::HANDOVER_S;

/// What the agent does this run (everything but the driver and the link).
#[derive(Debug, Clone, Copy)]
pub struct AgentConfig {
    pub role: Role,
    pub mode: Mode,
    pub n_dof: usize,
    /// TOOL: the prescription (validated again in [`AgentCycle::new`]).
    pub prescription: Option<Prescription>,
    /// TOOL: `Tde` (3.22/4.43) or `ModelOnly` (no TDE term, for comparison).
    pub estimation: Estimation,
    /// TOOL: nominal inertia M̄_s (first `n_dof` entries); `None` → [`MBAR_1DOF`] /
    /// [`MBAR_2DOF`].
    pub nominal_inertia: Option<[f64; 2]>,
    /// TOOL: the model-following error dynamics of the TDE law ([`ErrorDynamics`]); `None`
    /// runs (3.22)/(4.43) exactly as printed. Default [`ERROR_DYNAMICS`].
    pub error_dynamics: Option<ErrorDynamics>,
    /// TOOL: the share of the robot's limits the reference is shaped into
    /// ([`lar_core::control::shaping`]); `None` never shapes. Default [`EnvelopeShare::DEFAULT`].
    pub envelope: Option<EnvelopeShare>,
    pub bounds: ImpedanceBounds,
    /// The supervisor's watchdogs — the agent's one set: silent peer (TIL, default 50 ms; keep
    /// the link's `LossPolicy::safe_after` equal), stale sensor, and the deadline rule
    /// (5 missed periods in a row or more than 25 in a second, counted in robot time).
    pub watchdog: lar_core::safety::WatchdogConfig,
}

/// The TOOL law's constants and the reference envelope share: core's one definition
/// ([`lar_core::control::tool`]), which the prescription preview replays with too.
pub use lar_core::control::tool::{ERROR_DYNAMICS, EnvelopeShare, MBAR_1DOF, MBAR_2DOF};

impl AgentConfig {
    pub fn new(role: Role, mode: Mode, n_dof: usize) -> Self {
        Self {
            role,
            mode,
            n_dof,
            prescription: None,
            estimation: Estimation::Tde,
            nominal_inertia: None,
            error_dynamics: Some(ERROR_DYNAMICS),
            envelope: Some(EnvelopeShare::DEFAULT),
            bounds: ImpedanceBounds::THESIS,
            watchdog: lar_core::safety::WatchdogConfig::DEFAULT,
        }
    }
}

/// Quanser master joint limits (not in the thesis: a haptic handle moved by a therapist, so
/// generous rates; they catch a runaway, not normal motion).
pub const QUANSER_JOINT: JointLimit = JointLimit {
    velocity_rad_s: 3.0,
    accel_rad_s2: 300.0,
    torque_n_m: 5.0,
    min_rad: -0.8,
    max_rad: 0.8,
};

/// What the agent needs to know of the robots of an `N`-axis task (the thesis's two, for
/// [`Dof<1>`] and [`Dof<2>`]): their limits, joint zeros and the laws' default parameters. The
/// cycle ([`TaskCycle`]) is one generic body over this trait.
pub trait TaskRobots<const N: usize>: ToolRobot<N> {
    /// Limits of this agent's robot: Motoman (Appendix E) at home, Quanser at the master; 20 N;
    /// workspace ±40 mm (1-DOF) / ±60 mm (2-DOF) about the task zero.
    fn limits(role: Role) -> SafetyLimits<N>;
    /// The joint angles of the task zero of `role`'s robot.
    fn task_zero_rad(role: Role) -> [f64; N];
    /// The TIL law's thesis gains.
    const DFR_GAINS: DfrGains<N>;
}

impl TaskRobots<1> for Dof<1> {
    fn limits(role: Role) -> SafetyLimits<1> {
        match role {
            Role::Home => Dof::<1>::home_limits(),
            Role::Master => SafetyLimits {
                joints: [QUANSER_JOINT],
                ..SafetyLimits::motoman_1dof()
            },
        }
    }
    fn task_zero_rad(_role: Role) -> [f64; 1] {
        [0.0]
    }
    const DFR_GAINS: DfrGains<1> = DfrGains::<1>::THESIS;
}

impl TaskRobots<2> for Dof<2> {
    fn limits(role: Role) -> SafetyLimits<2> {
        match role {
            Role::Home => Dof::<2>::home_limits(),
            Role::Master => {
                let p0: [f64; 2] =
                    planar::master_position_m(planar::THESIS_LINKS_M, MASTER_ZERO_RAD).into();
                let mut l = SafetyLimits::motoman_2dof(p0);
                let mut j = QUANSER_JOINT;
                l.joints = [j, j];
                j.min_rad = MASTER_ZERO_RAD[0] - 0.8;
                j.max_rad = MASTER_ZERO_RAD[0] + 0.8;
                l.joints[0] = j;
                l
            }
        }
    }
    fn task_zero_rad(role: Role) -> [f64; 2] {
        match role {
            Role::Master => MASTER_ZERO_RAD,
            Role::Home => slave_zero_rad(),
        }
    }
    const DFR_GAINS: DfrGains<2> = DfrGains::<2>::THESIS;
}

/// One telemetry sample per cycle (`Copy`, fixed size).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Sample {
    pub cycle: u64,
    /// The period's deadline (its nominal sample time), s.
    pub t_s: f64,
    pub q_rad: [f64; 2],
    /// End-point position relative to the task zero (measured), m.
    pub position_m: [f64; 2],
    /// Task-space force from the F/T sensor, N (master: by the therapist on the handle; home:
    /// by the patient on the tool).
    pub force_n: [f64; 2],
    /// Torque applied (after the supervisor), N·m.
    pub torque_n_m: [f64; 2],
    /// TOOL: the reference the slave tracks, relative to the task zero, m: the target
    /// impedance model, shaped into the joint envelope where it would leave it.
    pub target_m: [f64; 2],
    /// TOOL: the reference was shaped this cycle (the target model asked for more speed or
    /// acceleration than the envelope allows).
    pub shaping: bool,
    /// TIL master: the home robot's end-point position relative to its task zero, m, and its
    /// task-space force `J_s⁻ᵀ τ_s`, N, from the newest peer packet (zeros before the first).
    pub peer_position_m: [f64; 2],
    pub peer_force_n: [f64; 2],
    pub tripped: bool,
    pub driving: bool,
}

/// Off-loop events (`Copy`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum AgentEvent {
    /// The safety layer entered the safe state.
    Trip { cycle: u64, trip: TripEvent },
    /// A reset was accepted; the robot will drive again (with a handover ramp).
    Reset { cycle: u64, t_s: f64 },
    /// A reset was refused (an e-stop is still pressed).
    ResetRefused {
        cycle: u64,
        t_s: f64,
        reason: TripReason,
    },
    /// The controller started driving (phase start, with a handover ramp).
    Driving { cycle: u64, t_s: f64 },
    /// A new prescription started blending in.
    PrescriptionApplied { cycle: u64, t_s: f64 },
    /// The force sensor reported a non-zero status word (ATI RDT): latched in the driver until
    /// the next accepted reset; the supervisor trips (`sensor_stale`, the sensor's data is not
    /// usable) in the same cycle. Reported once per latch.
    SensorFault { cycle: u64, t_s: f64, status: u32 },
    /// Datagrams from the TIL peer failed authentication (reported once a run): the two ends'
    /// session keys differ (`--key-hex`), or someone else is sending. They are dropped, so the
    /// peer looks silent and the silent-peer watchdog holds the robot.
    PeerAuthFailed {
        cycle: u64,
        t_s: f64,
        datagrams: u64,
    },
}

/// Commands into the loop (last value wins). The e-stop is a separate level input and the
/// reset a separate request flag, so neither displaces a prescription nor is displaced by one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControlCommand {
    /// Already validated by [`AgentHandle::set_prescription`].
    Prescription(Prescription),
}

/// The non-RT side's handle on a running cycle.
#[derive(Debug, Clone)]
pub struct AgentHandle {
    estop: Arc<AtomicBool>,
    /// Set by [`AgentHandle::reset`], taken by the loop's next period.
    reset_request: Arc<AtomicBool>,
    commands: CommandTx<ControlCommand>,
    n_dof: usize,
    bounds: ImpedanceBounds,
}

impl AgentHandle {
    /// Press the local e-stop (level; stays pressed until [`AgentHandle::reset`]).
    pub fn press_estop(&self) {
        self.estop.store(true, Ordering::SeqCst);
    }

    pub fn estop_pressed(&self) -> bool {
        self.estop.load(Ordering::SeqCst)
    }

    /// Release the local e-stop and ask the loop to leave the safe state.
    pub fn reset(&self) {
        self.estop.store(false, Ordering::SeqCst);
        self.reset_request.store(true, Ordering::SeqCst);
    }

    /// Validate `p` again (bounds, Theorem 1, ζ) and hand it to the loop; a rejected one never
    /// reaches the loop and the error names the field.
    pub fn set_prescription(&self, p: Prescription) -> Result<(), AgentError> {
        check_prescription(&p, self.n_dof, &self.bounds)?;
        self.commands.publish(ControlCommand::Prescription(p));
        Ok(())
    }
}

fn check_prescription(
    p: &Prescription,
    n_dof: usize,
    bounds: &ImpedanceBounds,
) -> Result<(), LarError> {
    if p.n_dof() != n_dof {
        return Err(LarError::invalid(
            "prescription",
            format!("is {}-DOF but the robot runs {n_dof}-DOF", p.n_dof()),
        ));
    }
    p.validate(bounds)
}

/// The consumer side of a cycle's rings.
#[derive(Debug, Clone)]
pub struct AgentRings {
    pub samples: TelemetryRx<Sample>,
    pub events: TelemetryRx<AgentEvent>,
}

/// The control law of one side: DFR force reflection (master), DFR position tracking (home,
/// TIL) or TDE impedance replay through a switch (home, TOOL) with the target model it is
/// measured against.
#[derive(Debug)]
enum Law<const N: usize> {
    Master(Dfr<N>),
    Home(Dfr<N>),
    Tool {
        sw: Box<TdeSwitch<N>>,
        target: TargetModel<N>,
    },
}

/// Running figures of a cycle (read after the loop ends).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CycleStats {
    pub cycles: u64,
    pub driving_cycles: u64,
    /// TOOL: max and rms of |measured position − target model| over driving cycles, m.
    pub tracking_max_m: f64,
    pub tracking_sum_sq_m2: f64,
    pub tracking_samples: u64,
    /// Largest |target displacement| from the task zero, m.
    pub target_max_m: f64,
    /// TOOL: tracked cycles in which the reference was shaped, and the largest distance
    /// between the shaped reference and the unshaped target model, m.
    pub shaping_cycles: u64,
    pub shaping_deviation_max_m: f64,
    /// Largest share of the joint speed / acceleration limit the supervisor's estimates
    /// reached while driving (1.0 trips).
    pub peak_velocity_share: f64,
    pub peak_accel_share: f64,
    pub max_force_n: f64,
    pub trips: u64,
    pub driver_faults: u64,
    /// Latched force-sensor status faults ([`AgentEvent::SensorFault`]).
    pub sensor_faults: u64,
    /// Cycle index of the first trip.
    pub first_trip_cycle: Option<u64>,
    pub peer_packets: u64,
}

impl CycleStats {
    /// Share of the tracked cycles in which the reference was shaped.
    pub fn shaping_share(&self) -> f64 {
        if self.tracking_samples == 0 {
            0.0
        } else {
            self.shaping_cycles as f64 / self.tracking_samples as f64
        }
    }

    pub fn tracking_rms_m(&self) -> f64 {
        if self.tracking_samples == 0 {
            0.0
        } else {
            (self.tracking_sum_sq_m2 / self.tracking_samples as f64).sqrt()
        }
    }
}

/// The 1 kHz cycle of one agent on an `N`-axis task: one generic body for screwdriving
/// (`N = 1`) and peg-in-hole (`N = 2`). [`AgentCycle`] picks `N` from the configuration.
#[derive(Debug)]
pub struct TaskCycle<D: RobotDriver, const N: usize> {
    config: AgentConfig,
    driver: D,
    link: Option<TilEndpoint>,
    law: Law<N>,
    supervisor: SafetySupervisor<N>,
    diff: JointDifferentiator<N>,
    blend: CosineBlend,
    driving: bool,
    estop: Arc<AtomicBool>,
    /// The server's e-stop level ([`Self::attach_remote_estop`]), read like the local button.
    remote_estop: Option<Arc<AtomicBool>>,
    commands: CommandRx<ControlCommand>,
    reset_request: Arc<AtomicBool>,
    reset_pending: bool,
    samples: TelemetryTx<Sample>,
    events: TelemetryTx<AgentEvent>,
    state: RobotState,
    last_heard_s: Option<f64>,
    /// Whether this side's trip came from its peer (then it does not flag SAFE_STATE back).
    tripped_by_peer: bool,
    /// A latched sensor status fault has been reported (until the next accepted reset).
    sensor_fault_reported: bool,
    /// [`AgentEvent::PeerAuthFailed`] has been reported.
    auth_failure_reported: bool,
    /// The last period wrote a torque command (not the safe state).
    torque_commanded: bool,
    /// Consecutive periods the controller reported its own safe state while commanded torque.
    controller_safe_periods: u32,
    applied: [f64; N],
    /// The task-zero end point of this side's robot (m).
    zero_m: SVector<f64, N>,
    stats: CycleStats,
}

/// However the cycle ends (the session's end, an error, a panic unwinding the loop thread), the
/// robot is left in its safe state: the last word to the driver is never a torque command.
impl<D: RobotDriver, const N: usize> Drop for TaskCycle<D, N> {
    fn drop(&mut self) {
        // Idempotent and valid after other calls failed (the trait's contract); a failure here
        // has nowhere left to be reported but the driver's own counters.
        let _ = self.driver.safe_state(self.state.received_at);
    }
}

/// Capacity of the event ring.
pub const EVENT_CAPACITY: usize = 256;

/// The channels of a new cycle, built before its law (so a refused law still commands the
/// driver's safe state and nothing else exists).
type Channels = (
    AgentHandle,
    CommandRx<ControlCommand>,
    Arc<AtomicBool>,
    TelemetryTx<Sample>,
    TelemetryTx<AgentEvent>,
    AgentRings,
    Arc<AtomicBool>,
);

fn channels(config: &AgentConfig, sample_capacity: usize) -> Channels {
    let estop = Arc::new(AtomicBool::new(false));
    let reset_request = Arc::new(AtomicBool::new(false));
    let (ctx, crx) = command_slot();
    let (stx, srx) = telemetry(sample_capacity);
    let (etx, erx) = telemetry(EVENT_CAPACITY);
    let handle = AgentHandle {
        estop: estop.clone(),
        reset_request: reset_request.clone(),
        commands: ctx,
        n_dof: config.n_dof,
        bounds: config.bounds,
    };
    let rings = AgentRings {
        samples: srx,
        events: erx,
    };
    (handle, crx, reset_request, stx, etx, rings, estop)
}

impl<D: RobotDriver, const N: usize> TaskCycle<D, N>
where
    Dof<N>: TaskRobots<N>,
{
    /// Build the cycle. TOOL needs a prescription, validated again here (bounds, Theorem 1,
    /// ζ ≥ 0.6): on rejection the driver is commanded to its safe state and the error names the
    /// field. TIL needs `link`. `sample_capacity` sizes the telemetry ring (drop-newest when
    /// full; size it to the run when recording under a simulated clock).
    pub fn new(
        config: AgentConfig,
        mut driver: D,
        link: Option<TilEndpoint>,
        sample_capacity: usize,
    ) -> Result<(Self, AgentHandle, AgentRings), AgentError> {
        match Self::parts(&config, &driver, link.is_some()) {
            Ok((law, supervisor)) => {
                let (handle, commands, reset_request, samples, events, rings, estop) =
                    channels(&config, sample_capacity);
                let zero = Dof::<N>::task_zero_rad(config.role);
                let zero_m = match config.role {
                    Role::Master => Dof::<N>::master_position_m(Dof::<N>::THESIS_LINKS_M, zero),
                    Role::Home => Dof::<N>::slave_position_m(Dof::<N>::THESIS_LINKS_M, zero),
                };
                let cycle = Self {
                    config,
                    driver,
                    link,
                    law,
                    supervisor,
                    diff: JointDifferentiator::new(),
                    blend: CosineBlend::new(HANDOVER_S)?,
                    driving: false,
                    estop,
                    remote_estop: None,
                    commands,
                    reset_request,
                    reset_pending: false,
                    samples,
                    events,
                    state: RobotState::default(),
                    last_heard_s: None,
                    tripped_by_peer: false,
                    sensor_fault_reported: false,
                    auth_failure_reported: false,
                    torque_commanded: false,
                    controller_safe_periods: 0,
                    applied: [0.0; N],
                    zero_m,
                    stats: CycleStats::default(),
                };
                Ok((cycle, handle, rings))
            }
            Err(e) => {
                let _ = driver.safe_state(Duration::ZERO);
                Err(e)
            }
        }
    }

    /// The law and the supervisor for `c`, or why not.
    fn parts(
        c: &AgentConfig,
        driver: &D,
        has_link: bool,
    ) -> Result<(Law<N>, SafetySupervisor<N>), AgentError> {
        if c.n_dof != N {
            return Err(AgentError::config(
                "dof",
                format!("config is {}-DOF, the cycle {N}-DOF", c.n_dof),
            ));
        }
        let joints = driver.n_joints();
        if joints != N {
            return Err(AgentError::config(
                "dof",
                format!("driver has {joints} joints, config {N}"),
            ));
        }
        let law = Self::build_law(c)?;
        if c.mode == Mode::Til && !has_link {
            return Err(AgentError::config(
                "peer",
                "TIL needs a peer link (--peer, --bind)",
            ));
        }
        let mut sc = SupervisorConfig::with_limits(Dof::<N>::limits(c.role));
        sc.watchdog = c.watchdog;
        Ok((law, SafetySupervisor::new(sc)?))
    }

    fn build_law(c: &AgentConfig) -> Result<Law<N>, AgentError> {
        let dfr = || Dfr::new(Dof::<N>::DFR_GAINS, Dof::<N>::THESIS_LINKS_M);
        Ok(match (c.role, c.mode) {
            (Role::Master, Mode::Til) => Law::Master(dfr()?),
            (Role::Master, Mode::Tool) => {
                return Err(AgentError::config(
                    "mode",
                    "TOOL replay runs on the home agent (role home)",
                ));
            }
            (Role::Home, Mode::Til) => Law::Home(dfr()?),
            (Role::Home, Mode::Tool) => {
                let Some(p) = c.prescription else {
                    return Err(AgentError::config(
                        "impedance",
                        "TOOL needs a prescription (--impedance or --prescription)",
                    ));
                };
                check_prescription(&p, N, &c.bounds)?;
                let z = p.impedance::<N>()?;
                // Core's one construction of the TOOL law (the preview's too).
                let (sw, target) = tool_law::<N>(
                    z,
                    &ToolLawConfig {
                        estimation: c.estimation,
                        nominal_inertia: c.nominal_inertia,
                        error_dynamics: c.error_dynamics,
                        envelope: c.envelope,
                    },
                )?;
                Law::Tool {
                    sw: Box::new(sw),
                    target,
                }
            }
        })
    }

    /// Read `level` every cycle as a second e-stop button of this side (the server's e-stop,
    /// set by the link on arrival): pressed, the cycle trips in the same period and refuses a
    /// reset until it is released.
    pub fn attach_remote_estop(&mut self, level: Arc<AtomicBool>) {
        self.remote_estop = Some(level);
    }

    pub fn driver(&self) -> &D {
        &self.driver
    }

    /// The driver, for commanding its safe state after the loop has ended (off the loop).
    pub fn driver_mut(&mut self) -> &mut D {
        &mut self.driver
    }

    pub fn link(&self) -> Option<&TilEndpoint> {
        self.link.as_ref()
    }

    pub fn link_mut(&mut self) -> Option<&mut TilEndpoint> {
        self.link.as_mut()
    }

    pub fn stats(&self) -> CycleStats {
        self.stats
    }

    pub fn is_tripped(&self) -> bool {
        self.supervisor.is_tripped()
    }

    pub fn trip_event(&self) -> Option<TripEvent> {
        self.supervisor.trip_event()
    }

    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    fn emit(&mut self, e: AgentEvent) {
        self.events.push(e);
    }

    fn record_trip(&mut self, cycle: u64, trip: Option<TripEvent>) {
        if let Some(trip) = trip {
            self.stats.trips += 1;
            self.stats.first_trip_cycle.get_or_insert(cycle);
            self.emit(AgentEvent::Trip { cycle, trip });
        }
    }

    /// The end point relative to the task zero and the absolute one (the workspace check).
    fn positions(&self, q: [f64; N]) -> ([f64; N], [f64; N]) {
        let links = Dof::<N>::THESIS_LINKS_M;
        let p = match self.config.role {
            Role::Master => Dof::<N>::master_position_m(links, q),
            Role::Home => Dof::<N>::slave_position_m(links, q),
        };
        ((p - self.zero_m).into(), p.into())
    }

    /// The slave's end-point position relative to its task zero from the home packet's joints.
    fn slave_position_from_packet(q_s: &[f64]) -> [f64; N] {
        let links = Dof::<N>::THESIS_LINKS_M;
        let zero = Dof::<N>::slave_position_m(links, Dof::<N>::task_zero_rad(Role::Home));
        (Dof::<N>::slave_position_m(links, first::<N>(q_s)) - zero).into()
    }

    /// The slave's task-space force from the home packet's joint torques `τ_s = J_sᵀ f_s`
    /// (zero at a singular pose).
    fn slave_force_from_packet(q_s: &[f64], tau_s: &[f64]) -> [f64; N] {
        let links = Dof::<N>::THESIS_LINKS_M;
        let js = Dof::<N>::slave_jacobian(links, first::<N>(q_s));
        if Dof::<N>::singular(links, &js) {
            return [0.0; N];
        }
        js.transpose().try_inverse().map_or([0.0; N], |jt_inv| {
            (jt_inv * SVector::from(first::<N>(tau_s))).into()
        })
    }

    /// The largest share of its limit that the estimated joint speed and acceleration reach
    /// on any joint this cycle.
    fn limit_shares(&self) -> (f64, f64) {
        let s = &self.supervisor;
        let lim = s.config().limits.joints;
        let (v, a) = (s.velocity_rad_s(), s.accel_rad_s2());
        (0..N).fold((0.0f64, 0.0f64), |(mv, ma), i| {
            (
                mv.max(v[i].abs() / lim[i].velocity_rad_s),
                ma.max(a[i].abs() / lim[i].accel_rad_s2),
            )
        })
    }
}

/// The first `N` entries of a packet field (zeros where it is shorter).
fn first<const N: usize>(v: &[f64]) -> [f64; N] {
    std::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0))
}

/// Widen an `N`-vector into the 2-wide [`Sample`] layout (1-DOF uses index 0).
fn wide<const N: usize>(v: [f64; N]) -> [f64; 2] {
    std::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0))
}

impl<D: RobotDriver, const N: usize> Cycle for TaskCycle<D, N>
where
    Dof<N>: TaskRobots<N>,
{
    /// One period, stage by stage (`stages.rs`): each stage reads what the earlier ones
    /// produced and nothing else.
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        self.stats.cycles += 1;
        self.take_command(tick);
        let r = self.read(tick);
        let p = self.poll_peer(tick);
        let c = self.control(tick, &r, &p);
        let v = self.supervise(tick, &r, &p, c.torque_n_m);
        let hold = self.command(tick, &v);
        self.tell_peer(tick, &r, hold);
        self.record(tick, &r, &p, &c, &v);
        CycleOutcome::Continue
    }

    fn on_trip(&mut self, tick: &Tick, reason: crate::rt::TripReason) {
        let _ = self.driver.safe_state(tick.wake);
        let r = match reason {
            crate::rt::TripReason::ConsecutiveMisses { .. } => TripReason::DeadlineMissed,
            crate::rt::TripReason::MissRate { .. } => TripReason::DeadlineMissRate,
        };
        let e = self.supervisor.trip(r, tick.wake.as_secs_f64());
        self.record_trip(tick.index, e);
    }

    /// A simulated world frozen with its stalled host lived through at most its plant gap.
    fn robot_misses(&self, period: Duration, host_misses: u64) -> u64 {
        match self.driver.max_stall_exposure() {
            // As the host counts them: of `n` periods lived through on one command, the first
            // is the command's own, the other `n - 1` are missed deadlines. A world that lives
            // through at most `gap` has `floor(gap / period) - 1` at most.
            Some(gap) => host_misses
                .min(((gap.as_nanos() / period.as_nanos().max(1)) as u64).saturating_sub(1)),
            None => host_misses,
        }
    }
}

/// The 1 kHz cycle of one agent, for a task whose axis count is known only at run time (the
/// CLI's `--task`, the server's session): a [`TaskCycle`] of 1 or 2 axes behind one match per
/// call. Code that knows `N` can use [`TaskCycle`] directly.
// Built once and never moved on the hot path; boxing would only add an indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum AgentCycle<D: RobotDriver> {
    One(TaskCycle<D, 1>),
    Two(TaskCycle<D, 2>),
}

/// `$body` on the [`TaskCycle`] inside an [`AgentCycle`].
macro_rules! each {
    ($self:expr, $c:ident => $body:expr) => {
        match $self {
            AgentCycle::One($c) => $body,
            AgentCycle::Two($c) => $body,
        }
    };
}

impl<D: RobotDriver> AgentCycle<D> {
    /// [`TaskCycle::new`] for `config.n_dof` axes (1 or 2; otherwise the driver is commanded
    /// to its safe state and the error names `dof`).
    pub fn new(
        config: AgentConfig,
        mut driver: D,
        link: Option<TilEndpoint>,
        sample_capacity: usize,
    ) -> Result<(Self, AgentHandle, AgentRings), AgentError> {
        match config.n_dof {
            1 => TaskCycle::new(config, driver, link, sample_capacity)
                .map(|(c, h, r)| (Self::One(c), h, r)),
            2 => TaskCycle::new(config, driver, link, sample_capacity)
                .map(|(c, h, r)| (Self::Two(c), h, r)),
            n => {
                let _ = driver.safe_state(Duration::ZERO);
                Err(AgentError::config(
                    "dof",
                    format!("must be 1 or 2, got {n}"),
                ))
            }
        }
    }

    pub fn attach_remote_estop(&mut self, level: Arc<AtomicBool>) {
        each!(self, c => c.attach_remote_estop(level))
    }
    pub fn driver(&self) -> &D {
        each!(self, c => c.driver())
    }
    pub fn driver_mut(&mut self) -> &mut D {
        each!(self, c => c.driver_mut())
    }
    pub fn link(&self) -> Option<&TilEndpoint> {
        each!(self, c => c.link())
    }
    pub fn link_mut(&mut self) -> Option<&mut TilEndpoint> {
        each!(self, c => c.link_mut())
    }
    pub fn link_stats(&self) -> Option<TilStats> {
        self.link().map(TilEndpoint::stats)
    }
    pub fn stats(&self) -> CycleStats {
        each!(self, c => c.stats())
    }
    pub fn is_tripped(&self) -> bool {
        each!(self, c => c.is_tripped())
    }
    pub fn trip_event(&self) -> Option<TripEvent> {
        each!(self, c => c.trip_event())
    }
    pub fn config(&self) -> &AgentConfig {
        each!(self, c => c.config())
    }
}

impl<D: RobotDriver> Cycle for AgentCycle<D> {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        each!(self, c => c.step(tick))
    }
    fn on_trip(&mut self, tick: &Tick, reason: crate::rt::TripReason) {
        each!(self, c => c.on_trip(tick, reason))
    }
    fn robot_misses(&self, period: Duration, host_misses: u64) -> u64 {
        each!(self, c => c.robot_misses(period, host_misses))
    }
}

/// Both ends of a TIL session in one loop (master first, then home, each period), linked over
/// loopback UDP: for fast deterministic tests on the simulated clock.
#[derive(Debug)]
pub struct PairCycle<M: RobotDriver, H: RobotDriver> {
    pub master: AgentCycle<M>,
    pub home: AgentCycle<H>,
    /// From this time on the master neither runs nor sends (a silent peer, for tests).
    pub master_silent_from: Option<Duration>,
}

impl<M: RobotDriver, H: RobotDriver> Cycle for PairCycle<M, H> {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        if self.master_silent_from.is_none_or(|t| tick.wake < t) {
            self.master.step(tick);
        }
        self.home.step(tick)
    }

    fn on_trip(&mut self, tick: &Tick, reason: crate::rt::TripReason) {
        self.master.on_trip(tick, reason);
        self.home.on_trip(tick, reason);
    }

    fn robot_misses(&self, period: Duration, host_misses: u64) -> u64 {
        self.master
            .robot_misses(period, host_misses)
            .max(self.home.robot_misses(period, host_misses))
    }
}

/// Drain an event ring into JSON lines (off the loop).
pub fn drain_events(events: &TelemetryRx<AgentEvent>, mut out: impl FnMut(&AgentEvent)) {
    while let Some(e) = events.pop() {
        out(&e);
    }
}

/// Convenience for tests and the CLI: the events currently in a ring.
pub fn collect_events(events: &TelemetryRx<AgentEvent>) -> Vec<AgentEvent> {
    let mut v = Vec::new();
    drain_events(events, |e| v.push(*e));
    v
}

/// A fresh random session key (for tests and local pairs; production keys come from the
/// server). Seeded from `seed` so a test run is reproducible.
pub fn session_key_from_seed(seed: u64) -> til::SessionKey {
    use rand::RngCore;
    let mut rng = lar_core::sim::component_rng(seed, 0x7e1);
    let mut k = [0u8; til::KEY_LEN];
    rng.fill_bytes(&mut k);
    til::SessionKey::from_bytes(k)
}

/// Bind both ends of a TIL link on 127.0.0.1 (ephemeral ports) and point each at the other.
pub fn loopback_til_pair(
    n_dof: usize,
    session_id: u64,
    key: &til::SessionKey,
    loss: crate::teleop_link::LossPolicy,
) -> Result<(TilEndpoint, TilEndpoint), AgentError> {
    use crate::teleop_link::TilConfig;
    let any: std::net::SocketAddr = "127.0.0.1:0"
        .parse()
        .map_err(|_| AgentError::config("bind", "bad loopback address"))?;
    let cfg = |role| TilConfig {
        role,
        local: any,
        peer: any,
        session_id,
        key: key.clone(),
        n_dof,
        loss,
    };
    let mut m = TilEndpoint::bind(cfg(Role::Master))?;
    let mut h = TilEndpoint::bind(cfg(Role::Home))?;
    let addr = |e: &TilEndpoint| e.local_addr().map_err(|e| AgentError::io("bind", e));
    let (ma, ha) = (addr(&m)?, addr(&h)?);
    m.set_peer(ha);
    h.set_peer(ma);
    Ok((m, h))
}
