//! Record-sized buffers kept for the next identification on the same thread.
//!
//! An identification fills half a dozen buffers as long as the record (the filtered signals,
//! their derivatives, the absorbed power and energy). Freshly allocated, each is page-faulted
//! in again: glibc hands large freed blocks back to the kernel, and for a 1-minute session
//! that costs about as much as all the filtering. [`crate::identify::identify_axis`] returns
//! its buffers here when it is done, and the next identification on the thread takes them
//! back, as a server identifying sessions one after another would want. At most
//! [`MAX_KEPT`] buffers and [`MAX_KEPT_BYTES`] are kept per thread; beyond, buffers are freed.

use std::cell::RefCell;

/// Buffers kept per thread.
pub const MAX_KEPT: usize = 12;
/// Bytes kept per thread (a 10-minute session at 1 kHz needs about 30 MB).
pub const MAX_KEPT_BYTES: usize = 64 << 20;

thread_local! {
    static FREE: RefCell<Vec<Vec<f64>>> = const { RefCell::new(Vec::new()) };
}

/// An empty buffer with room for at least `capacity` samples: a kept one if there is one (the
/// smallest that is large enough), else a new one.
pub fn take(capacity: usize) -> Vec<f64> {
    let kept = FREE.with(|free| {
        let mut free = free.borrow_mut();
        let best = free
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= capacity)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i)?;
        Some(free.swap_remove(best))
    });
    kept.unwrap_or_else(|| Vec::with_capacity(capacity))
}

/// Keep `buffer` for a later [`take`] on this thread. Past the limits the smallest kept
/// buffers are freed first (and `buffer` itself if it alone is over [`MAX_KEPT_BYTES`]): after
/// short records, those of a longer one must still be kept, or each of its identifications
/// would page-fault all its buffers in again.
pub fn give(mut buffer: Vec<f64>) {
    buffer.clear();
    if buffer.capacity() * 8 > MAX_KEPT_BYTES {
        return;
    }
    FREE.with(|free| {
        let mut free = free.borrow_mut();
        free.push(buffer);
        let mut bytes: usize = free.iter().map(|v| v.capacity() * 8).sum();
        while free.len() > MAX_KEPT || bytes > MAX_KEPT_BYTES {
            let smallest = (0..free.len())
                .min_by_key(|&i| free[i].capacity())
                .expect("over the limits, so not empty");
            bytes -= free.swap_remove(smallest).capacity() * 8;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_come_back_empty_and_large_enough_within_the_limits() {
        give(vec![1.0; 1000]);
        give(Vec::with_capacity(10));
        let b = take(500);
        assert!(b.is_empty() && b.capacity() >= 1000);
        let small = take(5);
        assert!(small.capacity() >= 5);
        assert!(take(1 << 20).capacity() >= 1 << 20);
        for _ in 0..2 * MAX_KEPT {
            give(Vec::with_capacity(16));
        }
        FREE.with(|f| assert!(f.borrow().len() <= MAX_KEPT));
        give(Vec::with_capacity(MAX_KEPT_BYTES));
        FREE.with(|f| {
            let bytes: usize = f.borrow().iter().map(|v| v.capacity() * 8).sum();
            assert!(bytes <= MAX_KEPT_BYTES);
        });
    }

    #[test]
    fn past_the_limits_the_smallest_buffers_go_first() {
        for _ in 0..MAX_KEPT {
            give(Vec::with_capacity(16));
        }
        give(Vec::with_capacity(4096));
        FREE.with(|f| {
            let f = f.borrow();
            assert_eq!(f.len(), MAX_KEPT);
            assert!(f.iter().any(|v| v.capacity() >= 4096));
        });
        // Bytes: two buffers of 3/8 of the limit are kept, a third evicts the smallest.
        let big = MAX_KEPT_BYTES * 3 / 8 / 8;
        for _ in 0..3 {
            give(Vec::with_capacity(big));
        }
        FREE.with(|f| {
            let f = f.borrow();
            let bytes: usize = f.iter().map(|v| v.capacity() * 8).sum();
            assert!(bytes <= MAX_KEPT_BYTES && f.len() <= MAX_KEPT);
            assert_eq!(f.iter().filter(|v| v.capacity() >= big).count(), 2);
        });
        assert!(take(big).capacity() >= big);
    }
}
