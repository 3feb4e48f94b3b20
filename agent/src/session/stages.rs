//! The stages of [`AgentCycle`]'s period, in the order [`Cycle::step`] runs them: take the
//! newest command, read the robot, poll the TIL peer, control, supervise, command the robot,
//! tell the peer, record. Each stage is a method that takes what the earlier ones produced as
//! plain values ([`Reading`], [`PeerView`], [`ControlOutput`], [`Verdict`]), so a test can
//! run one stage on a cycle and look at its output.
//!
//! Owns: the per-period data flow of one side. Must not own: control laws or limits
//! (`lar_core`), the loop's timing (`crate::rt`); nothing here allocates, locks, logs or blocks.
//!
//! [`Cycle::step`]: crate::rt::Cycle::step

use std::sync::atomic::Ordering;

use lar_core::control::TdeInput;
use lar_core::kinematics::Dof;
use lar_core::protocol::til::{self, Role, TilPacket};
use lar_core::safety::{Command as Verdict, SensorSnapshot, TripReason};

use super::{AgentEvent, ControlCommand, Law, Mode, Sample, TaskCycle, TaskRobots, first, wide};
use crate::drivers::{DriverFault, RobotDriver, RobotState, TorqueCommand};
use crate::rt::{Cycle, Tick};
use crate::teleop_link::{LinkState, SafeReason};

/// Periods the controller may report its own safe state while commanded torque before the
/// agent trips ([`TripReason::ControllerSafeState`]): 20 ms at 1 kHz, several round trips
/// through a controller PC.
pub const CONTROLLER_SAFE_TRIP_PERIODS: u32 = 20;

/// Stage 2: what the robot and the e-stop inputs said this period.
#[derive(Debug, Clone, Copy)]
pub(super) struct Reading<const N: usize> {
    pub state: RobotState,
    pub q_rad: [f64; N],
    pub w_rad_s: [f64; N],
    /// Task-space force (1-DOF: the Y component of the wrench).
    pub force_n: [f64; N],
    /// End-point position relative to the task zero.
    pub rel_m: [f64; N],
    /// Absolute end-point position (the workspace check).
    pub cart_m: [f64; N],
    /// The local button or the server's e-stop level.
    pub estop_local: bool,
    pub driver_fault: bool,
}

/// Stage 3: the TIL peer this period (TOOL: no peer, may drive).
#[derive(Debug, Clone, Copy)]
pub(super) struct PeerView {
    pub packet: Option<TilPacket>,
    pub may_drive: bool,
    /// The peer flags its own safe state.
    pub estop_remote: bool,
}

/// Stage 4: the control law's torque request and, in TOOL, its reference.
#[derive(Debug, Clone, Copy)]
pub(super) struct ControlOutput<const N: usize> {
    pub torque_n_m: [f64; N],
    /// The (shaped) reference the slave tracks, relative to the task zero.
    pub target_m: [f64; N],
    /// The unshaped target model's position, relative to the task zero.
    pub model_m: [f64; N],
    pub shaping: bool,
}

impl<const N: usize> Default for ControlOutput<N> {
    fn default() -> Self {
        Self {
            torque_n_m: [0.0; N],
            target_m: [0.0; N],
            model_m: [0.0; N],
            shaping: false,
        }
    }
}

fn minus<const N: usize>(a: [f64; N], b: [f64; N]) -> [f64; N] {
    std::array::from_fn(|i| a[i] - b[i])
}

