//! The `udp` driver against a fake robot controller on 127.0.0.1 (real sockets, simulated time).

mod common;

use std::net::UdpSocket;
use std::time::Duration;

use agent::drivers::udp::{RESYNC_AFTER, UdpBridgeConfig, UdpBridgeDriver};
use agent::drivers::{DriverFault, MAX_JOINTS, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use agent::rt::{Clock, SimClock};
use common::{eventually, loopback};
use lar_core::protocol::bridge::{
    self, BridgeMessage, BridgeState, COMMAND_LEN, CommandMode, STATE_LEN, state_flags,
};

struct Rig {
    controller: UdpSocket,
    driver: UdpBridgeDriver,
    clock: SimClock,
}

fn rig() -> Rig {
    let controller = UdpSocket::bind(loopback()).expect("bind controller");
    controller
        .set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    let driver = UdpBridgeDriver::connect(UdpBridgeConfig {
        local: loopback(),
        controller: controller.local_addr().expect("addr"),
        n_joints: 2,
        stale_after: Duration::from_millis(5),
    })
    .expect("driver binds");
    controller
        .connect(driver.local_addr().expect("addr"))
        .expect("connect");
    Rig {
        controller,
        driver,
        clock: SimClock::new(),
    }
}

fn state(seq: u64) -> BridgeState {
    let mut s = BridgeState {
        sequence: seq,
        timestamp_ns: seq * 1_000_000,
        n_joints: 2,
        flags: 0,
        q_rad: [0.0; MAX_JOINTS],
        dq_rad_s: [0.0; MAX_JOINTS],
        tau_nm: [0.0; MAX_JOINTS],
        wrench: [0.0, 0.0, -9.81, 0.0, 0.0, 0.0],
    };
    s.q_rad[0] = seq as f64 * 1e-3;
    s.q_rad[1] = -0.157;
    s.dq_rad_s[0] = 1.0;
    s
}

impl Rig {
    fn send_state(&self, s: &BridgeState) {
        let mut buf = [0u8; STATE_LEN];
        s.encode(&mut buf).expect("valid state");
        self.controller.send(&buf).expect("send");
    }

    /// Read until the driver has taken in `datagrams` datagrams in total.
    fn read_until(&mut self, datagrams: u64) -> (Result<ReadStatus, DriverFault>, RobotState) {
        let mut st = RobotState::default();
        let now = self.clock.now();
        let driver = &mut self.driver;
        eventually("datagrams to arrive", || {
            let r = driver.read(now, &mut st);
            (driver.stats().datagrams >= datagrams).then_some((r, st))
        })
    }

    fn recv_command(&self) -> BridgeMessage {
        let mut buf = [0u8; 512];
        let n = self.controller.recv(&mut buf).expect("command arrives");
        bridge::decode(&buf[..n]).expect("valid command datagram")
    }
}

#[test]
fn newest_state_is_read_then_held_then_stale() {
    let mut r = rig();
    let mut st = RobotState::default();
    assert_eq!(
        r.driver.read(r.clock.now(), &mut st),
        Err(DriverFault::NoData)
    );
    for seq in 0..3 {
        r.send_state(&state(seq));
    }
    let (res, st) = r.read_until(3);
    assert_eq!(res, Ok(ReadStatus::Fresh));
    assert_eq!(st.sequence, 2);
    assert_eq!(st.n_joints, 2);
    assert_eq!(st.q_rad[0], 2e-3);
    assert_eq!(st.q_rad[1], -0.157);
    assert!(st.has_wrench);
    assert_eq!(st.wrench[2], -9.81);
    assert!(!st.estop && !st.controller_safe);

    let mut held = RobotState::default();
    r.clock.advance(Duration::from_millis(5));
    assert_eq!(
        r.driver.read(r.clock.now(), &mut held),
        Ok(ReadStatus::Held)
    );
    assert_eq!(held.sequence, 2);
    r.clock.advance(Duration::from_micros(1));
    assert_eq!(
        r.driver.read(r.clock.now(), &mut held),
        Err(DriverFault::Stale {
            age: Duration::from_micros(5001)
        })
    );
}

#[test]
fn loss_reordering_duplicates_and_garbage_are_counted() {
    let mut r = rig();
    for seq in [10, 13, 11, 11] {
        r.send_state(&state(seq));
    }
    let mut corrupt = [0u8; STATE_LEN];
    state(14).encode(&mut corrupt).expect("valid");
    corrupt[40] ^= 0xff; // CRC now wrong
    r.controller.send(&corrupt).expect("send");
    r.controller.send(b"not a bridge datagram").expect("send");
    let mut three_joints = state(15);
    three_joints.n_joints = 3;
    r.send_state(&three_joints);
    let (res, st) = r.read_until(7);
    assert_eq!(res, Ok(ReadStatus::Fresh));
    assert_eq!(st.sequence, 13);
    let s = r.driver.stats();
    assert_eq!(s.datagrams, 7);
    assert_eq!(s.malformed, 2);
    assert_eq!(s.wrong_joints, 1);
    assert_eq!(s.sequence.fresh, 2);
    assert_eq!(s.sequence.reordered, 1);
    assert_eq!(s.sequence.duplicate, 1);
    assert_eq!(s.sequence.lost(), 1); // 12 never came
    assert_eq!(s.last_error.map(|e| e.field), Some("datagram")); // the short one came last
}

#[test]
fn flags_reach_the_state() {
    let mut r = rig();
    let mut s = state(1);
    s.flags = state_flags::ESTOP | state_flags::SAFE_STATE;
    r.send_state(&s);
    let (_, st) = r.read_until(1);
    assert!(st.estop && st.controller_safe);
}

#[test]
fn a_restarted_controller_is_resynchronised() {
    let mut r = rig();
    r.send_state(&state(5000));
    assert_eq!(r.read_until(1).0, Ok(ReadStatus::Fresh));
    for seq in 0..RESYNC_AFTER as u64 {
        r.send_state(&state(seq));
    }
    let (res, st) = r.read_until(1 + RESYNC_AFTER as u64);
    assert_eq!(res, Ok(ReadStatus::Fresh));
    assert_eq!(st.sequence, RESYNC_AFTER as u64 - 1);
    assert_eq!(r.driver.stats().resyncs, 1);
}

#[test]
fn torques_and_safe_state_reach_the_controller() {
    let mut r = rig();
    let mut cmd = TorqueCommand {
        n_joints: 2,
        ..TorqueCommand::default()
    };
    cmd.tau_nm[0] = 1.5;
    cmd.tau_nm[1] = -0.25;
    r.clock.advance(Duration::from_millis(3));
    r.driver.write(r.clock.now(), &cmd).expect("sent");
    let BridgeMessage::Command(c) = r.recv_command() else {
        panic!("expected a command")
    };
    assert_eq!(c.mode, CommandMode::Torque);
    assert_eq!(c.sequence, 0);
    assert_eq!(c.timestamp_ns, 3_000_000);
    assert_eq!(&c.tau_nm[..3], &[1.5, -0.25, 0.0]);

    r.driver.safe_state(r.clock.now()).expect("sent");
    let BridgeMessage::Command(c) = r.recv_command() else {
        panic!("expected a command")
    };
    assert_eq!(c.mode, CommandMode::SafeState);
    assert_eq!(c.sequence, 1);
    assert_eq!(c.tau_nm, [0.0; MAX_JOINTS]);
    assert_eq!(COMMAND_LEN, 92);

    cmd.tau_nm[1] = f64::NAN;
    let Err(DriverFault::Wire(e)) = r.driver.write(r.clock.now(), &cmd) else {
        panic!("NaN torque must be refused")
    };
    assert_eq!((e.field, e.index), ("tau_nm", Some(1)));
    cmd.n_joints = 3;
    assert_eq!(
        r.driver.write(r.clock.now(), &cmd),
        Err(DriverFault::Rejected { field: "n_joints" })
    );
    assert_eq!(r.driver.stats().commands_sent, 2);
}

#[test]
fn bad_configuration_is_rejected_by_field() {
    let taken = UdpSocket::bind(loopback()).expect("bind");
    let base = UdpBridgeConfig {
        local: loopback(),
        controller: loopback(),
        n_joints: 2,
        stale_after: Duration::from_millis(5),
    };
    for (config, field) in [
        (
            UdpBridgeConfig {
                n_joints: 0,
                ..base
            },
            "n_joints",
        ),
        (
            UdpBridgeConfig {
                n_joints: MAX_JOINTS + 1,
                ..base
            },
            "n_joints",
        ),
        (
            UdpBridgeConfig {
                stale_after: Duration::ZERO,
                ..base
            },
            "stale_after",
        ),
        (
            UdpBridgeConfig {
                local: taken.local_addr().expect("addr"), // in use: bind fails
                ..base
            },
            "local",
        ),
    ] {
        let Err(e) = UdpBridgeDriver::connect(config) else {
            panic!("{field} must be rejected")
        };
        assert_eq!(e.field(), Some(field));
    }
}
