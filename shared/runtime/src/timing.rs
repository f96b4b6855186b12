//! Timing histograms (HDR, nanoseconds) and their reports: a JSON summary and the
//! HdrHistogram percentile text (`.hgrm`).

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Highest value a histogram tracks, ns (60 s). Larger values are clamped to it.
pub const MAX_TRACKED_NS: u64 = 60_000_000_000;

/// Creating a histogram failed.
#[derive(Debug, thiserror::Error)]
pub enum HistCreateError {
    /// The bounds were refused by `hdrhistogram`.
    #[error("histogram bounds refused: {0}")]
    Bounds(String),
}

/// A latency histogram in nanoseconds. All memory is allocated up front
/// (`new_with_bounds`), so [`Hist::record`] never allocates.
#[derive(Debug, Clone)]
pub struct Hist(Histogram<u64>);

impl Hist {
    /// A histogram over 1 ns .. 60 s with 3 significant digits.
    pub fn new() -> Result<Self, HistCreateError> {
        Histogram::new_with_bounds(1, MAX_TRACKED_NS, 3)
            .map(Hist)
            .map_err(|e| HistCreateError::Bounds(format!("{e:?}")))
    }

    /// Records one value (clamped to the tracked range; never allocates).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.0.saturating_record(ns);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.0.len()
    }

    /// Percentiles, max and count.
    pub fn summary(&self) -> Summary {
        let h = &self.0;
        let q = |x: f64| {
            if h.is_empty() {
                0
            } else {
                h.value_at_quantile(x)
            }
        };
        Summary {
            p50: q(0.50),
            p90: q(0.90),
            p99: q(0.99),
            p999: q(0.999),
            max: if h.is_empty() { 0 } else { h.max() },
            mean: if h.is_empty() { 0.0 } else { h.mean() },
            count: h.len(),
        }
    }

    /// The HdrHistogram percentile distribution text, values in microseconds (the unit is
    /// stated in the header comment and in the footer).
    pub fn hgrm(&self, what: &str) -> String {
        const SCALE: f64 = 1000.0;
        let h = &self.0;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# {what}; unit: microseconds (recorded in ns, output value unit scaling ratio 1000)"
        );
        let _ = writeln!(
            s,
            "{:>12} {:>14} {:>10} {:>14}\n",
            "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
        );
        if !h.is_empty() {
            let mut total = 0u64;
            for v in h.iter_quantiles(5) {
                total += v.count_since_last_iteration();
                let p = v.quantile_iterated_to();
                let value = v.value_iterated_to() as f64 / SCALE;
                if p < 1.0 {
                    let _ = writeln!(
                        s,
                        "{value:>12.3} {p:>2.12} {total:>10} {:>14.2}",
                        1.0 / (1.0 - p)
                    );
                } else {
                    let _ = writeln!(s, "{value:>12.3} {p:>2.12} {total:>10}");
                }
            }
        }
        let mean = if h.is_empty() { 0.0 } else { h.mean() / SCALE };
        let sd = if h.is_empty() { 0.0 } else { h.stdev() / SCALE };
        let max = if h.is_empty() {
            0.0
        } else {
            h.max() as f64 / SCALE
        };
        let _ = writeln!(s, "#[Mean    = {mean:>12.3}, StdDeviation   = {sd:>12.3}]");
        let _ = writeln!(
            s,
            "#[Max     = {max:>12.3}, Total count    = {:>12}]",
            h.len()
        );
        let _ = writeln!(
            s,
            "#[Buckets = {:>12}, SubBuckets     = {:>12}]",
            h.buckets(),
            h.distinct_values()
        );
        s
    }
}

/// Percentiles of one histogram, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Largest value.
    pub max: u64,
    /// Mean.
    pub mean: f64,
    /// Number of values.
    pub count: u64,
}

#[cfg(test)]
mod tests {
    use super::Hist;

    /// The core's memory budget counts `HISTOGRAM_BYTES` per histogram: an upper bound.
    #[test]
    fn a_histogram_fits_the_budgeted_size() {
        let h = Hist::new().expect("bounds");
        let bytes = h.0.distinct_values() * core::mem::size_of::<u64>();
        assert!(
            bytes <= quadrig_msg::record::HISTOGRAM_BYTES,
            "{bytes} bytes"
        );
    }
}
