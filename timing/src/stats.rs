//! Latency distributions: an hdrhistogram of nanoseconds and its summary.

use hdrhistogram::Histogram;
use serde::Serialize;

/// Largest value a [`LatencyHistogram`] resolves, ns (60 s); larger values saturate to it.
pub const MAX_TRACKABLE_NS: u64 = 60_000_000_000;
/// Significant decimal digits kept by every histogram (relative error at most 0.1 %).
pub const SIGNIFICANT_DIGITS: u8 = 3;

/// A distribution of durations in nanoseconds (1 ns ..= 60 s, 3 significant digits).
///
/// Recording never allocates: the buckets are sized at construction.
#[derive(Clone, Debug)]
pub struct LatencyHistogram {
    histogram: Histogram<u64>,
    saturated: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram.
    pub fn new() -> Self {
        // The bounds are constants that hdrhistogram accepts (low >= 1, high >= 2 * low,
        // sigfig <= 5): construction cannot fail.
        let histogram = Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, SIGNIFICANT_DIGITS)
            .unwrap_or_else(|_| unreachable!("constant histogram bounds are valid"));
        Self {
            histogram,
            saturated: 0,
        }
    }

    /// Records one duration, ns. Values above [`MAX_TRACKABLE_NS`] are recorded as that
    /// value and counted in [`LatencyHistogram::saturated`].
    pub fn record(&mut self, value_ns: u64) {
        if value_ns > MAX_TRACKABLE_NS {
            self.saturated += 1;
        }
        self.histogram
            .saturating_record(value_ns.min(MAX_TRACKABLE_NS));
    }

    /// Records `count` samples of one duration, ns.
    pub fn record_n(&mut self, value_ns: u64, count: u64) {
        if value_ns > MAX_TRACKABLE_NS {
            self.saturated += count;
        }
        self.histogram
            .saturating_record_n(value_ns.min(MAX_TRACKABLE_NS), count);
    }

    /// A histogram of another's samples scaled by `factor` (e.g. microseconds to ns).
    pub fn from_scaled(other: &Histogram<u64>, factor: u64) -> Self {
        let mut h = Self::new();
        for v in other.iter_recorded() {
            h.record_n(
                v.value_iterated_to().saturating_mul(factor),
                v.count_at_value(),
            );
        }
        h
    }

    /// Adds every sample of `other`.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        // Both histograms share the same bounds, so adding cannot go out of range.
        let _ = self.histogram.add(&other.histogram);
        self.saturated += other.saturated;
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.histogram.len()
    }

    /// Samples that exceeded [`MAX_TRACKABLE_NS`].
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The value at `quantile` (0 ..= 1), ns; 0 for an empty histogram.
    pub fn quantile_ns(&self, quantile: f64) -> u64 {
        if self.histogram.is_empty() {
            return 0;
        }
        self.histogram.value_at_quantile(quantile.clamp(0.0, 1.0))
    }

    /// Samples whose value is at least `threshold_ns` (within the histogram's resolution).
    pub fn count_at_or_above(&self, threshold_ns: u64) -> u64 {
        if self.histogram.is_empty() || threshold_ns > self.histogram.max() {
            return 0;
        }
        self.histogram
            .count_between(threshold_ns.max(1), self.histogram.max())
    }

    /// The underlying hdrhistogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.histogram
    }

    /// Count, extremes, mean and the percentiles every table shows.
    pub fn summary(&self) -> Summary {
        let empty = self.histogram.is_empty();
        Summary {
            count: self.count(),
            min_ns: if empty { 0 } else { self.histogram.min() },
            p50_ns: self.quantile_ns(0.5),
            p90_ns: self.quantile_ns(0.9),
            p99_ns: self.quantile_ns(0.99),
            p999_ns: self.quantile_ns(0.999),
            max_ns: if empty { 0 } else { self.histogram.max() },
            mean_ns: if empty { 0.0 } else { self.histogram.mean() },
        }
    }

    /// Log-spaced bins `(low_ns, high_ns, count)` covering the recorded range, for plots.
    /// At most `bins` bins; empty when nothing was recorded.
    pub fn log_bins(&self, bins: usize) -> Vec<(f64, f64, u64)> {
        if self.histogram.is_empty() || bins == 0 {
            return Vec::new();
        }
        let low = (self.histogram.min().max(1)) as f64;
        let high = (self.histogram.max().max(2)) as f64 * 1.0001;
        let ratio = (high / low).powf(1.0 / bins as f64).max(1.000_001);
        let mut out = Vec::with_capacity(bins);
        let mut edge = low;
        let mut recorded = self.histogram.iter_recorded().peekable();
        for _ in 0..bins {
            let next = edge * ratio;
            let mut count = 0;
            while let Some(v) = recorded.peek() {
                let value = v.value_iterated_to() as f64;
                if value >= next {
                    break;
                }
                count += v.count_since_last_iteration();
                recorded.next();
            }
            out.push((edge, next, count));
            edge = next;
        }
        // Anything at the very top edge lands in the last bin.
        if let Some(last) = out.last_mut() {
            last.2 += recorded
                .map(|v| v.count_since_last_iteration())
                .sum::<u64>();
        }
        out
    }
}

