//! Sequence-number window shared by the robot bridge and the TIL link: classifies each arriving
//! sequence number as fresh, reordered (late but new), duplicate or too old, and keeps the loss
//! and reordering counts. Pure bookkeeping, no I/O, no allocation.
//!
//! The 64-packet bitmap is the anti-replay window of RFC 4303 §3.4.3 (hand-written: it is a
//! dozen lines and the crates that offer it bring a whole IPsec stack).

/// How many sequence numbers below the highest one are remembered individually.
pub const WINDOW: u64 = 64;

/// Classification of one arriving sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// Higher than every number seen so far; `skipped` numbers in between have not arrived (yet).
    Fresh { skipped: u64 },
    /// Lower than the highest seen but within the window and not seen before: it arrived late.
    Reordered,
    /// Seen before (a duplicate or a replay).
    Duplicate,
    /// Below the window: cannot tell duplicate from late, so it is treated as stale.
    TooOld,
}

/// Counters over the lifetime of a [`SequenceWindow`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SequenceStats {
    pub fresh: u64,
    pub reordered: u64,
    pub duplicate: u64,
    pub too_old: u64,
    /// Sum of `skipped` over fresh arrivals (numbers jumped over when they came).
    pub skipped: u64,
}

impl SequenceStats {
    /// Numbers that were skipped and never arrived later (within the window).
    pub fn lost(&self) -> u64 {
        self.skipped.saturating_sub(self.reordered)
    }
}

/// Sliding window over a u64 sequence space (u64 so that 1 kHz traffic never wraps).
#[derive(Debug, Clone, Copy, Default)]
pub struct SequenceWindow {
    highest: Option<u64>,
    /// Bit `i` set ⇔ `highest - i` has been seen.
    seen: u64,
    stats: SequenceStats,
}

impl SequenceWindow {
    pub const fn new() -> Self {
        Self {
            highest: None,
            seen: 0,
            stats: SequenceStats {
                fresh: 0,
                reordered: 0,
                duplicate: 0,
                too_old: 0,
                skipped: 0,
            },
        }
    }

    /// Classify `seq` without recording it (to check before authenticating, say).
    pub fn classify(&self, seq: u64) -> SeqVerdict {
        let Some(h) = self.highest else {
            return SeqVerdict::Fresh { skipped: 0 };
        };
        if seq > h {
            return SeqVerdict::Fresh {
                skipped: seq - h - 1,
            };
        }
        let back = h - seq;
        if back >= WINDOW {
            SeqVerdict::TooOld
        } else if self.seen & (1u64 << back) != 0 {
            SeqVerdict::Duplicate
        } else {
            SeqVerdict::Reordered
        }
    }

    /// Classify and record `seq`.
    pub fn observe(&mut self, seq: u64) -> SeqVerdict {
        let verdict = self.classify(seq);
        match verdict {
            SeqVerdict::Fresh { skipped } => {
                let shift = match self.highest {
                    Some(h) => seq - h,
                    None => WINDOW,
                };
                self.seen = if shift >= WINDOW {
                    0
                } else {
                    self.seen << shift
                };
                self.seen |= 1;
                self.highest = Some(seq);
                self.stats.fresh += 1;
                self.stats.skipped += skipped;
            }
            SeqVerdict::Reordered => {
                if let Some(h) = self.highest {
                    self.seen |= 1u64 << (h - seq);
                }
                self.stats.reordered += 1;
            }
            SeqVerdict::Duplicate => self.stats.duplicate += 1,
            SeqVerdict::TooOld => self.stats.too_old += 1,
        }
        verdict
    }

    /// Highest sequence number seen, if any.
    pub fn highest(&self) -> Option<u64> {
        self.highest
    }

    pub fn stats(&self) -> SequenceStats {
        self.stats
    }

    /// Forget the window (but keep the counters), e.g. after the peer restarted its sequence.
    pub fn resync(&mut self) {
        self.highest = None;
        self.seen = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_stream_has_no_loss() {
        let mut w = SequenceWindow::new();
        for s in 0..1000 {
            assert_eq!(w.observe(s), SeqVerdict::Fresh { skipped: 0 });
        }
        assert_eq!(w.stats().fresh, 1000);
        assert_eq!(w.stats().lost(), 0);
    }

    #[test]
    fn gap_counts_loss_and_late_arrival_repays_it() {
        let mut w = SequenceWindow::new();
        w.observe(0);
        assert_eq!(w.observe(4), SeqVerdict::Fresh { skipped: 3 });
        assert_eq!(w.stats().lost(), 3);
        assert_eq!(w.observe(2), SeqVerdict::Reordered);
        assert_eq!(w.stats().lost(), 2);
        assert_eq!(w.observe(2), SeqVerdict::Duplicate);
        assert_eq!(w.observe(4), SeqVerdict::Duplicate);
        assert_eq!(w.stats().reordered, 1);
        assert_eq!(w.stats().duplicate, 2);
    }

    #[test]
    fn numbers_below_the_window_are_too_old() {
        let mut w = SequenceWindow::new();
        w.observe(10);
        w.observe(10 + WINDOW);
        assert_eq!(w.observe(10), SeqVerdict::TooOld);
        assert_eq!(w.observe(11), SeqVerdict::Reordered);
        // A jump larger than the window forgets everything below it.
        w.observe(10_000);
        assert_eq!(w.observe(10_000 - 1), SeqVerdict::Reordered);
        assert_eq!(w.observe(10 + WINDOW), SeqVerdict::TooOld);
    }

    #[test]
    fn resync_accepts_a_restarted_peer() {
        let mut w = SequenceWindow::new();
        w.observe(500);
        assert_eq!(w.observe(0), SeqVerdict::TooOld);
        w.resync();
        assert_eq!(w.observe(0), SeqVerdict::Fresh { skipped: 0 });
        assert_eq!(w.stats().too_old, 1);
    }
}
