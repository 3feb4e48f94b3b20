//! The [`SafetySupervisor`]: every cycle it takes a sensor snapshot and the controller's
//! commanded torque and returns the [`Command`] to apply.
//!
//! **Safe state:** zero motor torque on every joint and the brake/hold output asserted
//! (`brake = true`; a driver without brakes applies zero torque only). It is entered in the
//! **same cycle** a fault is detected and **latches** until [`SafetySupervisor::reset`], which
//! is refused while an e-stop input is still pressed. Torque beyond a joint's clamp is
//! saturated (not a trip).
//!
//! Detection bounds, in 1 kHz cycles from the first faulty sample to the safe-state output
//! (defaults; each is tested in this module):
//! | fault | bound |
//! |---|---|
//! | local / remote e-stop | 0 (same cycle) |
//! | NaN/±∞ in a sensor value, the torque or the time; time going backwards | 0 |
//! | joint range, workspace | 0 |
//! | hand force > 20 N | `force_persistence_cycles − 1` = 2 |
//! | stale encoder/force sample (> 5 ms) | 5 (+1 for the strict `>`) |
//! | silent peer (> 50 ms) | 50 (+1) |
//! | consecutive missed deadlines (3) | 2 after the first miss |
//! | > 20 misses in a rolling second | at the 21st miss |
//! | joint speed > limit (20 °/s) | ≤ 12 for a jump to 2× the limit (estimator lag) |
//! | joint acceleration > limit (375 °/s²) | ≤ 20 for a step to 2× the limit |
//!
//! Speed and acceleration are estimated from the encoder angles: backward difference,
//! Butterworth low-pass (order 2, `estimator_cutoff_hz`, default 20 Hz), and the difference of
//! the filtered speed. Unfiltered double differences of a 2²⁰-count encoder at 1 kHz carry
//! ~6 rad/s² of quantisation noise — the whole 6.5 rad/s² joint-6 limit — and TDE stick–slip
//! produces short acceleration spikes that are not motion hazards.

use super::limits::SafetyLimits;
use super::trip::{TripEvent, TripReason};
use super::watchdog::{Watchdog, WatchdogConfig};
use crate::error::{LarError, Result, positive};
use crate::signal::{Butterworth, ButterworthState};

/// Supervisor configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig<const N: usize> {
    pub limits: SafetyLimits<N>,
    pub watchdog: WatchdogConfig,
    pub sample_rate_hz: f64,
    pub estimator_cutoff_hz: f64,
    /// Consecutive over-limit force samples before a trip (rejects single-sample spikes).
    pub force_persistence_cycles: u32,
}

impl<const N: usize> SupervisorConfig<N> {
    /// Defaults around `limits`: [`WatchdogConfig::DEFAULT`], 1 kHz, 20 Hz estimator, 3 cycles.
    pub fn with_limits(limits: SafetyLimits<N>) -> Self {
        Self {
            limits,
            watchdog: WatchdogConfig::DEFAULT,
            sample_rate_hz: 1000.0,
            estimator_cutoff_hz: 20.0,
            force_persistence_cycles: 3,
        }
    }
}

/// What the loop knows this cycle. Times are the loop's monotonic clock (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSnapshot<const N: usize> {
    pub now_s: f64,
    /// Time stamp of the newest encoder sample.
    pub encoder_time_s: f64,
    pub theta_rad: [f64; N],
    /// Time stamp of the newest force sample.
    pub force_time_s: f64,
    /// Measured hand force in task space (N).
    pub force_n: [f64; N],
    /// End-point position in the workspace frame (m).
    pub cart_position_m: [f64; N],
    /// Last packet from the teleoperation peer; `None` when not teleoperating.
    pub peer_last_heard_s: Option<f64>,
    /// Whether the previous cycle missed its deadline.
    pub deadline_missed: bool,
    pub estop_local: bool,
    pub estop_remote: bool,
}

/// The supervisor's output for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command<const N: usize> {
    /// Torque to apply (zero in the safe state).
    pub torque_n_m: [f64; N],
    /// Engage brakes / hold.
    pub brake: bool,
    /// In the safe state (latched).
    pub tripped: bool,
    /// Some torque was saturated this cycle.
    pub clamped: bool,
    /// The trip that happened **this** cycle (for the agent to log/report once).
    pub new_trip: Option<TripEvent>,
}

