//! `agent run --server URL`: the service mode. The agent connects to the hospital server with
//! [`crate::server_link`], says hello (announcing `--til-bind` as its TIL endpoint) and then
//! **waits for the server**: `session_assigned` + `start` start a session's 1 kHz loop (TIL
//! master/home over the direct UDP link with the server-issued key, or TOOL replay of a
//! prescription this agent validated), `stop` ends it, `e_stop` / `reset_e_stop` latch and
//! release the safe state, `prescription_dispatch` (validated by the link, and again by
//! [`AgentHandle::set_prescription`]) is stored and, during a TOOL session of the same DOF,
//! blended in ([`super::HANDOVER_S`]).
//!
//! Threads: the 1 kHz loop runs on its own thread ([`crate::rt::spawn`]); the link, batcher
//! and this controller run on a tokio runtime on other threads. They meet only through the
//! cycle's bounded rings (samples, events), its last-value command slot and the e-stop level.
//!
//! **Telemetry channels** (one batch = 100 samples at 1 kHz; `t_s` = sample index / 1000):
//! - master (TIL): `t_s, y_m, fy_n, slave_y_m, slave_fy_n` (1-DOF) / `t_s, x_m, y_m, fx_n,
//!   fy_n, slave_x_m, slave_y_m, slave_fx_n, slave_fy_n` (2-DOF) — first
//!   [`lar_core::cases::channels::master_til`], what the server's identification job reads,
//!   then the home robot's position and force as received over the TIL link, so the live view
//!   shows both sides;
//! - home (TOOL): `t_s, y_m, fy_n, target_y_m, shaping` / `t_s, x_m, y_m, fx_n, fy_n,
//!   target_x_m, target_y_m, shaping` — measured position and patient force, the reference
//!   the slave tracks (the target impedance model, shaped into the joint envelope where it
//!   would leave it) and `shaping` (1 while shaped, else 0), so the server can check the replay. In a TIL session only the master uploads
//!   (a recording belongs to the session, and its layout is the master's).
//!
//! Sample indices continue across an agent restart: the next index of a session is written to
//! `SPOOL/samples/s{session}.hwm` every 100 ms, and a restarted loop starts
//! [`RESTART_MARGIN`] samples past it (a gap is the time the agent was down; never a
//! duplicate index).
//!
//! **Policies.** Idle (no session, or after `stop`): no loop runs and the driver was last
//! commanded to its safe state (zero torque + brake). A lost server link does not change
//! the robot's state: a TOOL replay continues on the last validated prescription under the
//! local safety supervisor; a TIL session continues while the UDP peer is heard and goes to
//! the safe state through the peer watchdog otherwise; no new session starts until the link
//! is back (commands come only from the server). Telemetry keeps spooling to disk and is
//! uploaded after reconnecting. An e-stop latched while idle refuses `start` until reset.
//!
//! Stdout: one JSON line per event (`server_link`, `session_start`, `trip`, `reset`,
//! `session_end` with tracking figures, `refused`, `practice`, …) and a final `summary`. Stdin:
//! `stop` (end the process after draining the spool for up to 5 s), `estop`, `reset`, and for
//! the patient at a home agent `practice start` / `practice stop`: asks the server, which
//! starts (or stops) a TOOL session within the plan's dose or refuses with a reason, printed
//! as `{"event":"practice","action":…,"accepted":…,"session_id":…,"reason":…}`.
//!
//! Owns: the server-mode session state machine. Must not own: control laws, the link protocol
//! (`server_link`), the loop timing (`rt`).

use std::collections::BTreeMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use lar_core::cases::channels;
use lar_core::protocol::link::{
    AgentMessage, AgentState, PracticeAction, PrescriptionDispatch, SessionMode, TilPairing,
    TilRole,
};
use lar_core::protocol::til::{Role, SessionKey};
use lar_core::safety::TripReason;

