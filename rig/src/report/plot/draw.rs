//! Drawing a [`Figure`] with plotters, as `<name>.svg` and `<name>.png`, with DejaVu Sans
//! compiled into the binary (so no system font library is needed).

use super::data::{
    axis_range, decimate3, decimate_by, percentile_label, segments, tick_format, Finite,
};
use super::figure::{Body, Figure, LegendEntry, Line, Panel};
use anyhow::{anyhow, Context};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans (licence: assets/fonts/LICENSE-DejaVu.txt).
static FONT_BYTES: &[u8] = include_bytes!("../../../../assets/fonts/DejaVuSans.ttf");
/// The family the embedded font is registered under.
pub(super) const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters once.
pub(super) fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
                .map_err(|_| "the embedded DejaVuSans.ttf is not a valid font".to_string())
        })
        .clone()
        .map_err(|e| anyhow!(e))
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

/// Writes `<dir>/<name>.svg` and `<dir>/<name>.png`.
pub(super) fn save(dir: &Path, name: &str, fig: &Figure) -> anyhow::Result<Vec<PathBuf>> {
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
        Body::LogHistogram { x_label, lines } => draw_log_histogram(&body, x_label, lines, raster),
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

/// Both axes logarithmic: x the latency (from a decade below the smallest to a decade
/// above the largest), y the count per bin (from 0.5, so that single events show).
fn draw_log_histogram<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x_label: &str,
    lines: &[Line<(f64, f64)>],
    raster: Raster,
) -> anyhow::Result<()> {
    let pts = || lines.iter().flat_map(|l| l.pts.iter().copied());
    let lo = pts()
        .map(|p| p.0)
        .filter(|x| *x > 0.0)
        .fold(f64::INFINITY, f64::min);
    let hi = pts().map(|p| p.0).fold(0.0f64, f64::max);
    let top = pts().map(|p| p.1).fold(1.0f64, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > 0.0 {
        (
            10f64.powf(lo.log10().floor()),
            10f64.powf(hi.log10().ceil() + 0.01),
        )
    } else {
        (0.1, 1e6)
    };
    let top = 10f64.powf(top.log10().ceil() + 0.01);
    let mut chart = ChartBuilder::on(area)
        .margin_left(12)
        .margin_right(36)
        .margin_top(8)
        .margin_bottom(8)
        .x_label_area_size(56)
        .y_label_area_size(100)
        .build_cartesian_2d((lo..hi).log_scale(), (0.5..top).log_scale())
        .plotted()?;
    let xfmt = |x: &f64| format!("{x}");
    let yfmt = |y: &f64| format!("{y:.0}");
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("cycles per bin")
        .label_style((FONT, TICK_SIZE))
        .axis_desc_style((FONT, DESC_SIZE))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .axis_style(RGBColor(80, 80, 80))
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .max_light_lines(1)
        .draw()
        .plotted()?;
    for l in lines {
        let style = line_style(l);
        for seg in segments(&l.pts) {
            chart
                .draw_series(seg.iter().map(|&p| Circle::new(p, 3, style.filled())))
                .plotted()?;
            draw_solid(&mut chart, seg, style, raster)?;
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
