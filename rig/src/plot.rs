//! Plots like the paper's Figures 3-6 (SVG and PNG, with an embedded font).
//!
//! Every figure is written twice, as `<name>.svg` and `<name>.png`. Text is laid out (and, in
//! the PNG, rasterised) with DejaVu Sans compiled into the binary, so no system font library is
//! needed. Long series are decimated with a min/max-preserving bucketing before drawing, and
//! non-finite samples break a line instead of being drawn.

use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;
use quadrig::telemetry::TelemetryRow;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One labelled flight to draw.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The flight's telemetry.
    pub rows: &'a [TelemetryRow],
}

/// DejaVu Sans (licence: assets/fonts/LICENSE-DejaVu.txt).
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
pub(crate) const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters once.
pub(crate) fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "the embedded DejaVuSans.ttf is not a valid font".to_string())
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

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
const REF_COLOR: RGBColor = RGBColor(0, 0, 0);
const OWN_REF_LABEL: &str = "own reference (dashed, series colour)";

fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// How lines are drawn on one backend.
#[derive(Clone, Copy)]
struct Raster {
    /// Points per line after decimation.
    max_pts: usize,
    /// Draw wide polylines segment by segment: plotters' bitmap backend fills a wide polyline
    /// as one polygon, which leaves holes and miter spikes on dense zig-zags.
    segmented: bool,
}
const SVG: Raster = Raster {
    max_pts: 2000,
    segmented: false,
};
const PNG: Raster = Raster {
    max_pts: 3000,
    segmented: true,
};

const TITLE_SIZE: u32 = 26;
const LEGEND_SIZE: u32 = 17;
const DESC_SIZE: u32 = 18;
const TICK_SIZE: u32 = 15;

// ---------------------------------------------------------------------------------------------
// Figure descriptions (backend independent)
// ---------------------------------------------------------------------------------------------

/// A polyline; non-finite points split it into segments.
struct Line<P> {
    color: RGBColor,
    dashed: bool,
    width: u32,
    pts: Vec<P>,
}

struct LegendEntry {
    label: String,
    color: RGBColor,
    dashed: bool,
}

struct Panel {
    y_label: String,
    lines: Vec<Line<(f64, f64)>>,
    /// Use the panel's own x range instead of the range shared by all panels.
    own_x: bool,
}

