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
