//! The hot path allocates nothing: a counting global allocator, armed on the loop thread from
//! the first period to the last, sees zero allocations while the loop runs a cycle that uses the
//! udp driver, both ends of a TIL link, the telemetry queue and the command slot.

mod common;
#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use agent::drivers::udp::{UdpBridgeConfig, UdpBridgeDriver};
use agent::drivers::{MAX_JOINTS, RobotDriver, RobotState, TorqueCommand};
use agent::rt::buffers::{CommandRx, TelemetryTx, command_slot, telemetry};
use agent::rt::{
    Cycle, CycleOutcome, LoopConfig, LoopExit, RealtimeRequest, SimClock, Tick, TripReason,
    run_loop,
};
use agent::teleop_link::{LossPolicy, TilConfig, TilEndpoint};
use common::loopback;
use lar_core::protocol::bridge::{BridgeState, STATE_LEN};
use lar_core::protocol::til::{Role, SessionKey};

const CYCLES: u64 = 2000;

#[derive(Debug, Clone, Copy)]
struct Sample {
    index: u64,
    q_rad: [f64; MAX_JOINTS],
}

struct Everything {
    driver: UdpBridgeDriver,
    master: TilEndpoint,
    home: TilEndpoint,
    tx: TelemetryTx<Sample>,
    commands: CommandRx<f64>,
    gain: f64,
    state: RobotState,
}

impl Cycle for Everything {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        if tick.index == 0 {
            counting_alloc::set_armed(true);
        }
        if tick.index == CYCLES - 1 {
            counting_alloc::set_armed(false);
        }
        let now = tick.wake;
        let _ = self.driver.read(now, &mut self.state);
        if let Some(g) = self.commands.take() {
            self.gain = g;
        }
        let mut cmd = TorqueCommand {
            n_joints: 2,
            ..TorqueCommand::default()
        };
        cmd.tau_nm[0] = -self.gain * self.state.q_rad[0];
        let _ = self.driver.write(now, &cmd);
        let q = [self.state.q_rad[0], self.state.q_rad[1]];
        let _ = self.master.send(now, &q, &[0.0, 0.0], &[0.0, 0.0], 0);
        let _ = self.home.poll(now);
        let _ = self.home.send(now, &q, &[0.0, 0.0], &[1.0, 2.0], 0);
        let _ = self.master.poll(now);
        self.tx.push(Sample {
            index: tick.index,
            q_rad: self.state.q_rad,
        });
        CycleOutcome::Continue
    }

    fn on_trip(&mut self, tick: &Tick, _reason: TripReason) {
        let _ = self.driver.safe_state(tick.wake);
    }
}

#[test]
fn the_loop_and_its_drivers_never_allocate_on_the_hot_path() {
    let controller = UdpSocket::bind(loopback()).expect("bind");
    let driver = UdpBridgeDriver::connect(UdpBridgeConfig {
        local: loopback(),
        controller: controller.local_addr().expect("addr"),
        n_joints: 2,
        stale_after: Duration::from_millis(5),
    })
    .expect("driver");
    let driver_addr = driver.local_addr().expect("addr");
    for seq in 0..10 {
        let mut s = BridgeState {
            sequence: seq,
            timestamp_ns: 0,
            n_joints: 2,
            flags: 0,
            q_rad: [0.0; MAX_JOINTS],
            dq_rad_s: [0.0; MAX_JOINTS],
            tau_nm: [0.0; MAX_JOINTS],
            wrench: [0.0; 6],
        };
        s.q_rad[0] = 0.1;
        let mut buf = [0u8; STATE_LEN];
        s.encode(&mut buf).expect("valid");
        controller.send_to(&buf, driver_addr).expect("send");
    }
    let til = |role| {
        TilEndpoint::bind(TilConfig {
            role,
            local: loopback(),
            peer: loopback(),
            session_id: 1,
            key: SessionKey::from_bytes([9; 32]),
            n_dof: 2,
            loss: LossPolicy::default(),
        })
        .expect("bind")
    };
    let (mut master, mut home) = (til(Role::Master), til(Role::Home));
    master.set_peer(home.local_addr().expect("addr"));
    home.set_peer(master.local_addr().expect("addr"));
    let (tx, rx) = telemetry::<Sample>(256);
    let (cmd_tx, cmd_rx) = command_slot::<f64>();
    cmd_tx.publish(3.0);
    let mut cycle = Everything {
        driver,
        master,
        home,
        tx,
        commands: cmd_rx,
        gain: 0.0,
        state: RobotState::default(),
    };
    let config = LoopConfig {
        max_cycles: Some(CYCLES),
        realtime: RealtimeRequest {
            fifo_priority: None,
            lock_memory: false,
        },
        ..LoopConfig::default()
    };
    let clock = SimClock::new();
    let report = run_loop(&clock, &mut cycle, &config, &AtomicBool::new(false)).expect("runs");
    assert_eq!(report.exit, LoopExit::MaxCycles);
    assert_eq!(counting_alloc::allocations(), 0);
    // The cycle really did the work being measured.
    assert!(cycle.driver.stats().commands_sent >= CYCLES - 1);
    assert!(cycle.master.stats().sent == CYCLES && cycle.home.stats().sent == CYCLES);
    assert!(cycle.home.stats().accepted > 0 && cycle.master.stats().accepted > 0);
    assert_eq!(cycle.gain, 3.0);
    assert_eq!(rx.pushed(), CYCLES);
    let kept: Vec<Sample> = std::iter::from_fn(|| rx.pop()).collect();
    assert_eq!(kept.first().map(|s| s.index), Some(0));
    assert!(
        kept.iter().any(|s| s.q_rad[0] == 0.1),
        "robot state reached telemetry"
    );
}