enum Body {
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

struct Figure {
    title: String,
    legend: Vec<LegendEntry>,
    size: (u32, u32),
    body: Body,
}

// ---------------------------------------------------------------------------------------------
// Public API
// ---------------------------------------------------------------------------------------------

/// Position, attitude, control inputs, motor speeds and the 3D path.
pub fn flight_plots(dir: &Path, title: &str, flights: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let legend_base: Vec<LegendEntry> = flights
        .iter()
        .enumerate()
        .map(|(i, f)| LegendEntry {
            label: f.label.to_string(),
            color: color(i),
            dashed: false,
        })
        .collect();

    let pos_labels = ["x (m)", "y (m)", "z (m)"];
    let pos = (0..3)
        .map(|k| tracked_panel(pos_labels[k], flights, |r| r.pos[k], |r| r.pos_ref[k]))
        .collect::<Vec<_>>();
    out.extend(save(
        dir,
        "position",
        &time_figure(&format!("Position, {title}"), &legend_base, pos),
    )?);

    let att_labels = ["roll φ (rad)", "pitch θ (rad)", "yaw ψ (rad)"];
    let att = (0..3)
        .map(|k| tracked_panel(att_labels[k], flights, |r| r.euler[k], |r| r.euler_ref[k]))
        .collect::<Vec<_>>();
    out.extend(save(
        dir,
        "attitude",
        &time_figure(&format!("Attitude, {title}"), &legend_base, att),
    )?);

    let in_labels = ["U1 (N)", "U2 (N m)", "U3 (N m)", "U4 (N m)"];
    let inputs = (0..4)
        .map(|k| plain_panel(in_labels[k], flights, |r| r.wrench[k]))
        .collect::<Vec<_>>();
    out.extend(save(
        dir,
        "inputs",
        &time_figure(
            &format!("Control inputs (commanded), {title}"),
            &legend_base,
            inputs,
        ),
    )?);

    let m_labels = ["ω1 (rad/s)", "ω2 (rad/s)", "ω3 (rad/s)", "ω4 (rad/s)"];
    let motors = (0..4)
        .map(|k| plain_panel(m_labels[k], flights, |r| r.motor_speeds[k]))
        .collect::<Vec<_>>();
    out.extend(save(
        dir,
        "motors",
        &time_figure(&format!("Motor speeds, {title}"), &legend_base, motors),
    )?);

    out.extend(save(
        dir,
        "path3d",
        &path3d_figure(&format!("3D path, {title}"), &legend_base, flights),
    )?);
    Ok(out)
}

/// Yaw error against time for several alphas (Figure 4).
pub fn alpha_sweep_plot(
    dir: &Path,
    title: &str,
    flights: &[Series],
) -> anyhow::Result<Vec<PathBuf>> {
    let legend: Vec<LegendEntry> = flights
        .iter()
        .enumerate()
        .map(|(i, f)| LegendEntry {
            label: f.label.to_string(),
            color: color(i),
            dashed: false,
        })
        .collect();
    let panel = plain_panel("yaw error ψ − ψ_ref (rad)", flights, |r| {
        wrap_angle(r.euler[2] - r.euler_ref[2])
    });
    let mut panels = Vec::new();
    // The initial transient dwarfs the steady-state differences between the alphas: add a
    // panel zoomed on the part after the transient.
    if let Some(t_zoom) = settle_time(&panel.lines) {
        let lines = panel
            .lines
            .iter()
            .map(|l| Line {
                color: l.color,
                dashed: l.dashed,
                width: l.width,
                pts: l.pts.iter().copied().filter(|p| p.0 >= t_zoom).collect(),
            })
            .collect();
        panels.push(panel);
        panels.push(Panel {
            y_label: format!("after {t_zoom:.2} s (zoom, rad)"),
            lines,
            own_x: true,
        });
    } else {
        panels.push(panel);
    }
    let fig = Figure {
        title: title.to_string(),
        legend,
        size: (1200, 130 + 300 * panels.len() as u32),
        body: Body::Panels {
            x_label: "time (s)".into(),
            panels,
        },
    };
    save(dir, "yaw_error", &fig)
}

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

// ---------------------------------------------------------------------------------------------
// Building figures from telemetry
// ---------------------------------------------------------------------------------------------

fn wrap_angle(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// When the error lines have settled: the last time any of them exceeds 3 % of the largest
/// error, limited to the first half of the flight; `None` when there is nothing to zoom on.
fn settle_time(lines: &[Line<(f64, f64)>]) -> Option<f64> {
    let finite = || {
        lines
            .iter()
            .flat_map(|l| l.pts.iter().filter(|p| p.finite()))
    };
    let peak = finite().map(|p| p.1.abs()).fold(0.0f64, f64::max);
    let (t0, t1) = finite().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.0), b.max(p.0))
    });
    if peak <= 0.0 || t1 <= t0 {
        return None;
    }
    let settled = finite()
        .filter(|p| p.1.abs() > 0.03 * peak)
        .map(|p| p.0)
        .fold(t0, f64::max);
    let t = settled.min(t0 + 0.5 * (t1 - t0));
    (t > t0).then_some(t)
}

/// The smallest `1 - p` drawn (p = 100 % is drawn at 99.9999 %).
const MIN_TAIL: f64 = 1e-6;

fn percentile_to_x(p: f64) -> f64 {
    1.0 / (1.0 - p / 100.0).clamp(MIN_TAIL, 1.0)
}

fn series_points(rows: &[TelemetryRow], f: impl Fn(&TelemetryRow) -> f64) -> Vec<(f64, f64)> {
    rows.iter().map(|r| (r.t, f(r))).collect()
}

