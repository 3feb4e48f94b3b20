//! What the link does when the peer's stream stops: a state machine with explicit time input
//! (the loop clock), so it is tested on the simulated clock.
//!
//! ```text
//! AwaitingPeer ──packet──▶ Live ──silent > hold_after──▶ Holding ──silent > safe_after──▶ SafeState
//!                           ▲                               │                               │
//!                           └──────────packet───────────────┘            (latched; rearm() ─▶ AwaitingPeer)
//! Live/Holding ──peer flags SAFE_STATE──▶ SafeState
//! ```
//! While `Holding`, the consumer keeps using the last received value (zero-order hold); in
//! `SafeState` it must command the robot's safe state. `SafeState` latches: a reappearing peer
//! does not restart motion by itself — someone must call [`LossMonitor::rearm`].

use std::time::Duration;

use crate::error::AgentError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LossPolicy {
    /// Silence longer than this means packets are being lost: hold the last value (default 3 ms,
    /// i.e. 2 missed 1 kHz packets tolerated as jitter).
    pub hold_after: Duration,
    /// Silence longer than this ends the hold: safe state (default 50 ms).
    pub safe_after: Duration,
}

impl Default for LossPolicy {
    fn default() -> Self {
        Self {
            hold_after: Duration::from_millis(3),
            safe_after: Duration::from_millis(50),
        }
    }
}

impl LossPolicy {
    pub fn validate(&self) -> Result<(), AgentError> {
        if self.hold_after.is_zero() {
            return Err(AgentError::config("loss.hold_after", "must be > 0"));
        }
        if self.safe_after <= self.hold_after {
            return Err(AgentError::config(
                "loss.safe_after",
                format!(
                    "must be > hold_after ({} µs), got {} µs",
                    self.hold_after.as_micros(),
                    self.safe_after.as_micros()
                ),
            ));
        }
        Ok(())
    }
}

/// Why the link asked for the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum SafeReason {
    /// No valid packet for `silent_for`.
    PeerSilent { silent_for: Duration },
    /// The peer flagged its own safe state.
    PeerRequested,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum LinkState {
    /// No valid packet yet since start or rearm. Not safe to drive.
    AwaitingPeer,
    /// Packets arriving on time.
    Live,
    /// Packets missing since `since`: hold the last value.
    Holding { since: Duration },
    /// Latched until rearm.
    SafeState { reason: SafeReason, at: Duration },
}

impl LinkState {
    /// Whether the consumer may use the peer's (possibly held) value to drive the robot.
    pub fn may_drive(&self) -> bool {
        matches!(self, Self::Live | Self::Holding { .. })
    }
}

#[derive(Debug, Clone, Copy)]
pub struct LossMonitor {
    policy: LossPolicy,
    state: LinkState,
    last_rx: Option<Duration>,
    holds: u64,
    safe_trips: u64,
}

impl LossMonitor {
    pub fn new(policy: LossPolicy) -> Result<Self, AgentError> {
        policy.validate()?;
        Ok(Self {
            policy,
            state: LinkState::AwaitingPeer,
            last_rx: None,
            holds: 0,
            safe_trips: 0,
        })
    }

    pub fn policy(&self) -> LossPolicy {
        self.policy
    }

    /// A valid, fresh packet arrived at `now`; `peer_safe` is its SAFE_STATE flag.
    pub fn on_packet(&mut self, now: Duration, peer_safe: bool) {
        self.last_rx = Some(now);
        if matches!(self.state, LinkState::SafeState { .. }) {
            return;
        }
        if peer_safe {
            self.enter_safe(SafeReason::PeerRequested, now);
        } else {
            self.state = LinkState::Live;
        }
    }

    fn enter_safe(&mut self, reason: SafeReason, at: Duration) {
        self.state = LinkState::SafeState { reason, at };
        self.safe_trips += 1;
    }

    /// Advance to `now` and return the state.
    pub fn update(&mut self, now: Duration) -> LinkState {
        let Some(last) = self.last_rx else {
            return self.state;
        };
        let silent = now.saturating_sub(last);
        match self.state {
            LinkState::Live if silent > self.policy.safe_after => {
                self.enter_safe(SafeReason::PeerSilent { silent_for: silent }, now);
            }
            LinkState::Live if silent > self.policy.hold_after => {
                self.holds += 1;
                self.state = LinkState::Holding { since: last };
            }
            LinkState::Holding { .. } if silent > self.policy.safe_after => {
                self.enter_safe(SafeReason::PeerSilent { silent_for: silent }, now);
            }
            _ => {}
        }
        self.state
    }

