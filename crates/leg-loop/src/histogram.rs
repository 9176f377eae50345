//! A fixed-bucket latency histogram: written by the RT thread with relaxed atomics, read by
//! others. No lock, no allocation after construction.

use crate::telemetry::Percentiles;
use std::sync::atomic::{AtomicU64, Ordering};

/// Buckets of 1 us up to 2 ms, then 100 us up to 100 ms, then one overflow bucket.
const FINE_BUCKETS: usize = 2000;
const COARSE_BUCKETS: usize = 980;
const BUCKETS: usize = FINE_BUCKETS + COARSE_BUCKETS + 1;

/// A fixed-bucket latency histogram, written by the RT thread and read by others (relaxed
/// atomics: no locks, no allocation after construction).
pub struct Histogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    max: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            max: AtomicU64::new(0),
        }
    }

    fn bucket_of(ns: u64) -> usize {
        let us = ns / 1000;
        if us < FINE_BUCKETS as u64 {
            us as usize
        } else {
            let coarse = (us - FINE_BUCKETS as u64) / 100;
            FINE_BUCKETS + (coarse as usize).min(COARSE_BUCKETS)
        }
    }

    /// Upper edge of a bucket, ns.
    fn bucket_upper_ns(b: usize) -> u64 {
        if b < FINE_BUCKETS {
            (b as u64 + 1) * 1000
        } else {
            (FINE_BUCKETS as u64 + (b - FINE_BUCKETS) as u64 * 100 + 100) * 1000
        }
    }

    pub fn record(&self, ns: u64) {
        self.buckets[Self::bucket_of(ns)].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.max.fetch_max(ns, Ordering::Relaxed);
    }

    pub fn reset(&self) {
        for b in self.buckets.iter() {
            b.store(0, Ordering::Relaxed);
        }
        self.count.store(0, Ordering::Relaxed);
        self.max.store(0, Ordering::Relaxed);
    }

    /// Percentiles (bucket upper edges, so at most 1 us above the true value below 2 ms).
    pub fn percentiles(&self) -> Percentiles {
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        let max = self.max.load(Ordering::Relaxed);
        let at = |p: f64| -> u64 {
            if total == 0 {
                return 0;
            }
            let rank = ((p * total as f64).ceil() as u64).clamp(1, total);
            let mut seen = 0;
            for (b, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    return Self::bucket_upper_ns(b).min(max);
                }
            }
            max
        };
        Percentiles {
            count: total,
            p50_ns: at(0.5),
            p99_ns: at(0.99),
            p999_ns: at(0.999),
            max_ns: max,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_follow_the_recorded_distribution() {
        let h = Histogram::new();
        for i in 0..1000u64 {
            h.record(i * 1000 + 500); // 0.5 us .. 999.5 us
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50_ns as i64 - 500_000).abs() <= 1500, "{p:?}");
        assert!((p.p99_ns as i64 - 990_000).abs() <= 1500, "{p:?}");
        assert_eq!(p.max_ns, 999_500);
        h.record(50_000_000);
        assert_eq!(h.percentiles().max_ns, 50_000_000);
        h.record(u64::MAX / 2);
        assert_eq!(h.percentiles().count, 1002);
    }
}
