//! The `ati-netft` client against a simulated RDT server: a real UDP socket on 127.0.0.1 that
//! speaks the Net F/T's request/record format, scripted per request.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::thread::JoinHandle;
use std::time::Duration;

use agent::drivers::ati_netft::{NetFtConfig, NetFtSensor};
use agent::drivers::{DriverFault, ReadStatus, RobotDriver, RobotState, TorqueCommand};
use agent::rt::{Clock, SimClock};
use common::{eventually, loopback};
use lar_core::protocol::rdt::{RdtCommand, RdtRecord, RdtRequest, RdtScale};

fn record(seq: u32, status: u32, counts: [i32; 6]) -> RdtRecord {
    RdtRecord {
        rdt_sequence: seq,
        ft_sequence: seq.wrapping_mul(7).wrapping_add(1000),
        status,
        counts,
    }
}

/// A Net F/T stand-in: answers each request with the next scripted burst of datagrams and
/// reports every command it received. Ends on StopStreaming.
fn rdt_server(script: Vec<Vec<Vec<u8>>>) -> (SocketAddr, JoinHandle<Vec<RdtCommand>>) {
    let socket = UdpSocket::bind(loopback()).expect("bind server");
    socket
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let addr = socket.local_addr().expect("addr");
    let handle = std::thread::spawn(move || {
        let mut commands = Vec::new();
        let mut bursts = script.into_iter();
        let mut buf = [0u8; 64];
        while let Ok((n, client)) = socket.recv_from(&mut buf) {
            let Ok(req) = RdtRequest::decode(&buf[..n]) else {
                continue;
            };
            commands.push(req.command);
            if req.command == RdtCommand::StopStreaming {
                break;
            }
            for datagram in bursts.next().unwrap_or_default() {
                socket.send_to(&datagram, client).expect("send");
            }
        }
        commands
    });
    (addr, handle)
}

#[test]
fn streams_converts_counts_gaps_and_latches_status_faults() {
    let cpf = 1_000_000.0;
    let cpt = 500_000.0;
    let burst_start = vec![
        record(1, 0, [0; 6]).encode().to_vec(),
        record(2, 0, [1; 6]).encode().to_vec(),
        record(3, 0, [2; 6]).encode().to_vec(),
        // 4 lost
        record(5, 0, [2_500_000, -1_000_000, 9_810_000, 50_000, -25_000, 0])
            .encode()
            .to_vec(),
        vec![0u8; 35], // malformed
    ];
    // After the bias request: a late duplicate, a buffered datagram of two records, then a
    // record whose status word flags a fault.
    let mut buffered = record(6, 0, [0; 6]).encode().to_vec();
    buffered.extend_from_slice(&record(7, 0, [0; 6]).encode());
    let burst_bias = vec![
        record(4, 0, [0; 6]).encode().to_vec(),
        buffered,
        record(10, 0x0002_0000, [0; 6]).encode().to_vec(),
    ];
    let burst_reset = vec![
        record(11, 0, [1_000_000, 0, 0, 0, 0, 500_000])
            .encode()
            .to_vec(),
    ];
    let (addr, server) = rdt_server(vec![burst_start, burst_bias, burst_reset]);

    let clock = SimClock::new();
    let config = NetFtConfig::new(
        addr,
        loopback(),
        RdtScale::new(cpf, cpt).expect("positive scales"),
    );
    let mut sensor = NetFtSensor::connect(config).expect("client binds");
    assert_eq!(sensor.poll(clock.now()), Err(DriverFault::NoData));
    sensor.start_streaming().expect("request sent");

    let s = eventually("records 1..5", || {
        sensor
            .poll(clock.now())
            .ok()
            .filter(|_| sensor.stats().datagrams == 5)
    });
    assert_eq!(s.status, ReadStatus::Fresh);
    assert_eq!(s.rdt_sequence, 5);
    assert_eq!(s.ft_sequence, 1035);
    assert_eq!(s.wrench, [2.5, -1.0, 9.81, 0.1, -0.05, 0.0]);
    let st = sensor.stats();
    assert_eq!(
        (st.records, st.gaps, st.gap_records, st.malformed),
        (4, 1, 1, 1)
    );

    sensor.set_software_bias().expect("request sent");
    let fault = eventually("the fault record", || {
        let r = sensor.poll(clock.now());
        (sensor.stats().datagrams == 8).then_some(r)
    });
    assert_eq!(
        fault,
        Err(DriverFault::SensorStatus {
            status: 0x0002_0000
        })
    );
    let st = sensor.stats();
    assert_eq!(st.records, 8);
    assert_eq!(st.stale_records, 1); // record 4 arrived after 5
    assert_eq!((st.gaps, st.gap_records), (2, 3)); // 4, then 8 and 9
    assert_eq!(st.fault_records, 1);
    // Latched: still faulted with nothing new arriving.
    assert_eq!(
        sensor.poll(clock.now()),
        Err(DriverFault::SensorStatus {
            status: 0x0002_0000
        })
    );
    assert_eq!(sensor.latched_status(), Some(0x0002_0000));

    sensor.clear_fault().expect("request sent");
    let mut state = RobotState::default();
    let status = eventually("record 11", || {
        let r = sensor.read(clock.now(), &mut state);
        (state.sequence == 11).then_some(r)
    });
    assert_eq!(status, Ok(ReadStatus::Fresh));
    assert_eq!(state.wrench, [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    assert!(state.has_wrench);

    clock.advance(Duration::from_millis(6));
    assert!(matches!(
        sensor.poll(clock.now()),
        Err(DriverFault::Stale { .. })
    ));

    assert_eq!(sensor.name(), "ati-netft");
    assert_eq!(sensor.n_joints(), 0);
    assert_eq!(sensor.write(clock.now(), &TorqueCommand::default()), Ok(()));
    assert_eq!(
        sensor.write(
            clock.now(),
            &TorqueCommand {
                n_joints: 1,
                ..TorqueCommand::default()
            }
        ),
        Err(DriverFault::Rejected { field: "n_joints" })
    );
    sensor.stop_streaming().expect("request sent");
    let commands = server.join().expect("server thread");
    assert_eq!(
        commands,
        vec![
            RdtCommand::StartRealtime,
            RdtCommand::SetSoftwareBias,
            RdtCommand::ResetThresholdLatch,
            RdtCommand::StopStreaming
        ]
    );
}

#[test]
fn sequence_wrap_is_not_a_gap() {
    let burst = vec![
        record(u32::MAX - 1, 0, [0; 6]).encode().to_vec(),
        record(u32::MAX, 0, [0; 6]).encode().to_vec(),
        record(0, 0, [0; 6]).encode().to_vec(),
        record(1, 0, [0; 6]).encode().to_vec(),
    ];
    let (addr, server) = rdt_server(vec![burst]);
    let clock = SimClock::new();
    let scale = RdtScale::new(1e6, 1e6).expect("positive");
    let mut sensor = NetFtSensor::connect(NetFtConfig::new(addr, loopback(), scale)).expect("bind");
    sensor.start_streaming().expect("sent");
    let s = eventually("four records", || {
        sensor
            .poll(clock.now())
            .ok()
            .filter(|_| sensor.stats().records == 4)
    });
    assert_eq!(s.rdt_sequence, 1);
    assert_eq!(sensor.stats().gaps, 0);
    sensor.stop_streaming().expect("sent");
    server.join().expect("server");
}
