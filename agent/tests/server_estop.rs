//! The server's e-stop cannot be dropped (issue 11): with the agent's control queue full — the
//! consumer has fallen behind and further control messages are dropped — an `e_stop` from the
//! server still latches the robot within one 1 kHz cycle of its arrival, because the link
//! sets a level the loop reads every period (`LinkHandle::remote_estop`,
//! `AgentCycle::attach_remote_estop`) instead of queueing it.
//!
//! The server side here is a protocol peer speaking `lar_core::protocol::link` over a real
//! websocket on loopback; the link, the cycle, the sim driver and the supervisor are the real
//! ones.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpListener;
use tokio::sync::Notify;
use tokio_tungstenite::tungstenite::Message;

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::rt::{Cycle, Tick};
use agent::server_link::spool::Spool;
use agent::server_link::{LinkConfig, spawn_link};
use agent::session::{AgentConfig, AgentCycle, Mode, Prescription};
use lar_core::protocol::link::{LINK_VERSION, MAX_MESSAGE_BYTES, ServerMessage};
use lar_core::protocol::til::Role;
use lar_core::safety::TripReason;

const FLOOD: i64 = 200;
const QUEUE: usize = 8;

fn text(m: &ServerMessage) -> Message {
    Message::text(serde_json::to_string(m).expect("serialises"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_estop_latches_the_robot_within_one_cycle_with_the_control_queue_full() {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let release = Arc::new(Notify::new());
    let hold = release.clone();
    let server = tokio::spawn(async move {
        let (tcp, _) = listener.accept().await.expect("accept");
        let mut ws = tokio_tungstenite::accept_async(tcp).await.expect("upgrade");
        let hello = ws.next().await.expect("hello").expect("frame");
        assert!(hello.to_text().expect("text").contains("\"hello\""));
        ws.send(text(&ServerMessage::Welcome {
            protocol_version: LINK_VERSION,
            agent_id: 7,
            server_version: "test-peer".into(),
            heartbeat_interval_ms: 1000,
            missed_heartbeats: 30,
            max_message_bytes: MAX_MESSAGE_BYTES as u64,
        }))
        .await
        .expect("welcome");
        // More control messages than the queue holds; nobody drains it.
        for i in 0..FLOOD {
            ws.send(text(&ServerMessage::Start {
                session_id: 1000 + i,
            }))
            .await
            .expect("start");
        }
        ws.send(text(&ServerMessage::EStop {
            session_id: Some(1),
            reason: "test: therapist pressed e-stop".into(),
        }))
        .await
        .expect("e-stop");
        hold.notified().await;
    });

    let dir = tempfile::tempdir().expect("dir");
    let spool = Arc::new(Spool::open(dir.path(), 1 << 20).expect("spool"));
    let mut cfg = LinkConfig::new(format!("ws://{addr}/agents/ws"), "tdm_agt_test");
    cfg.control_queue = QUEUE;
    let handle = spawn_link(cfg, spool, Arc::new(Notify::new()));
    let level = handle.remote_estop.clone();

    // The home robot replaying TOOL, its loop stepped here period by period.
    let driver = SimDriver::new(SimConfig::new(SimRole::Home, 1, 3, 60.0)).expect("sim");
    let mut acfg = AgentConfig::new(Role::Home, Mode::Tool, 1);
    acfg.prescription = Some(Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"));
    let (mut cycle, _h, _rings) = AgentCycle::new(acfg, driver, None, 16).expect("cycle");
    cycle.attach_remote_estop(level.clone());
    let stepped = tokio::task::spawn_blocking(move || {
        let period = Duration::from_millis(1);
        for k in 0..20_000u64 {
            // Arrived before this period started: this period must trip.
            let arrived = level.load(Ordering::SeqCst);
            let t = period * (k as u32 + 1);
            cycle.step(&Tick {
                index: k,
                deadline: t,
                wake: t,
                period,
                dt_s: 1e-3,
                skipped: 0,
            });
            if arrived {
                return (k, cycle.is_tripped(), cycle.trip_event());
            }
            assert!(!cycle.is_tripped(), "cycle {k}: tripped before the e-stop");
            std::thread::sleep(Duration::from_micros(500));
        }
        panic!("the e-stop never arrived");
    })
    .await
    .expect("stepping");
    let (k, tripped, trip) = stepped;
    println!("e-stop seen before cycle {k}: tripped {tripped}, {trip:?}");
    assert!(tripped, "latched in the first cycle after its arrival");
    assert_eq!(trip.map(|t| t.reason), Some(TripReason::EStopLocal));
    let dropped = handle.status.borrow().control_dropped;
    assert!(
        dropped >= (FLOOD as u64) - (QUEUE as u64) - 1,
        "the control queue was full ({dropped} dropped)"
    );
    release.notify_one();
    handle.shutdown().await;
    let _ = server.await;
}
