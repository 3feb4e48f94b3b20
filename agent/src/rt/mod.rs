//! The agent's 1 kHz real-time loop: a named OS thread that sleeps to absolute deadlines on an
//! injectable [`Clock`], calls a [`Cycle`] once per period, records timing into fixed
//! [`Histogram`]s and feeds a [`DeadlineWatchdog`].
//!
//! Hot-path rules (everything inside [`run_loop`]'s `loop`): no allocation, no locks, no logging,
//! no blocking I/O. All buffers are allocated before the first period; the loop talks to the
//! rest of the agent only through [`buffers`]. Real-time scheduling (`SCHED_FIFO`, `mlockall`,
//! a pre-faulted stack, optional CPU pinning with [`LoopConfig::cpu`]) is requested in
//! [`spawn`] and logged there, before the loop starts.
//!
//! Owns: timing, scheduling, the watchdog. Must not own: control laws (`lar_core::control`),
//! safety limits (`lar_core::safety`), drivers (`crate::drivers`) — those live in the `Cycle`.

pub mod bench;
pub mod buffers;
pub mod clock;
pub mod histogram;
mod os;
pub mod watchdog;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::error::AgentError;

pub use clock::{Clock, MonotonicClock, SimClock};
pub use histogram::{Histogram, Summary};
pub use watchdog::{DeadlineWatchdog, TripReason, WatchdogConfig};

/// What the loop hands the cycle each period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Period number, from 0.
    pub index: u64,
    /// The deadline this period was scheduled for (clock time).
    pub deadline: Duration,
    /// When the loop actually woke (≥ `deadline`).
    pub wake: Duration,
    /// Nominal period.
    pub period: Duration,
    /// Time since the previous wake, s (the nominal period for the first tick): the `dt` to
    /// hand controllers.
    pub dt_s: f64,
    /// Deadlines skipped since the previous tick because that period overran.
    pub skipped: u64,
}

/// What a cycle wants after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleOutcome {
    Continue,
    /// End the loop after this period (e.g. the session finished or a safety stop completed).
    Stop,
}

/// One period's work. Implementations must not allocate, lock, log or block in `step`.
pub trait Cycle: Send {
    fn step(&mut self, tick: &Tick) -> CycleOutcome;

    /// The watchdog tripped after `tick`'s period: command the safe state now. This is the last
    /// call the loop makes when [`WatchdogAction::SafeStop`] is configured.
    fn on_trip(&mut self, tick: &Tick, reason: TripReason);

    /// Of `host_misses` periods the host just missed, how many the robot lived through on a
    /// stale command — what the deadline watchdog counts. A real robot runs on through a host
    /// stall (all of them, the default); a simulated world that runs on the stalled host
    /// freezes with it (see `drivers::RobotDriver::max_stall_exposure`).
    fn robot_misses(&self, _period: Duration, host_misses: u64) -> u64 {
        host_misses
    }
}

/// What the loop does when the watchdog trips.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WatchdogAction {
    /// Call [`Cycle::on_trip`] and end the loop (for driving robots).
    #[default]
    SafeStop,
    /// Count the trip, re-arm the watchdog and go on (for benchmarks only).
    CountAndRearm,
    /// The loop only measures: each [`Tick::skipped`] tells the cycle how many deadlines the
    /// previous period missed, and the cycle's own watchdog decides (the agent's cycles feed
    /// their safety supervisor, the one deadline rule). [`LoopConfig::watchdog`] is not used.
    Delegate,
}

/// Real-time scheduling requested for the loop thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeRequest {
    /// `SCHED_FIFO` priority (1..=99), or `None` for the normal scheduler.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
}

impl Default for RealtimeRequest {
    fn default() -> Self {
        Self {
            fifo_priority: Some(80),
            lock_memory: true,
        }
    }
}

/// What the OS granted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct RealtimeStatus {
    pub fifo_priority: Option<i32>,
    pub memory_locked: bool,
    /// The CPU the loop thread is pinned to, when pinning was requested and granted.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub period: Duration,
    pub watchdog: WatchdogConfig,
    pub watchdog_action: WatchdogAction,
    /// End after this many periods (`None`: run until stopped).
    pub max_cycles: Option<u64>,
    pub thread_name: String,
    pub realtime: RealtimeRequest,
    /// Pin the loop thread to this CPU (`None`: the scheduler's choice). Worth it with
    /// `SCHED_FIFO` on a machine whose other threads are pinned elsewhere; under the normal
    /// scheduler a pinned thread cannot escape a busy CPU, so it is off by default.
    pub cpu: Option<usize>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period: Duration::from_millis(1),
            watchdog: WatchdogConfig::default(),
            watchdog_action: WatchdogAction::SafeStop,
            max_cycles: None,
            thread_name: "tandem-rt".into(),
            realtime: RealtimeRequest::default(),
            cpu: None,
        }
    }
}

