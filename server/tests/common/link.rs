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

/// The home agent's screwdriving upload (`lar_core::cases::channels::home_upload(["y"])`).
pub const HOME_1DOF: [&str; 5] = ["t_s", "y_m", "fy_n", "target_y_m", "shaping"];

/// A home agent's telemetry path into `s`: the agent's real ring, batcher and link on the spool
/// `c.spool_dir/home`, in the [`HOME_1DOF`] layout.
pub struct HomeUploader {
    pub tx: agent::rt::buffers::TelemetryTx<agent::server_link::TelemetrySample<5>>,
    pub batcher: agent::server_link::Batcher,
    pub link: LinkHandle,
}

pub fn home_uploader(c: &Clinic, s: &Server, token: &str) -> HomeUploader {
    use agent::server_link::{BatchConfig, TelemetrySample, spawn_batcher};
    let (tx, rx) = agent::rt::buffers::telemetry::<TelemetrySample<5>>(1 << 16);
    let spool = Arc::new(Spool::open(c.spool_dir.join("home"), 1 << 30).expect("spool"));
    let mut cfg = BatchConfig::new(HOME_1DOF.iter().map(|s| (*s).to_owned()).collect(), 1000.0);
    cfg.max_batch_age = Duration::from_millis(50);
    let batcher = spawn_batcher(rx, cfg, spool.clone()).expect("batcher");
    let link = link(&s.ws_url(), token, spool, batcher.notify.clone());
    HomeUploader { tx, batcher, link }
}

impl HomeUploader {
    /// Push samples `0..n` of `session_id` with `values(index)`, and wait (within [`WAIT`])
    /// until the server has stored them all.
    pub async fn upload(
        &self,
        pool: &server::db::Db,
        session_id: i64,
        n: u64,
        values: impl Fn(u64) -> [f64; 5],
    ) {
        for index in 0..n {
            assert!(
                self.tx.push(agent::server_link::TelemetrySample {
                    session_id,
                    index,
                    values: values(index),
                }),
                "ring has room"
            );
        }
        let end = std::time::Instant::now() + WAIT;
        while super::stored_sample_count(pool, session_id).await
            < i64::try_from(n).unwrap_or(i64::MAX)
        {
            assert!(
                std::time::Instant::now() < end,
                "the upload is stored in time"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    pub async fn shutdown(self) {
        self.link.shutdown().await;
        drop(self.batcher);
    }
}
