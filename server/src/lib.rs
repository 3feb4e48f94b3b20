//! Tandem hospital server: clinic records (therapists, patients, agents, therapy tasks), the
//! session schedule and its state machine, recordings, identifications and versioned
//! prescriptions, behind a REST API under `/api/v1` with an OpenAPI document.
//!
//! Layout: [`config`] (command line and environment), [`db`] (the only module that talks SQL,
//! to SQLite or PostgreSQL), [`clinic`] (the domain: session and
//! prescription state machines as enums, the prescribing rules, the domain events),
//! [`auth`] (passwords, sessions, tokens), [`agents`] (the agent link: hub, protocol,
//! group-committed ingest, the dispatcher subscribed to clinic events), [`live`] (dashboard
//! fan-out, subscribed to clinic events), [`jobs`] (identification after a TIL session, off
//! the runtime), [`http`] (thin adapters: one module per resource, one error type, the two
//! websocket upgrades, the dashboard's static files), [`recording`] (the telemetry block
//! encoding), [`metrics`]. Imports point one way — http → jobs, agents, live → clinic → db —
//! and only `http` takes the whole [`AppState`] (`tests/layering.rs` fails on a new circle).
//! `main.rs` only parses the command line (`serve`, `admin`) and calls into here; the demo
//! launcher and the load benchmarks are the `tools` crate's (`tandem demo`, `tandem
//! bench-ingest`). This crate never imports `agent`; it shares only `lar-core` with it.

pub mod agents;
pub mod auth;
pub mod clinic;
pub mod cluster;
pub mod config;
pub mod db;
pub mod http;
pub mod jobs;
pub mod live;
pub mod metrics;
pub mod recording;

use std::future::Future;
use std::sync::Arc;

use tokio::net::TcpListener;

pub use config::Settings;
pub use http::{app, web};

/// Everything a request handler may reach.
#[derive(Clone, Debug)]
pub struct AppState {
    pub db: crate::db::Db,
    pub settings: Arc<Settings>,
    pub metrics: Arc<metrics::Metrics>,
    /// Connected agents (`/api/v1/agents/ws`).
    pub agents: Arc<agents::AgentHub>,
    /// Dashboard fan-out (`/api/v1/live/ws`).
    pub live: Arc<live::LiveHub>,
    /// The clinic's domain events ([`clinic::events`]), subscribed to by the agent
    /// dispatcher, the live view and the identification jobs.
    pub events: Arc<clinic::EventBus>,
    /// Running estimates of TIL sessions ([`jobs::live_identification`]).
    pub estimates: Arc<jobs::live_identification::LiveIdentifier>,
}

impl AppState {
    pub fn new(db: crate::db::Db, settings: Settings) -> Self {
        Self::with_link(
            db,
            settings,
            agents::LinkSettings::default(),
            live::LiveSettings::default(),
        )
    }

    /// With explicit agent-link and live-view settings.
    pub fn with_link(
        db: crate::db::Db,
        settings: Settings,
        link: agents::LinkSettings,
        live_settings: live::LiveSettings,
    ) -> Self {
        let metrics = Arc::new(metrics::Metrics::new());
        let live = Arc::new(live::LiveHub::new(live_settings, metrics.clone()));
        let estimates = Arc::new(jobs::live_identification::LiveIdentifier::new(
            db.clone(),
            live.clone(),
            settings.live_identification,
        ));
        let state = Self {
            db,
            settings: Arc::new(settings),
            agents: Arc::new(agents::AgentHub::new(link, metrics.clone())),
            live,
            events: Arc::new(clinic::EventBus::new()),
            estimates,
            metrics,
        };
        // The clinic's subscribers, in the order they hear each event: the learn step first
        // (a completed TIL is queued for identification; a running one is estimated live),
        // then the agents, then dashboards.
        state
            .events
            .subscribe(Arc::new(jobs::identification::Trigger {
                db: state.db.clone(),
            }));
        state.events.subscribe(Arc::new(state.estimates.clone()));
        state.events.subscribe(Arc::new(agents::Dispatcher {
            link: state.link_context(),
        }));
        state.events.subscribe(Arc::new(live::SessionFeed {
            live: state.live.clone(),
        }));
        state
    }

    /// What a live-view connection is given.
    pub fn live_context(&self) -> live::LiveContext {
        live::LiveContext {
            db: self.db.clone(),
            live: self.live.clone(),
            presence: self.agents.clone(),
            shutdown: self.agents.shutdown_signal(),
        }
    }

    /// What the agent link is given (not the whole state: the link knows nothing of HTTP).
    pub fn link_context(&self) -> agents::LinkContext {
        agents::LinkContext {
            db: self.db.clone(),
            agents: self.agents.clone(),
            live: self.live.clone(),
            metrics: self.metrics.clone(),
            events: Arc::downgrade(&self.events),
        }
    }
}

/// Serve the API on `listener` until `shutdown` resolves, then drain in-flight requests.
pub async fn run(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    run_with_web(listener, state, None, shutdown).await
}

/// [`run`], also serving the dashboard from `web_dir` at `/` (see [`web`]).
pub async fn run_with_web(
    listener: TcpListener,
    state: AppState,
    web_dir: Option<std::path::PathBuf>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let housekeeping = tokio::spawn(housekeeping(state.clone()));
    let scheduler = tokio::spawn(
        jobs::scheduler::Scheduler {
            db: state.db.clone(),
            events: state.events.clone(),
            presence: state.agents.clone(),
        }
        .run(state.settings.scheduler_interval),
    );
    jobs::resume_pending(&state.db).await;
    jobs::live_identification::resume(&state.estimates).await;
    let agents = state.agents.clone();
    let router = http::app_with_web(state, web_dir.as_deref());
    // Websocket connections are detached from the HTTP server: end them explicitly.
    let shutdown = async move {
        shutdown.await;
        agents.shutdown();
    };
    // Agent links carry small latency-sensitive frames (acks, e-stop, start/stop): without
    // TCP_NODELAY, Nagle + delayed ACK held them up to ~40 ms (measured on loopback).
    let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::warn!(error = %e, "could not set TCP_NODELAY on an accepted connection");
        }
    });
    let served = axum::serve(
        listener,
        router.into_make_service_with_connect_info::<std::net::SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await;
    housekeeping.abort();
    scheduler.abort();
    served
}

/// Every few minutes, delete expired browser sessions (they are also refused on use).
async fn housekeeping(state: AppState) {
    let mut tick = tokio::time::interval(std::time::Duration::from_secs(300));
    loop {
        tick.tick().await;
        let now = db::now_ms();
        let idle = auth::duration_ms(state.settings.session_idle);
        let absolute = auth::duration_ms(state.settings.session_absolute);
        match db::auth::purge_expired_sessions(&state.db, now - idle, now - absolute).await {
            Ok(n) if n > 0 => tracing::info!(expired = n, "purged browser sessions"),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "session purge failed"),
        }
    }
}

/// Resolves on Ctrl-C or SIGTERM (the binaries' shutdown for [`run`]).
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = terminate => {}
    }
}