/// A distribution's summary, every value in nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Samples.
    pub count: u64,
    /// Smallest sample.
    pub min_ns: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
    /// Mean.
    pub mean_ns: f64,
}

/// Formats nanoseconds for a table: `850 ns`, `12.3 us`, `4.56 ms`, `1.20 s`.
pub fn format_ns(ns: u64) -> String {
    let v = ns as f64;
    if ns < 1_000 {
        format!("{ns} ns")
    } else if ns < 1_000_000 {
        format!("{:.2} us", v / 1e3)
    } else if ns < 1_000_000_000 {
        format!("{:.2} ms", v / 1e6)
    } else {
        format!("{:.2} s", v / 1e9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_uniform_ramp() {
        // 1..=10_000 ns: the q-quantile is 10_000 q, within 0.1 %.
        let mut h = LatencyHistogram::new();
        for v in 1..=10_000u64 {
            h.record(v);
        }
        let s = h.summary();
        assert_eq!(s.count, 10_000);
        assert_eq!(s.min_ns, 1);
        for (got, want) in [
            (s.p50_ns, 5_000.0),
            (s.p99_ns, 9_900.0),
            (s.p999_ns, 9_990.0),
        ] {
            let rel = (got as f64 - want).abs() / want;
            assert!(rel <= 0.001, "got {got}, want {want}");
        }
        assert!((s.max_ns as f64 - 10_000.0).abs() <= 10.0);
        assert!((s.mean_ns - 5_000.5).abs() < 5.0);
    }

    #[test]
    fn tail_is_found_and_saturation_counted() {
        let mut h = LatencyHistogram::new();
        for _ in 0..999 {
            h.record(1_000);
        }
        h.record(MAX_TRACKABLE_NS * 2);
        assert_eq!(h.saturated(), 1);
        let s = h.summary();
        assert!((s.p50_ns as f64 - 1_000.0).abs() <= 1.0);
        assert!(s.max_ns >= MAX_TRACKABLE_NS - MAX_TRACKABLE_NS / 1000);
        assert_eq!(h.count_at_or_above(1_000_000), 1);
        assert_eq!(h.count_at_or_above(500), 1_000);
    }

    #[test]
    fn empty_histogram_summarises_to_zero() {
        let s = LatencyHistogram::new().summary();
        assert_eq!(s.count, 0);
        assert_eq!(s.max_ns, 0);
        assert_eq!(s.p99_ns, 0);
        assert!(LatencyHistogram::new().log_bins(10).is_empty());
    }

    #[test]
    fn log_bins_keep_every_sample() {
        let mut h = LatencyHistogram::new();
        for v in [10u64, 20, 30, 1_000, 50_000, 50_000, 1_000_000] {
            h.record(v);
        }
        let bins = h.log_bins(20);
        assert_eq!(bins.len(), 20);
        assert_eq!(bins.iter().map(|b| b.2).sum::<u64>(), 7);
        for pair in bins.windows(2) {
            assert!(
                (pair[0].1 - pair[1].0).abs() < 1e-6,
                "bins must tile the range"
            );
        }
    }

    #[test]
    fn scaled_copy_keeps_counts_and_scales_values() {
        let mut us = Histogram::<u64>::new_with_bounds(1, 1_000_000, 3).unwrap();
        us.record_n(500, 3).unwrap();
        us.record(2_000).unwrap();
        let h = LatencyHistogram::from_scaled(&us, 1_000);
        assert_eq!(h.count(), 4);
        assert!((h.quantile_ns(0.5) as f64 - 500_000.0).abs() <= 500.0);
        assert!((h.summary().max_ns as f64 - 2_000_000.0).abs() <= 2_000.0);
    }

    #[test]
    fn merged_histograms_add_counts() {
        let mut a = LatencyHistogram::new();
        let mut b = LatencyHistogram::new();
        a.record(100);
        b.record(200);
        b.record(300);
        a.merge(&b);
        assert_eq!(a.count(), 3);
    }

    #[test]
    fn formats_units() {
        assert_eq!(format_ns(850), "850 ns");
        assert_eq!(format_ns(12_345), "12.35 us");
        assert_eq!(format_ns(4_560_000), "4.56 ms");
        assert_eq!(format_ns(1_200_000_000), "1.20 s");
    }
}
