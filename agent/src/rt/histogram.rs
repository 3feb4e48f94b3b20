//! Fixed-bin timing histograms: constant memory, O(1) `record` with no allocation, quantiles
//! readable afterwards. Hand-written (40 lines) because `hdrhistogram` allocates on resize and
//! the loop needs exact 1 µs bins and an exact max anyway.

use std::time::Duration;

/// Counts of durations in bins of `bin_width`, plus an overflow bin; exact count, sum and max.
#[derive(Debug, Clone)]
pub struct Histogram {
    bin_ns: u64,
    bins: Box<[u64]>,
    overflow: u64,
    count: u64,
    sum_ns: u128,
    max_ns: u64,
}

/// Quantiles of a histogram, µs (upper bin edges, so to within one bin above the truth; `max_us`
/// is exact).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Summary {
    pub count: u64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Samples beyond the last bin.
    pub overflow: u64,
}

impl Histogram {
    /// `n_bins` bins of `bin_width` (≥ 1 ns) each; allocates once, here.
    pub fn new(bin_width: Duration, n_bins: usize) -> Self {
        Self {
            bin_ns: (bin_width.as_nanos() as u64).max(1),
            bins: vec![0; n_bins.max(1)].into_boxed_slice(),
            overflow: 0,
            count: 0,
            sum_ns: 0,
            max_ns: 0,
        }
    }

    /// The loop's timing histogram: 1 µs bins up to 2 ms, then overflow.
    pub fn timing() -> Self {
        Self::new(Duration::from_micros(1), 2000)
    }

    /// Record one sample. No allocation, no branches beyond the bin test.
    pub fn record(&mut self, d: Duration) {
        let ns = d.as_nanos().min(u64::MAX as u128) as u64;
        let i = (ns / self.bin_ns) as usize;
        match self.bins.get_mut(i) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
        self.count += 1;
        self.sum_ns += ns as u128;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max(&self) -> Duration {
        Duration::from_nanos(self.max_ns)
    }

    pub fn mean(&self) -> Duration {
        if self.count == 0 {
            return Duration::ZERO;
        }
        Duration::from_nanos((self.sum_ns / self.count as u128) as u64)
    }

    /// Upper edge of the bin holding the `q`-quantile (`q` in [0, 1]); the exact max if that
    /// sample overflowed. Zero for an empty histogram.
    pub fn quantile(&self, q: f64) -> Duration {
        if self.count == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, b) in self.bins.iter().enumerate() {
            seen += b;
            if seen >= rank {
                let edge = (i as u64 + 1) * self.bin_ns;
                return Duration::from_nanos(edge.min(self.max_ns));
            }
        }
        self.max()
    }

    /// Samples that fell at or above `threshold`, to bin resolution (the bin containing
    /// `threshold` counts when `threshold` is its lower edge).
    pub fn count_at_or_above(&self, threshold: Duration) -> u64 {
        let t = threshold.as_nanos().min(u64::MAX as u128) as u64;
        let first = t.div_ceil(self.bin_ns) as usize;
        self.bins.iter().skip(first).sum::<u64>() + self.overflow
    }

    pub fn summary(&self) -> Summary {
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        Summary {
            count: self.count,
            mean_us: us(self.mean()),
            p50_us: us(self.quantile(0.5)),
            p99_us: us(self.quantile(0.99)),
            p999_us: us(self.quantile(0.999)),
            max_us: us(self.max()),
            overflow: self.overflow,
        }
    }

    /// Add another histogram with the same bins.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.bins.iter_mut().zip(other.bins.iter()) {
            *a += b;
        }
        self.overflow += other.overflow;
        self.count += other.count;
        self.sum_ns += other.sum_ns;
        self.max_ns = self.max_ns.max(other.max_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn us(n: u64) -> Duration {
        Duration::from_micros(n)
    }

    #[test]
    fn quantiles_of_a_uniform_ramp() {
        let mut h = Histogram::timing();
        for i in 0..1000 {
            h.record(Duration::from_nanos(i * 1000 + 500)); // i µs + 0.5 µs
        }
        assert_eq!(h.count(), 1000);
        assert_eq!(h.quantile(0.5), us(500)); // 500th sample is 499.5 µs, bin edge 500
        assert_eq!(h.quantile(0.99), us(990));
        assert_eq!(h.quantile(0.999), us(999));
        assert_eq!(h.max(), Duration::from_nanos(999_500));
        assert_eq!(h.mean(), Duration::from_nanos(500_000));
    }

    #[test]
    fn overflow_keeps_exact_max_and_counts_late_periods() {
        let mut h = Histogram::timing();
        for _ in 0..997 {
            h.record(us(3));
        }
        h.record(us(1500));
        h.record(us(2500));
        h.record(Duration::from_millis(40));
        assert_eq!(h.summary().overflow, 2);
        assert_eq!(h.max(), Duration::from_millis(40));
        assert_eq!(h.quantile(1.0), Duration::from_millis(40));
        assert_eq!(h.quantile(0.5), us(4));
        assert_eq!(h.count_at_or_above(Duration::from_millis(1)), 3);
        assert_eq!(h.count_at_or_above(us(2)), 1000);
        assert_eq!(h.count_at_or_above(us(4)), 3);
    }

    #[test]
    fn empty_and_merged() {
        let mut a = Histogram::timing();
        assert_eq!(a.quantile(0.99), Duration::ZERO);
        let mut b = Histogram::timing();
        a.record(us(10));
        b.record(us(20));
        a.merge(&b);
        assert_eq!(a.count(), 2);
        assert_eq!(a.max(), us(20));
        assert_eq!(a.quantile(0.5), us(11));
    }
}
