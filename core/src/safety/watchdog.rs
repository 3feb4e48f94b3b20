//! Time-based watchdogs with explicit time input (no clock reads): silent teleoperation peer,
//! stale sensor samples, missed loop deadlines (consecutive and per rolling second). This is the
//! agent's one deadline watchdog: the 1 kHz loop only measures (`Tick::skipped`), the cycle
//! turns that into the periods the robot lived through and feeds them here through
//! [`super::SensorSnapshot::missed_deadlines`].

use serde::{Deserialize, Serialize};

use super::trip::TripReason;
use crate::error::{LarError, Result, positive};

/// The rolling second of the miss-rate rule is kept as this many buckets of 10 ms (fixed
/// memory for any `max_missed_per_s`; a miss leaves the window within 10 ms of its second).
pub const MISS_BUCKETS: usize = 100;
const BUCKET_S: f64 = 1.0 / MISS_BUCKETS as f64;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WatchdogConfig {
    /// Trip when the peer's last packet is older than this (s). 50 ms = 50 loop cycles.
    pub peer_timeout_s: f64,
    /// Trip when an encoder or force sample is older than this (s). 5 ms = 5 cycles.
    pub sensor_timeout_s: f64,
    /// Trip at this many consecutive missed deadlines (periods the robot lived through on a
    /// stale command; default 5).
    pub max_consecutive_missed: u32,
    /// Trip when more than this many deadlines were missed within the last second (default 25).
    pub max_missed_per_s: u32,
}

impl WatchdogConfig {
    pub const DEFAULT: Self = Self {
        peer_timeout_s: 0.05,
        sensor_timeout_s: 0.005,
        max_consecutive_missed: 5,
        max_missed_per_s: 25,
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
        if self.max_missed_per_s == 0 {
            return Err(LarError::invalid(
                "watchdog.max_missed_per_s",
                "must be >= 1",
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
    /// Per 10 ms bucket: its index `floor(t / 10 ms)` and the misses counted in it.
    bucket_ids: [i64; MISS_BUCKETS],
    bucket_counts: [u32; MISS_BUCKETS],
}

impl Watchdog {
    pub fn new(config: WatchdogConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            consecutive: 0,
            bucket_ids: [i64::MIN; MISS_BUCKETS],
            bucket_counts: [0; MISS_BUCKETS],
        })
    }

    pub fn reset(&mut self) {
        self.consecutive = 0;
        self.bucket_ids = [i64::MIN; MISS_BUCKETS];
        self.bucket_counts = [0; MISS_BUCKETS];
    }

    fn bucket(now_s: f64) -> i64 {
        (now_s / BUCKET_S).floor() as i64
    }

    /// Misses within the rolling second ending at `now_s` (10 ms buckets).
    pub fn misses_last_second(&self, now_s: f64) -> u32 {
        let now = Self::bucket(now_s);
        let mut n = 0u32;
        for (id, count) in self.bucket_ids.iter().zip(&self.bucket_counts) {
            if *id > now - MISS_BUCKETS as i64 && *id <= now {
                n = n.saturating_add(*count);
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
        missed_deadlines: u32,
    ) -> Option<WatchdogFault> {
        let c = self.config;
        if missed_deadlines > 0 {
            self.consecutive = self.consecutive.saturating_add(missed_deadlines);
            let id = Self::bucket(now_s);
            let slot = id.rem_euclid(MISS_BUCKETS as i64) as usize;
            if self.bucket_ids[slot] != id {
                self.bucket_ids[slot] = id;
                self.bucket_counts[slot] = 0;
            }
            self.bucket_counts[slot] = self.bucket_counts[slot].saturating_add(missed_deadlines);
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
        // A miss every 30 ms: 33 per second > 25, never 5 in a row.
        let mut tripped_at = None;
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            if let Some((r, _, _)) = w.check(t, t, t, None, u32::from(k % 30 == 0)) {
                assert_eq!(r, TripReason::DeadlineMissRate);
                tripped_at = Some(k);
                break;
            }
        }
        // The 26th miss within a second is at k = 750.
        assert_eq!(tripped_at, Some(750));
        // A miss every 50 ms (20 a second) never trips.
        let mut w = Watchdog::new(WatchdogConfig::DEFAULT).expect("valid");
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            assert!(
                w.check(t, t, t, None, u32::from(k % 50 == 0)).is_none(),
                "{k}"
            );
        }
        // Any rate bound is representable (fixed memory).
        assert!(
            Watchdog::new(WatchdogConfig {
                max_missed_per_s: 100_000,
                ..WatchdogConfig::DEFAULT
            })
            .is_ok()
        );
        assert!(
            Watchdog::new(WatchdogConfig {
                max_missed_per_s: 0,
                ..WatchdogConfig::DEFAULT
            })
            .is_err()
        );
    }
}
