//! `agent run` orchestration (non-RT): build the driver, link and [`AgentCycle`], start the
//! loop thread, the recorder and a stdin command reader, print every [`AgentEvent`] as a JSON
//! line on stdout while the loop runs, then a final `{"event":"summary",…}` line.
//!
//! Stdin commands (one per line): `estop` (press the local e-stop; latched), `reset` (release
//! it and leave the safe state; refused while any e-stop is pressed), `stop` (end the run).

use std::io::{BufRead, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde_json::{Value, json};

use lar_core::LarError;
use lar_core::control::Estimation;
use lar_core::protocol::til::{Role, SessionKey};

use super::recorder::Recorder;
use super::{AgentConfig, AgentCycle, AgentEvent, Mode, Prescription};
use crate::drivers::RobotDriver;
use crate::drivers::sim::{SimConfig, SimDriver, SimRole};
use crate::drivers::udp::{UdpBridgeConfig, UdpBridgeDriver};
use crate::rt::{self, Clock, LoopConfig, MonotonicClock, RealtimeRequest, SimClock};
use crate::teleop_link::{LossPolicy, TilConfig, TilEndpoint};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverKind {
    Sim,
    Udp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockKind {
    Real,
    Sim,
}

/// Everything `agent run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub driver: DriverKind,
    pub role: Role,
    pub mode: Mode,
    pub n_dof: usize,
    pub peer: Option<SocketAddr>,
    pub bind: Option<SocketAddr>,
    pub session_id: u64,
    pub key_hex: Option<String>,
    pub prescription: Option<Prescription>,
    pub estimation: Estimation,
    /// `None`: run until `stop`.
    pub seconds: Option<f64>,
    pub seed: u64,
    pub record: Option<PathBuf>,
    pub clock: ClockKind,
    /// udp driver: the robot controller PC and our local address for it.
    pub controller: Option<SocketAddr>,
    pub controller_bind: Option<SocketAddr>,
    pub realtime: RealtimeRequest,
    pub spin: Duration,
    /// TIL: silence after which the link and the supervisor enter the safe state.
    pub peer_timeout: Duration,
    /// The loop's deadline watchdog (5 consecutive / 25 a second by default).
    pub watchdog: crate::rt::WatchdogConfig,
}

fn loss_policy(o: &RunOptions) -> LossPolicy {
    LossPolicy {
        safe_after: o.peer_timeout,
        ..LossPolicy::default()
    }
}

fn build_link(o: &RunOptions) -> Result<Option<TilEndpoint>, LarError> {
    if o.mode != Mode::Til {
        return Ok(None);
    }
    let peer = o
        .peer
        .ok_or_else(|| LarError::invalid("peer", "TIL needs --peer ADDR"))?;
    let local = o
        .bind
        .ok_or_else(|| LarError::invalid("bind", "TIL needs --bind ADDR"))?;
    let key_hex = o
        .key_hex
        .as_deref()
        .ok_or_else(|| LarError::invalid("key_hex", "TIL needs --key-hex (64 hex digits)"))?;
    let key = SessionKey::from_hex(key_hex)?;
    TilEndpoint::bind(TilConfig {
        role: o.role,
        local,
        peer,
        session_id: o.session_id,
        key,
        n_dof: o.n_dof,
        loss: loss_policy(o),
    })
    .map(Some)
}

/// Run `agent run` to completion; `out` receives the JSON lines. Returns whether the run
/// ended without a trip.
pub fn run(o: &RunOptions, out: &mut dyn Write) -> Result<bool, LarError> {
    if !(1..=2).contains(&o.n_dof) {
        return Err(LarError::invalid(
            "dof",
            format!("must be 1 or 2, got {}", o.n_dof),
        ));
    }
    if let Some(s) = o.seconds
        && !(s.is_finite() && s > 0.0 && s <= 24.0 * 3600.0)
    {
        return Err(LarError::invalid(
            "seconds",
            format!("must be in (0, 86400], got {s}"),
        ));
    }
    match o.driver {
        DriverKind::Sim => {
            let role = match o.role {
                Role::Master => SimRole::Master,
                Role::Home => SimRole::Home,
            };
            let session_s = o.seconds.unwrap_or(3600.0);
            let driver = SimDriver::new(SimConfig::new(role, o.n_dof, o.seed, session_s))?;
            with_driver(o, driver, out)
        }
        DriverKind::Udp => {
            let controller = o.controller.ok_or_else(|| {
                LarError::invalid("controller", "the udp driver needs --controller ADDR")
            })?;
            let local = o
                .controller_bind
                .unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], 0)));
            let driver = UdpBridgeDriver::connect(UdpBridgeConfig {
                local,
                controller,
                n_joints: o.n_dof,
                stale_after: Duration::from_millis(5),
            })?;
            with_driver(o, driver, out)
        }
    }
}