use super::run::{ClockKind, DriverKind, RunOptions};
use super::{AgentConfig, AgentCycle, AgentEvent, AgentHandle, AgentRings, Mode};
use crate::drivers::RobotDriver;
use crate::drivers::sim::{SimConfig, SimDriver, SimRole};
use crate::error::AgentError;
use crate::rt::buffers::{TelemetryTx, telemetry};
use crate::rt::{self, LoopConfig, LoopHandle, MonotonicClock};
use crate::server_link::spool::{DEFAULT_SPOOL_LIMIT_BYTES, Spool};
use crate::server_link::{
    BatchConfig, Control, LinkConfig, LinkHandle, TelemetrySample, ValidatedPrescription,
    spawn_batcher, spawn_link, validate_prescription,
};
use crate::teleop_link::{LossPolicy, TilConfig, TilEndpoint};

/// Samples skipped after an agent restart beyond the last written high-water mark.
pub const RESTART_MARGIN: u64 = 2000;

/// Where the server is and where to spool.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The server's agent link, then other replicas of the same clinic to fall back on.
    pub urls: Vec<String>,
    pub token: String,
    pub spool_dir: PathBuf,
    /// Our UDP address for TIL (announced to the server in `hello`).
    pub til_bind: Option<SocketAddr>,
    /// A PEM file of CA certificates to trust for a `wss://` server besides the public roots.
    pub server_ca: Option<PathBuf>,
}

/// The telemetry channel layout of `role` with `n_dof` axes (module doc): core's
/// [`channels::home_upload`] / [`channels::master_upload`], which the server reads by name.
pub fn channel_layout(role: Role, n_dof: usize) -> Vec<String> {
    let axes: &[&str] = if n_dof == 1 { &["y"] } else { &["x", "y"] };
    match role {
        Role::Home => channels::home_upload(axes),
        Role::Master => channels::master_upload(axes),
    }
}

/// Run the service mode until `stop` on stdin. Returns whether no session ended tripped.
pub fn run_server(
    o: &RunOptions,
    s: &ServerOptions,
    out: &mut dyn Write,
) -> Result<bool, AgentError> {
    if o.driver != DriverKind::Sim {
        return Err(AgentError::config(
            "driver",
            "server mode runs the sim driver so far (--driver sim)",
        ));
    }
    if o.clock != ClockKind::Real {
        return Err(AgentError::config(
            "clock",
            "server mode needs --clock real (the server and the TIL peer run in real time)",
        ));
    }
    if o.pair {
        return Err(AgentError::config(
            "role",
            "server mode runs master or home",
        ));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("tandem-link")
        .enable_all()
        .build()
        .map_err(|e| AgentError::io("async runtime", e))?;
    // The row width is the layout's (`channel_layout`), fixed per task and role so the
    // telemetry ring holds plain arrays; `upload_row` fills it in the layout's order.
    match (o.role, o.n_dof) {
        (Role::Master, 1) => rt.block_on(serve::<5>(o, s, out)),
        (Role::Master, 2) => rt.block_on(serve::<9>(o, s, out)),
        (Role::Home, 1) => rt.block_on(serve::<5>(o, s, out)),
        (Role::Home, 2) => rt.block_on(serve::<8>(o, s, out)),
        (_, n) => Err(AgentError::config(
            "dof",
            format!("must be 1 or 2, got {n}"),
        )),
    }
}

/// One telemetry row of `x` at time `t_s` in the order of [`channel_layout`]`(role, n_dof)`:
/// `t_s`, the positions and forces of the task's axes, then the master's view of the patient
/// side (`slave_*`) or the home agent's reference (`target_*`, `shaping`).
pub fn upload_row<const W: usize>(
    role: Role,
    n_dof: usize,
    x: &super::Sample,
    t_s: f64,
) -> [f64; W] {
    let mut row = [0.0; W];
    let mut cols = row.iter_mut();
    let mut put = |v: f64| {
        if let Some(c) = cols.next() {
            *c = v;
        }
    };
    put(t_s);
    let side: [&[f64; 2]; 2] = match role {
        Role::Master => [&x.peer_position_m, &x.peer_force_n],
        Role::Home => [&x.target_m, &[f64::NAN; 2]],
    };
    let n_groups = if role == Role::Master { 4 } else { 3 };
    for group in [&x.position_m, &x.force_n, side[0], side[1]]
        .into_iter()
        .take(n_groups)
    {
        group[..n_dof].iter().for_each(|v| put(*v));
    }
    if role == Role::Home {
        put(f64::from(u8::from(x.shaping)));
    }
    row
}

/// A session the server assigned and has not stopped.
#[derive(Debug, Clone)]
struct Assignment {
    session_id: i64,
    mode: SessionMode,
    dof: u8,
    prescription_id: Option<i64>,
    til: Option<TilPairing>,
}

struct Running {
    session_id: i64,
    mode: Mode,
    upload: bool,
    stop: Arc<AtomicBool>,
    join: LoopHandle<AgentCycle<SimDriver>>,
    handle: AgentHandle,
    rings: AgentRings,
    offset: u64,
    next_index: u64,
    hwm_written: Instant,
}

struct Ctx<'a, const N: usize> {
    o: &'a RunOptions,
    s: &'a ServerOptions,
    out: &'a mut dyn Write,
    link: LinkHandle,
    spool: Arc<Spool>,
    ring: TelemetryTx<TelemetrySample<N>>,
    prescriptions: BTreeMap<i64, ValidatedPrescription>,
    assigned: Option<Assignment>,
    running: Option<Running>,
    estop_latched: bool,
    /// The patient's own e-stop (stdin `estop`), latched until the patient's `reset`: idle or
    /// not, across sessions, and not cleared by the server's reset.
    local_estop_latched: bool,
    clean: bool,
}

