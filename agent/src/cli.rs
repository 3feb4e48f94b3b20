//! The `agent` command line: clap definitions and the subcommand bodies. `main.rs` only parses
//! and boots. Subcommands: `bench` (real-time timing of the loop next to a bare loop) and `run`
//! (drive one robot: TIL master/home or TOOL replay; see [`crate::session::run`]; with
//! `--server` the service mode of [`crate::session::server_mode`]) and `simulate` (a whole
//! simulated session on the simulated clock, a shorthand for `run` with the sim driver).

use std::process::ExitCode;
use std::time::Duration;

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use lar_core::control::Estimation;
use lar_core::protocol::til::Role;

use crate::session::run::{ClockKind, DriverKind, RunOptions, SimPerson};
use crate::session::{self, Mode, Prescription};
use lar_core::sim::Msd;

use crate::error::AgentError;
use crate::rt::RealtimeRequest;
use crate::rt::bench::{BenchConfig, Pinning, format_table, run_bench};

#[derive(Debug, Parser)]
#[command(name = "agent", version, about = "Tandem home agent")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

// Parsed once at start-up.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Measure the 1 kHz loop's timing in real time next to a bare timing loop.
    Bench(BenchArgs),
    /// Drive one robot at 1 kHz: TIL teleoperation (master or home) or TOOL replay (home).
    /// Prints events (trips, resets) as JSON lines and a final summary line. Stdin commands:
    /// `estop`, `reset`, `stop`.
    Run(RunArgs),
    /// A whole simulated session on the simulated clock (sim robots and people, no real time):
    /// `--phase til` runs both ends in one process, `--phase tool` replays a prescription on
    /// the simulated home robot. Same output as `run`.
    Simulate(SimulateArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum TaskArg {
    /// 1-DOF screwdriving (chapter 3).
    Screwdriving,
    /// 2-DOF peg-in-hole (chapter 4).
    PegInHole,
}

#[derive(Debug, Args)]
// `--impedance -3.89,…` or `--seconds -5` reach our own checks (which name the limit), not
// clap's "unexpected argument".
#[command(allow_negative_numbers = true)]
pub struct SimulateArgs {
    #[arg(long, value_enum)]
    pub task: TaskArg,
    #[arg(long, value_enum)]
    pub phase: ModeArg,
    /// TOOL: a prescription JSON (the output of `lar desired-impedance`).
    #[arg(long, conflicts_with = "impedance")]
    pub impedance_file: Option<PathBuf>,
    /// TOOL: M,B,K (1-DOF) or Mx,Bx,Kx,My,By,Ky (diagonal 2-DOF).
    #[arg(long, allow_hyphen_values = true)]
    pub impedance: Option<String>,
    #[arg(long, value_enum, default_value = "tde")]
    pub estimation: EstimationArg,
    #[command(flatten)]
    pub law: LawArgs,
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the `lar identify` CSV here (TIL: the master's record).
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[command(flatten)]
    pub person: PersonArgs,
}

/// The simulated therapist of a TIL session (as `lar simulate` takes it).
#[derive(Debug, Args)]
pub struct PersonArgs {
    /// TIL: the simulated therapist's arm, `M,B,K` (1-DOF) or `Mx,Bx,Kx,My,By,Ky` (2-DOF), kg,
    /// N·s/m, N/m. Default: Table 3.1's average arm (1.92, 55.54, 1454.52) on every axis.
    #[arg(long, allow_hyphen_values = true)]
    pub therapist: Option<String>,
    /// TIL: voluntary corrective stiffness as a fraction of the arm's K (0 = none), acting on
    /// the position error delayed by `--delay-ms` (as `lar simulate --voluntary`).
    #[arg(long, default_value_t = 0.0)]
    pub voluntary: f64,
    /// TIL: the therapist's reflex delay for `--voluntary`, ms.
    #[arg(long, default_value_t = 180.0)]
    pub delay_ms: f64,
    /// TIL: the therapist's postural sway, N rms (default 0.1; 0 = none; as `lar simulate
    /// --sway-rms-n`).
    #[arg(long)]
    pub sway_rms_n: Option<f64>,
}

/// The simulated therapist the arguments describe. Errors name `therapist`, `voluntary`,
/// `delay_ms`.
fn person_options(a: &PersonArgs, n_dof: usize) -> Result<SimPerson, AgentError> {
    let therapist = match &a.therapist {
        None => None,
        Some(text) => {
            let v: Vec<f64> = text
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| AgentError::config("therapist", format!("not a number list: {e}")))?;
            if v.len() != 3 * n_dof {
                return Err(AgentError::config(
                    "therapist",
                    format!(
                        "expected {} values ({}), got {}",
                        3 * n_dof,
                        if n_dof == 1 {
                            "M,B,K"
                        } else {
                            "Mx,Bx,Kx,My,By,Ky"
                        },
                        v.len()
                    ),
                ));
            }
            let arm = |i: usize| Msd::arm(v[3 * i], v[3 * i + 1], v[3 * i + 2]);
            let x = arm(0).map_err(|e| AgentError::config("therapist", e.to_string()))?;
            let y = if n_dof == 2 {
                arm(1).map_err(|e| AgentError::config("therapist", e.to_string()))?
            } else {
                x
            };
            Some([x, y])
        }
    };
    lar_core::error::non_negative("voluntary", a.voluntary)?;
    lar_core::error::non_negative("delay_ms", a.delay_ms)?;
    if let Some(v) = a.sway_rms_n {
        lar_core::error::non_negative("sway_rms_n", v)?;
    }
    Ok(SimPerson {
        therapist,
        voluntary_share: a.voluntary,
        delay_s: a.delay_ms / 1000.0,
        sway_rms_n: a.sway_rms_n,
    })
}

/// TOOL law options shared by `run` and `simulate`.
#[derive(Debug, Args)]
pub struct LawArgs {
    /// TOOL: nominal inertia M̄_s, `M` (1-DOF) or `M1,M2` (2-DOF), kg·m².
    #[arg(long, allow_hyphen_values = true)]
    pub nominal_inertia: Option<String>,
    /// TOOL, 2-DOF: run (4.43) exactly as printed (tracking error decaying with the impedance's
    /// own poles) instead of its model-following form.
    #[arg(long)]
    pub printed_law: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DriverArg {
    Sim,
    Udp,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RoleArg {
    Master,
    Home,
    /// Both ends in one process (sim driver, loopback TIL link).
    Pair,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModeArg {
    Til,
    Tool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ClockArg {
    Real,
    Sim,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum EstimationArg {
    /// TDE (3.22 / 4.43).
    Tde,
    /// Model-based impedance control without the TDE term (for comparison only).
    ModelOnly,
}

#[derive(Debug, Args)]
// `--impedance -3.89,…` or `--seconds -5` reach our own checks (which name the limit), not
// clap's "unexpected argument".
#[command(allow_negative_numbers = true)]
pub struct RunArgs {
    #[arg(long, value_enum, default_value = "sim")]
    pub driver: DriverArg,
    #[arg(long, value_enum)]
    pub role: RoleArg,
    #[arg(long, value_enum, default_value = "til")]
    pub mode: ModeArg,
    #[arg(long, default_value_t = 1)]
    pub dof: usize,
    /// TIL: the peer agent's address.
    #[arg(long)]
    pub peer: Option<SocketAddr>,
    /// TIL: our UDP address.
    #[arg(long)]
    pub bind: Option<SocketAddr>,
    #[arg(long, default_value_t = 1)]
    pub session_id: u64,
    /// TIL: the per-session key, 64 hex digits.
    #[arg(long, env = "TANDEM_TIL_KEY")]
    pub key_hex: Option<String>,
    /// TOOL: M,B,K (1-DOF) or Mx,Bx,Kx,My,By,Ky (diagonal 2-DOF).
    #[arg(long, conflicts_with = "prescription", allow_hyphen_values = true)]
    pub impedance: Option<String>,
    /// TOOL: a prescription JSON (the output of `lar desired-impedance`).
    #[arg(long)]
    pub prescription: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "tde")]
    pub estimation: EstimationArg,
    #[command(flatten)]
    pub law: LawArgs,
    /// Run for this long (default: until `stop` on stdin).
    #[arg(long)]
    pub seconds: Option<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the `lar identify` CSV (t,y,fy / t,x,y,fx,fy) here.
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "real")]
    pub clock: ClockArg,
    /// udp driver: the robot controller PC.
    #[arg(long)]
    pub controller: Option<SocketAddr>,
    /// udp driver: our address towards the controller.
    #[arg(long)]
    pub controller_bind: Option<SocketAddr>,
    /// udp driver: take the hand force from an ATI Net F/T over RDT instead of the controller,
    /// `ati:HOST[:PORT][,counts_per_force=N,counts_per_torque=N]` (port 49152, counts
    /// 1000000 by default; a sensor status fault trips the safe state until `reset`).
    #[arg(long)]
    pub ft: Option<String>,
    /// Do not request SCHED_FIFO or mlockall.
    #[arg(long)]
    pub no_realtime: bool,
    /// Busy-wait this long before each deadline, µs.
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// TIL: peer silence before the safe state, ms.
    #[arg(long, default_value_t = 50)]
    pub peer_timeout_ms: u64,
    /// Loop watchdog: missed deadlines in a row before the safe state.
    #[arg(long, default_value_t = 5)]
    pub max_consecutive_misses: u32,
    /// Loop watchdog: missed deadlines within a second before the safe state.
    #[arg(long, default_value_t = 25)]
    pub max_misses_per_s: u32,
    /// Service mode: the hospital server's agent link, `ws://HOST:PORT/api/v1/agents/ws`; a
    /// comma-separated list names replicas of the same clinic, tried in turn when one cannot
    /// be reached.
    /// The agent then waits for the server's session assignments (see
    /// `agent::session::server_mode`); `--mode`, `--peer`, `--bind`, `--key-hex`,
    /// `--impedance` and `--seconds` do not apply.
    #[arg(long, requires_all = ["token", "spool_dir"])]
    pub server: Option<String>,
    /// Service mode: the agent token (`tdm_agt_…`).
    #[arg(long, env = "TANDEM_AGENT_TOKEN")]
    pub token: Option<String>,
    /// Service mode: directory of the telemetry spool (unacknowledged batches survive a
    /// restart here), validated prescriptions and sample high-water marks.
    #[arg(long)]
    pub spool_dir: Option<PathBuf>,
    /// Service mode: our UDP address for TIL teleoperation, announced to the server.
    #[arg(long)]
    pub til_bind: Option<SocketAddr>,
    /// Service mode, `wss://` server: a PEM file of CA certificates to trust besides the
    /// public web roots (a clinic's own CA).
    #[arg(long, env = "TANDEM_SERVER_CA")]
    pub server_ca: Option<PathBuf>,
    #[command(flatten)]
    pub person: PersonArgs,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Seconds per phase (bare loop and full loop each), split over `--rounds`.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Alternating rounds (bare/loop, loop/bare, …) so both phases see the same conditions.
    #[arg(long, default_value_t = 6)]
    pub rounds: u32,
    /// Pin the measuring thread to this CPU (default: the last allowed CPU when there are 2+).
    #[arg(long, conflicts_with = "no_pin")]
    pub rt_cpu: Option<usize>,
    /// Pin the telemetry consumer to this CPU (default: the other allowed CPUs).
    #[arg(long, conflicts_with = "no_pin")]
    pub consumer_cpu: Option<usize>,
    /// Do not pin any thread.
    #[arg(long)]
    pub no_pin: bool,
    /// Loop period, µs.
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Busy-wait this long before each deadline, µs (0: sleep only).
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// SCHED_FIFO priority to request (1..=99).
    #[arg(long, default_value_t = 80)]
    pub fifo_priority: i32,
    /// Do not request SCHED_FIFO or mlockall.
    #[arg(long)]
    pub no_realtime: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Run a parsed command line; errors are printed to stderr.
pub fn run(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Bench(args) => bench(&args),
        Command::Run(args) => run_cmd(&args),
        Command::Simulate(args) => simulate_cmd(&args),
    }
}

fn parse_nominal_inertia(text: Option<&str>) -> Result<Option<[f64; 2]>, AgentError> {
    let Some(text) = text else { return Ok(None) };
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| AgentError::config("nominal_inertia", format!("`{text}`: {e}")))?;
    let m = match v.as_slice() {
        [a] => [*a, *a],
        [a, b] => [*a, *b],
        _ => {
            return Err(AgentError::config(
                "nominal_inertia",
                format!("expected M or M1,M2, got {} values", v.len()),
            ));
        }
    };
    for (i, x) in m.iter().enumerate() {
        lar_core::error::positive(&format!("nominal_inertia[{i}]"), *x)?;
    }
    Ok(Some(m))
}

fn simulate_options(a: &SimulateArgs) -> Result<RunOptions, AgentError> {
    let prescription = match (&a.impedance, &a.impedance_file) {
        (Some(s), _) => Some(Prescription::parse_triplets(s)?),
        (None, Some(p)) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| AgentError::io_at("impedance_file", p.display(), e))?;
            Some(Prescription::parse_json(&text)?)
        }
        (None, None) => None,
    };
    let tool = matches!(a.phase, ModeArg::Tool);
    let n_dof = match a.task {
        TaskArg::Screwdriving => 1,
        TaskArg::PegInHole => 2,
    };
    let person = person_options(&a.person, n_dof)?;
    if tool && prescription.is_none() {
        return Err(AgentError::config(
            "impedance_file",
            "the TOOL phase needs --impedance-file or --impedance",
        ));
    }
    if !tool && prescription.is_some() {
        return Err(AgentError::config(
            if a.impedance.is_some() {
                "impedance"
            } else {
                "impedance_file"
            },
            "applies to the TOOL phase (--phase tool); in TIL the therapist's arm is --therapist",
        ));
    }
    Ok(RunOptions {
        driver: DriverKind::Sim,
        role: if tool { Role::Home } else { Role::Master },
        pair: !tool,
        mode: if tool { Mode::Tool } else { Mode::Til },
        n_dof,
        person,
        peer: None,
        bind: None,
        session_id: 1,
        key_hex: None,
        prescription,
        estimation: match a.estimation {
            EstimationArg::Tde => Estimation::Tde,
            EstimationArg::ModelOnly => Estimation::ModelOnly,
        },
        seconds: Some(a.seconds),
        seed: a.seed,
        record: a.record.clone(),
        clock: ClockKind::Sim,
        controller: None,
        controller_bind: None,
        realtime: RealtimeRequest {
            fifo_priority: None,
            lock_memory: false,
        },
        spin: Duration::ZERO,
        peer_timeout: Duration::from_millis(50),
        watchdog: crate::rt::WatchdogConfig {
            max_consecutive: 5,
            max_in_window: 25,
            window: Duration::from_secs(1),
        },
        ft: None,
        nominal_inertia: parse_nominal_inertia(a.law.nominal_inertia.as_deref())?,
        printed_law: a.law.printed_law,
    })
}

