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

use lar_core::control::{TdeInput1, TdeInput2};
use lar_core::protocol::til::{self, Role, TilPacket};
use lar_core::safety::TripReason;

use super::{
    AgentCycle, AgentEvent, ControlCommand, Law, Mode, Prescription, Sample, Snap, Verdict,
};
use crate::drivers::{DriverFault, RobotDriver, RobotState, TorqueCommand};
use crate::rt::{Cycle, Tick};
use crate::teleop_link::{LinkState, SafeReason};

/// Stage 2: what the robot and the e-stop inputs said this period (2-arrays; 1-DOF uses 0).
#[derive(Debug, Clone, Copy)]
pub(super) struct Reading {
    pub state: RobotState,
    pub q_rad: [f64; 2],
    pub w_rad_s: [f64; 2],
    pub force_n: [f64; 2],
    /// End-point position relative to the task zero.
    pub rel_m: [f64; 2],
    /// Absolute end-point position (the workspace check).
    pub cart_m: [f64; 2],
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
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ControlOutput {
    pub torque_n_m: [f64; 2],
    /// The (shaped) reference the slave tracks, relative to the task zero.
    pub target_m: [f64; 2],
    /// The unshaped target model's position.
    pub model_m: [f64; 2],
    pub shaping: bool,
}

impl<D: RobotDriver> AgentCycle<D> {
    /// Stage 1: the newest command from the async side (reset, new prescription).
    pub(super) fn take_command(&mut self, tick: &Tick) {
        let (cycle, t_s) = (tick.index, tick.wake.as_secs_f64());
        match self.commands.take() {
            Some(ControlCommand::Reset) => self.reset_pending = true,
            Some(ControlCommand::Prescription(p)) => match (&mut self.law, p) {
                (Law::Tool1 { sw, target }, Prescription::One(z)) => {
                    sw.request(z);
                    target.impedance = z;
                    self.emit(AgentEvent::PrescriptionApplied { cycle, t_s });
                }
                (Law::Tool2 { sw, target }, Prescription::Two(z)) => {
                    let accepted = sw.request(z).is_ok() && target.set_impedance(z).is_ok();
                    if accepted {
                        self.emit(AgentEvent::PrescriptionApplied { cycle, t_s });
                    }
                }
                _ => {}
            },
            None => {}
        }
    }

