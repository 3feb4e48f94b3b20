//! The only way the 1 kHz loop talks to the rest of the agent: bounded, lock-free queues from
//! `crossbeam-queue` (`ArrayQueue`, allocated once at construction). Values must be `Copy` so
//! nothing is ever freed on the loop's thread.
//!
//! Policies when full:
//! - **Telemetry** (loop → async, [`telemetry`]): *drop newest and count*. The loop never waits;
//!   the consumer sees the gap in the drop counter (and in the sample sequence numbers).
//! - **Commands** (async → loop, [`command_slot`]): *last value wins*. A one-slot queue where a
//!   new command displaces an unread one; the loop reads at most one, always the newest.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crossbeam_queue::ArrayQueue;

#[derive(Debug)]
struct Telemetry<T> {
    queue: ArrayQueue<T>,
    pushed: AtomicU64,
    dropped: AtomicU64,
}

/// Loop side of a telemetry queue.
#[derive(Debug)]
pub struct TelemetryTx<T> {
    shared: Arc<Telemetry<T>>,
}

/// Consumer side of a telemetry queue.
#[derive(Debug, Clone)]
pub struct TelemetryRx<T> {
    shared: Arc<Telemetry<T>>,
}

/// A telemetry queue holding at most `capacity` (≥ 1) unread samples.
pub fn telemetry<T: Copy + Send>(capacity: usize) -> (TelemetryTx<T>, TelemetryRx<T>) {
    let shared = Arc::new(Telemetry {
        queue: ArrayQueue::new(capacity.max(1)),
        pushed: AtomicU64::new(0),
        dropped: AtomicU64::new(0),
    });
    (
        TelemetryTx {
            shared: shared.clone(),
        },
        TelemetryRx { shared },
    )
}

impl<T: Copy + Send> TelemetryTx<T> {
    /// Enqueue `v`; when full, drop it, count it and return `false`. Never blocks.
    pub fn push(&self, v: T) -> bool {
        self.shared.pushed.fetch_add(1, Ordering::Relaxed);
        if self.shared.queue.push(v).is_ok() {
            true
        } else {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }
}

impl<T: Copy + Send> TelemetryRx<T> {
    pub fn pop(&self) -> Option<T> {
        self.shared.queue.pop()
    }

    /// Samples dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Samples offered by the loop (delivered + dropped).
    pub fn pushed(&self) -> u64 {
        self.shared.pushed.load(Ordering::Relaxed)
    }

    pub fn len(&self) -> usize {
        self.shared.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.shared.queue.is_empty()
    }
}

#[derive(Debug)]
struct Slot<T> {
    queue: ArrayQueue<T>,
    superseded: AtomicU64,
}

/// Async side of a command slot.
#[derive(Debug, Clone)]
pub struct CommandTx<T> {
    shared: Arc<Slot<T>>,
}

/// Loop side of a command slot.
#[derive(Debug)]
pub struct CommandRx<T> {
    shared: Arc<Slot<T>>,
}

/// A last-value-wins slot for commands to the loop.
pub fn command_slot<T: Copy + Send>() -> (CommandTx<T>, CommandRx<T>) {
    let shared = Arc::new(Slot {
        queue: ArrayQueue::new(1),
        superseded: AtomicU64::new(0),
    });
    (
        CommandTx {
            shared: shared.clone(),
        },
        CommandRx { shared },
    )
}

impl<T: Copy + Send> CommandTx<T> {
    /// Publish `v`, displacing an unread older command (returns `true` if one was displaced).
    pub fn publish(&self, v: T) -> bool {
        let displaced = self.shared.queue.force_push(v).is_some();
        if displaced {
            self.shared.superseded.fetch_add(1, Ordering::Relaxed);
        }
        displaced
    }

    /// Commands overwritten before the loop read them.
    pub fn superseded(&self) -> u64 {
        self.shared.superseded.load(Ordering::Relaxed)
    }
}

impl<T: Copy + Send> CommandRx<T> {
    /// The newest unread command, if any. Never blocks.
    pub fn take(&self) -> Option<T> {
        self.shared.queue.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn telemetry_drops_newest_when_full_and_counts() {
        let (tx, rx) = telemetry::<u32>(3);
        for i in 0..5 {
            let kept = tx.push(i);
            assert_eq!(kept, i < 3);
        }
        assert_eq!(rx.dropped(), 2);
        assert_eq!(rx.pushed(), 5);
        assert_eq!(
            std::iter::from_fn(|| rx.pop()).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
        assert!(tx.push(9));
        assert_eq!(rx.pop(), Some(9));
    }

    #[test]
    fn commands_are_last_value_wins() {
        let (tx, rx) = command_slot::<(u8, f64)>();
        assert_eq!(rx.take(), None);
        assert!(!tx.publish((1, 0.5)));
        assert!(tx.publish((2, 1.5)));
        assert!(tx.publish((3, 2.5)));
        assert_eq!(tx.superseded(), 2);
        assert_eq!(rx.take(), Some((3, 2.5)));
        assert_eq!(rx.take(), None);
    }

    #[test]
    fn telemetry_crosses_threads_without_loss_when_drained() {
        let (tx, rx) = telemetry::<u64>(1024);
        let producer = std::thread::spawn(move || {
            for i in 0..10_000u64 {
                while !tx.push(i) {
                    std::thread::yield_now();
                }
            }
        });
        let mut next = 0;
        while next < 10_000 {
            if let Some(v) = rx.pop() {
                assert_eq!(v, next);
                next += 1;
            }
        }
        producer.join().expect("producer");
        // Retried pushes are counted as drops: the policy is visible.
        assert_eq!(rx.pushed() - rx.dropped(), 10_000);
    }
}