fn io_err(what: &str, e: std::io::Error) -> AgentError {
    AgentError::io(what, e)
}

async fn serve<const N: usize>(
    o: &RunOptions,
    s: &ServerOptions,
    out: &mut dyn Write,
) -> Result<bool, AgentError> {
    if channel_layout(o.role, o.n_dof).len() != N {
        return Err(AgentError::config(
            "dof",
            "row width differs from the channel layout",
        ));
    }
    let spool = Arc::new(
        Spool::open(&s.spool_dir, DEFAULT_SPOOL_LIMIT_BYTES).map_err(|e| io_err("spool_dir", e))?,
    );
    std::fs::create_dir_all(s.spool_dir.join("prescriptions"))
        .map_err(|e| io_err("spool_dir", e))?;
    std::fs::create_dir_all(s.spool_dir.join("samples")).map_err(|e| io_err("spool_dir", e))?;
    let (ring, ring_rx) = telemetry::<TelemetrySample<N>>(1 << 16);
    let batcher = spawn_batcher(
        ring_rx,
        BatchConfig::new(channel_layout(o.role, o.n_dof), 1000.0),
        spool.clone(),
    )?;
    let Some((first, more)) = s.urls.split_first() else {
        return Err(AgentError::config("server", "no server URL".to_owned()));
    };
    let mut lc = LinkConfig::new(first.clone(), s.token.clone());
    lc.fallback_urls = more.to_vec();
    lc.til_endpoint = s.til_bind.map(|a| a.to_string());
    lc.tls = Some(
        crate::server_link::tls_config(s.server_ca.as_deref())
            .map_err(|e| AgentError::config("server-ca", e))?,
    );
    lc.capabilities.extend([
        format!("role:{}", role_name(o.role)),
        format!("dof:{}", o.n_dof),
        "til_v1".to_owned(),
    ]);
    if o.role == Role::Home {
        lc.capabilities.push("tool_v1".to_owned());
    }
    let link = spawn_link(lc, spool.clone(), batcher.notify.clone());
    let mut status = link.status.clone();
    let prescriptions = load_prescriptions(&s.spool_dir.join("prescriptions"));
    let mut cx = Ctx {
        o,
        s,
        out,
        link,
        spool,
        ring,
        prescriptions,
        assigned: None,
        running: None,
        estop_latched: false,
        local_estop_latched: false,
        clean: true,
    };
    cx.emit(
        json!({"event": "ready", "role": role_name(o.role), "dof": o.n_dof,
        "channels": channel_layout(o.role, o.n_dof),
        "prescriptions": cx.prescriptions.keys().collect::<Vec<_>>()}),
    );
    let (stdin_tx, mut stdin_rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let _ = std::thread::Builder::new()
        .name("tandem-stdin".into())
        .spawn(move || {
            use std::io::BufRead;
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if stdin_tx.send(line.trim().to_owned()).is_err() {
                    break;
                }
            }
        });
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    let mut connected = false;
    let mut stdin_open = true;
    loop {
        tokio::select! {
            c = cx.link.control.recv() => match c {
                Some(c) => cx.on_control(c),
                None => break,
            },
            line = stdin_rx.recv(), if stdin_open => match line.as_deref() {
                Some("stop") => break,
                // The local e-stop button: a level input of the running loop (`e_stop_local`).
                Some("estop") => cx.local_estop(true),
                Some("reset") => cx.local_estop(false),
                Some("practice start") => cx.practice(PracticeAction::Start),
                Some("practice stop") => cx.practice(PracticeAction::Stop),
                Some("") => {}
                Some(other) => cx.emit(json!({"event": "unknown_command", "command": other,
                    "commands": ["stop", "estop", "reset", "practice start", "practice stop"]})),
                // EOF: keep serving (a service may run with stdin closed); the branch is
                // disabled, not re-armed (a closed channel is always ready: a busy loop).
                None => stdin_open = false,
            },
            _ = tick.tick() => cx.poll(),
            _ = status.changed() => {
                let st = status.borrow_and_update().clone();
                if st.connected != connected {
                    connected = st.connected;
                    let policy = match cx.running.as_ref().map(|r| r.mode) {
                        Some(Mode::Tool) => "tool_continues_on_last_validated_prescription",
                        Some(Mode::Til) => "til_continues_while_peer_heard_else_safe_state",
                        None => "idle_safe_state",
                    };
                    cx.emit(json!({"event": "server_link", "connected": connected,
                        "agent_id": st.agent_id, "error": st.last_error,
                        "session_id": cx.running.as_ref().map(|r| r.session_id),
                        "policy": policy}));
                }
            }
        }
    }
    cx.end_session("process_stop");
    batcher.finish().await;
    // Give the link a moment to upload what is spooled (it stays on disk otherwise).
    let deadline = Instant::now() + Duration::from_secs(5);
    while !cx.spool.is_empty() && Instant::now() < deadline && cx.link.status.borrow().connected {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = cx.link.status.borrow().clone();
    let spooled = cx.spool.len();
    let clean = cx.clean;
    cx.emit(
        json!({"event": "summary", "role": role_name(o.role), "dof": o.n_dof,
        "acked_batches": st.acked, "rejected_batches": st.rejected,
        "spooled_batches": spooled, "connections": st.connections}),
    );
    cx.link.shutdown().await;
    Ok(clean)
}

fn role_name(r: Role) -> &'static str {
    match r {
        Role::Master => "master",
        Role::Home => "home",
    }
}

