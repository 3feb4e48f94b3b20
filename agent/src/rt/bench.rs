//! `agent bench`: the loop's real-time timing next to a bare timing loop measured in the same
//! run on the same clock. Prints only; nothing here asserts a time.
//!
//! Phase `bare`: sleep to the deadline, record the wake-up lateness, nothing else. Phase `loop`:
//! the full [`run_loop`](super::run_loop) with a representative cycle (one telemetry sample pushed through the
//! lock-free queue to a consumer thread, one command slot read) and the watchdog in
//! count-and-rearm mode so that the run always completes. Both phases skip deadlines that
//! passed during a late period (the loop's policy), so their "late" counts are comparable.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use lar_core::LarError;

use super::buffers::{CommandRx, TelemetryTx, command_slot, telemetry};
use super::{
    Clock, Cycle, CycleOutcome, Histogram, LoopConfig, MonotonicClock, RealtimeRequest,
    RealtimeStatus, Summary, Tick, TripReason, WatchdogAction, apply_realtime,
};

#[derive(Debug, Clone, Copy)]
pub struct BenchConfig {
    /// Duration of each phase.
    pub seconds: f64,
    pub period: Duration,
    pub spin: Duration,
    pub realtime: RealtimeRequest,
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
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    pub seconds_per_phase: f64,
    pub period_us: f64,
    pub spin_us: f64,
    pub realtime: RealtimeStatus,
    pub bare: PhaseReport,
    #[serde(rename = "loop")]
    pub rt_loop: PhaseReport,
    /// Telemetry samples the consumer received and the queue dropped.
    pub telemetry_received: u64,
    pub telemetry_dropped: u64,
}

/// Sleep to each deadline and record the lateness, `cycles` times; the bare reference loop.
pub fn bare_loop<C: Clock + ?Sized>(clock: &C, period: Duration, cycles: u64) -> (Histogram, u64) {
    let mut h = Histogram::timing();
    let period_ns = period.as_nanos() as u64;
    let mut skipped = 0;
    let mut deadline = clock.now() + period;
    for _ in 0..cycles {
        clock.sleep_until(deadline);
        let wake = clock.now();
        h.record(wake.saturating_sub(deadline));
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
}

impl std::fmt::Debug for BenchCycle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BenchCycle")
    }
}

impl Cycle for BenchCycle {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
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

fn phase(h: &Histogram, skipped: u64) -> PhaseReport {
    PhaseReport {
        periods: h.count(),
        period_error: h.summary(),
        late_over_1ms: h.count_at_or_above(Duration::from_millis(1)),
        skipped,
        compute: None,
        overruns: 0,
        watchdog_trips: 0,
    }
}

/// Run both phases (bare first, then the loop), each on its own thread with the same real-time
/// request and clock settings.
pub fn run_bench(config: BenchConfig) -> Result<BenchReport, LarError> {
    lar_core::error::positive("seconds", config.seconds)?;
    let cycles = (config.seconds / config.period.as_secs_f64())
        .round()
        .max(1.0) as u64;
    let loop_config = LoopConfig {
        period: config.period,
        watchdog_action: WatchdogAction::CountAndRearm,
        max_cycles: Some(cycles),
        thread_name: "tandem-rt-bench".into(),
        realtime: config.realtime,
        ..LoopConfig::default()
    };
    loop_config.validate()?;

    let (period, spin, realtime) = (config.period, config.spin, config.realtime);
    let bare = std::thread::Builder::new()
        .name("tandem-bare-bench".into())
        .spawn(move || {
            let status = apply_realtime(realtime);
            let clock = MonotonicClock::new(spin);
            (bare_loop(&clock, period, cycles), status)
        })
        .map_err(|e| LarError::invalid("bench", format!("cannot spawn: {e}")))?;
    let Ok(((bare_hist, bare_skipped), status)) = bare.join() else {
        return Err(LarError::invalid("bench", "bare loop thread panicked"));
    };

    let (tx, rx) = telemetry::<Sample>(4096);
    let (cmd_tx, cmd_rx) = command_slot::<[f64; 7]>();
    let done = Arc::new(AtomicBool::new(false));
    let consumer_done = done.clone();
    let consumer = std::thread::spawn(move || {
        let mut received = 0u64;
        let mut last = 0u64;
        while !consumer_done.load(Ordering::Relaxed) {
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
    });
    let cycle = BenchCycle {
        tx,
        commands: cmd_rx,
        held: [0.0; 7],
    };
    let handle = super::spawn(
        MonotonicClock::new(spin),
        cycle,
        loop_config,
        Arc::new(AtomicBool::new(false)),
    )?;
    let joined = handle.join();
    done.store(true, Ordering::Relaxed);
    let Ok(result) = joined else {
        return Err(LarError::invalid("bench", "loop thread panicked"));
    };
    let (_, report) = result?;
    let Ok((telemetry_received, telemetry_dropped)) = consumer.join() else {
        return Err(LarError::invalid("bench", "consumer thread panicked"));
    };

    let mut rt_loop = phase(&report.period_error, report.skipped);
    rt_loop.compute = Some(report.compute.summary());
    rt_loop.overruns = report.overruns;
    rt_loop.watchdog_trips = report.trips;
    Ok(BenchReport {
        seconds_per_phase: config.seconds,
        period_us: config.period.as_secs_f64() * 1e6,
        spin_us: config.spin.as_secs_f64() * 1e6,
        realtime: RealtimeStatus {
            fifo_priority: report.realtime.fifo_priority.and(status.fifo_priority),
            memory_locked: report.realtime.memory_locked && status.memory_locked,
        },
        bare: phase(&bare_hist, bare_skipped),
        rt_loop,
        telemetry_received,
        telemetry_dropped,
    })
}

/// An aligned table of a report, one row per phase.
pub fn format_table(r: &BenchReport) -> String {
    let rt = match r.realtime.fifo_priority {
        Some(p) => format!("SCHED_FIFO {p}"),
        None => "normal scheduler".to_string(),
    };
    let mut out = format!(
        "agent bench: {} s per phase, period {:.0} µs, spin {:.0} µs, {rt}, mlockall {}\n",
        r.seconds_per_phase,
        r.period_us,
        r.spin_us,
        if r.realtime.memory_locked {
            "yes"
        } else {
            "no"
        }
    );
    out.push_str(&format!(
        "{:<14} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>9}\n",
        "period error",
        "periods",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "≥1ms late",
        "skipped",
        "overruns"
    ));
    for (name, p) in [("bare", &r.bare), ("loop", &r.rt_loop)] {
        let s = &p.period_error;
        out.push_str(&format!(
            "{:<14} {:>8} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>9} {:>8} {:>9}\n",
            name,
            p.periods,
            s.p50_us,
            s.p99_us,
            s.p999_us,
            s.max_us,
            p.late_over_1ms,
            p.skipped,
            p.overruns
        ));
    }
    if let Some(c) = &r.rt_loop.compute {
        out.push_str(&format!(
            "{:<14} {:>8} {:>9.0} {:>9.0} {:>9.0} {:>9.0}\n",
            "loop compute", c.count, c.p50_us, c.p99_us, c.p999_us, c.max_us
        ));
    }
    out.push_str(&format!(
        "watchdog trips (would stop a robot): {}; telemetry received {}, dropped {}\n",
        r.rt_loop.watchdog_trips, r.telemetry_received, r.telemetry_dropped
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
}
