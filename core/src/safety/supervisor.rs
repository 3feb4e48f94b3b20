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
//! | NaN/±∞ in a sensor value, the torque, the time or the speed/acceleration estimates; time going backwards | 0 |
//! | joint range, workspace | 0 |
//! | hand force > 20 N | `force_persistence_cycles − 1` = 2 |
//! | stale encoder/force sample (> 5 ms) | 5 (+1 for the strict `>`) |
//! | silent peer (> 50 ms) | 50 (+1) |
//! | consecutive missed deadlines (5) | 4 after the first miss; a stall of ≥ 5 periods at once |
//! | > 25 misses in a rolling second | at the 26th miss |
//! | joint speed > limit (20 °/s), accelerating at 0.8× the accel limit | ≤ 12 after the true speed crosses it (measured 11.3) |
//! | joint acceleration > limit (375 °/s²), step to 2× the limit | ≤ 13 (measured 12) |
//! | same, a 7 ms stall 3 ms after the onset | ≤ 20 ms after the onset (measured 14) |
//! | same, every wake 0–0.9 ms late (dt 0.1–1.9 ms) | ≤ 15 ms after the onset (measured 14.9) |
//!
//! Speed and acceleration are estimated from the encoder angles: backward difference,
//! Butterworth low-pass (order 2, `estimator_cutoff_hz`, default 20 Hz), and the difference of
//! the filtered speed. Unfiltered double differences of a 2²⁰-count encoder at 1 kHz carry
//! ~6 rad/s² of quantisation noise — the whole 6.5 rad/s² joint-6 limit — and TDE stick–slip
//! produces short acceleration spikes that are not motion hazards.
//!
//! **Elapsed time.** [`SafetySupervisor::step`] takes the measured `dt_s` since the previous
//! step's sample (the loop's `Tick::dt_s`), never an assumed period: after a VM stall of 7 ms
//! the raw speed is `Δθ / 7 ms`, not `Δθ / 1 ms`. The filter runs at its design rate
//! (`sample_rate_hz`) on that speed held over the elapsed time (zero-order hold, `round(elapsed
//! / T)` filter steps, remainder carried, at most [`MAX_ESTIMATOR_STEPS`]), so its bandwidth in
//! real time does not depend on the loop's jitter, and the acceleration is the filtered speed's
//! change over the filter time it advanced. An interval shorter than `T/2` is carried into the
//! next one (estimates held). `dt_s` NaN/±∞ trips [`TripReason::NonFinite`], negative trips
//! [`TripReason::ClockFault`] (same cycle); zero holds the estimates and keeps the previous
//! angle, so a motion is attributed to the next positive interval (over-, never
//! under-estimated). Stalls themselves are the deadline watchdog's business.

use super::limits::SafetyLimits;
use super::trip::{TripEvent, TripReason};
use super::watchdog::{Watchdog, WatchdogConfig};
use crate::error::{LarError, Result, positive};
use crate::signal::{Butterworth, ButterworthState};