fn load_prescriptions(dir: &Path) -> BTreeMap<i64, ValidatedPrescription> {
    let mut out = BTreeMap::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let Ok(text) = std::fs::read_to_string(e.path()) else {
            continue;
        };
        let Ok(d) = serde_json::from_str::<PrescriptionDispatch>(&text) else {
            continue;
        };
        // Validated again on load: a file edited on disk is not trusted.
        if let Ok(impedance) = validate_prescription(&d, &lar_core::safety::ImpedanceBounds::THESIS)
        {
            out.insert(
                d.prescription_id,
                ValidatedPrescription {
                    dispatch: d,
                    impedance,
                },
            );
        }
    }
    out
}

/// Write `text` to `path` via a temporary file and a rename (no fsync: a lost update only
/// costs a larger restart gap or a re-dispatch).
fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("part");
    std::fs::write(&tmp, text)?;
    std::fs::rename(tmp, path)
}

impl<const N: usize> Ctx<'_, N> {
    fn emit(&mut self, v: Value) {
        let _ = writeln!(self.out, "{v}");
        let _ = self.out.flush();
    }

    /// The patient's practice request, to the server (home agents only).
    fn practice(&mut self, action: PracticeAction) {
        if self.o.role != Role::Home {
            self.emit(
                json!({"event": "practice", "action": action, "accepted": false,
                "reason": "practice runs on the patient's home agent"}),
            );
            return;
        }
        self.report(AgentMessage::PracticeRequest { action });
    }

    fn report(&mut self, msg: AgentMessage) {
        if self.link.report(msg).is_err() {
            tracing::warn!("report queue full; report dropped");
        }
    }

    fn state(&mut self, session_id: Option<i64>, state: AgentState, detail: Option<String>) {
        self.report(AgentMessage::StateChange {
            session_id,
            state,
            detail,
        });
    }

    fn refuse(&mut self, session_id: i64, why: String) {
        tracing::warn!(session_id, %why, "session refused");
        self.emit(json!({"event": "refused", "session_id": session_id, "reason": why}));
        self.state(Some(session_id), AgentState::SafeStop, Some(why));
    }

    fn on_control(&mut self, c: Control) {
        match c {
            Control::PracticeAnswer {
                action,
                accepted,
                session_id,
                reason,
            } => self.emit(
                json!({"event": "practice", "action": action, "accepted": accepted,
                "session_id": session_id, "reason": reason}),
            ),
            Control::SessionAssigned {
                session_id,
                mode,
                dof,
                prescription_id,
                til,
                ..
            } => {
                self.emit(
                    json!({"event": "session_assigned", "session_id": session_id,
                    "mode": mode, "dof": dof, "prescription_id": prescription_id}),
                );
                self.assigned = Some(Assignment {
                    session_id,
                    mode,
                    dof,
                    prescription_id,
                    til,
                });
                if self
                    .running
                    .as_ref()
                    .is_none_or(|r| r.session_id != session_id)
                {
                    self.state(Some(session_id), AgentState::Ready, None);
                }
            }
            Control::Start { session_id } => self.start(session_id),
            Control::Stop {
                session_id,
                outcome,
            } => {
                if self
                    .running
                    .as_ref()
                    .is_some_and(|r| r.session_id == session_id)
                {
                    self.end_session(&outcome);
                }
                if self
                    .assigned
                    .as_ref()
                    .is_some_and(|a| a.session_id == session_id)
                {
                    self.assigned = None;
                }
            }
            Control::Prescription(p) => self.on_prescription(p),
            Control::EStop { session_id, reason } => {
                self.estop_latched = true;
                self.emit(json!({"event": "e_stop", "session_id": session_id, "reason": reason}));
                match &self.running {
                    Some(r) => r.handle.press_estop(),
                    None => {
                        self.report(AgentMessage::SafetyEvent {
                            session_id,
                            reason: TripReason::EStopRemote,
                            t_s: 0.0,
                            detail: format!("e-stop while idle: {reason}"),
                        });
                        self.state(session_id, AgentState::SafeStop, Some(reason));
                    }
                }
            }
            Control::ResetEStop { session_id } => {
                self.estop_latched = false;
                self.emit(json!({"event": "reset_e_stop", "session_id": session_id}));
                if self.local_estop_latched {
                    // The server clears its own e-stop only; the patient's button is theirs.
                    let why = "the patient's e-stop is still pressed; reset it at the robot";
                    self.emit(json!({"event": "reset_refused", "session_id": session_id,
                        "reason": why}));
                    self.state(session_id, AgentState::SafeStop, Some(why.to_owned()));
                    return;
                }
                match &self.running {
                    Some(r) => r.handle.reset(),
                    None => self.state(session_id, AgentState::Idle, None),
                }
            }
        }
    }

    /// The server's e-stop is latched: its control message was handled, or (if the control
    /// queue dropped it) the link's level says so.
    fn estop_latched(&self) -> bool {
        self.estop_latched || self.link.remote_estop.load(Ordering::SeqCst)
    }

    fn local_estop(&mut self, pressed: bool) {
        self.local_estop_latched = pressed;
        self.emit(
            json!({"event": if pressed { "local_e_stop" } else { "local_reset" },
            "session_id": self.running.as_ref().map(|r| r.session_id)}),
        );
        if let Some(r) = &self.running {
            if pressed {
                r.handle.press_estop();
            } else {
                r.handle.reset();
            }
        } else if pressed {
            let why = "the patient's e-stop is pressed";
            self.state(None, AgentState::SafeStop, Some(why.to_owned()));
        } else if !self.estop_latched() {
            self.state(None, AgentState::Idle, None);
        }
    }

    fn on_prescription(&mut self, p: ValidatedPrescription) {
        let id = p.dispatch.prescription_id;
        let path = self
            .s
            .spool_dir
            .join("prescriptions")
            .join(format!("p{id}.json"));
        if let Ok(text) = serde_json::to_string(&p.dispatch)
            && let Err(e) = write_atomic(&path, &text)
        {
            tracing::error!(error = %e, "cannot store the prescription");
        }
        self.emit(json!({"event": "prescription", "prescription_id": id,
            "version": p.dispatch.version, "accepted": true}));
        let rx = p.impedance;
        self.prescriptions.insert(id, p);
        if let Some(r) = &self.running
            && r.mode == Mode::Tool
        {
            match r.handle.set_prescription(rx) {
                Ok(()) => {
                    let sid = r.session_id;
                    self.emit(json!({"event": "prescription_handover", "session_id": sid,
                        "prescription_id": id}));
                }
                Err(e) => {
                    let sid = r.session_id;
                    self.emit(
                        json!({"event": "prescription_not_applied", "session_id": sid,
                        "prescription_id": id, "reason": e.to_string()}),
                    );
                }
            }
        }
    }

    fn start(&mut self, session_id: i64) {
        if self
            .running
            .as_ref()
            .is_some_and(|r| r.session_id == session_id)
        {
            return; // resynchronisation after a reconnect: already running
        }
        let Some(a) = self.assigned.clone().filter(|a| a.session_id == session_id) else {
            self.refuse(session_id, "start without session_assigned".into());
            return;
        };
        if self.running.is_some() {
            // The server is the authority on which session runs.
            self.end_session("superseded");
        }
        if self.estop_latched() {
            self.refuse(session_id, "e-stop latched; reset first".into());
            return;
        }
        if self.local_estop_latched {
            self.refuse(
                session_id,
                "the patient's e-stop is pressed; reset it at the robot first".into(),
            );
            return;
        }
        match self.start_loop(&a) {
            Ok(r) => {
                self.emit(json!({"event": "session_start", "session_id": session_id,
                    "mode": r.mode, "sample_offset": r.offset, "upload": r.upload}));
                self.running = Some(r);
                self.state(Some(session_id), AgentState::Running, None);
            }
            Err(e) => self.refuse(session_id, e.to_string()),
        }
    }

    fn start_loop(&mut self, a: &Assignment) -> Result<Running, AgentError> {
        let o = self.o;
        if usize::from(a.dof) != o.n_dof {
            return Err(AgentError::config(
                "dof",
                format!("session is {}-DOF, this robot runs {}-DOF", a.dof, o.n_dof),
            ));
        }
        let (mode, link, prescription) = match a.mode {
            SessionMode::Til => {
                let Some(p) = &a.til else {
                    return Err(AgentError::config("til", "TIL session without pairing"));
                };
                let want = match o.role {
                    Role::Master => TilRole::Master,
                    Role::Home => TilRole::Home,
                };
                if p.role != want {
                    return Err(AgentError::config(
                        "til.role",
                        format!("assigned {:?}, this agent is {}", p.role, role_name(o.role)),
                    ));
                }
                let local = self
                    .s
                    .til_bind
                    .ok_or_else(|| AgentError::config("til_bind", "TIL needs --til-bind ADDR"))?;
                let peer: SocketAddr = p
                    .peer_endpoint
                    .as_deref()
                    .ok_or_else(|| {
                        AgentError::config("til.peer_endpoint", "the peer agent is not online")
                    })?
                    .parse()
                    .map_err(|e| AgentError::config("til.peer_endpoint", format!("{e}")))?;
                let key = SessionKey::from_hex(&p.session_key_hex)?;
                let ep = TilEndpoint::bind(TilConfig {
                    role: o.role,
                    local,
                    peer,
                    session_id: u64::try_from(a.session_id)
                        .map_err(|_| AgentError::config("session_id", "negative"))?,
                    key,
                    n_dof: o.n_dof,
                    loss: LossPolicy {
                        safe_after: o.peer_timeout,
                        ..LossPolicy::default()
                    },
                })?;
                (Mode::Til, Some(ep), None)
            }
            SessionMode::Tool => {
                if o.role != Role::Home {
                    return Err(AgentError::config("mode", "TOOL runs on a home agent"));
                }
                let id = a.prescription_id.ok_or_else(|| {
                    AgentError::config("prescription_id", "TOOL session without a prescription")
                })?;
                let p = self.prescriptions.get(&id).ok_or_else(|| {
                    AgentError::config(
                        "prescription_id",
                        format!("prescription {id} was not received or not accepted"),
                    )
                })?;
                (Mode::Tool, None, Some(p.impedance))
            }
        };
        let sim_role = match o.role {
            Role::Master => SimRole::Master,
            Role::Home => SimRole::Home,
        };
        let seed = o.seed.wrapping_add(a.session_id.unsigned_abs());
        let driver = SimDriver::new(SimConfig::new(sim_role, o.n_dof, seed, 3600.0))?;
        let mut cfg = AgentConfig::new(o.role, mode, o.n_dof);
        cfg.prescription = prescription;
        cfg.estimation = o.estimation;
        cfg.watchdog = o.supervisor_watchdog();
        let (mut cycle, handle, rings) = AgentCycle::new(cfg, driver, link, 1 << 16)?;
        // The server's e-stop reaches the loop through the link's level, never the queue.
        cycle.attach_remote_estop(self.link.remote_estop.clone());
        let stop = Arc::new(AtomicBool::new(false));
        let loop_cfg = LoopConfig {
            realtime: o.realtime,
            watchdog: o.watchdog,
            watchdog_action: rt::WatchdogAction::Delegate,
            thread_name: format!("tandem-rt-{}", role_name(o.role)),
            ..LoopConfig::default()
        };
        let join = rt::spawn(MonotonicClock::new(o.spin), cycle, loop_cfg, stop.clone())?;
        let offset = std::fs::read_to_string(self.hwm_path(a.session_id))
            .ok()
            .and_then(|t| t.trim().parse::<u64>().ok())
            .map_or(0, |n| n + RESTART_MARGIN);
        Ok(Running {
            session_id: a.session_id,
            mode,
            upload: mode == Mode::Tool || o.role == Role::Master,
            stop,
            join,
            handle,
            rings,
            offset,
            next_index: offset,
            hwm_written: Instant::now(),
        })
    }

    fn hwm_path(&self, session_id: i64) -> PathBuf {
        self.s
            .spool_dir
            .join("samples")
            .join(format!("s{session_id}.hwm"))
    }

    /// Drain the rings of the running session (10 ms tick).
    fn poll(&mut self) {
        let Some(r) = self.running.as_mut() else {
            return;
        };
        while let Some(x) = r.rings.samples.pop() {
            let index = r.offset + x.cycle;
            r.next_index = index + 1;
            if r.upload {
                let values = upload_row(self.o.role, self.o.n_dof, &x, index as f64 * 1e-3);
                if !self.ring.push(TelemetrySample {
                    session_id: r.session_id,
                    index,
                    values,
                }) {
                    tracing::warn!("telemetry ring full; sample dropped");
                }
            }
        }
        let sid = r.session_id;
        let mut events = Vec::new();
        while let Some(e) = r.rings.events.pop() {
            events.push(e);
        }
        if r.hwm_written.elapsed() >= Duration::from_millis(100) {
            r.hwm_written = Instant::now();
            let n = r.next_index;
            let path = self.s.spool_dir.join("samples").join(format!("s{sid}.hwm"));
            if let Err(e) = write_atomic(&path, &n.to_string()) {
                tracing::warn!(error = %e, "cannot write the sample high-water mark");
            }
        }
        let finished = r.join.is_finished();
        for e in events {
            self.on_event(sid, &e);
        }
        if finished {
            self.end_session("loop_ended");
        }
    }

    fn on_event(&mut self, sid: i64, e: &AgentEvent) {
        if let Ok(mut v) = serde_json::to_value(e) {
            if let Some(m) = v.as_object_mut() {
                m.insert("session_id".into(), Value::from(sid));
            }
            self.emit(v);
        }
        match e {
            AgentEvent::Trip { trip, .. } => {
                let reason = if trip.reason == TripReason::EStopLocal && self.estop_latched() {
                    TripReason::EStopRemote
                } else {
                    trip.reason
                };
                self.report(AgentMessage::SafetyEvent {
                    session_id: Some(sid),
                    reason,
                    t_s: trip.time_s,
                    detail: trip.detail(),
                });
                self.state(Some(sid), AgentState::SafeStop, Some(format!("{reason:?}")));
            }
            AgentEvent::Reset { .. } => self.state(Some(sid), AgentState::Running, None),
            AgentEvent::Driving { .. } | AgentEvent::PrescriptionApplied { .. } => {}
            AgentEvent::ResetRefused { .. } | AgentEvent::SensorFault { .. } => {}
            AgentEvent::PeerAuthFailed { datagrams, .. } => {
                tracing::warn!(
                    session_id = sid,
                    datagrams,
                    "TIL datagrams from the peer fail authentication: do both ends hold this \
                     session's key?"
                );
            }
        }
    }

    /// Stop the running loop, command the safe state, report, print `session_end`.
    fn end_session(&mut self, outcome: &str) {
        let Some(r) = self.running.take() else {
            return;
        };
        r.stop.store(true, Ordering::SeqCst);
        let joined = r.join.join();
        // Drain what the loop left in the rings.
        let mut next_index = r.next_index;
        while let Some(x) = r.rings.samples.pop() {
            let index = r.offset + x.cycle;
            next_index = index + 1;
            if r.upload {
                let values = upload_row(self.o.role, self.o.n_dof, &x, index as f64 * 1e-3);
                let _ = self.ring.push(TelemetrySample {
                    session_id: r.session_id,
                    index,
                    values,
                });
            }
        }
        let _ = write_atomic(&self.hwm_path(r.session_id), &next_index.to_string());
        let sid = r.session_id;
        while let Some(e) = r.rings.events.pop() {
            self.on_event(sid, &e);
        }
        let v = match joined {
            Ok(Ok((mut cycle, report))) => {
                let _ = cycle.driver_mut().safe_state(Duration::ZERO);
                let stats = cycle.stats();
                let tripped = cycle.is_tripped();
                if tripped {
                    self.clean = false;
                }
                json!({"event": "session_end", "session_id": sid, "outcome": outcome,
                    "mode": r.mode, "cycles": report.cycles, "exit": report.exit,
                    "tripped": tripped, "trip": cycle.trip_event(),
                    "driving_cycles": stats.driving_cycles,
                    "tracking_error_mm": {"rms": stats.tracking_rms_m() * 1e3,
                        "max": stats.tracking_max_m * 1e3},
                    "target_max_mm": stats.target_max_m * 1e3,
                    "shaping": super::run::shaping_json(&stats),
                    "max_force_n": stats.max_force_n, "peer_packets": stats.peer_packets,
                    "loop": {"skipped": report.skipped, "overruns": report.overruns,
                        "period_error_us": report.period_error.summary()},
                    "last_sample": r.offset + report.cycles})
            }
            Ok(Err(e)) => {
                self.clean = false;
                json!({"event": "session_end", "session_id": sid, "outcome": outcome,
                    "error": e.to_string()})
            }
            Err(_) => {
                self.clean = false;
                json!({"event": "session_end", "session_id": sid, "outcome": outcome,
                    "error": "loop thread panicked"})
            }
        };
        self.emit(v);
        self.state(Some(sid), AgentState::Stopped, Some(outcome.to_owned()));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upload_rows_follow_the_channel_layout() {
        let x = super::super::Sample {
            position_m: [1.0, 2.0],
            force_n: [3.0, 4.0],
            target_m: [5.0, 6.0],
            peer_position_m: [7.0, 8.0],
            peer_force_n: [9.0, 10.0],
            shaping: true,
            ..Default::default()
        };
        assert_eq!(
            upload_row::<5>(Role::Home, 1, &x, 0.5),
            [0.5, 1.0, 3.0, 5.0, 1.0]
        );
        assert_eq!(
            upload_row::<8>(Role::Home, 2, &x, 0.5),
            [0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0]
        );
        assert_eq!(
            upload_row::<5>(Role::Master, 1, &x, 0.5),
            [0.5, 1.0, 3.0, 7.0, 9.0]
        );
        assert_eq!(
            upload_row::<9>(Role::Master, 2, &x, 0.5),
            [0.5, 1.0, 2.0, 3.0, 4.0, 7.0, 8.0, 9.0, 10.0]
        );
        assert_eq!(channel_layout(Role::Master, 2).len(), 9);
        assert_eq!(channel_layout(Role::Home, 1).len(), 5);
    }
}
