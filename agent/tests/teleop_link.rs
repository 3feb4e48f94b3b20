//! The TIL link between a master and a home agent on 127.0.0.1: authenticated exchange,
//! round-trip measurement, rejection of foreign/replayed packets, and the loss behaviour on the
//! simulated clock.

mod common;

use std::net::UdpSocket;
use std::time::Duration;

use agent::rt::{Clock, SimClock};
use agent::teleop_link::{LinkState, LossPolicy, SafeReason, TilConfig, TilEndpoint};
use common::{eventually, loopback};
use lar_core::protocol::til::{self, PACKET_LEN, Role, SessionKey, TilCodec, TilPacket};

const SESSION: u64 = 0x5E55_1011;

fn key() -> SessionKey {
    SessionKey::from_bytes([0x42; til::KEY_LEN])
}

fn endpoint(role: Role) -> TilEndpoint {
    TilEndpoint::bind(TilConfig {
        role,
        local: loopback(),
        peer: loopback(),
        session_id: SESSION,
        key: key(),
        n_dof: 2,
        loss: LossPolicy::default(),
    })
    .expect("endpoint binds")
}

fn pair() -> (TilEndpoint, TilEndpoint) {
    let mut master = endpoint(Role::Master);
    let mut home = endpoint(Role::Home);
    master.set_peer(home.local_addr().expect("addr"));
    home.set_peer(master.local_addr().expect("addr"));
    (master, home)
}

/// Poll until a fresh packet arrives; returns its sequence.
fn recv(ep: &mut TilEndpoint, now: Duration) -> TilPacket {
    eventually("a fresh TIL packet", || {
        let v = ep.poll(now);
        if v.fresh { v.peer } else { None }
    })
}

#[test]
fn master_and_home_exchange_state_and_measure_round_trip() {
    let clock = SimClock::new();
    let (mut master, mut home) = pair();
    for k in 0..200u64 {
        clock.sleep_until(Duration::from_millis(k + 1));
        let q = [k as f64 * 1e-3, -0.157];
        master
            .send(clock.now(), &q, &[0.1, 0.2], &[0.0, 0.0], 0)
            .expect("sent");
        clock.advance(Duration::from_micros(300)); // one-way delay
        let got = recv(&mut home, clock.now());
        assert_eq!(got.q_rad[..2], q);
        assert_eq!(got.sequence, k + 1);
        clock.advance(Duration::from_micros(200)); // home's own processing
        home.send(clock.now(), &[0.5, 0.5], &[0.0, 0.0], &[1.5, -2.0], 0)
            .expect("sent");
        clock.advance(Duration::from_micros(100)); // return delay
        let back = recv(&mut master, clock.now());
        assert_eq!(back.tau_nm[..2], [1.5, -2.0]);
        assert_eq!(master.state(), LinkState::Live);
        assert_eq!(home.state(), LinkState::Live);
    }
    let (m, h) = (master.stats(), home.stats());
    assert_eq!(
        (m.sent, m.accepted, h.sent, h.accepted),
        (200, 200, 200, 200)
    );
    assert_eq!(m.sequence.lost() + h.sequence.lost(), 0);
    assert_eq!(
        m.bad_mac + m.malformed + m.replayed + h.bad_mac + h.replayed,
        0
    );
    // RTT excludes the 200 µs the home agent held the packet: 300 + 100 µs.
    let rtt = master.rtt();
    assert_eq!(rtt.count(), 200);
    assert_eq!(rtt.max(), Duration::from_micros(400));
    assert_eq!(rtt.quantile(0.5), Duration::from_micros(400));
    // The home side measures too (from the next period on): 100 + 300 µs, the master's wait
    // for its next period being subtracted as echoed delay.
    assert_eq!(home.rtt().count(), 199);
    assert_eq!(home.rtt().max(), Duration::from_micros(400));
}