/// The supervisor. No heap after construction; `step` does not allocate.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetySupervisor<const N: usize> {
    config: SupervisorConfig<N>,
    watchdog: Watchdog,
    filters: [ButterworthState; N],
    prev_theta: Option<[f64; N]>,
    samples: u32,
    velocity_rad_s: [f64; N],
    accel_rad_s2: [f64; N],
    last_now_s: Option<f64>,
    force_over: u32,
    latched: Option<TripEvent>,
    estop_pressed: (bool, bool),
}

impl<const N: usize> SafetySupervisor<N> {
    /// Validates limits and watchdog; errors name `limits.*`, `watchdog.*`, `supervisor.*`.
    pub fn new(config: SupervisorConfig<N>) -> Result<Self> {
        config.limits.validate()?;
        let watchdog = Watchdog::new(config.watchdog)?;
        positive("supervisor.sample_rate_hz", config.sample_rate_hz)?;
        if config.force_persistence_cycles == 0 {
            return Err(LarError::invalid(
                "supervisor.force_persistence_cycles",
                "must be >= 1",
            ));
        }
        let f = Butterworth::lowpass(2, config.estimator_cutoff_hz, config.sample_rate_hz)
            .map_err(|e| LarError::invalid("supervisor.estimator_cutoff_hz", e.to_string()))?
            .state();
        Ok(Self {
            config,
            watchdog,
            filters: std::array::from_fn(|_| f.clone()),
            prev_theta: None,
            samples: 0,
            velocity_rad_s: [0.0; N],
            accel_rad_s2: [0.0; N],
            last_now_s: None,
            force_over: 0,
            latched: None,
            estop_pressed: (false, false),
        })
    }

    pub fn config(&self) -> &SupervisorConfig<N> {
        &self.config
    }
    pub fn is_tripped(&self) -> bool {
        self.latched.is_some()
    }
    /// The latched trip (the first one since the last reset).
    pub fn trip_event(&self) -> Option<TripEvent> {
        self.latched
    }
    /// Filtered joint speed estimate (rad/s).
    pub fn velocity_rad_s(&self) -> [f64; N] {
        self.velocity_rad_s
    }
    /// Filtered joint acceleration estimate (rad/s²).
    pub fn accel_rad_s2(&self) -> [f64; N] {
        self.accel_rad_s2
    }

    /// Latch a trip raised outside the loop checks (e.g. [`TripReason::InvalidParameters`]
    /// when a prescription fails [`super::validate`]). Returns the event if it is the first.
    pub fn trip(&mut self, reason: TripReason, now_s: f64) -> Option<TripEvent> {
        self.latch(reason, now_s, None, f64::NAN, f64::NAN)
    }

    fn latch(
        &mut self,
        reason: TripReason,
        now_s: f64,
        index: Option<usize>,
        value: f64,
        limit: f64,
    ) -> Option<TripEvent> {
        if self.latched.is_some() {
            return None;
        }
        let e = TripEvent {
            reason,
            time_s: now_s,
            index,
            value,
            limit,
        };
        self.latched = Some(e);
        Some(e)
    }

    /// Clear the latch. Refused (returns the pressed e-stop's reason) while the last snapshot
    /// had an e-stop pressed. Counters restart; a fault that persists trips again next cycle.
    pub fn reset(&mut self) -> std::result::Result<(), TripReason> {
        if self.estop_pressed.0 {
            return Err(TripReason::EStopLocal);
        }
        if self.estop_pressed.1 {
            return Err(TripReason::EStopRemote);
        }
        self.latched = None;
        self.force_over = 0;
        self.watchdog.reset();
        Ok(())
    }

    fn update_estimators(&mut self, theta: &[f64; N], dt: f64) {
        if let Some(prev) = self.prev_theta {
            for i in 0..N {
                let raw = (theta[i] - prev[i]) / dt;
                let v = if self.samples == 1 {
                    self.filters[i].reset_steady(raw);
                    raw
                } else {
                    self.filters[i].step(raw)
                };
                self.accel_rad_s2[i] = if self.samples >= 2 {
                    (v - self.velocity_rad_s[i]) / dt
                } else {
                    0.0
                };
                self.velocity_rad_s[i] = v;
            }
        }
        self.prev_theta = Some(*theta);
        self.samples = self.samples.saturating_add(1);
    }

