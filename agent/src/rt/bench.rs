//! `agent bench`: the loop's real-time timing next to a bare timing loop measured in the same
//! run on the same clock. Prints only; nothing here asserts a time.
//!
//! Phase `bare`: sleep to the deadline, record the wake-up lateness, nothing else. Phase `loop`:
//! the full [`run_loop`] with a representative cycle (one telemetry sample pushed through the
//! lock-free queue to a consumer thread, one command slot read) and the watchdog in
//! count-and-rearm mode so that the run always completes. Both phases skip deadlines that
//! passed during a late period (the loop's policy), so their "late" counts are comparable.
//!
//! **Fairness.** Each phase's time is split into `rounds` that alternate (bare, loop, loop,
//! bare, bare, loop, …) so that both see the same VM conditions (host steal, other builds);
//! every phase runs on a fresh thread with the identical set-up ([`apply_realtime`], the same
//! CPU pin, the same clock and spin). The consumer exists only during loop rounds, drains in
//! batches every 5 ms (never spins) and is pinned away from the measuring CPU when pinning is
//! on. Per round the measuring thread's minor/major page faults and involuntary context
//! switches (`getrusage`) and the host steal time on its CPU (`/proc/stat`) are reported next
//! to the timing, so a late period can be told apart from a VM preemption.
//!
//! Owns: the benchmark. Must not touch: the loop itself (it calls [`run_loop`] unchanged).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::buffers::{CommandRx, TelemetryTx, command_slot, telemetry};
use super::os::{self, ThreadUsage};
use super::{
    Clock, Cycle, CycleOutcome, Histogram, LoopConfig, LoopReport, MonotonicClock, RealtimeRequest,
    RealtimeStatus, Summary, Tick, TripReason, WatchdogAction, apply_realtime, pin_current_thread,
    run_loop,
};
use crate::error::AgentError;

/// Where the bench's threads run.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Pinning {
    /// The measuring thread (bare loop and rt loop alike).
    pub rt_cpu: Option<usize>,
    /// The telemetry consumer.
    pub consumer_cpus: Vec<usize>,
}

