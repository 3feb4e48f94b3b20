//! Time-based watchdogs with explicit time input (no clock reads): silent teleoperation peer,
//! stale sensor samples, missed loop deadlines (consecutive and per rolling second).

use serde::{Deserialize, Serialize};

use super::trip::TripReason;
use crate::error::{LarError, Result, positive};

/// Capacity of the rolling miss-time ring; `max_missed_per_s` must be below it.
pub const MISS_RING: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WatchdogConfig {
    /// Trip when the peer's last packet is older than this (s). 50 ms = 50 loop cycles.
    pub peer_timeout_s: f64,
    /// Trip when an encoder or force sample is older than this (s). 5 ms = 5 cycles.
    pub sensor_timeout_s: f64,
    /// Trip at this many consecutive missed deadlines.
    pub max_consecutive_missed: u32,
    /// Trip when more than this many deadlines were missed within the last second.
    pub max_missed_per_s: u32,
}

impl WatchdogConfig {
    pub const DEFAULT: Self = Self {
        peer_timeout_s: 0.05,
        sensor_timeout_s: 0.005,
        max_consecutive_missed: 3,
        max_missed_per_s: 20,
    };

    /// Errors name `watchdog.<field>`.
    pub fn validate(&self) -> Result<()> {
        positive("watchdog.peer_timeout_s", self.peer_timeout_s)?;
        positive("watchdog.sensor_timeout_s", self.sensor_timeout_s)?;
        if self.max_consecutive_missed == 0 {
            return Err(LarError::invalid(
                "watchdog.max_consecutive_missed",
                "must be >= 1",
            ));
        }
        if self.max_missed_per_s as usize >= MISS_RING || self.max_missed_per_s == 0 {
            return Err(LarError::invalid(
                "watchdog.max_missed_per_s",
                format!("must be in 1..{MISS_RING}, got {}", self.max_missed_per_s),
            ));
        }
        Ok(())
    }
}

/// A detected watchdog fault: reason, offending value, limit.
pub type WatchdogFault = (TripReason, f64, f64);

/// Watchdog state. `Copy`-sized, no heap.
#[derive(Debug, Clone, PartialEq)]
pub struct Watchdog {
    pub config: WatchdogConfig,
    consecutive: u32,
    miss_times_s: [f64; MISS_RING],
    head: usize,
    len: usize,
}

impl Watchdog {
    pub fn new(config: WatchdogConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            consecutive: 0,
            miss_times_s: [0.0; MISS_RING],
            head: 0,
            len: 0,
        })
    }

    pub fn reset(&mut self) {
        self.consecutive = 0;
        self.len = 0;
        self.head = 0;
    }

    /// Misses within `(now_s − 1, now_s]`.
    pub fn misses_last_second(&self, now_s: f64) -> u32 {
        let mut n = 0;
        for i in 0..self.len {
            let idx = (self.head + MISS_RING - 1 - i) % MISS_RING;
            if self.miss_times_s[idx] > now_s - 1.0 {
                n += 1;
            }
        }
        n
    }

    /// One cycle. Returns the first fault found (stale sensor, silent peer, consecutive
    /// misses, miss rate), or `None`.
    pub fn check(
        &mut self,
        now_s: f64,
        encoder_time_s: f64,
        force_time_s: f64,
        peer_last_heard_s: Option<f64>,
        deadline_missed: bool,
    ) -> Option<WatchdogFault> {
        let c = self.config;
        if deadline_missed {
            self.consecutive += 1;
            self.miss_times_s[self.head] = now_s;
            self.head = (self.head + 1) % MISS_RING;
            self.len = (self.len + 1).min(MISS_RING);
        } else {
            self.consecutive = 0;
        }
        let age = (now_s - encoder_time_s).max(now_s - force_time_s);
        if age > c.sensor_timeout_s {
            return Some((TripReason::SensorStale, age, c.sensor_timeout_s));
        }
        if let Some(t) = peer_last_heard_s {
            let silent = now_s - t;
            if silent > c.peer_timeout_s {
                return Some((TripReason::PeerSilent, silent, c.peer_timeout_s));
            }
        }
        if self.consecutive >= c.max_consecutive_missed {
            return Some((
                TripReason::DeadlineMissed,
                f64::from(self.consecutive),
                f64::from(c.max_consecutive_missed),
            ));
        }
        let per_s = self.misses_last_second(now_s);
        if per_s > c.max_missed_per_s {
            return Some((
                TripReason::DeadlineMissRate,
                f64::from(per_s),
                f64::from(c.max_missed_per_s),
            ));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn miss_rate_counts_a_rolling_second() {
        let mut w = Watchdog::new(WatchdogConfig::DEFAULT).expect("valid");
        // A miss every 40 ms: 25 per second > 20, never 3 in a row.
        let mut tripped_at = None;
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            if let Some((r, _, _)) = w.check(t, t, t, None, k % 40 == 0) {
                assert_eq!(r, TripReason::DeadlineMissRate);
                tripped_at = Some(k);
                break;
            }
        }
        // The 21st miss within a second is at k = 800.
        assert_eq!(tripped_at, Some(800));
        assert!(
            Watchdog::new(WatchdogConfig {
                max_missed_per_s: 64,
                ..WatchdogConfig::DEFAULT
            })
            .is_err()
        );
    }
}
