//! The real-time loop on the simulated clock: scheduling, timing histograms, overrun and
//! watchdog logic, buffers. Deterministic and faster than real time; no wall-clock assertions.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use agent::rt::buffers::{CommandRx, TelemetryTx, command_slot, telemetry};
use agent::rt::{
    Clock, Cycle, CycleOutcome, LoopConfig, LoopExit, RealtimeRequest, SimClock, Tick, TripReason,
    run_loop, spawn,
};

fn us(n: u64) -> Duration {
    Duration::from_micros(n)
}

fn config(max_cycles: u64) -> LoopConfig {
    LoopConfig {
        max_cycles: Some(max_cycles),
        realtime: RealtimeRequest {
            fifo_priority: None,
            lock_memory: false,
        },
        ..LoopConfig::default()
    }
}

/// A cycle that spends `compute(index)` of simulated time per step and records what it saw.
struct Scripted<F: Fn(u64) -> Duration + Send> {
    clock: SimClock,
    compute: F,
    ticks: Vec<Tick>,
    trip: Option<(u64, TripReason)>,
    stop_at: Option<u64>,
}

impl<F: Fn(u64) -> Duration + Send> Scripted<F> {
    fn new(clock: &SimClock, compute: F) -> Self {
        Self {
            clock: clock.clone(),
            compute,
            // Test-side bookkeeping; allocated up front like a real cycle would.
            ticks: Vec::with_capacity(20_000),
            trip: None,
            stop_at: None,
        }
    }
}

impl<F: Fn(u64) -> Duration + Send> Cycle for Scripted<F> {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        self.ticks.push(*tick);
        self.clock.advance((self.compute)(tick.index));
        if self.stop_at == Some(tick.index) {
            CycleOutcome::Stop
        } else {
            CycleOutcome::Continue
        }
    }

    fn on_trip(&mut self, tick: &Tick, reason: TripReason) {
        self.trip = Some((tick.index, reason));
    }
}

#[test]
fn ten_simulated_seconds_run_on_the_exact_1khz_grid() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |_| us(250));
    let stop = AtomicBool::new(false);
    let r = run_loop(&clock, &mut cycle, &config(10_000), &stop).expect("valid config");
    assert_eq!(r.exit, LoopExit::MaxCycles);
    assert_eq!(r.cycles, 10_000);
    assert_eq!(r.overruns, 0);
    assert_eq!(r.period_error.max(), Duration::ZERO);
    assert_eq!(r.compute.quantile(0.5), us(250));
    assert_eq!(r.compute.max(), us(250));
    for (k, t) in cycle.ticks.iter().enumerate() {
        assert_eq!(t.index, k as u64);
        assert_eq!(t.deadline, us(1000 * (k as u64 + 1)));
        assert_eq!(t.wake, t.deadline);
        assert!((t.dt_s - 1e-3).abs() < 1e-12);
        assert_eq!(t.skipped, 0);
    }
    assert_eq!(clock.now(), Duration::from_secs(10) + us(250));
}

#[test]
fn an_isolated_late_period_is_counted_skipped_and_tolerated() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |k| if k == 100 { us(1500) } else { us(100) });
    let r = run_loop(&clock, &mut cycle, &config(1000), &AtomicBool::new(false)).expect("valid");
    assert_eq!(r.exit, LoopExit::MaxCycles);
    assert_eq!(r.overruns, 1);
    assert_eq!(r.skipped, 1);
    assert_eq!(r.trips, 0);
    // Period 100 started at 101 ms and ended at 102.5 ms: 102 ms was missed, 103 ms is next.
    let next = cycle.ticks[101];
    assert_eq!(next.deadline, us(103_000));
    assert_eq!(next.skipped, 1);
    assert!((next.dt_s - 2e-3).abs() < 1e-12);
    assert_eq!(r.compute.max(), us(1500));
    assert_eq!(r.compute.count_at_or_above(Duration::from_millis(1)), 1);
}

#[test]
fn a_stalled_loop_trips_the_watchdog_and_the_cycle_is_told() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |k| if k == 500 { us(6000) } else { us(100) });
    let r = run_loop(&clock, &mut cycle, &config(10_000), &AtomicBool::new(false)).expect("valid");
    let reason = TripReason::ConsecutiveMisses { count: 6 };
    assert_eq!(r.exit, LoopExit::Tripped(reason));
    assert_eq!(cycle.trip, Some((500, reason)));
    assert_eq!(r.cycles, 501);
}

