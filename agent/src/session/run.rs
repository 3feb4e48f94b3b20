//! `agent run` orchestration (non-RT): build the driver, link and [`AgentCycle`], start the
//! loop thread, the recorder and a stdin command reader, print every [`AgentEvent`] as a JSON
//! line on stdout while the loop runs, then a final `{"event":"summary",…}` line — always the
//! last line (stdout is JSON lines; logs go to stderr). A TOOL summary carries
//! `tracking_error_mm` (against the reference the slave tracks) and `shaping` (cycles and share
//! of them in which the reference was shaped, its largest deviation from the unshaped target
//! model, the peak share of the speed and acceleration limits); a sim-driver master or pair
//! names the simulated therapist's arm in `therapist`.
//!
//! `--role pair` runs master and home in one process over a loopback link (sim drivers), so a
//! whole TIL session can run on the simulated clock.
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

use lar_core::control::Estimation;
use lar_core::protocol::til::{Role, SessionKey};

use super::recorder::Recorder;
use super::{AgentConfig, AgentCycle, AgentEvent, CycleStats, Mode, Prescription};
use crate::drivers::RobotDriver;
use crate::drivers::sim::{SimConfig, SimDriver, SimRole};
use crate::drivers::udp::{UdpBridgeConfig, UdpBridgeDriver};
use crate::drivers::udp_netft::{FtSpec, UdpNetFtDriver};
use crate::error::AgentError;
use crate::rt::{self, Clock, LoopConfig, MonotonicClock, RealtimeRequest, SimClock};
use crate::teleop_link::{LossPolicy, TilConfig, TilEndpoint};
use lar_core::sim::{Msd, VoluntaryCorrection};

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
    /// Run both ends (master and home) in this process (`--role pair`); `role` is ignored.
    pub pair: bool,
    pub mode: Mode,
    pub n_dof: usize,
    /// The simulated therapist (sim driver, master side).
    pub person: SimPerson,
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
    /// udp driver: take the hand force from this ATI Net F/T (`--ft ati:HOST…`).
    pub ft: Option<FtSpec>,
    /// TOOL: M̄_s override (`None`: the agent's defaults).
    pub nominal_inertia: Option<[f64; 2]>,
    /// TOOL, 2-DOF: run (4.43) as printed, without the model-following error dynamics.
    pub printed_law: bool,
}

/// The simulated therapist of a sim-driver master (`--therapist`, `--voluntary`, `--delay-ms`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimPerson {
    /// Per task axis (1-DOF: `[0]`); `None`: Table 3.1's average arm on every axis.
    pub therapist: Option<[Msd; 2]>,
    /// Voluntary corrective stiffness as a share of each axis's K (0: none).
    pub voluntary_share: f64,
    /// Reflex delay of the voluntary correction, s.
    pub delay_s: f64,
    /// The therapist's postural sway, N rms (`None`: the simulator's default).
    pub sway_rms_n: Option<f64>,
}

impl SimPerson {
    /// The sim driver's configuration for `role` with this person.
    pub fn sim_config(&self, role: SimRole, n_dof: usize, seed: u64, session_s: f64) -> SimConfig {
        let mut c = SimConfig::new(role, n_dof, seed, session_s);
        if let Some(t) = self.therapist {
            c.therapist = t;
        }
        if let Some(rms_n) = self.sway_rms_n {
            c.sway.rms_n = rms_n;
        }
        c.voluntary = c.therapist.map(|arm| {
            (self.voluntary_share > 0.0).then_some(VoluntaryCorrection {
                stiffness_n_m: self.voluntary_share * arm.k_n_m,
                delay_s: self.delay_s,
            })
        });
        c
    }

    /// The arm the simulated therapist uses, for the summary.
    fn summary(&self, n_dof: usize, seed: u64) -> Value {
        let c = self.sim_config(SimRole::Master, n_dof, seed, 1.0);
        let axes: &[&str] = if n_dof == 1 { &["y"] } else { &["x", "y"] };
        let arms: serde_json::Map<String, Value> = axes
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let arm = c.therapist[i];
                (
                    (*a).to_owned(),
                    json!({"m": arm.m_kg, "b": arm.b_n_s_m, "k": arm.k_n_m,
                        "voluntary_stiffness_n_m": c.voluntary[i].map_or(0.0, |v| v.stiffness_n_m)}),
                )
            })
            .collect();
        json!({"arm": arms, "voluntary": self.voluntary_share, "delay_ms": self.delay_s * 1e3,
            "sway_rms_n": c.sway.rms_n})
    }
}

fn loss_policy(o: &RunOptions) -> LossPolicy {
    LossPolicy {
        safe_after: o.peer_timeout,
        ..LossPolicy::default()
    }
}

