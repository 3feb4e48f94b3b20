//! Deadline watchdog: tells an isolated late period (tolerated) from a stalled or overloaded
//! loop (trip). Two independent rules, both configurable: `max_consecutive` missed deadlines in
//! a row, or `max_in_window` missed deadlines within any sliding `window`. Trips latch until
//! [`DeadlineWatchdog::reset`]. Allocation happens once, in [`DeadlineWatchdog::new`].

use std::fmt;
use std::time::Duration;

use crate::error::AgentError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WatchdogConfig {
    /// Trip after this many missed deadlines in a row (default 5).
    pub max_consecutive: u32,
    /// Trip after this many missed deadlines within `window` (default 25).
    pub max_in_window: u32,
    /// Sliding window of the rate rule (default 1 s).
    pub window: Duration,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            max_consecutive: 5,
            max_in_window: 25,
            window: Duration::from_secs(1),
        }
    }
}

impl WatchdogConfig {
    pub fn validate(&self) -> Result<(), AgentError> {
        if self.max_consecutive == 0 {
            return Err(AgentError::config(
                "watchdog.max_consecutive",
                "must be >= 1",
            ));
        }
        if self.max_in_window == 0 || self.max_in_window > 100_000 {
            return Err(AgentError::config(
                "watchdog.max_in_window",
                format!("must be in 1..=100000, got {}", self.max_in_window),
            ));
        }
        if self.window.is_zero() {
            return Err(AgentError::config("watchdog.window", "must be > 0"));
        }
        Ok(())
    }
}

/// Why the watchdog tripped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum TripReason {
    /// `count` deadlines missed in a row: the loop is stalled.
    ConsecutiveMisses { count: u64 },
    /// `misses` deadlines missed within `window`: the loop is overloaded.
    MissRate { misses: u32, window: Duration },
}

impl fmt::Display for TripReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ConsecutiveMisses { count } => {
                write!(f, "{count} consecutive deadlines missed (loop stalled)")
            }
            Self::MissRate { misses, window } => write!(
                f,
                "{misses} deadlines missed within {} ms (loop overloaded)",
                window.as_millis()
            ),
        }
    }
}

#[derive(Debug, Clone)]
pub struct DeadlineWatchdog {
    config: WatchdogConfig,
    consecutive: u64,
    /// Ring of the times of the most recent `max_in_window` misses.
    ring: Box<[Duration]>,
    head: usize,
    filled: usize,
    total_misses: u64,
    tripped: Option<TripReason>,
}

impl DeadlineWatchdog {
    pub fn new(config: WatchdogConfig) -> Result<Self, AgentError> {
        config.validate()?;
        Ok(Self {
            config,
            consecutive: 0,
            ring: vec![Duration::ZERO; config.max_in_window as usize].into_boxed_slice(),
            head: 0,
            filled: 0,
            total_misses: 0,
            tripped: None,
        })
    }

    pub fn config(&self) -> WatchdogConfig {
        self.config
    }

    /// Report one completed period at time `now` that missed `misses` deadlines (0 = on time).
    /// Returns the trip reason the first time a rule is broken (and `Some` again on every call
    /// until [`reset`](Self::reset)).
    pub fn observe(&mut self, now: Duration, misses: u64) -> Option<TripReason> {
        if self.tripped.is_some() {
            return self.tripped;
        }
        if misses == 0 {
            self.consecutive = 0;
            return None;
        }
        self.consecutive += misses;
        self.total_misses += misses;
        let cap = self.ring.len();
        for _ in 0..misses.min(cap as u64) {
            self.ring[self.head] = now;
            self.head = (self.head + 1) % cap;
            self.filled = (self.filled + 1).min(cap);
        }
        if self.consecutive >= self.config.max_consecutive as u64 {
            self.tripped = Some(TripReason::ConsecutiveMisses {
                count: self.consecutive,
            });
        } else if self.filled == cap {
            // `head` now points at the oldest of the last `cap` misses.
            let oldest = self.ring[self.head];
            if now.saturating_sub(oldest) < self.config.window {
                self.tripped = Some(TripReason::MissRate {
                    misses: self.config.max_in_window,
                    window: self.config.window,
                });
            }
        }
        self.tripped
    }

    pub fn tripped(&self) -> Option<TripReason> {
        self.tripped
    }

    pub fn total_misses(&self) -> u64 {
        self.total_misses
    }

    /// Clear the latch and the history (after the operator re-arms).
    pub fn reset(&mut self) {
        self.consecutive = 0;
        self.head = 0;
        self.filled = 0;
        self.tripped = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn wd() -> DeadlineWatchdog {
        DeadlineWatchdog::new(WatchdogConfig::default()).expect("default config is valid")
    }

    #[test]
    fn isolated_late_periods_do_not_trip() {
        let mut w = wd();
        // One miss every 50 ms for 10 s: 20 per second, never 5 in a row.
        for t in 0..10_000u64 {
            let misses = u64::from(t % 50 == 0);
            assert_eq!(w.observe(ms(t), misses), None, "t = {t} ms");
        }
        assert_eq!(w.total_misses(), 200);
    }

    #[test]
    fn four_in_a_row_is_tolerated_five_trips() {
        let mut w = wd();
        for t in 0..4 {
            assert_eq!(w.observe(ms(t), 1), None);
        }
        assert_eq!(w.observe(ms(4), 0), None);
        for t in 5..9 {
            assert_eq!(w.observe(ms(t), 1), None);
        }
        assert_eq!(
            w.observe(ms(9), 1),
            Some(TripReason::ConsecutiveMisses { count: 5 })
        );
        // Latched.
        assert!(w.observe(ms(10), 0).is_some());
        w.reset();
        assert_eq!(w.observe(ms(11), 0), None);
    }

    #[test]
    fn one_long_stall_trips_as_consecutive() {
        let mut w = wd();
        assert_eq!(
            w.observe(ms(40), 30),
            Some(TripReason::ConsecutiveMisses { count: 30 })
        );
    }

    #[test]
    fn twenty_five_scattered_misses_within_a_second_trip_the_rate_rule() {
        let mut w = wd();
        let mut tripped = None;
        for k in 0..25u64 {
            // A miss every 30 ms (pairs separated by on-time periods).
            assert_eq!(tripped, None);
            tripped = w.observe(ms(30 * k), 1);
            if tripped.is_none() {
                assert_eq!(w.observe(ms(30 * k + 1), 0), None);
            }
        }
        assert_eq!(
            tripped,
            Some(TripReason::MissRate {
                misses: 25,
                window: Duration::from_secs(1)
            })
        );
    }

    #[test]
    fn invalid_configs_are_named() {
        let bad = WatchdogConfig {
            max_consecutive: 0,
            ..WatchdogConfig::default()
        };
        let Err(e) = DeadlineWatchdog::new(bad) else {
            panic!("zero consecutive must be rejected")
        };
        assert_eq!(e.field(), Some("watchdog.max_consecutive"));
        let bad = WatchdogConfig {
            window: Duration::ZERO,
            ..WatchdogConfig::default()
        };
        assert!(DeadlineWatchdog::new(bad).is_err());
    }
}