    /// Stage 2: read the driver (a fault is counted, a status fault reported once) and the
    /// e-stop levels; joint velocity by differences at the nominal period.
    pub(super) fn read(&mut self, tick: &Tick) -> Reading {
        let now = tick.wake;
        let n = self.config.n_dof;
        let estop_local = self.estop.load(Ordering::Relaxed)
            || self
                .remote_estop
                .as_ref()
                .is_some_and(|l| l.load(Ordering::Relaxed));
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
        let q = [s.q_rad[0], if n == 2 { s.q_rad[1] } else { 0.0 }];
        let force = if n == 1 {
            [s.wrench[1], 0.0]
        } else {
            [s.wrench[0], s.wrench[1]]
        };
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
    pub(super) fn control(&mut self, tick: &Tick, r: &Reading, p: &PeerView) -> ControlOutput {
        let (cycle, now_s) = (tick.index, tick.wake.as_secs_f64());
        let dt = tick.period.as_secs_f64();
        if r.driver_fault {
            let e = self.supervisor.trip(TripReason::SensorStale, now_s);
            self.record_trip(cycle, e);
        }
        let wants_drive = p.may_drive && !self.supervisor.is_tripped();
        if wants_drive && !self.driving {
            self.driving = true;
            self.blend.start();
            match &mut self.law {
                Law::Tool1 { sw, target } => {
                    sw.restart();
                    target.reset(r.rel_m[0], 0.0);
                }
                Law::Tool2 { sw, target } => {
                    sw.restart();
                    let p0 = target.setpoint_m;
                    target.reset([r.rel_m[0] + p0[0], r.rel_m[1] + p0[1]], [0.0; 2]);
                }
                _ => {}
            }
            self.emit(AgentEvent::Driving { cycle, t_s: now_s });
        }
        let mut out = ControlOutput::default();
        if !self.driving {
            return out;
        }
        let (q, w, force) = (r.q_rad, r.w_rad_s, r.force_n);
        let cmd = &mut out.torque_n_m;
        match &mut self.law {
            Law::Master1(dfr) => {
                if let Some(pk) = &p.packet {
                    let f = Self::slave_force_from_packet(1, &pk.q_rad, &pk.tau_nm);
                    cmd[0] = dfr.master_torque(q[0], f[0]);
                }
            }
            Law::Master2(dfr) => {
                if let Some(pk) = &p.packet {
                    let f = Self::slave_force_from_packet(2, &pk.q_rad, &pk.tau_nm);
                    *cmd = dfr.master_torque(q, f);
                }
            }
            Law::Home1(dfr) => {
                if let Some(pk) = &p.packet {
                    cmd[0] = dfr.slave_torque(pk.q_rad[0], pk.dq_rad_s[0], q[0], w[0]);
                }
            }
            Law::Home2(dfr) => {
                if let Some(pk) = &p.packet {
                    *cmd = dfr.slave_torque(
                        [pk.q_rad[0], pk.q_rad[1]],
                        [pk.dq_rad_s[0], pk.dq_rad_s[1]],
                        q,
                        w,
                    );
                }
            }
            Law::Tool1 { sw, target: tm } => {
                cmd[0] = sw.step(
                    dt,
                    TdeInput1 {
                        theta_rad: q[0],
                        theta_dot_rad_s: w[0],
                        force_n: force[0],
                    },
                );
                out.model_m[0] = tm.step(dt, sw.active().filtered_force_n());
                out.target_m[0] = sw.active().reference_position_m().unwrap_or(out.model_m[0]);
                out.shaping = sw.active().reference_shaped();
            }
            Law::Tool2 { sw, target: tm } => {
                *cmd = sw.step(
                    dt,
                    TdeInput2 {
                        theta_rad: q,
                        theta_dot_rad_s: w,
                        force_n: force,
                    },
                );
                let pt = tm.step(dt, sw.active().filtered_force_n());
                let p0 = tm.setpoint_m;
                out.model_m = [pt[0] - p0[0], pt[1] - p0[1]];
                out.target_m = sw
                    .active()
                    .reference_position_m()
                    .map_or(out.model_m, |r| [r[0] - p0[0], r[1] - p0[1]]);
                out.shaping = sw.active().reference_shaped();
            }
        }
        if self.blend.is_active() {
            out.torque_n_m = self.blend.step2(dt, [0.0; 2], out.torque_n_m);
        }
        out
    }

    /// Stage 5: the safety supervisor's verdict on the requested torque (its watchdog fed with
    /// the periods the robot lived through), then a pending operator reset.
    pub(super) fn supervise(
        &mut self,
        tick: &Tick,
        r: &Reading,
        p: &PeerView,
        torque_n_m: [f64; 2],
    ) -> Verdict {
        let (cycle, now_s) = (tick.index, tick.wake.as_secs_f64());
        let snap = Snap {
            now_s,
            encoder_time_s: r.state.received_at.as_secs_f64(),
            force_time_s: r.state.received_at.as_secs_f64(),
            theta: r.q_rad,
            force: r.force_n,
            cart: r.cart_m,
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
                Err(reason) => self.emit(AgentEvent::ResetRefused {
                    cycle,
                    t_s: now_s,
                    reason,
                }),
            }
        }
        v
    }

    /// Stage 6: write the supervised torque, or command the driver's safe state (tripped,
    /// braking or not driving); the TDE law learns the torque actually applied. Returns
    /// whether the robot is held.
    pub(super) fn command(&mut self, tick: &Tick, v: &Verdict) -> bool {
        let now = tick.wake;
        let n = self.config.n_dof;
        let hold = v.tripped || v.brake || !self.driving;
        if v.tripped {
            self.driving = false;
        }
        if hold {
            self.applied = [0.0; 2];
            let _ = self.driver.safe_state(now);
        } else {
            self.applied = v.torque;
            let mut tc = TorqueCommand {
                n_joints: n,
                ..TorqueCommand::default()
            };
            tc.tau_nm[..n].copy_from_slice(&v.torque[..n]);
            if self.driver.write(now, &tc).is_err() {
                self.stats.driver_faults += 1;
                let _ = self.driver.safe_state(now);
            }
        }
        match &mut self.law {
            Law::Tool1 { sw, .. } => sw.set_applied_torque(self.applied[0]),
            Law::Tool2 { sw, .. } => sw.set_applied_torque(self.applied),
            _ => {}
        }
        hold
    }