#[test]
fn foreign_tampered_and_replayed_packets_are_dropped_and_counted() {
    let clock = SimClock::new();
    let mut master = endpoint(Role::Master);
    // The "home" side here is a raw socket sealing packets itself, so the test can replay.
    let home_sock = UdpSocket::bind(loopback()).expect("bind");
    master.set_peer(home_sock.local_addr().expect("addr"));
    let master_addr = master.local_addr().expect("addr");
    let home_codec = TilCodec::new(Role::Home, SESSION, &key()).expect("codec");
    let seal = |codec: &TilCodec, seq: u64| {
        let mut p = TilPacket {
            sequence: seq,
            timestamp_ns: seq * 1_000_000,
            n_dof: 2,
            ..TilPacket::default()
        };
        p.q_rad[0] = seq as f64;
        let mut buf = [0u8; PACKET_LEN];
        codec.seal(&p, &mut buf).expect("valid");
        buf
    };
    let attacker = UdpSocket::bind(loopback()).expect("bind");
    let wrong_key =
        TilCodec::new(Role::Home, SESSION, &SessionKey::from_bytes([7; 32])).expect("codec");
    let wrong_session = TilCodec::new(Role::Home, SESSION + 1, &key()).expect("codec");

    // From the real peer address: 1..=5 in order, then replays of 3 and 5, then 8 and a late 7.
    let valid = |s: u64| {
        home_sock
            .send_to(&seal(&home_codec, s), master_addr)
            .map(|_| ())
    };
    for s in 1..=5 {
        valid(s).expect("send");
    }
    valid(3).expect("send");
    valid(5).expect("send");
    // From anyone (even the real peer's address): wrong key, wrong session, garbage, tampering.
    home_sock
        .send_to(&seal(&wrong_key, 6), master_addr)
        .expect("send");
    attacker
        .send_to(&seal(&wrong_session, 6), master_addr)
        .expect("send");
    attacker.send_to(b"hello", master_addr).expect("send");
    let mut tampered = seal(&home_codec, 6);
    tampered[60] ^= 1;
    attacker.send_to(&tampered, master_addr).expect("send");
    // A perfectly sealed packet, but from the wrong address.
    attacker
        .send_to(&seal(&home_codec, 6), master_addr)
        .expect("send");
    // A reflection of master's own role is rejected by the codec (role check).
    let master_codec = TilCodec::new(Role::Master, SESSION, &key()).expect("codec");
    home_sock
        .send_to(&seal(&master_codec, 6), master_addr)
        .expect("send");
    valid(8).expect("send");
    valid(7).expect("send");

    let total = 5 + 2 + 6 + 2;
    let stats = eventually("all datagrams", || {
        master.poll(clock.now());
        let s = master.stats();
        (s.datagrams == total).then_some(s)
    });
    assert_eq!(stats.accepted, 6); // 1..=5 and 8
    assert_eq!(stats.replayed, 2);
    assert_eq!(stats.reordered, 1); // 7 after 8
    assert_eq!(stats.bad_mac, 2); // wrong key, tampered
    assert_eq!(stats.wrong_session, 1);
    assert_eq!(stats.malformed, 2); // "hello", reflected role
    assert_eq!(stats.wrong_source, 1);
    assert_eq!(stats.sequence.lost(), 1); // 6 never came from the peer
    let view = master.poll(clock.now());
    assert_eq!(view.peer.map(|p| p.sequence), Some(8));
    assert_eq!(view.peer.map(|p| p.q_rad[0]), Some(8.0));
}

#[test]
fn loss_holds_the_last_value_then_signals_safe_state_until_rearmed() {
    let clock = SimClock::new();
    let (mut master, mut home) = pair();
    let send = |m: &mut TilEndpoint, now: Duration, q: f64, flags: u8| {
        m.send(now, &[q, 0.0], &[0.0, 0.0], &[0.0, 0.0], flags)
            .expect("sent")
    };
    for k in 1..=10u64 {
        clock.sleep_until(Duration::from_millis(k));
        send(&mut master, clock.now(), k as f64, 0);
        recv(&mut home, clock.now());
    }
    let last = Duration::from_millis(10);
    // The master falls silent.
    clock.sleep_until(last + Duration::from_millis(3));
    assert_eq!(home.poll(clock.now()).state, LinkState::Live);
    clock.advance(Duration::from_micros(1));
    let held = home.poll(clock.now());
    assert_eq!(held.state, LinkState::Holding { since: last });
    assert!(held.state.may_drive());
    assert!(!held.fresh);
    assert_eq!(held.peer.map(|p| p.q_rad[0]), Some(10.0));
    clock.sleep_until(last + Duration::from_millis(50));
    assert!(matches!(
        home.poll(clock.now()).state,
        LinkState::Holding { .. }
    ));
    clock.advance(Duration::from_micros(1));
    let safe = home.poll(clock.now());
    assert_eq!(
        safe.state,
        LinkState::SafeState {
            reason: SafeReason::PeerSilent {
                silent_for: Duration::from_micros(50_001)
            },
            at: last + Duration::from_micros(50_001)
        }
    );
    assert!(!safe.state.may_drive());

    // The master comes back: still latched.
    send(&mut master, clock.now(), 11.0, 0);
    recv(&mut home, clock.now());
    assert!(matches!(home.state(), LinkState::SafeState { .. }));
    home.rearm();
    assert_eq!(home.state(), LinkState::AwaitingPeer);
    clock.advance(Duration::from_millis(1));
    send(&mut master, clock.now(), 12.0, 0);
    let p = recv(&mut home, clock.now());
    assert_eq!(p.q_rad[0], 12.0);
    assert_eq!(home.state(), LinkState::Live);

    // The master asks for the safe state explicitly.
    clock.advance(Duration::from_millis(1));
    send(&mut master, clock.now(), 13.0, til::flags::SAFE_STATE);
    recv(&mut home, clock.now());
    assert!(matches!(
        home.state(),
        LinkState::SafeState {
            reason: SafeReason::PeerRequested,
            ..
        }
    ));
    let s = home.stats();
    assert_eq!((s.holds, s.safe_trips), (1, 2));
}