fn with_driver<D: RobotDriver + 'static>(
    o: &RunOptions,
    mut driver: D,
    out: &mut dyn Write,
) -> Result<bool, LarError> {
    let link = match build_link(o) {
        Ok(l) => l,
        Err(e) => {
            let _ = driver.safe_state(Duration::ZERO);
            return Err(e);
        }
    };
    let mut cfg = AgentConfig::new(o.role, o.mode, o.n_dof);
    cfg.prescription = o.prescription;
    cfg.estimation = o.estimation;
    cfg.peer_timeout_s = o.peer_timeout.as_secs_f64();
    // Under the simulated clock the loop outruns any writer: size the ring to the whole run.
    let capacity = match (o.clock, o.seconds) {
        (ClockKind::Sim, Some(s)) => (s * 1000.0) as usize + 16,
        _ => 1 << 16,
    };
    let (cycle, handle, rings) = AgentCycle::new(cfg, driver, link, capacity)?;
    let recorder = match &o.record {
        Some(p) => Some(Recorder::start(p, o.n_dof, rings.samples.clone())?),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let (stop, handle) = (stop.clone(), handle.clone());
        // Detached: a blocking read of stdin; it ends with the process.
        let _ = std::thread::Builder::new()
            .name("tandem-stdin".into())
            .spawn(move || {
                for line in std::io::stdin().lock().lines() {
                    let Ok(line) = line else { break };
                    match line.trim() {
                        "estop" => handle.press_estop(),
                        "reset" => handle.reset(),
                        "stop" => stop.store(true, Ordering::SeqCst),
                        "" => {}
                        other => tracing::warn!(command = other, "unknown stdin command"),
                    }
                }
            });
    }
    let loop_cfg = LoopConfig {
        max_cycles: o.seconds.map(|s| (s * 1000.0).round() as u64),
        realtime: o.realtime,
        watchdog: o.watchdog,
        thread_name: format!("tandem-rt-{}", o.role_name()),
        ..LoopConfig::default()
    };
    let joined = match o.clock {
        ClockKind::Real => spawn_and_print(
            MonotonicClock::new(o.spin),
            cycle,
            loop_cfg,
            stop,
            &rings.events,
            out,
        )?,
        ClockKind::Sim => {
            spawn_and_print(SimClock::new(), cycle, loop_cfg, stop, &rings.events, out)?
        }
    };
    let (cycle, report) = joined;
    let record = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    let stats = cycle.stats();
    let trip = cycle.trip_event();
    let ms = |d: Duration| d.as_secs_f64() * 1e6;
    let teleop: Value = match cycle.link() {
        Some(l) => {
            let s = l.stats();
            json!({
                "stats": s,
                "rtt_us": {"p50": ms(l.rtt().quantile(0.5)), "p99": ms(l.rtt().quantile(0.99))},
            })
        }
        None => Value::Null,
    };
    let summary = json!({
        "event": "summary",
        "role": o.role_name(),
        "mode": o.mode,
        "dof": o.n_dof,
        "driver": cycle.driver().name(),
        "cycles": report.cycles,
        "exit": report.exit,
        "tripped": cycle.is_tripped(),
        "trip": trip,
        "tracking_error_mm": if o.mode == Mode::Tool {
            json!({"rms": stats.tracking_rms_m() * 1e3, "max": stats.tracking_max_m * 1e3})
        } else { Value::Null },
        "max_force_n": stats.max_force_n,
        "peer_packets": stats.peer_packets,
        "trips": stats.trips,
        "teleop": teleop,
        "loop": {
            "period_error_us": report.period_error.summary(),
            "compute_us": report.compute.summary(),
            "overruns": report.overruns,
            "realtime": report.realtime,
        },
        "record": record,
        "telemetry_dropped": if o.record.is_some() { rings.samples.dropped() } else { 0 },
    });
    writeln!(out, "{summary}").map_err(|e| LarError::invalid("stdout", e.to_string()))?;
    let _ = out.flush();
    Ok(trip.is_none())
}

type Joined<D> = (AgentCycle<D>, rt::LoopReport);

fn spawn_and_print<C: Clock + 'static, D: RobotDriver + 'static>(
    clock: C,
    cycle: AgentCycle<D>,
    cfg: LoopConfig,
    stop: Arc<AtomicBool>,
    events: &crate::rt::buffers::TelemetryRx<AgentEvent>,
    out: &mut dyn Write,
) -> Result<Joined<D>, LarError> {
    let handle = rt::spawn(clock, cycle, cfg, stop)?;
    let print = |out: &mut dyn Write| {
        while let Some(e) = events.pop() {
            if let Ok(s) = serde_json::to_string(&e) {
                let _ = writeln!(out, "{s}");
            }
        }
        let _ = out.flush();
    };
    while !handle.is_finished() {
        print(out);
        std::thread::sleep(Duration::from_millis(10));
    }
    let joined = handle
        .join()
        .map_err(|_| LarError::invalid("loop", "the loop thread panicked"))??;
    print(out);
    Ok(joined)
}

impl RunOptions {
    fn role_name(&self) -> &'static str {
        match self.role {
            Role::Master => "master",
            Role::Home => "home",
        }
    }
}
