//! Plots like the paper's Figures 3-6 (SVG and PNG, with an embedded font).
//! PLACEHOLDER: being written; the functions below keep the CLI building.

use quadrig::telemetry::TelemetryRow;
use std::path::{Path, PathBuf};

/// One labelled flight to draw.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The flight's telemetry.
    pub rows: &'a [TelemetryRow],
}

/// Position, attitude, control inputs, motor speeds and the 3D path.
pub fn flight_plots(_dir: &Path, _title: &str, _flights: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    Ok(Vec::new())
}

/// Yaw error against time for several alphas (Figure 4).
pub fn alpha_sweep_plot(_dir: &Path, _title: &str, _flights: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    Ok(Vec::new())
}
