//! Latency percentile plots (`rig bench`'s wake-up figures): one line per series on a
//! log "1/(1-p)" axis.

use super::draw::save;
use super::figure::{color, Body, Figure, LegendEntry, Line};
use std::path::{Path, PathBuf};

/// Used by `rig bench` (the wake-up plots of each point, rig beside cyclictest).
///
/// Latency distributions (HdrHistogram-style percentile plot: x = percentile on a log "1/(1-p)" axis labelled 50%, 90%, 99%, 99.9%, 99.99%; y = latency in microseconds), one line per series.
pub fn latency_plot(
    dir: &Path,
    name: &str,
    title: &str,
    series: &[(String, Vec<(f64 /*percentile 0..100*/, f64 /*value ns*/)>)],
) -> anyhow::Result<Vec<PathBuf>> {
    let mut legend = Vec::new();
    let mut lines = Vec::new();
    for (i, (label, pts)) in series.iter().enumerate() {
        legend.push(LegendEntry {
            label: label.clone(),
            color: color(i),
            dashed: false,
        });
        let mut pts: Vec<(f64, f64)> = pts
            .iter()
            .filter(|(p, v)| p.is_finite() && v.is_finite() && *p >= 0.0)
            .map(|&(p, v)| (percentile_to_x(p), v / 1000.0))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        lines.push(Line {
            color: color(i),
            dashed: false,
            width: 2,
            pts,
        });
    }
    let fig = Figure {
        title: title.to_string(),
        legend,
        size: (1200, 700),
        body: Body::Percentiles {
            y_label: "latency (µs)".into(),
            lines,
        },
    };
    save(dir, name, &fig)
}

/// The smallest `1 - p` drawn (p = 100 % is drawn at 99.9999 %).
const MIN_TAIL: f64 = 1e-6;

fn percentile_to_x(p: f64) -> f64 {
    1.0 / (1.0 - p / 100.0).clamp(MIN_TAIL, 1.0)
}

/// Bins per decade of a [`LogBins`].
pub const BINS_PER_DECADE: usize = 20;
/// The smallest latency binned, ns (below it: the first bin).
const FIRST_NS: f64 = 100.0;
/// Bins: 100 ns to 10 s.
const BINS: usize = 8 * BINS_PER_DECADE;

/// Counts of latencies in logarithmic bins, 20 per decade from 100 ns to 10 s (past the
/// ends: the first and last bin); fixed size, recorded without allocating.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LogBins {
    /// Count per bin; bin `i` starts at `100 ns x 10^(i/20)`.
    pub counts: Vec<u64>,
}

impl Default for LogBins {
    fn default() -> Self {
        LogBins {
            counts: vec![0; BINS],
        }
    }
}

impl LogBins {
    /// One latency of `ns`.
    pub fn record(&mut self, ns: u64) {
        let x = (ns as f64 / FIRST_NS).max(1.0).log10() * BINS_PER_DECADE as f64;
        let i = (x as usize).min(BINS - 1);
        self.counts[i] += 1;
    }

    /// Latencies recorded.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// `(bin centre in µs, count)` of each bin that holds any, a non-finite point between
    /// bins apart (the line breaks over empty bins, which a log axis cannot draw).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let mut last = None;
        for (i, &c) in self.counts.iter().enumerate().filter(|(_, &c)| c > 0) {
            if last.is_some_and(|l| l + 1 < i) {
                out.push((f64::NAN, f64::NAN));
            }
            let centre = FIRST_NS * 10f64.powf((i as f64 + 0.5) / BINS_PER_DECADE as f64);
            out.push((centre / 1000.0, c as f64));
            last = Some(i);
        }
        out
    }
}

/// The latency histogram of a `rig run` (`<name>.svg`, `.png`): one line per series of
/// [`LogBins`], both axes logarithmic, counts per bin, as cyclictest's users plot theirs.
pub fn latency_histogram(
    dir: &Path,
    name: &str,
    title: &str,
    series: &[(String, &LogBins)],
) -> anyhow::Result<Vec<PathBuf>> {
    let mut legend = Vec::new();
    let mut lines = Vec::new();
    for (i, (label, bins)) in series.iter().filter(|(_, b)| b.total() > 0).enumerate() {
        legend.push(LegendEntry {
            label: format!("{label} ({} cycles)", bins.total()),
            color: color(i),
            dashed: false,
        });
        lines.push(Line {
            color: color(i),
            dashed: false,
            width: 2,
            pts: bins.points(),
        });
    }
    let fig = Figure {
        title: title.to_string(),
        legend,
        size: (1200, 700),
        body: Body::LogHistogram {
            x_label: "latency (µs)".into(),
            lines,
        },
    };
    save(dir, name, &fig)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latencies_fall_in_their_decade_and_past_the_ends_in_the_end_bins() {
        let mut b = LogBins::default();
        for ns in [0, 50, 100, 1_000, 1_100, 1_000_000, 99_000_000_000] {
            b.record(ns);
        }
        assert_eq!(b.total(), 7);
        assert_eq!(b.counts[0], 3, "below 100 ns and 100 ns itself");
        assert_eq!(
            b.counts[BINS_PER_DECADE], 2,
            "1 µs starts the second decade, 1.1 µs in it"
        );
        assert_eq!(b.counts[4 * BINS_PER_DECADE], 1, "1 ms");
        assert_eq!(b.counts[BINS - 1], 1, "past 10 s");
        let p = b.points();
        let finite: Vec<_> = p.iter().filter(|q| q.0.is_finite()).collect();
        assert_eq!(finite.len(), 4, "{p:?}");
        assert_eq!(p.len(), 7, "a break between each two bins apart: {p:?}");
        assert!(p[0].0 > 0.1 && p[0].0 < 0.2, "{p:?}");
    }
}