    pub fn state(&self) -> LinkState {
        self.state
    }

    /// Leave a latched safe state; the next valid packet makes the link live again.
    pub fn rearm(&mut self) {
        self.state = LinkState::AwaitingPeer;
        self.last_rx = None;
    }

    /// Hold episodes entered.
    pub fn holds(&self) -> u64 {
        self.holds
    }

    /// Safe-state entries.
    pub fn safe_trips(&self) -> u64 {
        self.safe_trips
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::{Clock, SimClock};

    fn us(n: u64) -> Duration {
        Duration::from_micros(n)
    }

    fn monitor() -> LossMonitor {
        LossMonitor::new(LossPolicy::default()).expect("default policy is valid")
    }

    #[test]
    fn on_time_packets_stay_live_and_jitter_is_tolerated() {
        let clock = SimClock::new();
        let mut m = monitor();
        assert_eq!(m.update(clock.now()), LinkState::AwaitingPeer);
        for k in 1..=1000u64 {
            // Every 1 ms, with every 7th packet 2.9 ms late (under hold_after).
            let jitter = if k % 7 == 0 { us(2900) } else { Duration::ZERO };
            clock.sleep_until(us(1000 * k) + jitter);
            m.on_packet(clock.now(), false);
            assert_eq!(m.update(clock.now()), LinkState::Live);
            clock.advance(us(2999));
            assert_eq!(m.update(clock.now()), LinkState::Live);
        }
        assert_eq!(m.holds(), 0);
    }

    #[test]
    fn loss_holds_then_signals_safe_state_after_n_ms() {
        let clock = SimClock::new();
        let mut m = monitor();
        m.on_packet(clock.now(), false);
        clock.advance(us(3000));
        assert_eq!(m.update(clock.now()), LinkState::Live);
        clock.advance(us(1));
        assert_eq!(
            m.update(clock.now()),
            LinkState::Holding {
                since: Duration::ZERO
            }
        );
        assert!(m.state().may_drive());
        clock.sleep_until(us(50_000));
        assert!(matches!(m.update(clock.now()), LinkState::Holding { .. }));
        clock.advance(us(1));
        assert_eq!(
            m.update(clock.now()),
            LinkState::SafeState {
                reason: SafeReason::PeerSilent {
                    silent_for: us(50_001)
                },
                at: us(50_001)
            }
        );
        assert!(!m.state().may_drive());
    }

    #[test]
    fn a_packet_during_hold_resumes_but_safe_state_latches() {
        let clock = SimClock::new();
        let mut m = monitor();
        m.on_packet(clock.now(), false);
        clock.advance(us(10_000));
        assert!(matches!(m.update(clock.now()), LinkState::Holding { .. }));
        m.on_packet(clock.now(), false);
        assert_eq!(m.update(clock.now()), LinkState::Live);
        assert_eq!(m.holds(), 1);

        clock.advance(us(60_000));
        // One big jump straight from Live past safe_after.
        assert!(matches!(m.update(clock.now()), LinkState::SafeState { .. }));
        m.on_packet(clock.now(), false);
        assert!(matches!(m.update(clock.now()), LinkState::SafeState { .. }));
        m.rearm();
        assert_eq!(m.update(clock.now()), LinkState::AwaitingPeer);
        m.on_packet(clock.now(), false);
        assert_eq!(m.update(clock.now()), LinkState::Live);
        assert_eq!(m.safe_trips(), 1);
    }

    #[test]
    fn peer_requested_safe_state_is_immediate() {
        let mut m = monitor();
        m.on_packet(us(0), false);
        m.on_packet(us(1000), true);
        assert_eq!(
            m.update(us(1000)),
            LinkState::SafeState {
                reason: SafeReason::PeerRequested,
                at: us(1000)
            }
        );
    }

    #[test]
    fn policy_is_validated() {
        let bad = LossPolicy {
            hold_after: us(5000),
            safe_after: us(5000),
        };
        let Err(e) = LossMonitor::new(bad) else {
            panic!("safe_after == hold_after must be rejected")
        };
        assert_eq!(e.field(), Some("loss.safe_after"));
    }
}