fn simulate_cmd(args: &SimulateArgs) -> ExitCode {
    match simulate_options(args).and_then(|o| session::run::run(&o, &mut std::io::stdout())) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent simulate: {e}");
            ExitCode::from(2)
        }
    }
}

fn run_options(a: &RunArgs) -> Result<RunOptions, AgentError> {
    let prescription = match (&a.impedance, &a.prescription) {
        (Some(s), _) => Some(Prescription::parse_triplets(s)?),
        (None, Some(p)) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| AgentError::io_at("prescription", p.display(), e))?;
            Some(Prescription::parse_json(&text)?)
        }
        (None, None) => None,
    };
    Ok(RunOptions {
        driver: match a.driver {
            DriverArg::Sim => DriverKind::Sim,
            DriverArg::Udp => DriverKind::Udp,
        },
        role: match a.role {
            RoleArg::Master | RoleArg::Pair => Role::Master,
            RoleArg::Home => Role::Home,
        },
        pair: matches!(a.role, RoleArg::Pair),
        mode: match a.mode {
            ModeArg::Til => Mode::Til,
            ModeArg::Tool => Mode::Tool,
        },
        n_dof: a.dof,
        person: person_options(&a.person, a.dof)?,
        peer: a.peer,
        bind: a.bind,
        session_id: a.session_id,
        key_hex: a.key_hex.clone(),
        prescription,
        estimation: match a.estimation {
            EstimationArg::Tde => Estimation::Tde,
            EstimationArg::ModelOnly => Estimation::ModelOnly,
        },
        seconds: a.seconds,
        seed: a.seed,
        record: a.record.clone(),
        clock: match a.clock {
            ClockArg::Real => ClockKind::Real,
            ClockArg::Sim => ClockKind::Sim,
        },
        controller: a.controller,
        controller_bind: a.controller_bind,
        realtime: if a.no_realtime {
            RealtimeRequest {
                fifo_priority: None,
                lock_memory: false,
            }
        } else {
            RealtimeRequest::default()
        },
        spin: Duration::from_micros(a.spin_us),
        peer_timeout: Duration::from_millis(a.peer_timeout_ms),
        watchdog: crate::rt::WatchdogConfig {
            max_consecutive: a.max_consecutive_misses,
            max_in_window: a.max_misses_per_s,
            window: Duration::from_secs(1),
        },
        ft: a
            .ft
            .as_deref()
            .map(crate::drivers::udp_netft::FtSpec::parse)
            .transpose()?,
        nominal_inertia: parse_nominal_inertia(a.law.nominal_inertia.as_deref())?,
        printed_law: a.law.printed_law,
    })
}