fn time_figure(title: &str, legend_base: &[LegendEntry], panels: Vec<Panel>) -> Figure {
    let mut legend: Vec<LegendEntry> = legend_base
        .iter()
        .map(|e| LegendEntry {
            label: e.label.clone(),
            color: e.color,
            dashed: e.dashed,
        })
        .collect();
    let has_ref = panels
        .iter()
        .any(|p| p.lines.iter().any(|l| l.dashed && l.color == REF_COLOR));
    let has_own_ref = panels
        .iter()
        .any(|p| p.lines.iter().any(|l| l.dashed && l.color != REF_COLOR));
    if has_ref {
        legend.push(LegendEntry {
            label: "reference".into(),
            color: REF_COLOR,
            dashed: true,
        });
    }
    if has_own_ref {
        legend.push(LegendEntry {
            label: OWN_REF_LABEL.into(),
            color: RGBColor(120, 120, 120),
            dashed: true,
        });
    }
    let n = panels.len().max(1) as u32;
    Figure {
        title: title.to_string(),
        legend,
        size: (1200, 130 + 260 * n),
        body: Body::Panels {
            x_label: "time (s)".into(),
            panels,
        },
    }
}

fn plain_panel(y_label: &str, flights: &[Series], f: impl Fn(&TelemetryRow) -> f64) -> Panel {
    let lines = flights
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            color: color(i),
            dashed: false,
            width: 2,
            pts: series_points(s.rows, &f),
        })
        .collect();
    Panel {
        y_label: y_label.to_string(),
        lines,
        own_x: false,
    }
}

/// Whether two reference traces are the same signal.
fn same_trace(a: &[(f64, f64)], b: &[(f64, f64)]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            let close =
                |u: f64, v: f64| (u == v) || (u - v).abs() <= 1e-9 * (1.0 + u.abs().max(v.abs()));
            close(p.0, q.0) && close(p.1, q.1)
        })
}

/// A tracked quantity with its reference: one black dashed reference when all series share it,
/// otherwise a dashed reference per series in the series' colour.
fn tracked_panel(
    y_label: &str,
    flights: &[Series],
    actual: impl Fn(&TelemetryRow) -> f64,
    reference: impl Fn(&TelemetryRow) -> f64,
) -> Panel {
    let mut lines: Vec<Line<(f64, f64)>> = flights
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            color: color(i),
            dashed: false,
            width: 2,
            pts: series_points(s.rows, &actual),
        })
        .collect();
    let refs: Vec<Vec<(f64, f64)>> = flights
        .iter()
        .filter(|s| !s.rows.is_empty())
        .map(|s| series_points(s.rows, &reference))
        .collect();
    if let Some(first) = refs.first() {
        if refs.iter().all(|r| same_trace(first, r)) {
            lines.push(Line {
                color: REF_COLOR,
                dashed: true,
                width: 2,
                pts: first.clone(),
            });
        } else {
            for (i, s) in flights.iter().enumerate() {
                if !s.rows.is_empty() {
                    lines.push(Line {
                        color: color(i),
                        dashed: true,
                        width: 1,
                        pts: series_points(s.rows, &reference),
                    });
                }
            }
        }
    }
    Panel {
        y_label: y_label.to_string(),
        lines,
        own_x: false,
    }
}

fn path3d_figure(title: &str, legend_base: &[LegendEntry], flights: &[Series]) -> Figure {
    let mut legend: Vec<LegendEntry> = legend_base
        .iter()
        .map(|e| LegendEntry {
            label: e.label.clone(),
            color: e.color,
            dashed: e.dashed,
        })
        .collect();
    let mut lines: Vec<Line<[f64; 3]>> = flights
        .iter()
        .enumerate()
        .map(|(i, s)| Line {
            color: color(i),
            dashed: false,
            width: 2,
            pts: s.rows.iter().map(|r| r.pos).collect(),
        })
        .collect();
    if let Some(s) = flights.iter().find(|s| !s.rows.is_empty()) {
        lines.push(Line {
            color: REF_COLOR,
            dashed: true,
            width: 2,
            pts: s.rows.iter().map(|r| r.pos_ref).collect(),
        });
        legend.push(LegendEntry {
            label: "reference".into(),
            color: REF_COLOR,
            dashed: true,
        });
    }
    Figure {
        title: title.to_string(),
        legend,
        size: (1100, 950),
        body: Body::Path3d { lines },
    }
}

// ---------------------------------------------------------------------------------------------
// Data helpers
// ---------------------------------------------------------------------------------------------

