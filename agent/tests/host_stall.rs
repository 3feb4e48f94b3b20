//! No trips from host stalls (issue 10): five 60 s TOOL replays of the real `agent` binary on
//! the real clock, all at once, with two CPU-burning processes beside them on this 2-core
//! machine. The simulated robot and patient run on the agent's host, so a stall of the host
//! freezes them too (`SimConfig::max_plant_gap_s`); the deadline watchdog counts the periods
//! the *robot* lived through on a stale command (`Cycle::robot_misses`), so the stalls that
//! do happen here (counted as loop overruns in each summary) trip nothing. A real driver lives
//! through every stalled period and still trips (`rt_loop.rs`). The limits are the defaults.
//!
//! The burners are bounded (150 s by their own clock) and killed when the test ends, pass or
//! fail.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use serde_json::Value;

mod common;

use agent::drivers::sim::{SimConfig, SimDriver, SimRole};
use agent::session::Prescription;
use common::tool::tool_cycle;

/// Stops its burners on drop (a failing assertion does not leave them behind). Each burner is
/// the shell's own busy loop (`:` is a builtin, no grandchildren), so killing the child stops
/// it; `timeout` would not do here — killing `timeout` leaves its child running.
struct Burners(Vec<Child>);

impl Drop for Burners {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A CPU burner bounded twice: by the drop above and, should the test process itself be
/// killed, by its own clock (bash ends the loop after 150 s; `$SECONDS` and `((…))` are
/// builtins, so the loop spawns nothing).
fn burner() -> Child {
    Command::new("bash")
        .args([
            "-c",
            "end=$((SECONDS + 150)); while ((SECONDS < end)); do :; done",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn a CPU burner (bash)")
}

#[test]
fn five_real_clock_tool_replays_beside_two_cpu_burners_trip_nothing() {
    let burners = Burners(vec![burner(), burner()]);
    let runs: [(&str, &str); 5] = [
        ("1", "3.89,160.14,3467.36"),
        ("1", "3.0,120,2000"),
        ("1", "1.5,60,800"),
        ("2", "10.35,226,3419,2.98,49.05,386"),
        ("2", "10.35,226,3419,2.98,49.05,386"),
    ];
    let agents: Vec<(usize, Child)> = runs
        .iter()
        .enumerate()
        .map(|(i, (dof, z))| {
            let child = Command::new(env!("CARGO_BIN_EXE_agent"))
                .args([
                    "run",
                    "--role",
                    "home",
                    "--mode",
                    "tool",
                    "--dof",
                    dof,
                    "--impedance",
                    z,
                    "--seconds",
                    "60",
                    "--clock",
                    "real",
                    "--seed",
                ])
                .arg((i + 1).to_string())
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .expect("spawn agent");
            (i, child)
        })
        .collect();
    let mut failures = Vec::new();
    let mut overruns_total = 0u64;
    for (i, mut child) in agents {
        let out = child.stdout.take().expect("stdout");
        let lines: Vec<String> = BufReader::new(out).lines().map_while(Result::ok).collect();
        let status = child.wait().expect("agent exits");
        let Some(summary) = lines
            .last()
            .and_then(|l| serde_json::from_str::<Value>(l).ok())
            .filter(|v| v["event"] == "summary")
        else {
            failures.push(format!("run {i}: no summary line (exit {status})"));
            continue;
        };
        let overruns = summary["loop"]["overruns"].as_u64().unwrap_or(0);
        let max_late_us = summary["loop"]["period_error_us"]["max_us"]
            .as_f64()
            .unwrap_or(0.0);
        overruns_total += overruns;
        println!(
            "run {i} ({}-DOF {}): cycles {}, tripped {}, trips {}, overruns {overruns}, \
             latest wake {max_late_us:.0} µs, tracking max {:.4} mm, shaping share {:.4}",
            runs[i].0,
            runs[i].1,
            summary["cycles"],
            summary["tripped"],
            summary["trips"],
            summary["tracking_error_mm"]["max"]
                .as_f64()
                .unwrap_or(f64::NAN),
            summary["shaping"]["share"].as_f64().unwrap_or(f64::NAN),
        );
        if summary["tripped"] != false || summary["trips"] != 0 {
            failures.push(format!("run {i}: tripped: {}", summary["trip"]));
        }
        if summary["cycles"].as_u64().unwrap_or(0) < 55_000 {
            failures.push(format!("run {i}: only {} cycles", summary["cycles"]));
        }
        for l in &lines {
            if l.contains("\"event\":\"trip\"") {
                failures.push(format!("run {i}: {l}"));
            }
        }
    }
    drop(burners);
    println!("host stalls over the five runs: {overruns_total} overrun periods");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A 1-DOF replay of the thesis impedance on a sim world that freezes with its host for at
/// most `gap` s (`None`: it runs on through a stall, as a real robot does).
fn thesis_replay(seed: u64, gap: Option<f64>) -> agent::session::AgentCycle<SimDriver> {
    let mut sim = SimConfig::new(SimRole::Home, 1, seed, 10.0);
    sim.max_plant_gap_s = gap;
    tool_cycle(
        sim,
        Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis"),
        |_| {},
    )
}

#[test]
fn the_watchdog_counts_a_stall_in_robot_time() {
    use agent::rt::Cycle;
    use std::time::Duration;

    let cycle = |gap: Option<f64>| thesis_replay(1, gap);
    let period = Duration::from_millis(1);
    // The simulated world frozen with its host lived through 1.2 ms of a 30 ms stall: one
    // period on the last command plus 0.2 ms, no missed deadline in its time.
    assert_eq!(cycle(Some(0.0012)).robot_misses(period, 30), 0);
    assert_eq!(cycle(Some(0.0012)).robot_misses(period, 0), 0);
    // A world that may live through 3.5 ms of it missed two deadlines (as the host counts:
    // 3 periods on one command, the first its own).
    assert_eq!(cycle(Some(0.0035)).robot_misses(period, 30), 2);
    assert_eq!(cycle(Some(0.0035)).robot_misses(period, 1), 1);
    // A world that runs on (like a real robot) lived through all of it: the watchdog trips.
    assert_eq!(cycle(None).robot_misses(period, 30), 30);
}

#[test]
fn a_stall_the_robot_lived_through_trips_the_supervisor_in_the_next_cycle() {
    use agent::rt::{Cycle, Tick};
    use lar_core::safety::TripReason;
    use std::time::Duration;

    // One deadline rule: the loop only reports `skipped`; the supervisor decides.
    let run = |gap: Option<f64>| {
        let mut c = thesis_replay(2, gap);
        let period = Duration::from_millis(1);
        let mut t = Duration::ZERO;
        for k in 0..200u64 {
            // A 6 ms stall before cycle 100.
            let skipped = if k == 100 { 6 } else { 0 };
            t += period * (skipped as u32 + 1);
            c.step(&Tick {
                index: k,
                deadline: t,
                wake: t,
                period,
                dt_s: 1e-3 * (skipped as f64 + 1.0),
                skipped,
            });
            if c.is_tripped() {
                return Some((k, c.trip_event().map(|e| e.reason)));
            }
        }
        None
    };
    // A world that ran on through the stall: tripped in the cycle that learns of it.
    assert_eq!(run(None), Some((100, Some(TripReason::DeadlineMissed))));
    // The simulated world froze with its host: nothing to trip on.
    assert_eq!(run(Some(0.0012)), None);
}