    /// Stage 7: send this side's state to the TIL peer (flags: `SAFE_STATE` when this side
    /// tripped for a reason of its own, `HOLDING` when held otherwise).
    pub(super) fn tell_peer(&mut self, tick: &Tick, r: &Reading, hold: bool) {
        let n = self.config.n_dof;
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
            Role::Home => [r.state.tau_nm[0], r.state.tau_nm[1]],
        };
        let finite = |a: [f64; 2]| a.map(|x| if x.is_finite() { x } else { 0.0 });
        let _ = link.send(
            tick.wake,
            &finite(r.q_rad)[..n],
            &finite(r.w_rad_s)[..n],
            &finite(tau)[..n],
            flags,
        );
    }

    /// Stage 8: the running figures and the telemetry sample of this period.
    pub(super) fn record(
        &mut self,
        tick: &Tick,
        r: &Reading,
        p: &PeerView,
        c: &ControlOutput,
        v: &Verdict,
    ) {
        let n = self.config.n_dof;
        let (rel, target, model, force) = (r.rel_m, c.target_m, c.model_m, r.force_n);
        let (peer_position_m, peer_force_n) = match (&p.packet, self.config.role) {
            (Some(pk), Role::Master) => (
                Self::slave_position_from_packet(n, &pk.q_rad),
                Self::slave_force_from_packet(n, &pk.q_rad, &pk.tau_nm),
            ),
            _ => ([0.0; 2], [0.0; 2]),
        };
        if self.driving && !v.tripped {
            self.stats.driving_cycles += 1;
            let (vs, a_s) = self.supervisor.limit_shares();
            if vs.is_finite() && a_s.is_finite() {
                self.stats.peak_velocity_share = self.stats.peak_velocity_share.max(vs);
                self.stats.peak_accel_share = self.stats.peak_accel_share.max(a_s);
            }
            if self.config.mode == Mode::Tool && !self.blend.is_active() {
                let e = ((rel[0] - target[0]).powi(2) + (rel[1] - target[1]).powi(2)).sqrt();
                self.stats.tracking_max_m = self.stats.tracking_max_m.max(e);
                self.stats.tracking_sum_sq_m2 += e * e;
                self.stats.tracking_samples += 1;
                let d = (target[0].powi(2) + target[1].powi(2)).sqrt();
                self.stats.target_max_m = self.stats.target_max_m.max(d);
                if c.shaping {
                    self.stats.shaping_cycles += 1;
                }
                let dev = ((model[0] - target[0]).powi(2) + (model[1] - target[1]).powi(2)).sqrt();
                self.stats.shaping_deviation_max_m = self.stats.shaping_deviation_max_m.max(dev);
            }
        }
        let fmag = (force[0].powi(2) + force[1].powi(2)).sqrt();
        if fmag.is_finite() {
            self.stats.max_force_n = self.stats.max_force_n.max(fmag);
        }
        self.samples.push(Sample {
            cycle: tick.index,
            t_s: tick.deadline.as_secs_f64(),
            q_rad: r.q_rad,
            position_m: rel,
            force_n: force,
            torque_n_m: self.applied,
            target_m: target,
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
    use crate::session::{AgentConfig, AgentHandle, AgentRings};

    /// The thesis's 1-DOF TOOL replay on the simulated home robot, before its first period.
    fn tool_cycle() -> (AgentCycle<SimDriver>, AgentHandle, AgentRings) {
        let driver = SimDriver::new(SimConfig::new(SimRole::Home, 1, 1, 10.0)).expect("sim");
        let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
        cfg.prescription =
            Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis Z_d"));
        AgentCycle::new(cfg, driver, None, 16).expect("cycle")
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
        assert_eq!(out.torque_n_m, [0.0; 2]);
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
        let v = c.supervise(&t, &r, &NO_PEER, [1.0, 0.0]);
        assert!(v.tripped, "{v:?}");
        assert_eq!(v.new_trip.map(|e| e.reason), Some(TripReason::EStopLocal));
        assert!(c.command(&t, &v), "held");
        assert_eq!(c.applied, [0.0; 2]);
        assert!(!c.driving);
        c.record(&t, &r, &NO_PEER, &ctl, &v);
        assert_eq!(c.stats.driving_cycles, 0);
    }
}
