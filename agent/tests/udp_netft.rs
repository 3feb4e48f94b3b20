//! The `udp` robot driver with its hand force from an ATI Net F/T, end to end through the
//! agent's TOOL cycle: a simulated robot controller (Appendix B bridge datagrams, integrating
//! the stiction-heavy 1-DOF Motoman plant under the commanded torque) and a simulated RDT
//! server (records of the patient's force, in counts) on 127.0.0.1, both driven from the test
//! thread one 1 ms period at a time (simulated time, real sockets).

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use agent::drivers::ati_netft::NetFtConfig;
use agent::drivers::udp::UdpBridgeConfig;
use agent::drivers::udp_netft::UdpNetFtDriver;
use agent::drivers::{MAX_JOINTS, RobotDriver};
use agent::rt::{Cycle, Tick};
use agent::session::{AgentConfig, AgentCycle, AgentEvent, Mode, Prescription, collect_events};
use common::{eventually, loopback};
use lar_core::protocol::bridge::{self, BridgeMessage, BridgeState, CommandMode, STATE_LEN};
use lar_core::protocol::rdt::{RdtCommand, RdtRecord, RdtRequest, RdtScale};
use lar_core::protocol::til::Role;
use lar_core::safety::TripReason;
use lar_core::sim::robots::OneDofRobot;

const CPF: f64 = 1_000_000.0;
const DT: f64 = 1e-3;

/// The patient: raised-cosine pushes on Y, N.
fn push_n(t: f64) -> f64 {
    [(0.5, 0.8, 8.0), (1.6, 0.8, -6.0), (3.2, 0.8, 7.0)]
        .iter()
        .filter(|(s, d, _)| t >= *s && t < s + d)
        .map(|(s, d, a)| a * 0.5 * (1.0 - (std::f64::consts::TAU * (t - s) / d).cos()))
        .sum()
}

struct Rig {
    controller: UdpSocket,
    rdt: UdpSocket,
    rdt_client: SocketAddr,
    rdt_commands: Vec<RdtCommand>,
    plant: OneDofRobot,
    rdt_seq: u32,
    modes: Vec<CommandMode>,
}

impl Rig {
    /// Serve one period: the RDT record and the robot state for `t`, then (after the agent's
    /// step) the command back into the plant.
    fn send(&mut self, k: u64, status: u32, seq_jump: u32) {
        let t = k as f64 * DT;
        self.rdt_seq = self.rdt_seq.wrapping_add(1 + seq_jump);
        let mut counts = [0i32; 6];
        counts[1] = (push_n(t) * CPF).round() as i32;
        let rec = RdtRecord {
            rdt_sequence: self.rdt_seq,
            ft_sequence: self.rdt_seq,
            status,
            counts,
        };
        self.rdt
            .send_to(&rec.encode(), self.rdt_client)
            .expect("rdt send");
        let st = self.plant.state();
        let mut s = BridgeState {
            sequence: k,
            timestamp_ns: k * 1_000_000,
            n_joints: 1,
            flags: 0,
            q_rad: [0.0; MAX_JOINTS],
            dq_rad_s: [0.0; MAX_JOINTS],
            tau_nm: [0.0; MAX_JOINTS],
            // The controller's own wrench field stays zero: the force must come from the ATI.
            wrench: [0.0; 6],
        };
        s.q_rad[0] = st.theta_rad;
        s.dq_rad_s[0] = st.theta_dot_rad_s;
        let mut buf = [0u8; STATE_LEN];
        s.encode(&mut buf).expect("state");
        self.controller.send(&buf).expect("state send");
    }

    fn receive(&mut self, k: u64) {
        let mut buf = [0u8; 512];
        let controller = &self.controller;
        let cmd = eventually("the period's command", || {
            let n = controller.recv(&mut buf).ok()?;
            match bridge::decode(&buf[..n]) {
                Ok(BridgeMessage::Command(c)) => Some(c),
                _ => None,
            }
        });
        self.modes.push(cmd.mode);
        let tau = if cmd.mode == CommandMode::Torque {
            cmd.tau_nm[0]
        } else {
            0.0
        };
        let f = push_n(k as f64 * DT);
        let ext = self.plant.jacobian_m() * f;
        self.plant.step(DT, tau, ext);
        let mut rbuf = [0u8; 64];
        while let Ok(n) = self.rdt.recv(&mut rbuf) {
            if let Ok(r) = RdtRequest::decode(&rbuf[..n]) {
                self.rdt_commands.push(r.command);
            }
        }
    }
}

fn tick(k: u64) -> Tick {
    let t = Duration::from_millis(k);
    Tick {
        index: k,
        deadline: t,
        wake: t,
        period: Duration::from_millis(1),
        dt_s: DT,
        skipped: 0,
    }
}