fn build_link(o: &RunOptions) -> Result<Option<TilEndpoint>, AgentError> {
    if o.mode != Mode::Til {
        return Ok(None);
    }
    let peer = o
        .peer
        .ok_or_else(|| AgentError::config("peer", "TIL needs --peer ADDR"))?;
    let local = o
        .bind
        .ok_or_else(|| AgentError::config("bind", "TIL needs --bind ADDR"))?;
    let key_hex = o
        .key_hex
        .as_deref()
        .ok_or_else(|| AgentError::config("key_hex", "TIL needs --key-hex (64 hex digits)"))?;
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

/// Longest run on the simulated clock: its samples are buffered whole (the loop outruns any
/// writer), about 150 bytes each, so an hour is about 0.5 GB.
pub const MAX_SIM_CLOCK_SECONDS: f64 = 3600.0;

/// `--seconds` in (0, 86400], and at most [`MAX_SIM_CLOCK_SECONDS`] on the simulated clock,
/// for every role (a TIL pair included), before anything is allocated.
fn check_seconds(o: &RunOptions) -> Result<(), AgentError> {
    let Some(s) = o.seconds else {
        return Ok(());
    };
    let max = match o.clock {
        ClockKind::Sim => MAX_SIM_CLOCK_SECONDS,
        ClockKind::Real => 24.0 * 3600.0,
    };
    if !(s.is_finite() && s > 0.0 && s <= max) {
        let why = match o.clock {
            ClockKind::Sim => " on the simulated clock (its samples are buffered whole)",
            ClockKind::Real => "",
        };
        return Err(AgentError::config(
            "seconds",
            format!("must be in (0, {max}]{why}, got {s}"),
        ));
    }
    Ok(())
}

/// Run `agent run` to completion; `out` receives the JSON lines. Returns whether the run
/// ended without a trip.
pub fn run(o: &RunOptions, out: &mut dyn Write) -> Result<bool, AgentError> {
    check_seconds(o)?;
    if o.pair {
        return run_pair(o, out);
    }
    if o.ft.is_some() && o.driver != DriverKind::Udp {
        return Err(AgentError::config(
            "ft",
            "--ft attaches a force sensor to the udp driver (--driver udp)",
        ));
    }
    if !(1..=2).contains(&o.n_dof) {
        return Err(AgentError::config(
            "dof",
            format!("must be 1 or 2, got {}", o.n_dof),
        ));
    }
    match o.driver {
        DriverKind::Sim => {
            let role = match o.role {
                Role::Master => SimRole::Master,
                Role::Home => SimRole::Home,
            };
            let session_s = o.seconds.unwrap_or(3600.0);
            let driver = SimDriver::new(o.person.sim_config(role, o.n_dof, o.seed, session_s))?;
            with_driver(o, driver, out)
        }
        DriverKind::Udp => {
            let controller = o.controller.ok_or_else(|| {
                AgentError::config("controller", "the udp driver needs --controller ADDR")
            })?;
            let local = o
                .controller_bind
                .unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], 0)));
            let bridge = UdpBridgeConfig {
                local,
                controller,
                n_joints: o.n_dof,
                stale_after: Duration::from_millis(5),
            };
            match o.ft {
                Some(spec) => {
                    let driver = UdpNetFtDriver::from_spec(bridge, spec, Duration::from_millis(5))?;
                    with_driver(o, driver, out)
                }
                None => with_driver(o, UdpBridgeDriver::connect(bridge)?, out),
            }
        }
    }
}

fn with_driver<D: RobotDriver + 'static>(
    o: &RunOptions,
    mut driver: D,
    out: &mut dyn Write,
) -> Result<bool, AgentError> {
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
    cfg.nominal_inertia = o.nominal_inertia;
    if o.printed_law {
        cfg.error_dynamics = None;
    }
    cfg.watchdog = o.supervisor_watchdog();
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
    spawn_stdin(stop.clone(), vec![handle]);
    let loop_cfg = LoopConfig {
        max_cycles: o.seconds.map(|s| (s * 1000.0).round() as u64),
        realtime: o.realtime,
        watchdog: o.watchdog,
        watchdog_action: rt::WatchdogAction::Delegate,
        thread_name: format!("tandem-rt-{}", o.role_name()),
        ..LoopConfig::default()
    };
    let joined = match o.clock {
        ClockKind::Real => spawn_and_print(
            MonotonicClock::new(o.spin),
            cycle,
            loop_cfg,
            stop,
            &[("", &rings.events)],
            out,
        )?,
        ClockKind::Sim => spawn_and_print(
            SimClock::new(),
            cycle,
            loop_cfg,
            stop,
            &[("", &rings.events)],
            out,
        )?,
    };
    let (cycle, report) = joined;
    let record = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    let stats = cycle.stats();
    let trip = cycle.trip_event();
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
        "therapist": if o.driver == DriverKind::Sim && o.role == Role::Master {
            o.person.summary(o.n_dof, o.seed)
        } else { Value::Null },
        "tracking_error_mm": if o.mode == Mode::Tool {
            json!({"rms": stats.tracking_rms_m() * 1e3, "max": stats.tracking_max_m * 1e3})
        } else { Value::Null },
        "shaping": if o.mode == Mode::Tool { shaping_json(&stats) } else { Value::Null },
        "max_force_n": stats.max_force_n,
        "peer_packets": stats.peer_packets,
        "trips": stats.trips,
        "sensor_faults": stats.sensor_faults,
        "force_sensor": cycle.driver().force_sensor_stats(),
        "teleop": teleop_json(cycle.link()),
        "loop": loop_json(&report),
        "record": record,
        "telemetry_dropped": if o.record.is_some() { rings.samples.dropped() } else { 0 },
    });
    writeln!(out, "{summary}").map_err(|e| AgentError::io("stdout", e))?;
    let _ = out.flush();
    Ok(trip.is_none())
}