fn norm<const N: usize>(a: [f64; N]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl<D: RobotDriver, const N: usize> TaskCycle<D, N>
where
    Dof<N>: TaskRobots<N>,
{
    /// Stage 1: the newest command from the async side (reset, new prescription).
    pub(super) fn take_command(&mut self, tick: &Tick) {
        let (cycle, t_s) = (tick.index, tick.wake.as_secs_f64());
        if self.reset_request.swap(false, Ordering::AcqRel) {
            self.reset_pending = true;
        }
        match self.commands.take() {
            Some(ControlCommand::Prescription(p)) => {
                // Validated for this robot's axis count by `AgentHandle::set_prescription`.
                if let (Law::Tool { sw, target }, Ok(z)) = (&mut self.law, p.impedance::<N>()) {
                    let accepted = sw.request(z).is_ok() && target.set_impedance(z).is_ok();
                    if accepted {
                        self.emit(AgentEvent::PrescriptionApplied { cycle, t_s });
                    }
                }
            }
            None => {}
        }
    }

    /// Stage 2: read the driver (a fault is counted, a status fault reported once) and the
    /// e-stop levels; joint velocity by differences at the nominal period.
    pub(super) fn read(&mut self, tick: &Tick) -> Reading<N> {
        let now = tick.wake;
        let mut driver_fault = false;
        if let Err(fault) = self.driver.read(now, &mut self.state) {
            driver_fault = true;
            self.stats.driver_faults += 1;
            if let DriverFault::SensorStatus { status } = fault
                && !self.sensor_fault_reported
            {
                self.sensor_fault_reported = true;
                self.stats.sensor_faults += 1;
                self.emit(AgentEvent::SensorFault {
                    cycle: tick.index,
                    t_s: now.as_secs_f64(),
                    status,
                });
            }
        }
        let s = self.state;
        // The patient's button, the server's e-stop and the robot's own hardware e-stop (as the
        // driver last reported it): each trips, and a reset is refused while one is pressed.
        let estop_local = self.estop.load(Ordering::Relaxed)
            || self
                .remote_estop
                .as_ref()
                .is_some_and(|l| l.load(Ordering::Relaxed))
            || s.estop;
        let q: [f64; N] = first(&s.q_rad);
        // The task's axes of the wrench: Y for screwdriving, X and Y for peg-in-hole.
        let force: [f64; N] = std::array::from_fn(|i| s.wrench[2 - N + i]);
        // The control laws are discrete-time designs at the nominal rate (TDE with L = 1
        // sample, fixed-coefficient filters), so they step by the nominal period; the
        // supervisor takes the measured dt (`supervise`). A late period is the deadline
        // watchdog's business, and the simulated plant freezes with its host.
        let w = self.diff.step(tick.period.as_secs_f64(), q);
        let (rel, cart) = self.positions(q);
        Reading {
            state: s,
            q_rad: q,
            w_rad_s: w,
            force_n: force,
            rel_m: rel,
            cart_m: cart,
            estop_local,
            driver_fault,
        }
    }

    /// Stage 3: the TIL link's newest packet and state; a silent peer trips here.
    pub(super) fn poll_peer(&mut self, tick: &Tick) -> PeerView {
        let now_s = tick.wake.as_secs_f64();
        let mut out = PeerView {
            packet: None,
            may_drive: self.config.mode == Mode::Tool,
            estop_remote: false,
        };
        let Some(link) = self.link.as_mut() else {
            return out;
        };
        let view = link.poll(tick.wake);
        let bad_mac = link.stats().bad_mac;
        if bad_mac > 0 && !self.auth_failure_reported {
            self.auth_failure_reported = true;
            self.emit(AgentEvent::PeerAuthFailed {
                cycle: tick.index,
                t_s: now_s,
                datagrams: bad_mac,
            });
        }
        if view.fresh {
            self.last_heard_s = Some(now_s);
            self.stats.peer_packets += 1;
        }
        out.may_drive = view.state.may_drive();
        if let Some(p) = view.peer {
            out.estop_remote = p.flags & til::flags::SAFE_STATE != 0;
            out.packet = Some(p);
        }
        if let LinkState::SafeState {
            reason: SafeReason::PeerSilent { .. },
            ..
        } = view.state
        {
            let e = self.supervisor.trip(TripReason::PeerSilent, now_s);
            self.record_trip(tick.index, e);
        }
        out
    }

    /// Stage 4: latch a sensor fault of this period, start driving when allowed (a fresh
    /// phase: the law restarted, the reference at the measured state, the output blended in
    /// from zero) and run the control law.
    pub(super) fn control(
        &mut self,
        tick: &Tick,
        r: &Reading<N>,
        p: &PeerView,
    ) -> ControlOutput<N> {
        let (cycle, now_s) = (tick.index, tick.wake.as_secs_f64());
        let dt = tick.period.as_secs_f64();
        if r.driver_fault {
            let e = self.supervisor.trip(TripReason::SensorStale, now_s);
            self.record_trip(cycle, e);
        }
        // The controller holding its own safe state while we command torque: its watchdog or
        // stop took over. A few periods are its round trip after the safe state we commanded;
        // beyond that our torque is not being applied.
        if self.torque_commanded && r.state.controller_safe {
            self.controller_safe_periods += 1;
            if self.controller_safe_periods >= CONTROLLER_SAFE_TRIP_PERIODS {
                let e = self.supervisor.trip(TripReason::ControllerSafeState, now_s);
                self.record_trip(cycle, e);
            }
        } else {
            self.controller_safe_periods = 0;
        }
        let wants_drive = p.may_drive && !self.supervisor.is_tripped();
        if wants_drive && !self.driving {
            self.driving = true;
            self.blend.start();
            if let Law::Tool { sw, target } = &mut self.law {
                sw.restart();
                let p0 = target.setpoint_m;
                target.reset(std::array::from_fn(|i| r.rel_m[i] + p0[i]), [0.0; N]);
            }
            self.emit(AgentEvent::Driving { cycle, t_s: now_s });
        }
        let mut out = ControlOutput::default();
        if !self.driving {
            return out;
        }
        let (q, w, force) = (r.q_rad, r.w_rad_s, r.force_n);
        match &mut self.law {
            Law::Master(dfr) => {
                if let Some(pk) = &p.packet {
                    let f = Self::slave_force_from_packet(&pk.q_rad, &pk.tau_nm);
                    out.torque_n_m = dfr.master_torque(q, f);
                }
            }
            Law::Home(dfr) => {
                if let Some(pk) = &p.packet {
                    out.torque_n_m = dfr.slave_torque(first(&pk.q_rad), first(&pk.dq_rad_s), q, w);
                }
            }
            Law::Tool { sw, target: tm } => {
                out.torque_n_m = sw.step(
                    dt,
                    TdeInput {
                        theta_rad: q,
                        theta_dot_rad_s: w,
                        force_n: force,
                    },
                );
                let p0 = tm.setpoint_m;
                out.model_m = minus(tm.step(dt, sw.active().filtered_force_n()), p0);
                out.target_m = sw
                    .active()
                    .reference_position_m()
                    .map_or(out.model_m, |r| minus(r, p0));
                out.shaping = sw.active().reference_shaped();
            }
        }
        if self.blend.is_active() {
            out.torque_n_m = self.blend.step_joints(dt, [0.0; N], out.torque_n_m);
        }
        out
    }

    /// Stage 5: the safety supervisor's verdict on the requested torque (its watchdog fed with
    /// the periods the robot lived through), then a pending operator reset.
    pub(super) fn supervise(
        &mut self,
        tick: &Tick,
        r: &Reading<N>,
        p: &PeerView,
        torque_n_m: [f64; N],
    ) -> Verdict<N> {
        let (cycle, now_s) = (tick.index, tick.wake.as_secs_f64());
        let snap = SensorSnapshot {
            now_s,
            encoder_time_s: r.state.received_at.as_secs_f64(),
            force_time_s: r.state.received_at.as_secs_f64(),
            theta_rad: r.q_rad,
            force_n: r.force_n,
            cart_position_m: r.cart_m,
            peer_last_heard_s: if self.link.is_some() {
                self.last_heard_s
            } else {
                None
            },
            missed_deadlines: u32::try_from(self.robot_misses(tick.period, tick.skipped))
                .unwrap_or(u32::MAX),
            estop_local: r.estop_local,
            estop_remote: p.estop_remote,
        };
        // The robot time the sample spans where the driver knows it (the simulated plant freezes
        // with a stalled host), else the measured time since the previous wake (the driver
        // samples at wake); not the nominal period.
        let sample_dt_s = r
            .state
            .sample_interval_s
            .filter(|dt| dt.is_finite() && *dt > 0.0)
            .unwrap_or(tick.dt_s);
        let v = self.supervisor.step(&snap, torque_n_m, sample_dt_s);
        if let Some(t) = v.new_trip {
            self.tripped_by_peer = t.reason == TripReason::EStopRemote;
        }
        self.record_trip(cycle, v.new_trip);
        if self.reset_pending {
            self.reset_pending = false;
            match self.supervisor.reset() {
                Ok(()) => {
                    if let Some(link) = self.link.as_mut() {
                        link.rearm();
                    }
                    self.tripped_by_peer = false;
                    self.driving = false;
                    // The operator's reset also re-arms latched sensor faults; one still
                    // present latches (and trips) again on the next read.
                    if self.driver.clear_faults().is_err() {
                        self.stats.driver_faults += 1;
                    }
                    self.sensor_fault_reported = false;
                    self.emit(AgentEvent::Reset { cycle, t_s: now_s });
                }
                Err(reason) => {
                    // Refused only for the TIL peer's SAFE_STATE: this side's own cause is the
                    // operator's to clear, and that reset has now been asked for. It stays
                    // latched but stops flagging SAFE_STATE (HOLDING instead), so when both
                    // sides tripped for reasons of their own (both e-stops at once, a link
                    // lost both ways) neither waits on the other forever: the peer's reset is
                    // accepted next, then this side's again.
                    if reason == TripReason::EStopRemote {
                        self.tripped_by_peer = true;
                    }
                    self.emit(AgentEvent::ResetRefused {
                        cycle,
                        t_s: now_s,
                        reason,
                    });
                }
            }
        }
        v
    }

    /// Stage 6: write the supervised torque, or command the driver's safe state (tripped,
    /// braking or not driving); the TDE law learns the torque actually applied. Returns
    /// whether the robot is held.
    pub(super) fn command(&mut self, tick: &Tick, v: &Verdict<N>) -> bool {
        let now = tick.wake;
        let hold = v.tripped || v.brake || !self.driving;
        if v.tripped {
            self.driving = false;
        }
        self.torque_commanded = !hold;
        if hold {
            self.applied = [0.0; N];
            let _ = self.driver.safe_state(now);
        } else {
            self.applied = v.torque_n_m;
            let mut tc = TorqueCommand {
                n_joints: N,
                ..TorqueCommand::default()
            };
            tc.tau_nm[..N].copy_from_slice(&v.torque_n_m);
            if self.driver.write(now, &tc).is_err() {
                self.stats.driver_faults += 1;
                let _ = self.driver.safe_state(now);
            }
        }
        if let Law::Tool { sw, .. } = &mut self.law {
            sw.set_applied_torque(self.applied);
        }
        hold
    }

    /// Stage 7: send this side's state to the TIL peer (flags: `SAFE_STATE` when this side
    /// tripped for a reason of its own, `HOLDING` when held otherwise).
    pub(super) fn tell_peer(&mut self, tick: &Tick, r: &Reading<N>, hold: bool) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        let flags = if self.supervisor.is_tripped() && !self.tripped_by_peer {
            til::flags::SAFE_STATE
        } else if hold {
            til::flags::HOLDING
        } else {
            0
        };
        // Master: its applied torque; home: the measured patient joint torque J_sᵀ f_p.
        let tau = match self.config.role {
            Role::Master => self.applied,
            Role::Home => first(&r.state.tau_nm),
        };
        let finite = |a: [f64; N]| a.map(|x| if x.is_finite() { x } else { 0.0 });
        let _ = link.send(
            tick.wake,
            &finite(r.q_rad),
            &finite(r.w_rad_s),
            &finite(tau),
            flags,
        );
    }

    /// Stage 8: the running figures and the telemetry sample of this period.
    pub(super) fn record(
        &mut self,
        tick: &Tick,
        r: &Reading<N>,
        p: &PeerView,
        c: &ControlOutput<N>,
        v: &Verdict<N>,
    ) {
        let (rel, target, model, force) = (r.rel_m, c.target_m, c.model_m, r.force_n);
        let (peer_position_m, peer_force_n) = match (&p.packet, self.config.role) {
            (Some(pk), Role::Master) => (
                wide(Self::slave_position_from_packet(&pk.q_rad)),
                wide(Self::slave_force_from_packet(&pk.q_rad, &pk.tau_nm)),
            ),
            _ => ([0.0; 2], [0.0; 2]),
        };
        if self.driving && !v.tripped {
            self.stats.driving_cycles += 1;
            let (vs, a_s) = self.limit_shares();
            if vs.is_finite() && a_s.is_finite() {
                self.stats.peak_velocity_share = self.stats.peak_velocity_share.max(vs);
                self.stats.peak_accel_share = self.stats.peak_accel_share.max(a_s);
            }
            if self.config.mode == Mode::Tool && !self.blend.is_active() {
                let e = norm(minus(rel, target));
                self.stats.tracking_max_m = self.stats.tracking_max_m.max(e);
                self.stats.tracking_sum_sq_m2 += e * e;
                self.stats.tracking_samples += 1;
                let d = norm(target);
                self.stats.target_max_m = self.stats.target_max_m.max(d);
                if c.shaping {
                    self.stats.shaping_cycles += 1;
                }
                let dev = norm(minus(model, target));
                self.stats.shaping_deviation_max_m = self.stats.shaping_deviation_max_m.max(dev);
            }
        }
        let fmag = norm(force);
        if fmag.is_finite() {
            self.stats.max_force_n = self.stats.max_force_n.max(fmag);
        }
        self.samples.push(Sample {
            cycle: tick.index,
            t_s: tick.deadline.as_secs_f64(),
            q_rad: wide(r.q_rad),
            position_m: wide(rel),
            force_n: wide(force),
            torque_n_m: wide(self.applied),
            target_m: wide(target),
            shaping: c.shaping,
            peer_position_m,
            peer_force_n,
            tripped: v.tripped,
            driving: self.driving,
        });
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use lar_core::safety::TripReason;

    use super::*;
    use crate::drivers::sim::{SimConfig, SimDriver, SimRole};
    use crate::session::{AgentConfig, AgentHandle, AgentRings, Prescription};

    /// The thesis's 1-DOF TOOL replay on the simulated home robot, before its first period.
    fn tool_cycle() -> (TaskCycle<SimDriver, 1>, AgentHandle, AgentRings) {
        let driver = SimDriver::new(SimConfig::new(SimRole::Home, 1, 1, 10.0)).expect("sim");
        let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
        cfg.prescription =
            Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis Z_d"));
        TaskCycle::new(cfg, driver, None, 16).expect("cycle")
    }

    fn tick(index: u64) -> Tick {
        let period = Duration::from_millis(1);
        let t = period * u32::try_from(index).expect("small");
        Tick {
            index,
            deadline: t,
            wake: t,
            period,
            dt_s: 1e-3,
            skipped: 0,
        }
    }

    const NO_PEER: PeerView = PeerView {
        packet: None,
        may_drive: true,
        estop_remote: false,
    };

    /// The simulated robot with a test's `edit(read index, state)` after each read (a hardware
    /// e-stop, a controller taking over) and what was last asked of it in `last` (1 a torque,
    /// 2 the safe state).
    #[derive(Debug)]
    struct Scripted {
        inner: SimDriver,
        reads: u64,
        edit: fn(u64, &mut crate::drivers::RobotState),
        last: std::sync::Arc<std::sync::atomic::AtomicU8>,
    }

    impl RobotDriver for Scripted {
        fn name(&self) -> &'static str {
            "sim+scripted"
        }
        fn n_joints(&self) -> usize {
            self.inner.n_joints()
        }
        fn read(
            &mut self,
            now: Duration,
            state: &mut crate::drivers::RobotState,
        ) -> Result<crate::drivers::ReadStatus, DriverFault> {
            let r = self.inner.read(now, state);
            (self.edit)(self.reads, state);
            self.reads += 1;
            r
        }
        fn write(
            &mut self,
            now: Duration,
            command: &crate::drivers::TorqueCommand,
        ) -> Result<(), DriverFault> {
            self.last.store(1, Ordering::SeqCst);
            self.inner.write(now, command)
        }
        fn safe_state(&mut self, now: Duration) -> Result<(), DriverFault> {
            self.last.store(2, Ordering::SeqCst);
            self.inner.safe_state(now)
        }
    }

    type ScriptedCycle = (TaskCycle<Scripted, 1>, AgentHandle, AgentRings);

    /// The thesis's 1-DOF TOOL replay on a [`Scripted`] robot, and its `last` record.
    fn scripted_cycle(
        edit: fn(u64, &mut crate::drivers::RobotState),
    ) -> (ScriptedCycle, std::sync::Arc<std::sync::atomic::AtomicU8>) {
        let last = std::sync::Arc::new(std::sync::atomic::AtomicU8::new(0));
        let driver = Scripted {
            inner: SimDriver::new(SimConfig::new(SimRole::Home, 1, 1, 10.0)).expect("sim"),
            reads: 0,
            edit,
            last: last.clone(),
        };
        let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
        cfg.prescription =
            Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis Z_d"));
        (TaskCycle::new(cfg, driver, None, 16).expect("cycle"), last)
    }

    #[test]
    fn a_controller_holding_its_own_safe_state_under_torque_trips_the_agent() {
        use crate::rt::Cycle;
        let ((mut c, _h, _rings), _) = scripted_cycle(|k, s| s.controller_safe |= k >= 500);
        let mut tripped_at = None;
        for k in 0..1000 {
            c.step(&tick(k));
            if tripped_at.is_none() && c.is_tripped() {
                tripped_at = Some(k);
            }
        }
        let k = tripped_at.expect("trips");
        let e = c.trip_event().expect("latched");
        assert_eq!(e.reason, TripReason::ControllerSafeState);
        assert_eq!(
            k,
            500 + u64::from(CONTROLLER_SAFE_TRIP_PERIODS) - 1,
            "bound in periods"
        );
    }

    #[test]
    fn the_robots_hardware_estop_trips_and_holds_off_a_reset_until_released() {
        use crate::rt::Cycle;
        let ((mut c, h, rings), _) = scripted_cycle(|k, s| s.estop = (500..1500).contains(&k));
        for k in 0..500 {
            c.step(&tick(k));
        }
        assert!(!c.is_tripped(), "{:?}", c.trip_event());
        c.step(&tick(500));
        let e = c
            .trip_event()
            .expect("the pressed hardware e-stop trips in its cycle");
        assert_eq!(e.reason, TripReason::EStopLocal);
        // Pressed: a reset is refused and the robot stays held.
        h.reset();
        for k in 501..1000 {
            c.step(&tick(k));
        }
        assert!(c.is_tripped());
        let mut refused = false;
        crate::session::drain_events(&rings.events, |e| {
            refused |= matches!(
                e,
                AgentEvent::ResetRefused {
                    reason: TripReason::EStopLocal,
                    ..
                }
            );
        });
        assert!(
            refused,
            "the reset is refused while the hardware e-stop is pressed"
        );
        // Released: the operator's reset is accepted.
        for k in 1000..1600 {
            c.step(&tick(k));
        }
        assert!(c.is_tripped(), "released but not reset: still latched");
        h.reset();
        c.step(&tick(1600));
        assert!(!c.is_tripped(), "{:?}", c.trip_event());
    }

    #[test]
    fn a_cycle_ending_while_driving_or_by_a_panic_leaves_the_robot_in_its_safe_state() {
        use crate::rt::Cycle;
        let ((mut c, _h, _rings), last) = scripted_cycle(|_, _| {});
        for k in 0..300 {
            c.step(&tick(k));
        }
        assert!(!c.is_tripped());
        assert_eq!(
            last.load(Ordering::SeqCst),
            1,
            "driving: the last call is a torque"
        );
        drop(c);
        assert_eq!(
            last.load(Ordering::SeqCst),
            2,
            "ended: the last call is the safe state"
        );
        // A panic on the loop thread unwinds through the cycle: the same.
        let ((c, _h, _rings), last) = scripted_cycle(|_, _| {});
        let joined = std::thread::spawn(move || {
            let mut c = c;
            for k in 0..300 {
                c.step(&tick(k));
            }
            panic!("a bug in the loop");
        })
        .join();
        assert!(joined.is_err());
        assert_eq!(last.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn a_reset_and_a_prescription_in_the_same_period_both_take_effect() {
        use crate::rt::Cycle;
        let (mut c, h, rings) = tool_cycle();
        for k in 0..200 {
            c.step(&tick(k));
        }
        crate::session::drain_events(&rings.events, |_| {});
        let light = Prescription::from_axes(&[[2.0, 90.0, 1500.0]]).expect("valid");
        for (k, reset_first) in [(200, false), (201, true)] {
            if reset_first {
                h.reset();
                h.set_prescription(light).expect("valid");
            } else {
                h.set_prescription(light).expect("valid");
                h.reset();
            }
            c.step(&tick(k));
            let (mut applied, mut reset) = (false, false);
            crate::session::drain_events(&rings.events, |e| {
                applied |= matches!(e, AgentEvent::PrescriptionApplied { .. });
                reset |= matches!(e, AgentEvent::Reset { .. });
            });
            assert!(
                applied && reset,
                "reset first {reset_first}: applied {applied}, reset {reset}"
            );
        }
    }

    #[test]
    fn read_sees_the_estop_level_and_the_robot_at_rest() {
        let (mut c, h, _rings) = tool_cycle();
        let r = c.read(&tick(0));
        assert!(!r.estop_local && !r.driver_fault);
        assert!(r.q_rad.iter().chain(&r.force_n).all(|x| x.is_finite()));
        assert!(
            r.rel_m[0].abs() < 1e-3,
            "starts at the task zero: {:?}",
            r.rel_m
        );
        h.press_estop();
        assert!(c.read(&tick(1)).estop_local);
    }

    #[test]
    fn control_holds_until_the_link_may_drive_then_starts_a_blended_phase() {
        let (mut c, _h, rings) = tool_cycle();
        let r = c.read(&tick(0));
        let held = PeerView {
            may_drive: false,
            ..NO_PEER
        };
        let out = c.control(&tick(0), &r, &held);
        assert_eq!(out.torque_n_m, [0.0]);
        assert!(!c.driving);
        let out = c.control(&tick(1), &r, &NO_PEER);
        assert!(
            c.driving && c.blend.is_active(),
            "phase start blends in from zero"
        );
        assert!(out.torque_n_m[0].is_finite());
        let mut started = 0;
        while let Some(e) = rings.events.pop() {
            started += usize::from(matches!(e, AgentEvent::Driving { cycle: 1, .. }));
        }
        assert_eq!(started, 1);
    }

    #[test]
    fn supervise_trips_on_the_estop_and_command_then_holds_the_robot() {
        let (mut c, h, _rings) = tool_cycle();
        h.press_estop();
        let t = tick(0);
        let r = c.read(&t);
        let ctl = c.control(&t, &r, &NO_PEER);
        let v = c.supervise(&t, &r, &NO_PEER, [1.0]);
        assert!(v.tripped, "{v:?}");
        assert_eq!(v.new_trip.map(|e| e.reason), Some(TripReason::EStopLocal));
        assert!(c.command(&t, &v), "held");
        assert_eq!(c.applied, [0.0]);
        assert!(!c.driving);
        c.record(&t, &r, &NO_PEER, &ctl, &v);
        assert_eq!(c.stats.driving_cycles, 0);
    }
}