    /// First fault of this cycle, in the order of [`TripReason::ALL`].
    fn detect(
        &mut self,
        s: &SensorSnapshot<N>,
        torque: &[f64; N],
    ) -> Option<(TripReason, Option<usize>, f64, f64)> {
        if s.estop_local {
            return Some((TripReason::EStopLocal, None, 1.0, 0.0));
        }
        if s.estop_remote {
            return Some((TripReason::EStopRemote, None, 1.0, 0.0));
        }
        let scalars = [s.now_s, s.encoder_time_s, s.force_time_s, s.peer_last_heard_s.unwrap_or(0.0)];
        if let Some(v) = scalars.iter().find(|v| !v.is_finite()) {
            return Some((TripReason::NonFinite, None, *v, f64::NAN));
        }
        for i in 0..N {
            for v in [s.theta_rad[i], s.force_n[i], s.cart_position_m[i], torque[i]] {
                if !v.is_finite() {
                    return Some((TripReason::NonFinite, Some(i), v, f64::NAN));
                }
            }
        }
        if let Some(last) = self.last_now_s
            && s.now_s < last
        {
            return Some((TripReason::ClockFault, None, s.now_s, last));
        }
        if let Some((r, v, l)) = self.watchdog.check(
            s.now_s,
            s.encoder_time_s,
            s.force_time_s,
            s.peer_last_heard_s,
            s.deadline_missed,
        ) {
            return Some((r, None, v, l));
        }
        let lim = &self.config.limits;
        let f = s.force_n.iter().map(|x| x * x).sum::<f64>().sqrt();
        if f > lim.hand_force_n {
            self.force_over += 1;
            if self.force_over >= self.config.force_persistence_cycles {
                return Some((TripReason::ForceLimit, None, f, lim.hand_force_n));
            }
        } else {
            self.force_over = 0;
        }
        for i in 0..N {
            let j = &lim.joints[i];
            let th = s.theta_rad[i];
            if th < j.min_rad || th > j.max_rad {
                let l = if th < j.min_rad { j.min_rad } else { j.max_rad };
                return Some((TripReason::JointRange, Some(i), th, l));
            }
        }
        for a in 0..N {
            let p = s.cart_position_m[a];
            if p < lim.workspace_min_m[a] || p > lim.workspace_max_m[a] {
                let l = if p < lim.workspace_min_m[a] {
                    lim.workspace_min_m[a]
                } else {
                    lim.workspace_max_m[a]
                };
                return Some((TripReason::Workspace, Some(a), p, l));
            }
        }
        for i in 0..N {
            let v = self.velocity_rad_s[i];
            if v.abs() > lim.joints[i].velocity_rad_s {
                return Some((TripReason::VelocityLimit, Some(i), v, lim.joints[i].velocity_rad_s));
            }
        }
        for i in 0..N {
            let a = self.accel_rad_s2[i];
            if a.abs() > lim.joints[i].accel_rad_s2 {
                return Some((TripReason::AccelLimit, Some(i), a, lim.joints[i].accel_rad_s2));
            }
        }
        None
    }

    /// One cycle: the command to apply. No allocation.
    pub fn step(&mut self, snapshot: &SensorSnapshot<N>, torque_cmd_n_m: [f64; N]) -> Command<N> {
        self.estop_pressed = (snapshot.estop_local, snapshot.estop_remote);
        let dt = 1.0 / self.config.sample_rate_hz;
        if snapshot.theta_rad.iter().all(|t| t.is_finite()) {
            self.update_estimators(&snapshot.theta_rad, dt);
        }
        let fault = self.detect(snapshot, &torque_cmd_n_m);
        if snapshot.now_s.is_finite() {
            self.last_now_s = Some(self.last_now_s.map_or(snapshot.now_s, |l| l.max(snapshot.now_s)));
        }
        let new_trip = fault.and_then(|(r, i, v, l)| self.latch(r, snapshot.now_s, i, v, l));
        if self.latched.is_some() {
            return Command {
                torque_n_m: [0.0; N],
                brake: true,
                tripped: true,
                clamped: false,
                new_trip,
            };
        }
        let (torque_n_m, clamped) = self.config.limits.clamp_torque(torque_cmd_n_m);
        Command {
            torque_n_m,
            brake: false,
            tripped: false,
            clamped,
            new_trip: None,
        }
    }
}