/// The TOOL reference shaping figures of a run: tracked cycles shaped, their share, and the
/// largest distance of the shaped reference from the unshaped target model.
pub fn shaping_json(stats: &CycleStats) -> Value {
    json!({
        "cycles": stats.shaping_cycles,
        "share": stats.shaping_share(),
        "max_deviation_mm": stats.shaping_deviation_max_m * 1e3,
        "peak_velocity_share": stats.peak_velocity_share,
        "peak_accel_share": stats.peak_accel_share,
    })
}

/// Spawn the loop thread and print the rings' events as JSON lines until it ends. With more
/// than one ring each line gets a `"side"` field.
fn spawn_and_print<C: Clock + 'static, Y: rt::Cycle + 'static>(
    clock: C,
    cycle: Y,
    cfg: LoopConfig,
    stop: Arc<AtomicBool>,
    events: &[(&str, &crate::rt::buffers::TelemetryRx<AgentEvent>)],
    out: &mut dyn Write,
) -> Result<(Y, rt::LoopReport), AgentError> {
    let handle = rt::spawn(clock, cycle, cfg, stop)?;
    let print = |out: &mut dyn Write| {
        for (side, ring) in events {
            while let Some(e) = ring.pop() {
                let Ok(mut v) = serde_json::to_value(e) else {
                    continue;
                };
                if events.len() > 1
                    && let Some(o) = v.as_object_mut()
                {
                    o.insert("side".into(), Value::from(*side));
                }
                let _ = writeln!(out, "{v}");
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
        .map_err(|_| AgentError::config("loop", "the loop thread panicked"))??;
    print(out);
    Ok(joined)
}

fn loop_json(report: &rt::LoopReport) -> Value {
    json!({
        "period_error_us": report.period_error.summary(),
        "compute_us": report.compute.summary(),
        "overruns": report.overruns,
        "realtime": report.realtime,
    })
}

fn teleop_json(link: Option<&TilEndpoint>) -> Value {
    let ms = |d: Duration| d.as_secs_f64() * 1e6;
    match link {
        Some(l) => json!({
            "stats": l.stats(),
            "rtt_us": {"p50": ms(l.rtt().quantile(0.5)), "p99": ms(l.rtt().quantile(0.99))},
        }),
        None => Value::Null,
    }
}

/// `--role pair`: master and home in one process (sim drivers, loopback TIL link), for a
/// whole simulated session faster than real time with `--clock sim`.
fn run_pair(o: &RunOptions, out: &mut dyn Write) -> Result<bool, AgentError> {
    if o.mode != Mode::Til {
        return Err(AgentError::config("role", "pair runs TIL (--mode til)"));
    }
    if o.driver != DriverKind::Sim {
        return Err(AgentError::config(
            "driver",
            "pair runs the sim driver only",
        ));
    }
    let Some(seconds) = o.seconds else {
        return Err(AgentError::config("seconds", "pair needs --seconds"));
    };
    let key = match o.key_hex.as_deref() {
        Some(k) => SessionKey::from_hex(k)?,
        None => super::session_key_from_seed(o.seed),
    };
    let (ml, hl) = super::loopback_til_pair(o.n_dof, o.session_id, &key, loss_policy(o))?;
    let capacity = match o.clock {
        ClockKind::Sim => (seconds * 1000.0) as usize + 16,
        ClockKind::Real => 1 << 16,
    };
    let side = |role: Role, sim: SimRole, link: TilEndpoint, cap: usize| {
        let mut cfg = AgentConfig::new(role, Mode::Til, o.n_dof);
        cfg.watchdog = o.supervisor_watchdog();
        let driver = SimDriver::new(o.person.sim_config(sim, o.n_dof, o.seed, seconds))?;
        AgentCycle::new(cfg, driver, Some(link), cap)
    };
    let (m, mh, mr) = side(Role::Master, SimRole::Master, ml, capacity)?;
    let (h, hh, hr) = side(Role::Home, SimRole::Home, hl, 16)?;
    let recorder = match &o.record {
        Some(p) => Some(Recorder::start(p, o.n_dof, mr.samples.clone())?),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    spawn_stdin(stop.clone(), vec![mh, hh]);
    let loop_cfg = LoopConfig {
        max_cycles: Some((seconds * 1000.0).round() as u64),
        realtime: o.realtime,
        watchdog: o.watchdog,
        watchdog_action: rt::WatchdogAction::Delegate,
        thread_name: "tandem-rt-pair".into(),
        ..LoopConfig::default()
    };
    let pair = super::PairCycle {
        master: m,
        home: h,
        master_silent_from: None,
    };
    let rings = [("master", &mr.events), ("home", &hr.events)];
    let (pair, report) = match o.clock {
        ClockKind::Real => spawn_and_print(
            MonotonicClock::new(o.spin),
            pair,
            loop_cfg,
            stop,
            &rings,
            out,
        )?,
        ClockKind::Sim => spawn_and_print(SimClock::new(), pair, loop_cfg, stop, &rings, out)?,
    };
    let record = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    let side_json = |c: &dyn SideView| {
        json!({
            "tripped": c.trip().is_some(),
            "trip": c.trip(),
            "max_force_n": c.stats().max_force_n,
            "peer_packets": c.stats().peer_packets,
            "teleop": teleop_json(c.link()),
        })
    };
    let summary = json!({
        "event": "summary",
        "role": "pair",
        "mode": o.mode,
        "dof": o.n_dof,
        "cycles": report.cycles,
        "exit": report.exit,
        "master": side_json(&pair.master),
        "home": side_json(&pair.home),
        "therapist": o.person.summary(o.n_dof, o.seed),
        "loop": loop_json(&report),
        "record": record,
    });
    writeln!(out, "{summary}").map_err(|e| AgentError::io("stdout", e))?;
    let _ = out.flush();
    Ok(pair.master.trip_event().is_none() && pair.home.trip_event().is_none())
}

trait SideView {
    fn trip(&self) -> Option<lar_core::safety::TripEvent>;
    fn stats(&self) -> super::CycleStats;
    fn link(&self) -> Option<&TilEndpoint>;
}

impl<D: RobotDriver> SideView for AgentCycle<D> {
    fn trip(&self) -> Option<lar_core::safety::TripEvent> {
        self.trip_event()
    }
    fn stats(&self) -> super::CycleStats {
        AgentCycle::stats(self)
    }
    fn link(&self) -> Option<&TilEndpoint> {
        AgentCycle::link(self)
    }
}

/// Read `estop` / `reset` / `stop` lines from stdin on a detached thread (it ends with the
/// process); e-stop and reset go to every handle.
fn spawn_stdin(stop: Arc<AtomicBool>, handles: Vec<super::AgentHandle>) {
    let _ = std::thread::Builder::new()
        .name("tandem-stdin".into())
        .spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                match line.trim() {
                    "estop" => handles.iter().for_each(super::AgentHandle::press_estop),
                    "reset" => handles.iter().for_each(super::AgentHandle::reset),
                    "stop" => stop.store(true, Ordering::SeqCst),
                    "" => {}
                    "practice start" | "practice stop" => tracing::warn!(
                        command = line.trim(),
                        "practice needs a server (agent run --server …): it decides within the \
                         plan's dose"
                    ),
                    other => tracing::warn!(
                        command = other,
                        "unknown stdin command (estop, reset, stop)"
                    ),
                }
            }
        });
}

impl RunOptions {
    /// The supervisor's watchdogs from the command line: the silent-peer limit and the deadline
    /// rule (`--watchdog-*`: misses in a row, misses within a second), the agent's one set.
    pub fn supervisor_watchdog(&self) -> lar_core::safety::WatchdogConfig {
        lar_core::safety::WatchdogConfig {
            peer_timeout_s: self.peer_timeout.as_secs_f64(),
            max_consecutive_missed: self.watchdog.max_consecutive,
            max_missed_per_s: self.watchdog.max_in_window,
            ..lar_core::safety::WatchdogConfig::DEFAULT
        }
    }

    fn role_name(&self) -> &'static str {
        match self.role {
            Role::Master => "master",
            Role::Home => "home",
        }
    }
}