impl Pinning {
    /// With two or more allowed CPUs: the measuring thread on the last, the consumer on the
    /// others. Otherwise no pinning.
    pub fn auto() -> Self {
        let allowed = super::allowed_cpus();
        match allowed.split_last() {
            Some((&rt, rest)) if !rest.is_empty() => Self {
                rt_cpu: Some(rt),
                consumer_cpus: rest.to_vec(),
            },
            _ => Self::default(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Total duration of each phase (split over the rounds).
    pub seconds: f64,
    pub period: Duration,
    pub spin: Duration,
    pub realtime: RealtimeRequest,
    /// Alternating rounds (≥ 1); each runs both phases for `seconds / rounds`.
    pub rounds: u32,
    pub pinning: Pinning,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ThreadCounters {
    pub minor_faults: u64,
    pub major_faults: u64,
    /// Times the measuring thread was preempted (involuntary context switches).
    pub preemptions: u64,
    /// Host steal time on the measuring CPU (all CPUs when unpinned) during the phase, ms.
    pub steal_ms: u64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct PhaseReport {
    pub periods: u64,
    /// Wake-up lateness (`wake − deadline`).
    pub period_error: Summary,
    /// Periods that woke 1 ms or more late.
    pub late_over_1ms: u64,
    /// Deadlines skipped because a period ran past the next one.
    pub skipped: u64,
    /// Time inside the cycle (loop phase only).
    pub compute: Option<Summary>,
    pub overruns: u64,
    /// Watchdog trips that would have stopped a robot (loop phase only).
    pub watchdog_trips: u64,
    pub counters: ThreadCounters,
    /// `(s since the bench started, lateness ms)` of the first periods that woke ≥ 1 ms late.
    pub late_periods: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct RoundReport {
    pub round: u32,
    /// The phase that ran first in this round.
    pub first: &'static str,
    pub bare: PhaseReport,
    #[serde(rename = "loop")]
    pub rt_loop: PhaseReport,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    pub seconds_per_phase: f64,
    pub rounds: u32,
    pub period_us: f64,
    pub spin_us: f64,
    pub realtime: RealtimeStatus,
    pub consumer_cpus: Vec<usize>,
    /// Totals over all rounds.
    pub bare: PhaseReport,
    #[serde(rename = "loop")]
    pub rt_loop: PhaseReport,
    pub per_round: Vec<RoundReport>,
    /// Telemetry samples the consumer received and the queue dropped.
    pub telemetry_received: u64,
    pub telemetry_dropped: u64,
}

/// Most late periods whose time is kept per phase and round.
pub const LATE_LOG_CAPACITY: usize = 32;

/// When (monotonic time) and how late the first [`LATE_LOG_CAPACITY`] periods of a phase that
/// woke ≥ 1 ms late were; fixed storage, no allocation when recording.
#[derive(Debug, Clone, Copy)]
struct LateLog {
    events: [(Duration, Duration); LATE_LOG_CAPACITY],
    len: usize,
}

impl LateLog {
    const THRESHOLD: Duration = Duration::from_millis(1);

    fn new() -> Self {
        Self {
            events: [(Duration::ZERO, Duration::ZERO); LATE_LOG_CAPACITY],
            len: 0,
        }
    }

    fn note(&mut self, late: Duration) {
        if late >= Self::THRESHOLD && self.len < LATE_LOG_CAPACITY {
            self.events[self.len] = (os::monotonic_now(), late);
            self.len += 1;
        }
    }

    /// `(seconds since `start`, lateness ms)` of the logged periods.
    fn relative_to(&self, start: Duration) -> Vec<(f64, f64)> {
        self.events[..self.len]
            .iter()
            .map(|(at, late)| {
                (
                    at.saturating_sub(start).as_secs_f64(),
                    late.as_secs_f64() * 1e3,
                )
            })
            .collect()
    }
}

/// Sleep to each deadline and record the lateness, `cycles` times; the bare reference loop.
pub fn bare_loop<C: Clock + ?Sized>(clock: &C, period: Duration, cycles: u64) -> (Histogram, u64) {
    bare_loop_logged(clock, period, cycles, &mut LateLog::new())
}

fn bare_loop_logged<C: Clock + ?Sized>(
    clock: &C,
    period: Duration,
    cycles: u64,
    log: &mut LateLog,
) -> (Histogram, u64) {
    let mut h = Histogram::timing();
    let period_ns = period.as_nanos() as u64;
    let mut skipped = 0;
    let mut deadline = clock.now() + period;
    for _ in 0..cycles {
        clock.sleep_until(deadline);
        let wake = clock.now();
        h.record(wake.saturating_sub(deadline));
        log.note(wake.saturating_sub(deadline));
        let misses = wake.saturating_sub(deadline).as_nanos() as u64 / period_ns;
        skipped += misses;
        deadline += Duration::from_nanos(period_ns * (misses + 1));
    }
    (h, skipped)
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    index: u64,
    wake_ns: u64,
    q: [f64; 7],
}

struct BenchCycle {
    tx: TelemetryTx<Sample>,
    commands: CommandRx<[f64; 7]>,
    held: [f64; 7],
    late: LateLog,
}

impl std::fmt::Debug for BenchCycle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BenchCycle")
    }
}

impl Cycle for BenchCycle {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        self.late.note(tick.wake.saturating_sub(tick.deadline));
        if let Some(c) = self.commands.take() {
            self.held = c;
        }
        let mut q = self.held;
        for (i, v) in q.iter_mut().enumerate() {
            *v += (tick.index as f64 * 1e-3 + i as f64).sin();
        }
        self.tx.push(Sample {
            index: tick.index,
            wake_ns: tick.wake.as_nanos() as u64,
            q,
        });
        CycleOutcome::Continue
    }

    fn on_trip(&mut self, _tick: &Tick, _reason: TripReason) {}
}

fn phase(h: &Histogram, skipped: u64, counters: ThreadCounters) -> PhaseReport {
    PhaseReport {
        periods: h.count(),
        period_error: h.summary(),
        late_over_1ms: h.count_at_or_above(Duration::from_millis(1)),
        skipped,
        compute: None,
        overruns: 0,
        watchdog_trips: 0,
        counters,
        late_periods: Vec::new(),
    }
}

/// Cumulative steal ticks of `cpu` (the `cpu` total line when `None`), from `/proc/stat`.
fn steal_ticks(cpu: Option<usize>) -> u64 {
    let Ok(stat) = std::fs::read_to_string("/proc/stat") else {
        return 0;
    };
    let name = cpu.map_or_else(|| "cpu".to_string(), |c| format!("cpu{c}"));
    stat.lines()
        .find(|l| l.split_whitespace().next() == Some(name.as_str()))
        .and_then(|l| l.split_whitespace().nth(8))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Counters of the calling thread and its CPU's steal, sampled before and after a phase.
#[derive(Debug, Clone, Copy)]
struct Probe {
    usage: ThreadUsage,
    steal: u64,
    cpu: Option<usize>,
}

impl Probe {
    fn start(cpu: Option<usize>) -> Self {
        Self {
            usage: os::thread_usage().unwrap_or_default(),
            steal: steal_ticks(cpu),
            cpu,
        }
    }

    fn finish(self) -> ThreadCounters {
        let u = os::thread_usage().unwrap_or_default().since(self.usage);
        let ticks = steal_ticks(self.cpu).saturating_sub(self.steal);
        ThreadCounters {
            minor_faults: u.minor_faults,
            major_faults: u.major_faults,
            preemptions: u.involuntary_switches,
            steal_ms: ticks * 1000 / os::clock_ticks_per_s(),
        }
    }
}

/// The identical set-up of every measuring thread: real-time request, pre-faulted stack, pin.
fn setup_measuring_thread(realtime: RealtimeRequest, cpu: Option<usize>) -> RealtimeStatus {
    let mut status = apply_realtime(realtime);
    if let Some(c) = cpu
        && pin_current_thread("bench", &[c])
    {
        status.cpu = Some(c);
    }
    status
}

fn run_bare_round(
    config: &BenchConfig,
    cycles: u64,
    start: Duration,
) -> Result<(Histogram, PhaseReport, RealtimeStatus), AgentError> {
    let (period, spin, realtime) = (config.period, config.spin, config.realtime);
    let cpu = config.pinning.rt_cpu;
    let t = std::thread::Builder::new()
        .name("tandem-bare-bench".into())
        .spawn(move || {
            let status = setup_measuring_thread(realtime, cpu);
            let clock = MonotonicClock::new(spin);
            let probe = Probe::start(status.cpu);
            let mut log = LateLog::new();
            let (h, skipped) = bare_loop_logged(&clock, period, cycles, &mut log);
            let counters = probe.finish();
            let mut report = phase(&h, skipped, counters);
            report.late_periods = log.relative_to(start);
            (h, report, status)
        })
        .map_err(AgentError::spawn("bench"))?;
    t.join()
        .map_err(|_| AgentError::Panicked("bare bench loop"))
}

struct LoopRound {
    report: LoopReport,
    phase: PhaseReport,
    status: RealtimeStatus,
    received: u64,
    dropped: u64,
}

fn run_loop_round(
    config: &BenchConfig,
    cycles: u64,
    start: Duration,
) -> Result<LoopRound, AgentError> {
    let loop_config = LoopConfig {
        period: config.period,
        watchdog_action: WatchdogAction::CountAndRearm,
        max_cycles: Some(cycles),
        thread_name: "tandem-rt-bench".into(),
        realtime: config.realtime,
        cpu: config.pinning.rt_cpu,
        ..LoopConfig::default()
    };
    loop_config.validate()?;
    let (tx, rx) = telemetry::<Sample>(4096);
    let (cmd_tx, cmd_rx) = command_slot::<[f64; 7]>();
    let done = Arc::new(AtomicBool::new(false));
    let consumer_done = done.clone();
    let consumer_cpus = config.pinning.consumer_cpus.clone();
    // Spawned from this (normal-scheduler) thread, so it does not inherit SCHED_FIFO.
    let consumer = std::thread::Builder::new()
        .name("tandem-bench-consumer".into())
        .spawn(move || {
            if !consumer_cpus.is_empty() {
                pin_current_thread("bench consumer", &consumer_cpus);
            }
            let mut received = 0u64;
            let mut last = 0u64;
            while !consumer_done.load(Ordering::Relaxed) {
                // Batch-drain, then sleep: never spin, never wake per sample.
                while let Some(s) = rx.pop() {
                    received += 1;
                    last = s.index ^ s.wake_ns ^ s.q[0].to_bits();
                }
                cmd_tx.publish([received as f64 * 1e-6; 7]);
                std::thread::sleep(Duration::from_millis(5));
            }
            while rx.pop().is_some() {
                received += 1;
            }
            std::hint::black_box(last);
            (received, rx.dropped())
        })
        .map_err(AgentError::spawn("bench"))?;
    let (spin, realtime, cpu) = (config.spin, config.realtime, config.pinning.rt_cpu);
    let rt = std::thread::Builder::new()
        .name(loop_config.thread_name.clone())
        .spawn(move || {
            let status = setup_measuring_thread(realtime, cpu);
            let mut cycle = BenchCycle {
                tx,
                commands: cmd_rx,
                held: [0.0; 7],
                late: LateLog::new(),
            };
            let clock = MonotonicClock::new(spin);
            let probe = Probe::start(status.cpu);
            let report = run_loop(&clock, &mut cycle, &loop_config, &AtomicBool::new(false));
            let counters = probe.finish();
            report.map(|r| (r, counters, status, cycle.late.relative_to(start)))
        })
        .map_err(AgentError::spawn("bench"))?;
    let joined = rt.join();
    done.store(true, Ordering::Relaxed);
    let Ok(result) = joined else {
        return Err(AgentError::Panicked("bench loop"));
    };
    let (report, counters, status, late_periods) = result?;
    let Ok((received, dropped)) = consumer.join() else {
        return Err(AgentError::Panicked("bench consumer"));
    };
    let mut p = phase(&report.period_error, report.skipped, counters);
    p.compute = Some(report.compute.summary());
    p.overruns = report.overruns;
    p.watchdog_trips = report.trips;
    p.late_periods = late_periods;
    Ok(LoopRound {
        report,
        phase: p,
        status,
        received,
        dropped,
    })
}

fn add_counters(a: &mut ThreadCounters, b: ThreadCounters) {
    a.minor_faults += b.minor_faults;
    a.major_faults += b.major_faults;
    a.preemptions += b.preemptions;
    a.steal_ms += b.steal_ms;
}

/// Run `rounds` alternating rounds of both phases (ABBA order), each phase on a fresh thread
/// with the same real-time request, pin, clock and spin; totals merge the rounds.
pub fn run_bench(config: BenchConfig) -> Result<BenchReport, AgentError> {
    lar_core::error::positive("seconds", config.seconds)?;
    if config.rounds == 0 || config.rounds > 1000 {
        return Err(AgentError::config(
            "rounds",
            format!("must be in 1..=1000, got {}", config.rounds),
        ));
    }
    let per_round_s = config.seconds / f64::from(config.rounds);
    let cycles = (per_round_s / config.period.as_secs_f64()).round().max(1.0) as u64;
    // Validates the period and the priority before anything runs.
    LoopConfig {
        period: config.period,
        realtime: config.realtime,
        ..LoopConfig::default()
    }
    .validate()?;

    let mut bare_total = Histogram::timing();
    let mut loop_total = Histogram::timing();
    let mut compute_total = Histogram::timing();
    let (mut bare_counters, mut loop_counters) =
        (ThreadCounters::default(), ThreadCounters::default());
    let (mut bare_skipped, mut loop_skipped, mut overruns, mut trips) = (0, 0, 0, 0);
    let (mut received, mut dropped) = (0, 0);
    let mut status: Option<RealtimeStatus> = None;
    let mut merge_status = |s: RealtimeStatus| {
        status = Some(match status {
            None => s,
            Some(a) => RealtimeStatus {
                fifo_priority: a.fifo_priority.and(s.fifo_priority),
                memory_locked: a.memory_locked && s.memory_locked,
                cpu: a.cpu.filter(|c| s.cpu == Some(*c)),
            },
        });
    };
    let mut per_round = Vec::with_capacity(config.rounds as usize);
    let start = os::monotonic_now();
    for round in 0..config.rounds {
        // ABBA: rounds 0, 3, 4, 7, … start with bare; 1, 2, 5, 6, … with the loop.
        let bare_first = matches!(round % 4, 0 | 3);
        let mut bare = None;
        let mut rt = None;
        for bare_now in [bare_first, !bare_first] {
            if bare_now {
                let (h, p, s) = run_bare_round(&config, cycles, start)?;
                bare_total.merge(&h);
                bare_skipped += p.skipped;
                add_counters(&mut bare_counters, p.counters);
                merge_status(s);
                bare = Some(p);
            } else {
                let r = run_loop_round(&config, cycles, start)?;
                loop_total.merge(&r.report.period_error);
                compute_total.merge(&r.report.compute);
                loop_skipped += r.report.skipped;
                overruns += r.report.overruns;
                trips += r.report.trips;
                received += r.received;
                dropped += r.dropped;
                add_counters(&mut loop_counters, r.phase.counters);
                merge_status(r.status);
                rt = Some(r.phase);
            }
        }
        let (Some(bare), Some(rt_loop)) = (bare, rt) else {
            return Err(AgentError::config(
                "bench",
                "a round did not run both phases",
            ));
        };
        per_round.push(RoundReport {
            round,
            first: if bare_first { "bare" } else { "loop" },
            bare,
            rt_loop,
        });
    }
    let mut rt_loop = phase(&loop_total, loop_skipped, loop_counters);
    rt_loop.compute = Some(compute_total.summary());
    rt_loop.overruns = overruns;
    rt_loop.watchdog_trips = trips;
    Ok(BenchReport {
        seconds_per_phase: config.seconds,
        rounds: config.rounds,
        period_us: config.period.as_secs_f64() * 1e6,
        spin_us: config.spin.as_secs_f64() * 1e6,
        realtime: status.unwrap_or_default(),
        consumer_cpus: config.pinning.consumer_cpus.clone(),
        bare: phase(&bare_total, bare_skipped, bare_counters),
        rt_loop,
        per_round,
        telemetry_received: received,
        telemetry_dropped: dropped,
    })
}

fn row(name: &str, p: &PhaseReport) -> String {
    let s = &p.period_error;
    let c = &p.counters;
    format!(
        "{:<12} {:>8} {:>7.0} {:>7.0} {:>8.0} {:>7.0} {:>9} {:>7} {:>6} {:>7} {:>6}\n",
        name,
        p.periods,
        s.p50_us,
        s.p99_us,
        s.p999_us,
        s.max_us,
        p.late_over_1ms,
        p.skipped,
        c.minor_faults + c.major_faults,
        c.preemptions,
        c.steal_ms
    )
}

/// An aligned table of a report: one row per phase and round, then the totals.
pub fn format_table(r: &BenchReport) -> String {
    let rt = match r.realtime.fifo_priority {
        Some(p) => format!("SCHED_FIFO {p}"),
        None => "normal scheduler".to_string(),
    };
    let pin = match r.realtime.cpu {
        Some(c) => format!(
            "measuring thread on CPU {c}, consumer on {:?}",
            r.consumer_cpus
        ),
        None => "unpinned".to_string(),
    };
    let mut out = format!(
        "agent bench: {} s per phase in {} alternating rounds, period {:.0} µs, spin {:.0} µs, \
         {rt}, mlockall {}, {pin}\n",
        r.seconds_per_phase,
        r.rounds,
        r.period_us,
        r.spin_us,
        if r.realtime.memory_locked {
            "yes"
        } else {
            "no"
        }
    );
    out.push_str(&format!(
        "{:<12} {:>8} {:>7} {:>7} {:>8} {:>7} {:>9} {:>7} {:>6} {:>7} {:>6}\n",
        "period error",
        "periods",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "≥1ms late",
        "skipped",
        "faults",
        "preempt",
        "steal"
    ));
    for rr in &r.per_round {
        let (a, b) = if rr.first == "bare" {
            (("bare", &rr.bare), ("loop", &rr.rt_loop))
        } else {
            (("loop", &rr.rt_loop), ("bare", &rr.bare))
        };
        for (name, p) in [a, b] {
            out.push_str(&row(&format!("r{} {name}", rr.round), p));
        }
    }
    out.push_str(&row("total bare", &r.bare));
    out.push_str(&row("total loop", &r.rt_loop));
    if let Some(c) = &r.rt_loop.compute {
        out.push_str(&format!(
            "{:<12} {:>8} {:>7.0} {:>7.0} {:>8.0} {:>7.0}\n",
            "loop compute", c.count, c.p50_us, c.p99_us, c.p999_us, c.max_us
        ));
    }
    let mut late: Vec<(f64, f64, &str)> = Vec::new();
    for rr in &r.per_round {
        late.extend(rr.bare.late_periods.iter().map(|&(t, l)| (t, l, "bare")));
        late.extend(rr.rt_loop.late_periods.iter().map(|&(t, l)| (t, l, "loop")));
    }
    late.sort_by(|a, b| a.0.total_cmp(&b.0));
    if !late.is_empty() {
        out.push_str("periods ≥ 1 ms late (s since start: ms late, phase):");
        for (t, l, p) in &late {
            out.push_str(&format!(" {t:.1}: {l:.1} {p};"));
        }
        out.push('\n');
    }
    out.push_str(&format!(
        "overruns {}; watchdog trips (would stop a robot): {}; telemetry received {}, dropped \
         {}\n(faults: minor+major page faults of the measuring thread; preempt: its involuntary \
         context switches; steal: host steal on its CPU, ms)\n",
        r.rt_loop.overruns, r.rt_loop.watchdog_trips, r.telemetry_received, r.telemetry_dropped
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::SimClock;

    #[test]
    fn bare_loop_on_a_simulated_clock_is_exact() {
        let clock = SimClock::new();
        let (h, skipped) = bare_loop(&clock, Duration::from_millis(1), 1000);
        assert_eq!(h.count(), 1000);
        assert_eq!(h.max(), Duration::ZERO);
        assert_eq!(skipped, 0);
        assert_eq!(clock.now(), Duration::from_secs(1));
    }

    #[test]
    fn rounds_alternate_and_totals_merge_them() {
        // A short real-time run (no assertion on any time): 4 rounds of 20 periods each.
        let report = run_bench(BenchConfig {
            seconds: 0.08,
            period: Duration::from_millis(1),
            spin: Duration::ZERO,
            realtime: RealtimeRequest {
                fifo_priority: None,
                lock_memory: false,
            },
            rounds: 4,
            pinning: Pinning::default(),
        })
        .expect("bench runs");
        let firsts: Vec<_> = report.per_round.iter().map(|r| r.first).collect();
        assert_eq!(firsts, ["bare", "loop", "loop", "bare"]);
        for r in &report.per_round {
            assert_eq!((r.bare.periods, r.rt_loop.periods), (20, 20));
        }
        assert_eq!((report.bare.periods, report.rt_loop.periods), (80, 80));
        assert_eq!(report.telemetry_received + report.telemetry_dropped, 80);
        let zero_rounds = BenchConfig {
            seconds: 1.0,
            period: Duration::from_millis(1),
            spin: Duration::ZERO,
            realtime: RealtimeRequest::default(),
            rounds: 0,
            pinning: Pinning::default(),
        };
        let Err(e) = run_bench(zero_rounds) else {
            panic!("zero rounds must be rejected")
        };
        assert_eq!(e.field(), Some("rounds"));
    }
}