trait Finite {
    fn finite(&self) -> bool;
}
impl Finite for (f64, f64) {
    fn finite(&self) -> bool {
        self.0.is_finite() && self.1.is_finite()
    }
}
impl Finite for [f64; 3] {
    fn finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

/// Splits a polyline at its non-finite points.
fn segments<P: Finite + Copy>(pts: &[P]) -> Vec<Vec<P>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for p in pts {
        if p.finite() {
            cur.push(*p);
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Reduces a segment to about `max` points, keeping the first and last point and, in each
/// bucket, the minimum and the maximum of `key` (in their original order).
fn decimate_by<P: Copy>(seg: &[P], max: usize, key: impl Fn(&P) -> f64) -> Vec<P> {
    let max = max.max(4);
    if seg.len() <= max {
        return seg.to_vec();
    }
    let buckets = (max - 2) / 2;
    let inner = &seg[1..seg.len() - 1];
    let mut out = Vec::with_capacity(max);
    out.push(seg[0]);
    for b in 0..buckets {
        let lo = b * inner.len() / buckets;
        let hi = ((b + 1) * inner.len() / buckets)
            .max(lo + 1)
            .min(inner.len());
        if lo >= hi {
            continue;
        }
        let chunk = &inner[lo..hi];
        let (mut imin, mut imax) = (0, 0);
        for (j, p) in chunk.iter().enumerate() {
            if key(p) < key(&chunk[imin]) {
                imin = j;
            }
            if key(p) > key(&chunk[imax]) {
                imax = j;
            }
        }
        let (a, b) = (imin.min(imax), imin.max(imax));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out.push(seg[seg.len() - 1]);
    out
}

/// 3D decimation: min/max of the coordinate with the largest spread, plus a stride that keeps
/// the overall shape.
fn decimate3(seg: &[[f64; 3]], max: usize) -> Vec<[f64; 3]> {
    if seg.len() <= max {
        return seg.to_vec();
    }
    let stride = seg.len().div_ceil(max).max(1);
    let mut out: Vec<[f64; 3]> = seg.iter().step_by(stride).copied().collect();
    if out.last() != seg.last() {
        out.push(seg[seg.len() - 1]);
    }
    out
}

/// A padded axis range over finite values; degenerate ranges are widened.
fn axis_range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    let scale = lo.abs().max(hi.abs());
    if span <= 1e-9 * scale.max(1e-300) || span < 1e-12 {
        let d = (0.05 * scale).max(1e-3);
        return (lo - d, hi + d);
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Tick label format suited to a range.
fn tick_format(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs();
    let mag = lo.abs().max(hi.abs());
    let sci = mag >= 1e6 || (mag > 0.0 && mag < 1e-3);
    let decimals = if span > 0.0 {
        (-(span / 8.0).log10()).ceil().clamp(0.0, 8.0) as usize
    } else {
        2
    };
    move |v: &f64| {
        if sci {
            format!("{v:.1e}")
        } else {
            let s = format!("{v:.decimals$}");
            // avoid "-0.00"
            if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
                s[1..].to_string()
            } else {
                s
            }
        }
    }
}

fn percentile_label(x: f64) -> String {
    if x <= 1.0 {
        return "0%".into();
    }
    let p = 100.0 * (1.0 - 1.0 / x);
    let mut s = format!("{p:.6}");
    while s.ends_with('0') {
        s.pop();
    }
    if s.ends_with('.') {
        s.pop();
    }
    format!("{s}%")
}

// ---------------------------------------------------------------------------------------------
// Rendering
// ---------------------------------------------------------------------------------------------

/// Writes `<dir>/<name>.svg` and `<dir>/<name>.png`.
fn save(dir: &Path, name: &str, fig: &Figure) -> anyhow::Result<Vec<PathBuf>> {
    ensure_font()?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let svg = dir.join(format!("{name}.svg"));
    {
        let root = SVGBackend::new(&svg, fig.size).into_drawing_area();
        draw_figure(&root, fig, SVG)
            .and_then(|_| root.present().map_err(|e| anyhow!("{e}")))
            .with_context(|| format!("drawing {}", svg.display()))?;
    }
    let png = dir.join(format!("{name}.png"));
    {
        let root = BitMapBackend::new(&png, fig.size).into_drawing_area();
        draw_figure(&root, fig, PNG)
            .and_then(|_| root.present().map_err(|e| anyhow!("{e}")))
            .with_context(|| format!("drawing {}", png.display()))?;
    }
    Ok(vec![svg, png])
}

/// Converts plotters' errors (which borrow the backend's error type) into anyhow errors.
trait Plotted<T> {
    fn plotted(self) -> anyhow::Result<T>;
}
impl<T, E: std::fmt::Display> Plotted<T> for Result<T, E> {
    fn plotted(self) -> anyhow::Result<T> {
        self.map_err(|e| anyhow!("{e}"))
    }
}

fn line_style(l: &Line<impl Sized>) -> ShapeStyle {
    ShapeStyle {
        color: l.color.to_rgba(),
        filled: false,
        stroke_width: l.width,
    }
}

/// A solid polyline, as one path (SVG) or as separate segments (bitmap, see [`Raster`]).
fn draw_solid<DB: DrawingBackend, CT: CoordTranslate>(
    chart: &mut ChartContext<'_, DB, CT>,
    pts: Vec<CT::From>,
    style: ShapeStyle,
    raster: Raster,
) -> anyhow::Result<()>
where
    CT::From: Clone + 'static,
{
    if raster.segmented && style.stroke_width > 1 {
        chart
            .draw_series(pts.windows(2).map(|w| PathElement::new(w.to_vec(), style)))
            .plotted()?;
    } else {
        chart.draw_series(LineSeries::new(pts, style)).plotted()?;
    }
    Ok(())
}

fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    raster: Raster,
) -> anyhow::Result<()> {
    root.fill(&WHITE).plotted()?;
    let body = root
        .titled(&fig.title, (FONT, TITLE_SIZE).into_font().color(&BLACK))
        .plotted()?;
    let body = draw_legend(&body, &fig.legend)?;
    match &fig.body {
        Body::Panels { x_label, panels } => draw_panels(&body, x_label, panels, raster),
        Body::Path3d { lines } => draw_path3d(&body, lines, raster),
        Body::Percentiles { y_label, lines } => draw_percentiles(&body, y_label, lines, raster),
    }
}

/// Draws the legend as rows of entries under the title; returns the area below it.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> anyhow::Result<DrawingArea<DB, Shift>> {
    if entries.is_empty() {
        return Ok(area.clone());
    }
    let style = (FONT, LEGEND_SIZE).into_font().color(&BLACK);
    let (w, _) = area.dim_in_pixel();
    let (sample, gap, pad) = (36i32, 8i32, 28i32);
    let row_h = LEGEND_SIZE as i32 + 12;
    // lay out entries into rows
    let mut rows: Vec<Vec<(usize, i32)>> = vec![Vec::new()];
    let mut row_w = 0i32;
    let max_w = w as i32 - 40;
    for (i, e) in entries.iter().enumerate() {
        let (tw, _) = area.estimate_text_size(&e.label, &style).plotted()?;
        let ew = sample + gap + tw as i32;
        let cur = rows.last_mut().expect("rows is never empty");
        if !cur.is_empty() && row_w + pad + ew > max_w {
            rows.push(vec![(i, ew)]);
            row_w = ew;
        } else {
            row_w += if cur.is_empty() { ew } else { pad + ew };
            cur.push((i, ew));
        }
    }
    let height = rows.len() as i32 * row_h + 8;
    let (legend, rest) = area.split_vertically(height);
    for (r, row) in rows.iter().enumerate() {
        let total: i32 = row.iter().map(|(_, ew)| ew).sum::<i32>() + pad * (row.len() as i32 - 1);
        let mut x = (w as i32 - total) / 2;
        let y = 4 + r as i32 * row_h + row_h / 2;
        for &(i, ew) in row {
            let e = &entries[i];
            let st = ShapeStyle {
                color: e.color.to_rgba(),
                filled: false,
                stroke_width: 3,
            };
            if e.dashed {
                let mut sx = x;
                while sx < x + sample {
                    legend
                        .draw(&PathElement::new(
                            vec![(sx, y), ((sx + 7).min(x + sample), y)],
                            st,
                        ))
                        .plotted()?;
                    sx += 11;
                }
            } else {
                legend
                    .draw(&PathElement::new(vec![(x, y), (x + sample, y)], st))
                    .plotted()?;
            }
            let ty = y - LEGEND_SIZE as i32 / 2 - 1;
            legend
                .draw(&Text::new(
                    e.label.clone(),
                    (x + sample + gap, ty),
                    style.clone(),
                ))
                .plotted()?;
            x += ew + pad;
        }
    }
    Ok(rest)
}

fn draw_panels<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x_label: &str,
    panels: &[Panel],
    raster: Raster,
) -> anyhow::Result<()> {
    if panels.is_empty() {
        return Ok(());
    }
    let shared_x = x_range(panels.iter().flat_map(|p| p.lines.iter()));
    let areas = area.split_evenly((panels.len(), 1));
    for (n, (a, panel)) in areas.iter().zip(panels).enumerate() {
        let last = n + 1 == panels.len();
        let (x0, x1) = if panel.own_x {
            x_range(panel.lines.iter())
        } else {
            shared_x
        };
        let xfmt = tick_format(x0, x1);
        let (y0, y1) = axis_range(
            panel
                .lines
                .iter()
                .flat_map(|l| l.pts.iter().filter(|q| q.finite()).map(|q| q.1)),
        );
        let yfmt = tick_format(y0, y1);
        let mut chart = ChartBuilder::on(a)
            .margin_left(12)
            .margin_right(28)
            .margin_top(6)
            .margin_bottom(4)
            .x_label_area_size(if last { 52 } else { 28 })
            .y_label_area_size(100)
            .build_cartesian_2d(x0..x1, y0..y1)
            .plotted()?;
        chart
            .configure_mesh()
            .x_desc(if last { x_label } else { "" })
            .y_desc(panel.y_label.as_str())
            .label_style((FONT, TICK_SIZE))
            .axis_desc_style((FONT, DESC_SIZE))
            .bold_line_style(RGBColor(215, 215, 215))
            .light_line_style(RGBColor(240, 240, 240))
            .axis_style(RGBColor(80, 80, 80))
            .x_label_formatter(&xfmt)
            .y_label_formatter(&yfmt)
            .x_labels(12)
            .y_labels(6)
            .max_light_lines(1)
            .draw()
            .plotted()?;
        // series first, references on top
        let order = panel
            .lines
            .iter()
            .filter(|l| !l.dashed)
            .chain(panel.lines.iter().filter(|l| l.dashed));
        for l in order {
            for seg in segments(&l.pts) {
                let pts = decimate_by(&seg, raster.max_pts, |p| p.1);
                if l.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(pts, 9, 6, line_style(l)))
                        .plotted()?;
                } else {
                    draw_solid(&mut chart, pts, line_style(l), raster)?;
                }
            }
        }
    }
    Ok(())
}

