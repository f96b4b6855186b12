//! The figures as data, before any backend draws them: lines, legend entries, panels and
//! the figure's body (stacked panels, a 3D path, a percentile plot), with the series
//! colours.

use plotters::style::RGBColor;

/// Series colours (Tableau 10 without grey; black is kept for references).
pub(super) const PALETTE: [RGBColor; 9] = [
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
pub(super) const REF_COLOR: RGBColor = RGBColor(0, 0, 0);

pub(super) fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A polyline; non-finite points split it into segments.
pub(super) struct Line<P> {
    pub(super) color: RGBColor,
    pub(super) dashed: bool,
    pub(super) width: u32,
    pub(super) pts: Vec<P>,
}

pub(super) struct LegendEntry {
    pub(super) label: String,
    pub(super) color: RGBColor,
    pub(super) dashed: bool,
}

pub(super) struct Panel {
    pub(super) y_label: String,
    pub(super) lines: Vec<Line<(f64, f64)>>,
    /// Use the panel's own x range instead of the range shared by all panels.
    pub(super) own_x: bool,
}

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
}

pub(super) struct Figure {
    pub(super) title: String,
    pub(super) legend: Vec<LegendEntry>,
    pub(super) size: (u32, u32),
    pub(super) body: Body,
}