#[test]
fn tool_replay_takes_its_force_from_the_netft_and_a_status_fault_trips_until_reset() {
    let controller = UdpSocket::bind(loopback()).expect("controller");
    controller
        .set_read_timeout(Some(Duration::from_millis(1)))
        .expect("timeout");
    let rdt = UdpSocket::bind(loopback()).expect("rdt server");
    rdt.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    let driver = UdpNetFtDriver::connect(
        UdpBridgeConfig {
            local: loopback(),
            controller: controller.local_addr().expect("addr"),
            n_joints: 1,
            stale_after: Duration::from_millis(5),
        },
        NetFtConfig::new(
            rdt.local_addr().expect("addr"),
            loopback(),
            RdtScale::new(CPF, CPF).expect("scale"),
        ),
    )
    .expect("driver");
    controller
        .connect(driver.bridge_local_addr().expect("addr"))
        .expect("connect");
    // The sensor was asked to stream (that is how the server learns the client's address).
    let mut buf = [0u8; 64];
    let (n, rdt_client) = rdt.recv_from(&mut buf).expect("start request");
    assert_eq!(
        RdtRequest::decode(&buf[..n]).expect("request").command,
        RdtCommand::StartRealtime
    );
    rdt.set_nonblocking(true).expect("nonblocking");
    let mut cfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    cfg.prescription = Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"));
    let (mut cycle, handle, rings) = AgentCycle::new(cfg, driver, None, 16).expect("cycle");
    let mut rig = Rig {
        controller,
        rdt,
        rdt_client,
        rdt_commands: Vec::new(),
        plant: OneDofRobot::thesis_slave(),
        rdt_seq: 0,
        modes: Vec::new(),
    };
    let (gap_at, fault_at, reset_at, end) = (1200, 2600, 2800, 4400);
    let mut events = Vec::new();
    let mut tracking_before_fault = None;
    for k in 0..end {
        let status = if (fault_at..fault_at + 3).contains(&k) {
            0x8000_0010 // the Net F/T's "sensor saturated / threshold" latch bits
        } else {
            0
        };
        rig.send(k, status, if k == gap_at { 3 } else { 0 });
        cycle.step(&tick(k));
        rig.receive(k);
        if k == reset_at {
            handle.reset();
        }
        if k == fault_at - 1 {
            tracking_before_fault = Some(cycle.stats());
        }
        events.extend(collect_events(&rings.events));
    }
    let before = tracking_before_fault.expect("stats");
    println!(
        "udp + ATI Net F/T TOOL replay: max {:.4} mm rms {:.4} mm, target up to {:.3} mm; sensor {:?}",
        before.tracking_max_m * 1e3,
        before.tracking_rms_m() * 1e3,
        before.target_max_m * 1e3,
        cycle.driver().force_sensor_stats()
    );
    // The force came from the sensor: the target model moved by millimetres and the slave
    // followed it (the bridge's own wrench field was zero throughout).
    assert!(before.target_max_m > 2e-3, "{before:?}");
    assert!(before.tracking_max_m < 0.5e-3, "{before:?}");
    assert!(before.max_force_n > 7.0 && before.max_force_n < 8.5);
    // The sequence gap is counted.
    let ft = cycle
        .driver()
        .force_sensor_stats()
        .expect("a sensor is attached");
    assert_eq!((ft.gaps, ft.gap_records), (1, 3));
    assert_eq!(ft.fault_records, 3);
    // The status fault tripped the supervisor in its own period, reported once.
    let faults: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            AgentEvent::SensorFault { cycle, status, .. } => Some((*cycle, *status)),
            _ => None,
        })
        .collect();
    assert_eq!(faults, vec![(fault_at, 0x8000_0010)]);
    let trip = events
        .iter()
        .find_map(|e| match e {
            AgentEvent::Trip { cycle, trip } => Some((*cycle, trip.reason)),
            _ => None,
        })
        .expect("a trip");
    assert_eq!(trip, (fault_at, TripReason::SensorStale));
    // Safe state from the fault on, held (latched) although the records were good again…
    let fault = fault_at as usize;
    let reset = reset_at as usize;
    assert!(
        rig.modes[..fault]
            .iter()
            .skip(600)
            .all(|m| *m == CommandMode::Torque)
    );
    assert!(
        rig.modes[fault..=reset]
            .iter()
            .all(|m| *m == CommandMode::SafeState)
    );
    // …until the reset (taken in the next period), which cleared the sensor's latch (RDT 0x0041) and drove again.
    assert!(rig.rdt_commands.contains(&RdtCommand::ResetThresholdLatch));
    assert!(
        events
            .iter()
            .any(|e| matches!(e, AgentEvent::Reset { cycle, .. } if *cycle == reset_at + 1))
    );
    assert!(
        rig.modes[reset + 600..]
            .iter()
            .all(|m| *m == CommandMode::Torque)
    );
    assert_eq!(cycle.stats().trips, 1);
    assert!(!cycle.is_tripped());
}