/// The x extent of some lines' finite points (unpadded; (0, 1) when there are none).
fn x_range<'l>(lines: impl Iterator<Item = &'l Line<(f64, f64)>>) -> (f64, f64) {
    let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
    for q in lines.flat_map(|l| l.pts.iter().filter(|q| q.finite())) {
        x0 = x0.min(q.0);
        x1 = x1.max(q.0);
    }
    if !(x0.is_finite() && x1.is_finite()) {
        (0.0, 1.0)
    } else if x1 - x0 <= 0.0 {
        (x0, x0 + 1.0)
    } else {
        (x0, x1)
    }
}

fn draw_path3d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    lines: &[Line<[f64; 3]>],
    raster: Raster,
) -> anyhow::Result<()> {
    let finite = || {
        lines
            .iter()
            .flat_map(|l| l.pts.iter().filter(|p| p.finite()))
    };
    let (x0, x1) = axis_range(finite().map(|p| p[0]));
    let (y0, y1) = axis_range(finite().map(|p| p[1]));
    let (z0, z1) = axis_range(finite().map(|p| p[2]));
    let (fx, fy, fz) = (
        tick_format(x0, x1),
        tick_format(y0, y1),
        tick_format(z0, z1),
    );
    // plotters' 3D charts have a vertical second axis: chart (X, Y, Z) = world (x, z, y).
    let mut chart = ChartBuilder::on(area)
        .margin(30)
        .margin_left(40)
        .build_cartesian_3d(x0..x1, z0..z1, y0..y1)
        .plotted()?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.6;
        pb.pitch = 0.35;
        pb.scale = 0.8;
        pb.into_matrix()
    });
    chart
        .configure_axes()
        .label_style((FONT, TICK_SIZE))
        .bold_grid_style(RGBColor(210, 210, 210))
        .light_grid_style(RGBColor(238, 238, 238))
        .max_light_lines(2)
        .x_formatter(&fx)
        .y_formatter(&fz)
        .z_formatter(&fy)
        .x_labels(6)
        .y_labels(6)
        .z_labels(6)
        .draw()
        .plotted()?;
    let desc = (FONT, DESC_SIZE).into_font().color(&BLACK);
    let xm = 0.5 * (x0 + x1);
    let ym = 0.5 * (y0 + y1);
    let dz = 0.3 * (y1 - y0);
    let dx = 0.12 * (x1 - x0);
    chart
        .draw_series(std::iter::once(Text::new(
            "x (m)",
            (xm + 0.15 * (x1 - x0), z0, y1 + dz),
            desc.clone(),
        )))
        .plotted()?;
    chart
        .draw_series(std::iter::once(Text::new(
            "y (m)",
            (x1 + dx, z0, ym),
            desc.clone(),
        )))
        .plotted()?;
    chart
        .draw_series(std::iter::once(Text::new(
            "z (m)",
            (x0, z1 + 0.08 * (z1 - z0), y1),
            desc,
        )))
        .plotted()?;
    // shadows of the flown paths on the floor help to read the depth
    for l in lines.iter().filter(|l| !l.dashed) {
        let c = l.color;
        let light = RGBColor(
            ((c.0 as u16 + 255) / 2) as u8,
            ((c.1 as u16 + 255) / 2) as u8,
            ((c.2 as u16 + 255) / 2) as u8,
        );
        let style = ShapeStyle {
            color: light.to_rgba(),
            filled: false,
            stroke_width: 1,
        };
        for seg in segments(&l.pts) {
            let pts: Vec<(f64, f64, f64)> = decimate3(&seg, raster.max_pts)
                .into_iter()
                .map(|p| (p[0], z0, p[1]))
                .collect();
            draw_solid(&mut chart, pts, style, raster)?;
        }
    }
    // the reference's end point (the set point of a fixed-point flight is a single point)
    for l in lines.iter().filter(|l| l.dashed) {
        if let Some(p) = l.pts.iter().rev().find(|p| p.finite()) {
            let st = ShapeStyle {
                color: l.color.to_rgba(),
                filled: true,
                stroke_width: 1,
            };
            chart
                .draw_series(std::iter::once(Circle::new((p[0], p[2], p[1]), 5, st)))
                .plotted()?;
        }
    }
    let order = lines
        .iter()
        .filter(|l| !l.dashed)
        .chain(lines.iter().filter(|l| l.dashed));
    for l in order {
        for seg in segments(&l.pts) {
            let pts: Vec<(f64, f64, f64)> = decimate3(&seg, raster.max_pts)
                .into_iter()
                .map(|p| (p[0], p[2], p[1]))
                .collect();
            if l.dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts, 9, 6, line_style(l)))
                    .plotted()?;
            } else {
                draw_solid(&mut chart, pts, line_style(l), raster)?;
            }
        }
    }
    Ok(())
}

