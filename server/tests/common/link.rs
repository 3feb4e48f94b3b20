//! In-process agent links for the tests: the real `agent::server_link` client (no agent
//! process, no loop) with a fast reconnect backoff, on a spool under the clinic's directory.
#![allow(dead_code)] // each test crate uses a different subset

use std::sync::Arc;
use std::time::Duration;

use agent::server_link::spool::Spool;
use agent::server_link::{LinkConfig, LinkHandle, spawn_link};

use super::{Clinic, Server, WAIT};

/// `spawn_link` to `ws_url` with `token`, reconnecting after 20–200 ms.
pub fn link(
    ws_url: &str,
    token: &str,
    spool: Arc<Spool>,
    notify: Arc<tokio::sync::Notify>,
) -> LinkHandle {
    let mut cfg = LinkConfig::new(ws_url, token);
    cfg.backoff_min = Duration::from_millis(20);
    cfg.backoff_max = Duration::from_millis(200);
    spawn_link(cfg, spool, notify)
}

/// A link to `s` with `token` on the spool `c.spool_dir/name`, nothing batched into it.
pub fn control_link(c: &Clinic, s: &Server, token: &str, name: &str) -> LinkHandle {
    let spool = Arc::new(Spool::open(c.spool_dir.join(name), 1 << 30).expect("spool"));
    link(
        &s.ws_url(),
        token,
        spool,
        Arc::new(tokio::sync::Notify::new()),
    )
}

/// Wait (within [`WAIT`]) until the link is connected; the agent id its welcome carries.
pub async fn connected(h: &mut LinkHandle) -> i64 {
    let st = tokio::time::timeout(WAIT, h.status.wait_for(|s| s.connected))
        .await
        .expect("connects in time")
        .expect("link alive")
        .clone();
    st.agent_id.expect("welcome carries the agent id")
}
