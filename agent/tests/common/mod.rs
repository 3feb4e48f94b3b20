//! Helpers shared by the agent's integration tests (loopback sockets only).
#![allow(dead_code)]

use std::time::Duration;

/// Retry `f` until it yields `Some`, for at most 5000 tries 1 ms apart: loopback datagrams are
/// delivered asynchronously. A bounded wait for an event, never a timing assertion.
pub fn eventually<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    for _ in 0..5000 {
        if let Some(v) = f() {
            return v;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("gave up waiting for {what}");
}

pub fn loopback() -> std::net::SocketAddr {
    "127.0.0.1:0".parse().expect("loopback address")
}

pub mod pair;
pub mod tool;