/// Most estimator filter steps one supervisor step runs (1 s at 1 kHz): bounds the work after a
/// long gap; beyond it the filter advances this far only (the deadline watchdog trips first).
pub const MAX_ESTIMATOR_STEPS: u32 = 1000;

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
    /// Deadlines missed since the previous snapshot (periods the robot lived through on a stale
    /// command; 0 when on time).
    pub missed_deadlines: u32,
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
    /// Elapsed time since `prev_theta` not yet consumed by filter steps (s).
    pending_s: f64,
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
            pending_s: 0.0,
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
    /// had an e-stop pressed. Counters and the speed/acceleration estimates restart; a fault that
    /// persists trips again next cycle.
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
        // The speed and acceleration estimates start afresh from the next samples: whatever
        // the filters hold from before the trip (a wild encoder value, a long gap) must not
        // carry into supervised driving.
        self.prev_theta = None;
        self.samples = 0;
        self.pending_s = 0.0;
        self.velocity_rad_s = [0.0; N];
        self.accel_rad_s2 = [0.0; N];
        Ok(())
    }

    /// Advance the speed/acceleration estimates by the elapsed `dt_s` (> 0, finite).
    fn update_estimators(&mut self, theta: &[f64; N], dt_s: f64) {
        let Some(prev) = self.prev_theta else {
            self.prev_theta = Some(*theta);
            self.pending_s = 0.0;
            self.samples = 1;
            return;
        };
        let ts = 1.0 / self.config.sample_rate_hz;
        let elapsed = self.pending_s + dt_s;
        let steps = (elapsed / ts).round();
        if steps < 1.0 {
            // Less than half a filter period: carry it (and the angle change) into the next.
            self.pending_s = elapsed;
            return;
        }
        let capped = steps > f64::from(MAX_ESTIMATOR_STEPS);
        let steps = steps.min(f64::from(MAX_ESTIMATOR_STEPS));
        // Beyond the cap the rest of the gap is dropped, not carried: carried, it would divide
        // the next intervals' angle changes by seconds and blind the speed estimate.
        self.pending_s = if capped {
            0.0
        } else {
            (elapsed - steps * ts).max(0.0)
        };
        let n = steps as u32;
        for i in 0..N {
            let raw = (theta[i] - prev[i]) / elapsed;
            let v = if self.samples == 1 {
                self.filters[i].reset_steady(raw);
                raw
            } else {
                let mut v = self.velocity_rad_s[i];
                for _ in 0..n {
                    v = self.filters[i].step(raw);
                }
                v
            };
            self.accel_rad_s2[i] = if self.samples >= 2 {
                (v - self.velocity_rad_s[i]) / (steps * ts)
            } else {
                0.0
            };
            self.velocity_rad_s[i] = v;
        }
        self.prev_theta = Some(*theta);
        self.samples = self.samples.saturating_add(1);
    }

    /// First fault of this cycle, in the order of [`TripReason::ALL`].
    fn detect(
        &mut self,
        s: &SensorSnapshot<N>,
        torque: &[f64; N],
        dt_s: f64,
    ) -> Option<(TripReason, Option<usize>, f64, f64)> {
        if s.estop_local {
            return Some((TripReason::EStopLocal, None, 1.0, 0.0));
        }
        if s.estop_remote {
            return Some((TripReason::EStopRemote, None, 1.0, 0.0));
        }
        let scalars = [
            s.now_s,
            s.encoder_time_s,
            s.force_time_s,
            s.peer_last_heard_s.unwrap_or(0.0),
            dt_s,
        ];
        if let Some(v) = scalars.iter().find(|v| !v.is_finite()) {
            return Some((TripReason::NonFinite, None, *v, f64::NAN));
        }
        for i in 0..N {
            for v in [
                s.theta_rad[i],
                s.force_n[i],
                s.cart_position_m[i],
                torque[i],
            ] {
                if !v.is_finite() {
                    return Some((TripReason::NonFinite, Some(i), v, f64::NAN));
                }
            }
        }
        // A finite but huge angle step (1e306 rad) overflows the estimates to ±∞ or NaN, which
        // no limit comparison would catch.
        for i in 0..N {
            for v in [self.velocity_rad_s[i], self.accel_rad_s2[i]] {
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
        if dt_s < 0.0 {
            return Some((TripReason::ClockFault, None, dt_s, 0.0));
        }
        if let Some((r, v, l)) = self.watchdog.check(
            s.now_s,
            s.encoder_time_s,
            s.force_time_s,
            s.peer_last_heard_s,
            s.missed_deadlines,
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
                return Some((
                    TripReason::VelocityLimit,
                    Some(i),
                    v,
                    lim.joints[i].velocity_rad_s,
                ));
            }
        }
        for i in 0..N {
            let a = self.accel_rad_s2[i];
            if a.abs() > lim.joints[i].accel_rad_s2 {
                return Some((
                    TripReason::AccelLimit,
                    Some(i),
                    a,
                    lim.joints[i].accel_rad_s2,
                ));
            }
        }
        None
    }

    /// One cycle: the command to apply. `dt_s` is the measured time since the previous step's
    /// sample (s; the loop's `Tick::dt_s`); see the module docs for NaN, zero and negative
    /// values. No allocation.
    pub fn step(
        &mut self,
        snapshot: &SensorSnapshot<N>,
        torque_cmd_n_m: [f64; N],
        dt_s: f64,
    ) -> Command<N> {
        self.estop_pressed = (snapshot.estop_local, snapshot.estop_remote);
        if dt_s.is_finite() && dt_s > 0.0 && snapshot.theta_rad.iter().all(|t| t.is_finite()) {
            self.update_estimators(&snapshot.theta_rad, dt_s);
        }
        let fault = self.detect(snapshot, &torque_cmd_n_m, dt_s);
        if snapshot.now_s.is_finite() {
            self.last_now_s = Some(
                self.last_now_s
                    .map_or(snapshot.now_s, |l| l.max(snapshot.now_s)),
            );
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

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn sup() -> SafetySupervisor<1> {
        SafetySupervisor::new(SupervisorConfig::with_limits(SafetyLimits::motoman_1dof()))
            .expect("valid")
    }

    fn at_rest(k: usize) -> SensorSnapshot<1> {
        let t = k as f64 * DT;
        SensorSnapshot {
            now_s: t,
            encoder_time_s: t,
            theta_rad: [0.0],
            force_time_s: t,
            force_n: [2.0],
            cart_position_m: [0.0],
            peer_last_heard_s: Some(t),
            missed_deadlines: 0,
            estop_local: false,
            estop_remote: false,
        }
    }

    /// Run 100 nominal cycles, then `fault(k, snapshot)` from cycle 100 on; return the number
    /// of cycles from the first faulty one to the first safe-state output, and the event.
    fn cycles_to_safe(
        mut s: SafetySupervisor<1>,
        fault: impl Fn(usize, &mut SensorSnapshot<1>, &mut [f64; 1]),
    ) -> (usize, TripEvent) {
        for k in 0..100 {
            let c = s.step(&at_rest(k), [1.0], DT);
            assert!(
                !c.tripped,
                "nominal cycle {k} tripped: {:?}",
                s.trip_event()
            );
            assert_eq!(c.torque_n_m, [1.0]);
        }
        for k in 100..2000 {
            let mut snap = at_rest(k);
            let mut tau = [1.0];
            fault(k, &mut snap, &mut tau);
            let c = s.step(&snap, tau, DT);
            if c.tripped {
                assert_eq!(c.torque_n_m, [0.0]);
                assert!(c.brake);
                let e = c.new_trip.expect("the trip is reported on its cycle");
                // Latched: nominal snapshots keep the safe state.
                for j in 1..10 {
                    let c2 = s.step(&at_rest(k + j), [1.0], DT);
                    assert!(
                        c2.tripped && c2.brake && c2.torque_n_m == [0.0] && c2.new_trip.is_none()
                    );
                }
                return (k - 100, e);
            }
        }
        panic!("no trip");
    }

    #[test]
    fn e_stops_trip_in_the_same_cycle_and_latch_until_reset() {
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.estop_local = true);
        assert_eq!((n, e.reason), (0, TripReason::EStopLocal));
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.estop_remote = true);
        assert_eq!((n, e.reason), (0, TripReason::EStopRemote));

        let mut s = sup();
        s.step(&at_rest(0), [1.0], DT);
        let mut p = at_rest(1);
        p.estop_local = true;
        assert!(s.step(&p, [1.0], DT).tripped);
        // Still pressed: reset refused, still safe.
        p.now_s = 2.0 * DT;
        p.encoder_time_s = p.now_s;
        p.force_time_s = p.now_s;
        p.peer_last_heard_s = Some(p.now_s);
        s.step(&p, [1.0], DT);
        assert_eq!(s.reset(), Err(TripReason::EStopLocal));
        // Released but not reset: still latched.
        for k in 3..50 {
            assert!(s.step(&at_rest(k), [1.0], DT).tripped);
        }
        s.reset().expect("released");
        let c = s.step(&at_rest(50), [1.0], DT);
        assert!(!c.tripped && !c.brake && c.torque_n_m == [1.0]);
    }

    #[test]
    fn a_huge_finite_angle_trips_and_a_reset_restores_speed_supervision() {
        let mut s = sup();
        for k in 0..100 {
            assert!(!s.step(&at_rest(k), [1.0], DT).tripped);
        }
        let mut wild = at_rest(100);
        wild.theta_rad = [1e306];
        let c = s.step(&wild, [1.0], DT);
        assert!(c.tripped, "{:?}", s.trip_event());
        // The estimates overflowed; back at rest the supervisor stays tripped and says so.
        for k in 101..200 {
            assert!(s.step(&at_rest(k), [1.0], DT).tripped);
        }
        s.reset().expect("no e-stop pressed");
        for k in 200..300 {
            let c = s.step(&at_rest(k), [1.0], DT);
            assert!(!c.tripped, "at rest after the reset: {:?}", s.trip_event());
        }
        assert!(s.velocity_rad_s()[0].is_finite() && s.accel_rad_s2()[0].is_finite());
        // A ramp at twice the speed limit inside the joint range is caught again.
        let limit = SafetyLimits::<1>::motoman_1dof().joints[0].velocity_rad_s;
        let mut tripped = None;
        for k in 300..600 {
            let mut p = at_rest(k);
            p.theta_rad = [2.0 * limit * (k - 300) as f64 * DT];
            if s.step(&p, [1.0], DT).tripped {
                tripped = s.trip_event();
                break;
            }
        }
        let e = tripped.expect("the over-speed ramp trips");
        assert!(
            matches!(e.reason, TripReason::VelocityLimit | TripReason::AccelLimit),
            "{e:?}"
        );
    }

    #[test]
    fn a_gap_beyond_the_estimator_cap_is_not_carried_into_later_intervals() {
        let mut s = sup();
        for k in 0..100 {
            s.step(&at_rest(k), [1.0], DT);
        }
        // A 60 s gap (the watchdogs trip; the estimator advances its 1 s cap), then motion at
        // 0.1 rad/s: the speed estimate follows within a few filter time constants, not after
        // the 59 s beyond the cap have been divided into the next 59 intervals.
        let t0 = 100.0 * DT + 60.0;
        let snap = |t: f64, th: f64| SensorSnapshot {
            now_s: t,
            encoder_time_s: t,
            force_time_s: t,
            peer_last_heard_s: Some(t),
            theta_rad: [th],
            ..at_rest(0)
        };
        s.step(&snap(t0, 0.0), [1.0], 60.0);
        for k in 1..=50 {
            let t = t0 + k as f64 * DT;
            s.step(&snap(t, 0.1 * k as f64 * DT), [1.0], DT);
        }
        let v = s.velocity_rad_s()[0];
        assert!(
            (v - 0.1).abs() < 0.02,
            "speed estimate {v} rad/s after 50 ms at 0.1 rad/s"
        );
    }

    #[test]
    fn non_finite_and_clock_faults_trip_in_the_same_cycle() {
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.theta_rad[0] = f64::NAN);
        assert_eq!((n, e.reason), (0, TripReason::NonFinite));
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.force_n[0] = f64::INFINITY);
        assert_eq!((n, e.reason), (0, TripReason::NonFinite));
        let (n, e) = cycles_to_safe(sup(), |_, _, t| t[0] = f64::NAN);
        assert_eq!((n, e.reason), (0, TripReason::NonFinite));
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.now_s = f64::NAN);
        assert_eq!((n, e.reason), (0, TripReason::NonFinite));
        let (n, e) = cycles_to_safe(sup(), |_, s, _| {
            s.now_s -= 0.05;
            s.encoder_time_s = s.now_s;
            s.force_time_s = s.now_s;
            s.peer_last_heard_s = Some(s.now_s);
        });
        assert_eq!((n, e.reason), (0, TripReason::ClockFault));
    }

    #[test]
    fn watchdogs_trip_within_their_bounds() {
        // Encoder frozen from cycle 100 (last good sample at cycle 99): > 5 ms.
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.encoder_time_s = 99.0 * DT);
        assert_eq!(e.reason, TripReason::SensorStale);
        assert!(n <= 5, "{n}");
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.force_time_s = 99.0 * DT);
        assert_eq!(e.reason, TripReason::SensorStale);
        assert!(n <= 5, "{n}");
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.peer_last_heard_s = Some(99.0 * DT));
        assert_eq!(e.reason, TripReason::PeerSilent);
        assert!((49..=50).contains(&n), "{n}");
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.missed_deadlines = 1);
        assert_eq!((n, e.reason), (4, TripReason::DeadlineMissed));
        // One stall of 30 periods is 30 misses at once.
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.missed_deadlines = 30);
        assert_eq!((n, e.reason), (0, TripReason::DeadlineMissed));
        let (n, e) = cycles_to_safe(sup(), |k, s, _| s.missed_deadlines = u32::from(k % 30 == 0));
        assert_eq!(e.reason, TripReason::DeadlineMissRate);
        assert!(n <= 1000);
    }

    #[test]
    fn force_limit_trips_after_persistence_and_ignores_a_spike() {
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.force_n[0] = 25.0);
        assert_eq!((n, e.reason), (2, TripReason::ForceLimit));
        assert_eq!((e.value, e.limit), (25.0, 20.0));
        let mut s = sup();
        for k in 0..100 {
            let mut p = at_rest(k);
            if k == 50 {
                p.force_n[0] = 60.0;
            }
            assert!(!s.step(&p, [0.0], DT).tripped);
        }
    }

    #[test]
    fn range_and_workspace_trip_in_the_same_cycle() {
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.cart_position_m[0] = 0.05);
        assert_eq!((n, e.reason, e.index), (0, TripReason::Workspace, Some(0)));
        // Jumping the angle would also trip the rate checks; range is checked first.
        let (n, e) = cycles_to_safe(sup(), |_, s, _| s.theta_rad[0] = -0.4);
        assert_eq!((n, e.reason), (0, TripReason::JointRange));
    }

    #[test]
    fn acceleration_and_speed_trip_within_their_bounds() {
        let lim = SafetyLimits::motoman_1dof().joints[0];
        // Acceleration step to 2× the limit from rest.
        let a = 2.0 * lim.accel_rad_s2;
        let (n, e) = cycles_to_safe(sup(), move |k, s, _| {
            let t = (k - 99) as f64 * DT;
            s.theta_rad[0] = 0.5 * a * t * t;
        });
        assert_eq!(e.reason, TripReason::AccelLimit);
        println!("accel 2x: {n} cycles");
        assert!(n <= 13, "{n}");
        // Speed: accelerate at 0.8× the acceleration limit until past the speed limit; count
        // from the cycle the true speed exceeds it.
        let a = 0.8 * lim.accel_rad_s2;
        let t_cross = lim.velocity_rad_s / a;
        let (n, e) = cycles_to_safe(sup(), move |k, s, _| {
            let t = (k - 99) as f64 * DT;
            s.theta_rad[0] = 0.5 * a * t * t;
        });
        assert_eq!(e.reason, TripReason::VelocityLimit);
        let after_cross = n as f64 - t_cross / DT;
        println!("speed: {after_cross} cycles after crossing");
        assert!(after_cross <= 12.0, "{after_cross}");
    }

    fn snap_at(t: f64, theta: f64) -> SensorSnapshot<1> {
        let mut s = at_rest(0);
        (s.now_s, s.encoder_time_s, s.force_time_s) = (t, t, t);
        s.peer_last_heard_s = Some(t);
        s.theta_rad = [theta];
        s
    }

    /// Feed `theta(t)` sampled at the wake times `times` (s), quantised to a 2²⁰-count encoder,
    /// with `dt_of(measured gap)` as the step's dt; the first trip, if any.
    fn first_trip(
        times: &[f64],
        theta: impl Fn(f64) -> f64,
        dt_of: impl Fn(f64) -> f64,
    ) -> Option<TripEvent> {
        let q = std::f64::consts::TAU / f64::from(1u32 << 20);
        let mut s = sup();
        let mut prev = times[0] - DT;
        for &t in times {
            let th = (theta(t) / q).round() * q;
            let c = s.step(&snap_at(t, th), [0.0], dt_of(t - prev));
            prev = t;
            if c.tripped {
                return s.trip_event();
            }
        }
        None
    }

    /// 1 ms wake times over `seconds`, with a `stall_s` gap (deadlines skipped) every `every_s`.
    fn times_with_stalls(seconds: f64, stall_s: f64, every_s: f64) -> Vec<f64> {
        let mut out = Vec::new();
        let (mut t, mut next_stall) = (0.0, every_s);
        while t < seconds {
            out.push(t);
            if t >= next_stall {
                t += stall_s;
                next_stall += every_s;
            } else {
                t += DT;
            }
        }
        out
    }

    /// Normal therapy motion: a 3 Hz sine at 60 % of both the speed and acceleration limits.
    fn normal_motion() -> impl Fn(f64) -> f64 {
        let lim = SafetyLimits::motoman_1dof().joints[0];
        let w = lim.accel_rad_s2 / lim.velocity_rad_s;
        let amp = 0.6 * lim.velocity_rad_s / w;
        move |t| amp * (w * t).sin()
    }

    #[test]
    fn a_7_ms_stall_with_normal_motion_does_not_trip_the_rate_limits() {
        let times = times_with_stalls(3.0, 0.007, 0.137);
        assert_eq!(first_trip(&times, normal_motion(), |gap| gap), None);
        // The same samples with the old fixed-period assumption see 7× the speed after each
        // stall and trip: the test can fail.
        let old = first_trip(&times, normal_motion(), |_| DT).expect("fixed dt trips");
        assert!(
            matches!(
                old.reason,
                TripReason::AccelLimit | TripReason::VelocityLimit
            ),
            "{old:?}"
        );
    }

    #[test]
    fn jittered_wake_ups_with_normal_motion_do_not_trip() {
        use rand::{Rng, SeedableRng};
        // Each wake 0–900 µs after its 1 ms deadline: dt between 0.1 and 1.9 ms.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let times: Vec<f64> = (0..3000)
            .map(|k| k as f64 * DT + rng.random_range(0.0..0.9e-3))
            .collect();
        assert_eq!(first_trip(&times, normal_motion(), |gap| gap), None);
    }

    #[test]
    fn over_acceleration_still_trips_through_stalls_and_jitter() {
        let lim = SafetyLimits::motoman_1dof().joints[0];
        let a = 2.0 * lim.accel_rad_s2;
        let onset = 0.1;
        let ramp = move |t: f64| {
            let u = (t - onset).max(0.0);
            0.5 * a * u * u
        };
        // A 7 ms stall 3 ms after the onset, and stalls every 137 ms elsewhere.
        let mut times = times_with_stalls(0.103, 0.007, 0.137);
        let resume = 0.103 + 0.007;
        times.extend((0..500).map(|k| resume + k as f64 * DT));
        let e = first_trip(&times, ramp, |gap| gap).expect("trips");
        assert_eq!(e.reason, TripReason::AccelLimit);
        let after_ms = (e.time_s - onset) * 1e3;
        println!("accel 2x with a 7 ms stall: tripped {after_ms:.1} ms after the onset");
        // Bound: 13 ms at 1 kHz (see the table) plus the 7 ms the stall hid.
        assert!(after_ms <= 20.0 + 1e-9, "{after_ms}");

        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let times: Vec<f64> = (0..1000)
            .map(|k| k as f64 * DT + rng.random_range(0.0..0.9e-3))
            .collect();
        let e = first_trip(&times, ramp, |gap| gap).expect("trips");
        assert_eq!(e.reason, TripReason::AccelLimit);
        let after_ms = (e.time_s - onset) * 1e3;
        println!("accel 2x with jitter: tripped {after_ms:.1} ms after the onset");
        // Bound: 13 cycles plus up to one period of wake lateness and one held interval.
        assert!(after_ms <= 15.0, "{after_ms}");
    }

    #[test]
    fn invalid_dt_has_a_defined_safe_result() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (n, e) = cycles_to_safe_dt(bad);
            assert_eq!((n, e.reason), (0, TripReason::NonFinite), "dt = {bad}");
        }
        let (n, e) = cycles_to_safe_dt(-1e-3);
        assert_eq!((n, e.reason), (0, TripReason::ClockFault));
        assert_eq!(e.value, -1e-3);

        // Zero dt: estimates are held (no trip, no division by zero) and the angle change is
        // attributed to the next positive interval — here 10 mrad in 1 ms, a rate trip.
        let mut s = sup();
        for k in 0..100 {
            assert!(!s.step(&at_rest(k), [0.0], DT).tripped);
        }
        let c = s.step(&snap_at(100.0 * DT, 0.01), [0.0], 0.0);
        assert!(!c.tripped);
        assert_eq!(s.velocity_rad_s(), [0.0]);
        assert!(s.accel_rad_s2()[0].is_finite());
        let c = s.step(&snap_at(101.0 * DT, 0.01), [0.0], DT);
        assert!(c.tripped);
        let r = s.trip_event().map(|e| e.reason);
        assert!(
            matches!(r, Some(TripReason::AccelLimit | TripReason::VelocityLimit)),
            "{r:?}"
        );
    }

    /// Nominal cycles, then one step with `dt`: cycles to the safe state and the event.
    fn cycles_to_safe_dt(dt: f64) -> (usize, TripEvent) {
        let mut s = sup();
        for k in 0..100 {
            assert!(!s.step(&at_rest(k), [1.0], DT).tripped);
        }
        let c = s.step(&at_rest(100), [1.0], dt);
        assert!(c.tripped && c.brake && c.torque_n_m == [0.0]);
        (0, c.new_trip.expect("reported on its cycle"))
    }

    #[test]
    fn torque_is_clamped_and_external_trips_latch() {
        let mut s = sup();
        let c = s.step(&at_rest(0), [100.0], DT);
        assert!(c.clamped && !c.tripped && c.torque_n_m == [30.0]);
        let e = s.trip(TripReason::InvalidParameters, 0.001).expect("first");
        assert_eq!(e.reason, TripReason::InvalidParameters);
        assert!(
            s.trip(TripReason::ForceLimit, 0.002).is_none(),
            "first trip stays"
        );
        assert!(s.step(&at_rest(1), [1.0], DT).tripped);
        assert_eq!(
            s.trip_event().map(|e| e.reason),
            Some(TripReason::InvalidParameters)
        );
        s.reset().expect("no e-stop");
        assert!(!s.step(&at_rest(2), [1.0], DT).tripped);
    }
}
