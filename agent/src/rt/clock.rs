//! The loop's injectable clock: [`MonotonicClock`] for real time, [`SimClock`] for tests and
//! simulations (sleeping advances it instantly, so a simulated hour takes milliseconds and every
//! run is identical).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use super::os;

/// A monotonic time source the loop sleeps on. Times are offsets from the clock's own epoch.
pub trait Clock: Send + Sync {
    fn now(&self) -> Duration;
    /// Return once `now() >= deadline` (immediately if it already is).
    fn sleep_until(&self, deadline: Duration);
}

/// `CLOCK_MONOTONIC` with absolute-deadline sleep (`clock_nanosleep(TIMER_ABSTIME)`) and an
/// optional final busy-wait of `spin` before each deadline, which trades CPU for wake-up jitter.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: Duration,
    spin: Duration,
}

impl MonotonicClock {
    pub fn new(spin: Duration) -> Self {
        Self {
            epoch: os::monotonic_now(),
            spin,
        }
    }

    pub fn spin(&self) -> Duration {
        self.spin
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new(Duration::ZERO)
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        os::monotonic_now().saturating_sub(self.epoch)
    }

    fn sleep_until(&self, deadline: Duration) {
        let abs = self.epoch + deadline;
        if self.spin.is_zero() {
            os::sleep_until_monotonic(abs);
            return;
        }
        os::sleep_until_monotonic(abs.saturating_sub(self.spin));
        while os::monotonic_now() < abs {
            std::hint::spin_loop();
        }
    }
}

/// Simulated time, shared by clones: `sleep_until` jumps to the deadline, [`SimClock::advance`]
/// models time spent computing. Starts at zero.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    ns: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// Move time forward by `d` (e.g. inside a `Cycle::step` to simulate a slow computation).
    pub fn advance(&self, d: Duration) {
        self.ns.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }

    /// Set the time to `t` if that is later than now (time never goes back).
    pub fn advance_to(&self, t: Duration) {
        self.ns.fetch_max(t.as_nanos() as u64, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.ns.load(Ordering::SeqCst))
    }

    fn sleep_until(&self, deadline: Duration) {
        self.advance_to(deadline);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_sleeps_instantly_and_never_goes_back() {
        let c = SimClock::new();
        let shared = c.clone();
        c.sleep_until(Duration::from_millis(5));
        assert_eq!(shared.now(), Duration::from_millis(5));
        c.sleep_until(Duration::from_millis(2));
        assert_eq!(c.now(), Duration::from_millis(5));
        shared.advance(Duration::from_micros(250));
        assert_eq!(c.now(), Duration::from_micros(5250));
    }

    #[test]
    fn monotonic_clock_reaches_its_deadline() {
        // Logic only: after sleep_until the clock is at or past the deadline.
        for spin in [Duration::ZERO, Duration::from_micros(50)] {
            let c = MonotonicClock::new(spin);
            let deadline = c.now() + Duration::from_micros(300);
            c.sleep_until(deadline);
            assert!(c.now() >= deadline);
        }
    }
}