fn run_cmd(args: &RunArgs) -> ExitCode {
    let result =
        run_options(args).and_then(|o| match (&args.server, &args.token, &args.spool_dir) {
            (Some(url), Some(token), Some(dir)) => {
                let s = session::server_mode::ServerOptions {
                    urls: url
                        .split(',')
                        .map(str::trim)
                        .filter(|u| !u.is_empty())
                        .map(str::to_owned)
                        .collect(),
                    token: token.clone(),
                    spool_dir: dir.clone(),
                    til_bind: args.til_bind,
                    server_ca: args.server_ca.clone(),
                };
                session::server_mode::run_server(&o, &s, &mut std::io::stdout())
            }
            (Some(_), _, _) => Err(AgentError::config(
                "server",
                "service mode needs --token and --spool-dir",
            )),
            _ => session::run::run(&o, &mut std::io::stdout()),
        });
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agent run: {e}");
            ExitCode::from(2)
        }
    }
}

fn bench(args: &BenchArgs) -> ExitCode {
    let realtime = if args.no_realtime {
        RealtimeRequest {
            fifo_priority: None,
            lock_memory: false,
        }
    } else {
        RealtimeRequest {
            fifo_priority: Some(args.fifo_priority),
            lock_memory: true,
        }
    };
    let pinning = if args.no_pin {
        Pinning::default()
    } else {
        let auto = Pinning::auto();
        let rt_cpu = args.rt_cpu.or(auto.rt_cpu);
        let consumer_cpus = match args.consumer_cpu {
            Some(c) => vec![c],
            None => auto
                .consumer_cpus
                .into_iter()
                .chain(auto.rt_cpu)
                .filter(|c| Some(*c) != rt_cpu)
                .collect(),
        };
        Pinning {
            rt_cpu,
            consumer_cpus,
        }
    };
    let config = BenchConfig {
        seconds: args.seconds,
        period: Duration::from_micros(args.period_us),
        spin: Duration::from_micros(args.spin_us),
        realtime,
        rounds: args.rounds,
        pinning,
    };
    let report = match run_bench(config) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("agent bench: {e}");
            return ExitCode::from(2);
        }
    };
    if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(s) => println!("{s}"),
            Err(e) => {
                eprintln!("agent bench: cannot serialise report: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        print!("{}", format_table(&report));
    }
    ExitCode::SUCCESS
}
