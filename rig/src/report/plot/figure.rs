//! The figures as data, before any backend draws them: lines, legend entries, panels and
//! the figure's body (stacked panels, a 3D path, a percentile plot), with the series
//! colours.

use plotters::style::RGBColor;

/// Series colours (Tableau 10 without grey; black is kept for references).
const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
/// The colour of a reference shared by every series.
pub(super) const REF_COLOR: RGBColor = RGBColor(0, 0, 0);

/// The colour of series `i`.
pub(super) fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A polyline; non-finite points split it into segments.
pub(super) struct Line<P> {
    /// Its colour.
    pub(super) color: RGBColor,
    /// Dashed (a reference) or solid (a series).
    pub(super) dashed: bool,
    /// Stroke width, pixels.
    pub(super) width: u32,
    /// Its points.
    pub(super) pts: Vec<P>,
}

/// One entry of a figure's legend: a line sample and its label.
pub(super) struct LegendEntry {
    /// The label.
    pub(super) label: String,
    /// The sample's colour.
    pub(super) color: RGBColor,
    /// A dashed sample.
    pub(super) dashed: bool,
}

/// One panel of stacked panels: lines against time.
pub(super) struct Panel {
    /// The y axis's label.
    pub(super) y_label: String,
    /// Its lines, `(t, value)` points.
    pub(super) lines: Vec<Line<(f64, f64)>>,
    /// Use the panel's own x range instead of the range shared by all panels.
    pub(super) own_x: bool,
}

/// What a figure draws below its title and legend.
pub(super) enum Body {
    /// Stacked panels sharing the x axis.
    Panels { x_label: String, panels: Vec<Panel> },
    /// A 3D path; points are (x, y, z) in the world frame.
    Path3d { lines: Vec<Line<[f64; 3]>> },
    /// Percentile plot: points are (1/(1-p), value).
    Percentiles {
        y_label: String,
        lines: Vec<Line<(f64, f64)>>,
    },
    /// Latency histogram with both axes logarithmic, as cyclictest's users plot it:
    /// points are (latency in µs, count in that bin), empty bins left out.
    LogHistogram {
        x_label: String,
        lines: Vec<Line<(f64, f64)>>,
    },
}

/// One figure, backend independent.
pub(super) struct Figure {
    /// Its title.
    pub(super) title: String,
    /// Its legend, in rows under the title.
    pub(super) legend: Vec<LegendEntry>,
    /// Width and height, pixels.
    pub(super) size: (u32, u32),
    /// What it draws.
    pub(super) body: Body,
}