impl LoopConfig {
    pub fn validate(&self) -> Result<(), AgentError> {
        if self.period < Duration::from_micros(50) || self.period > Duration::from_secs(1) {
            return Err(AgentError::config(
                "period",
                format!("must be in 50 µs..=1 s, got {:?}", self.period),
            ));
        }
        if let Some(p) = self.realtime.fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(AgentError::config(
                "realtime.fifo_priority",
                format!("must be in 1..=99, got {p}"),
            ));
        }
        self.watchdog.validate()
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LoopExit {
    /// The stop flag was raised.
    Stopped,
    /// The cycle returned [`CycleOutcome::Stop`].
    CycleStopped,
    /// `max_cycles` periods ran.
    MaxCycles,
    /// The watchdog tripped (with [`WatchdogAction::SafeStop`]).
    Tripped(TripReason),
}

/// Timing of one run, readable after the loop ends.
#[derive(Debug, Clone)]
pub struct LoopReport {
    pub cycles: u64,
    /// Wake-up lateness, `wake − deadline`, per period.
    pub period_error: Histogram,
    /// Time inside `Cycle::step`, per period.
    pub compute: Histogram,
    /// Periods whose work finished after the next deadline.
    pub overruns: u64,
    /// Deadlines that passed without a period starting (sum of `Tick::skipped`).
    pub skipped: u64,
    /// Watchdog trips (more than one only with [`WatchdogAction::CountAndRearm`]).
    pub trips: u64,
    pub exit: LoopExit,
    pub realtime: RealtimeStatus,
}

/// Run the loop on the calling thread until the stop flag, the cycle, `max_cycles` or the
/// watchdog ends it. The first deadline is one period after the call.
pub fn run_loop<C, Y>(
    clock: &C,
    cycle: &mut Y,
    config: &LoopConfig,
    stop: &AtomicBool,
) -> Result<LoopReport, AgentError>
where
    C: Clock + ?Sized,
    Y: Cycle + ?Sized,
{
    config.validate()?;
    let mut watchdog = DeadlineWatchdog::new(config.watchdog)?;
    let mut report = LoopReport {
        cycles: 0,
        period_error: Histogram::timing(),
        compute: Histogram::timing(),
        overruns: 0,
        skipped: 0,
        trips: 0,
        exit: LoopExit::Stopped,
        realtime: RealtimeStatus::default(),
    };
    let period = config.period;
    let period_ns = period.as_nanos() as u64;
    let max_cycles = config.max_cycles.unwrap_or(u64::MAX);
    let mut deadline = clock.now() + period;
    let mut prev_wake: Option<Duration> = None;
    let mut skipped = 0u64;

    // ---- hot path: no allocation, locks or logging below ----
    loop {
        if stop.load(Ordering::Relaxed) {
            report.exit = LoopExit::Stopped;
            break;
        }
        if report.cycles >= max_cycles {
            report.exit = LoopExit::MaxCycles;
            break;
        }
        clock.sleep_until(deadline);
        let wake = clock.now();
        report.period_error.record(wake.saturating_sub(deadline));
        let tick = Tick {
            index: report.cycles,
            deadline,
            wake,
            period,
            dt_s: prev_wake
                .map_or(period, |p| wake.saturating_sub(p))
                .as_secs_f64(),
            skipped,
        };
        prev_wake = Some(wake);
        let outcome = cycle.step(&tick);
        let end = clock.now();
        report.compute.record(end.saturating_sub(wake));
        report.cycles += 1;

        // Deadlines in (deadline, end] have passed: those periods are missed and skipped
        // (no burst of catch-up periods); the next period starts at the first future deadline.
        let late_ns = end.saturating_sub(deadline).as_nanos() as u64;
        let misses = late_ns / period_ns;
        if misses > 0 {
            report.overruns += 1;
        }
        skipped = misses;
        report.skipped += misses;
        deadline += Duration::from_nanos(period_ns.saturating_mul(misses + 1));

        if config.watchdog_action == WatchdogAction::Delegate {
            // The cycle sees `skipped` on its next tick and decides.
        } else if let Some(reason) = watchdog.observe(end, cycle.robot_misses(period, misses)) {
            report.trips += 1;
            match config.watchdog_action {
                WatchdogAction::SafeStop => {
                    cycle.on_trip(&tick, reason);
                    report.exit = LoopExit::Tripped(reason);
                    break;
                }
                WatchdogAction::CountAndRearm | WatchdogAction::Delegate => watchdog.reset(),
            }
        }
        if outcome == CycleOutcome::Stop {
            report.exit = LoopExit::CycleStopped;
            break;
        }
    }
    Ok(report)
}

/// Request `SCHED_FIFO` and `mlockall` for the calling thread as configured, logging what was
/// granted and, when refused, why and how to grant it.
pub fn apply_realtime(request: RealtimeRequest) -> RealtimeStatus {
    let mut status = RealtimeStatus::default();
    if let Err(e) = os::set_timer_slack_ns(1) {
        tracing::warn!(error = %e, "rt loop: cannot reduce timer slack; wake-ups may be ~50 µs late");
    }
    if let Some(p) = request.fifo_priority {
        match os::set_fifo_priority(p) {
            Ok(()) => {
                status.fifo_priority = Some(p);
                tracing::info!(priority = p, "rt loop: SCHED_FIFO granted");
            }
            Err(e) => tracing::warn!(
                priority = p,
                error = %e,
                "rt loop: SCHED_FIFO not permitted, running under the normal scheduler \
                 (grant CAP_SYS_NICE or an rtprio limit for real-time timing)"
            ),
        }
    } else {
        tracing::info!("rt loop: SCHED_FIFO not requested, normal scheduler");
    }
    if request.lock_memory {
        match os::lock_memory() {
            Ok(()) => {
                status.memory_locked = true;
                tracing::info!("rt loop: memory locked (mlockall)");
            }
            Err(e) => tracing::warn!(
                error = %e,
                "rt loop: mlockall not permitted, pages may fault (raise RLIMIT_MEMLOCK)"
            ),
        }
    }
    prefault_stack();
    status
}

/// Touch 256 KiB of this thread's stack so the loop's first deep calls do not page-fault
/// (locked in RAM by `mlockall`, resident anyway otherwise).
#[inline(never)]
fn prefault_stack() {
    let mut page = [0u8; 256 * 1024];
    for b in page.iter_mut().step_by(4096) {
        // Through `black_box` so the writes (and the array) are not optimised away.
        *std::hint::black_box(b) = 1;
    }
    std::hint::black_box(&page);
}

/// Pin the calling thread to `cpus`, logging the outcome; `false` (and a warning naming the
/// error) when refused or when a CPU is not in the process's allowed set.
pub fn pin_current_thread(what: &str, cpus: &[usize]) -> bool {
    match os::allowed_cpus() {
        Ok(allowed) if cpus.iter().any(|c| !allowed.contains(c)) => {
            tracing::warn!(
                thread = what,
                ?cpus,
                ?allowed,
                "rt: cannot pin, CPU not in the allowed set; running unpinned"
            );
            return false;
        }
        _ => {}
    }
    match os::set_affinity(cpus) {
        Ok(()) => {
            tracing::info!(thread = what, ?cpus, "rt: thread pinned");
            true
        }
        Err(e) => {
            tracing::warn!(
                thread = what,
                ?cpus,
                error = %e,
                "rt: sched_setaffinity not permitted; running unpinned"
            );
            false
        }
    }
}

/// The CPUs this process may run on, ascending (empty if the kernel will not say).
pub fn allowed_cpus() -> Vec<usize> {
    os::allowed_cpus().unwrap_or_default()
}

/// The loop thread: joins to the cycle (final state) and the report.
pub type LoopHandle<Y> = JoinHandle<Result<(Y, LoopReport), AgentError>>;

/// Start the loop on its own named thread with the configured real-time request. The thread
/// returns the cycle (to read its final state) and the report.
pub fn spawn<C, Y>(
    clock: C,
    mut cycle: Y,
    config: LoopConfig,
    stop: Arc<AtomicBool>,
) -> Result<LoopHandle<Y>, AgentError>
where
    C: Clock + 'static,
    Y: Cycle + 'static,
{
    config.validate()?;
    std::thread::Builder::new()
        .name(config.thread_name.clone())
        .spawn(move || {
            let mut realtime = apply_realtime(config.realtime);
            if let Some(cpu) = config.cpu
                && pin_current_thread(&config.thread_name, &[cpu])
            {
                realtime.cpu = Some(cpu);
            }
            let mut report = run_loop(&clock, &mut cycle, &config, &stop)?;
            report.realtime = realtime;
            Ok((cycle, report))
        })
        .map_err(AgentError::spawn("1 kHz loop"))
}
