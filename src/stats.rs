//! Timing statistics with one percentile definition for every figure the tools print
//! (`bench`, `bench-kernels`, `load`): an HDR histogram at microsecond resolution and three
//! significant digits, whose quantile is the smallest recorded value with at least that share
//! of the samples at or below it.

use hdrhistogram::Histogram;

/// Durations in milliseconds, recorded into an HDR histogram.
#[derive(Debug, Clone)]
pub struct Timings {
    h: Histogram<u64>,
}

impl Default for Timings {
    fn default() -> Self {
        Self::new()
    }
}

impl Timings {
    pub fn new() -> Self {
        // 1 us .. ~1 h, 3 significant digits: 0.1% resolution at every magnitude.
        Self { h: Histogram::new_with_bounds(1, 3_600_000_000, 3).expect("valid histogram bounds") }
    }

    /// Records `ms` milliseconds (clamped to the histogram's range).
    pub fn record_ms(&mut self, ms: f64) {
        let us = (ms * 1e3).round().clamp(1.0, 3_600_000_000.0) as u64;
        self.h.saturating_record(us);
    }

    pub fn len(&self) -> usize {
        self.h.len() as usize
    }

    pub fn is_empty(&self) -> bool {
        self.h.is_empty()
    }

    /// The `q` quantile (0..=1) in milliseconds; NaN when empty.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        if self.h.is_empty() { f64::NAN } else { self.h.value_at_quantile(q) as f64 / 1e3 }
    }

    pub fn median_ms(&self) -> f64 {
        self.quantile_ms(0.5)
    }

    pub fn max_ms(&self) -> f64 {
        if self.h.is_empty() { f64::NAN } else { self.h.max() as f64 / 1e3 }
    }

    pub fn mean_ms(&self) -> f64 {
        if self.h.is_empty() { f64::NAN } else { self.h.mean() / 1e3 }
    }
}

impl FromIterator<f64> for Timings {
    fn from_iter<I: IntoIterator<Item = f64>>(iter: I) -> Self {
        let mut t = Timings::new();
        for ms in iter {
            t.record_ms(ms);
        }
        t
    }
}

/// The same quantile for figures that are not durations (heap sizes): the smallest value with
/// at least the share `q` of the values at or below it; NaN when empty.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((q * n as f64).ceil() as usize).clamp(1, n) - 1],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plain_quantile_agrees_with_the_histogram() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let t: Timings = v.iter().copied().collect();
        for q in [0.0, 0.1, 0.5, 0.9, 0.99, 1.0] {
            assert!(
                (quantile(&v, q) - t.quantile_ms(q)).abs() < 0.1,
                "q {q}: {} vs {}",
                quantile(&v, q),
                t.quantile_ms(q)
            );
        }
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn quantiles_of_known_samples() {
        let t: Timings = (1..=100).map(f64::from).collect();
        assert_eq!(t.len(), 100);
        assert!((t.median_ms() - 50.0).abs() < 0.1, "{}", t.median_ms());
        assert!((t.quantile_ms(0.9) - 90.0).abs() < 0.1);
        assert!((t.quantile_ms(0.99) - 99.0).abs() < 0.1);
        assert!((t.max_ms() - 100.0).abs() < 0.1);
        assert!((t.mean_ms() - 50.5).abs() < 0.1);
        assert!(Timings::new().median_ms().is_nan());
        // Sub-millisecond and hour-long values keep their magnitude.
        let t: Timings = [0.25, 2_000_000.0].into_iter().collect();
        assert!((t.quantile_ms(0.0) - 0.25).abs() < 0.001);
        assert!((t.max_ms() / 2_000_000.0 - 1.0).abs() < 0.001);
    }
}