fn draw_percentiles<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    y_label: &str,
    lines: &[Line<(f64, f64)>],
    raster: Raster,
) -> anyhow::Result<()> {
    let xmax_data = lines
        .iter()
        .flat_map(|l| l.pts.iter().map(|p| p.0))
        .fold(1.0f64, f64::max);
    let decades = xmax_data.log10().ceil().clamp(4.0, 6.0) as i32;
    let xmax = 10f64.powi(decades);
    let mut keys = vec![1.0, 2.0];
    keys.extend((1..=decades).map(|d| 10f64.powi(d)));
    let ymax = lines
        .iter()
        .flat_map(|l| l.pts.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let ymax = if ymax > 0.0 { ymax * 1.08 } else { 1.0 };
    let yfmt = tick_format(0.0, ymax);
    let xfmt = |x: &f64| percentile_label(*x);
    let mut chart = ChartBuilder::on(area)
        .margin_left(12)
        .margin_right(36)
        .margin_top(8)
        .margin_bottom(8)
        .x_label_area_size(56)
        .y_label_area_size(100)
        .build_cartesian_2d((1.0..xmax).log_scale().with_key_points(keys), 0.0..ymax)
        .plotted()?;
    chart
        .configure_mesh()
        .x_desc("percentile")
        .y_desc(y_label)
        .label_style((FONT, TICK_SIZE))
        .axis_desc_style((FONT, DESC_SIZE))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .axis_style(RGBColor(80, 80, 80))
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .y_labels(8)
        .max_light_lines(1)
        .draw()
        .plotted()?;
    for l in lines {
        for seg in segments(&l.pts) {
            let pts = decimate_by(&seg, raster.max_pts, |p| p.1);
            draw_solid(&mut chart, pts, line_style(l), raster)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(n: usize, gain: f64) -> Vec<TelemetryRow> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let e = (-t / gain).exp();
                let refp = [(0.5 * t).cos(), (0.5 * t).sin(), 0.2 * t];
                TelemetryRow {
                    tick: k as u64,
                    t,
                    pos: [refp[0] - e, refp[1] - 0.5 * e, refp[2] - e],
                    pos_ref: refp,
                    euler: [0.1 * e * (20.0 * t).sin(), -0.1 * e, 0.3 * (1.0 - e)],
                    euler_ref: [0.05 * e * gain, -0.05 * e, 0.3],
                    wrench: [9.0 + e, 0.01 * e, -0.01 * e, 0.0],
                    motor_speeds: [400.0 + 10.0 * e; 4],
                    omega_cmd: [400.0; 4],
                    ..Default::default()
                }
            })
            .collect()
    }

    #[test]
    fn renders_all_plots() {
        let dir = std::env::temp_dir().join(format!("quadrig-plot-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let a = synthetic(10_000, 0.5);
        let mut b = synthetic(3_000, 1.5);
        b[100].pos[0] = f64::NAN;
        b[200].euler[2] = f64::INFINITY;
        let empty: Vec<TelemetryRow> = Vec::new();
        let flights = [
            Series {
                label: "fobsmc",
                rows: &a,
            },
            Series {
                label: "bsmc",
                rows: &b,
            },
            Series {
                label: "empty",
                rows: &empty,
            },
        ];
        let mut files = flight_plots(&dir, "synthetic", &flights).unwrap();
        files.extend(alpha_sweep_plot(&dir, "yaw error against alpha", &flights).unwrap());
        files.extend(flight_plots(&dir.join("none"), "nothing", &[]).unwrap());
        let lat: Vec<(f64, f64)> = (0..200)
            .map(|i| {
                let p = 100.0 * (1.0 - 10f64.powf(-(i as f64) / 40.0));
                (p, 5000.0 + 1000.0 * (i as f64 / 40.0).powi(2))
            })
            .chain([(100.0, 60_000.0), (f64::NAN, 1.0)])
            .collect();
        files.extend(
            latency_plot(
                &dir,
                "latency",
                "cycle latency",
                &[("loop".into(), lat), ("empty".into(), vec![])],
            )
            .unwrap(),
        );
        assert_eq!(files.len(), 2 * (5 + 1 + 5 + 1));
        for f in &files {
            let len = std::fs::metadata(f)
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
                .len();
            assert!(len > 0, "{} is empty", f.display());
        }
        for stem in [
            "position",
            "attitude",
            "inputs",
            "motors",
            "path3d",
            "yaw_error",
            "latency",
        ] {
            assert!(dir.join(format!("{stem}.png")).exists());
            assert!(dir.join(format!("{stem}.svg")).exists());
        }
        if std::env::var_os("QUADRIG_KEEP_PLOTS").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        } else {
            eprintln!("plots kept in {}", dir.display());
        }
    }

    #[test]
    fn decimation_keeps_extremes() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64, if i == 54_321 { 7.0 } else { 0.0 }))
            .collect();
        let d = decimate_by(&pts, 2000, |p| p.1);
        assert!(d.len() <= 2000);
        assert!(d.iter().any(|p| p.1 == 7.0));
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn percentile_labels() {
        assert_eq!(percentile_label(2.0), "50%");
        assert_eq!(percentile_label(10.0), "90%");
        assert_eq!(percentile_label(1e4), "99.99%");
        assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
    }
}