#[test]
fn frequent_isolated_misses_trip_the_rate_rule() {
    let clock = SimClock::new();
    // Every 40th period overruns by 0.2 ms: one miss each, 25 within 0.96 s.
    let mut cycle = Scripted::new(&clock, |k| if k % 40 == 39 { us(1200) } else { us(100) });
    let r = run_loop(&clock, &mut cycle, &config(10_000), &AtomicBool::new(false)).expect("valid");
    assert!(matches!(
        r.exit,
        LoopExit::Tripped(TripReason::MissRate { misses: 25, .. })
    ));
    assert_eq!(r.overruns, 25);
    assert_eq!(cycle.trip.map(|(k, _)| k), Some(25 * 40 - 1));
}

#[test]
fn the_same_misses_spread_thinner_never_trip() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |k| if k % 50 == 49 { us(1200) } else { us(100) });
    let r = run_loop(&clock, &mut cycle, &config(20_000), &AtomicBool::new(false)).expect("valid");
    assert_eq!(r.exit, LoopExit::MaxCycles);
    assert_eq!(r.overruns, 20_000 / 50);
    assert_eq!(r.trips, 0);
}

#[test]
fn the_cycle_and_the_stop_flag_end_the_loop() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |_| us(10));
    cycle.stop_at = Some(41);
    let r = run_loop(&clock, &mut cycle, &config(1000), &AtomicBool::new(false)).expect("valid");
    assert_eq!(r.exit, LoopExit::CycleStopped);
    assert_eq!(r.cycles, 42);

    let mut cycle = Scripted::new(&clock, |_| us(10));
    let r = run_loop(&clock, &mut cycle, &config(1000), &AtomicBool::new(true)).expect("valid");
    assert_eq!(r.exit, LoopExit::Stopped);
    assert_eq!(r.cycles, 0);
}

#[test]
fn invalid_configs_are_rejected_by_field() {
    let clock = SimClock::new();
    let mut cycle = Scripted::new(&clock, |_| us(10));
    let mut c = config(10);
    c.period = us(10);
    let Err(e) = run_loop(&clock, &mut cycle, &c, &AtomicBool::new(false)) else {
        panic!("a 10 µs period must be rejected")
    };
    assert_eq!(e.field(), Some("period"));
    let mut c = config(10);
    c.realtime.fifo_priority = Some(0);
    let Err(e) = run_loop(&clock, &mut cycle, &c, &AtomicBool::new(false)) else {
        panic!("priority 0 must be rejected")
    };
    assert_eq!(e.field(), Some("realtime.fifo_priority"));
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    index: u64,
    gain: f64,
}

struct Buffered {
    tx: TelemetryTx<Sample>,
    commands: CommandRx<f64>,
    gain: f64,
    thread_name: Option<String>,
}

impl Cycle for Buffered {
    fn step(&mut self, tick: &Tick) -> CycleOutcome {
        if tick.index == 0 {
            // Test-only: record where we run (a real cycle would not allocate).
            self.thread_name = std::thread::current().name().map(str::to_owned);
        }
        if let Some(g) = self.commands.take() {
            self.gain = g;
        }
        self.tx.push(Sample {
            index: tick.index,
            gain: self.gain,
        });
        CycleOutcome::Continue
    }

    fn on_trip(&mut self, _: &Tick, _: TripReason) {}
}

#[test]
fn spawned_loop_runs_on_its_named_thread_and_talks_only_through_buffers() {
    let clock = SimClock::new();
    let (tx, rx) = telemetry::<Sample>(100);
    let (cmd_tx, cmd_rx) = command_slot::<f64>();
    cmd_tx.publish(1.0);
    cmd_tx.publish(2.5); // last value wins
    let cycle = Buffered {
        tx,
        commands: cmd_rx,
        gain: 0.0,
        thread_name: None,
    };
    let handle = spawn(
        clock.clone(),
        cycle,
        config(1000),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("valid config");
    let (cycle, report) = handle.join().expect("loop thread").expect("loop ran");
    assert_eq!(report.cycles, 1000);
    assert_eq!(cycle.thread_name.as_deref(), Some("tandem-rt"));
    assert_eq!(report.realtime.fifo_priority, None);
    // Nobody drained: the first 100 samples are kept, the 900 newer ones dropped and counted.
    assert_eq!(rx.dropped(), 900);
    let got: Vec<Sample> = std::iter::from_fn(|| rx.pop()).collect();
    assert_eq!(got.len(), 100);
    assert_eq!(
        got[0],
        Sample {
            index: 0,
            gain: 2.5
        }
    );
    assert_eq!(got[99].index, 99);
    assert_eq!(clock.now(), Duration::from_secs(1));
}
