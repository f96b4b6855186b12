//! Campaign plots: box plots of Monte Carlo metrics and the cost-against-alpha curve (SVG and
//! PNG, with the embedded font of [`super::draw`]).

use super::draw::{ensure_font, FONT};
use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;
use quadrig::campaign::Summary;
use std::path::Path;

const W: u32 = 1000;
const H: u32 = 600;

fn span(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let pad = ((hi - lo).abs() * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

/// One box per label: whiskers at the 5 and 95 % quantiles, box from 25 to 75 %, the median
/// as a line and the mean's 95 % bootstrap CI as a red bar. Writes `<name>.svg` and `.png`.
pub fn boxes(
    dir: &Path,
    name: &str,
    title: &str,
    items: &[(String, Summary)],
) -> anyhow::Result<()> {
    ensure_font()?;
    let lo = items.iter().map(|b| b.1.q05).fold(f64::INFINITY, f64::min);
    let hi = items
        .iter()
        .map(|b| b.1.q95)
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = span(lo, hi);
    draw_boxes(
        SVGBackend::new(&dir.join(format!("{name}.svg")), (W, H)).into_drawing_area(),
        title,
        items,
        (lo, hi),
    )?;
    draw_boxes(
        BitMapBackend::new(&dir.join(format!("{name}.png")), (W, H)).into_drawing_area(),
        title,
        items,
        (lo, hi),
    )
}

fn draw_boxes<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    items: &[(String, Summary)],
    (lo, hi): (f64, f64),
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let n = items.len().max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(-0.5f64..n as f64 - 0.5, lo..hi)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < items.len() {
                items[i as usize].0.clone()
            } else {
                String::new()
            }
        })
        .label_style((FONT, 15))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (i, (_, s)) in items.iter().enumerate() {
        if s.n == 0 {
            continue;
        }
        let x = i as f64;
        let c = Palette99::pick(i).to_rgba();
        let e = |r| anyhow!("{r}");
        chart
            .draw_series([Rectangle::new(
                [(x - 0.3, s.q25), (x + 0.3, s.q75)],
                c.mix(0.35).filled(),
            )])
            .map_err(e)?;
        chart
            .draw_series([Rectangle::new(
                [(x - 0.3, s.q25), (x + 0.3, s.q75)],
                c.stroke_width(2),
            )])
            .map_err(|r| anyhow!("{r}"))?;
        for seg in [
            vec![(x - 0.3, s.median), (x + 0.3, s.median)],
            vec![(x, s.q75), (x, s.q95)],
            vec![(x, s.q25), (x, s.q05)],
            vec![(x - 0.15, s.q95), (x + 0.15, s.q95)],
            vec![(x - 0.15, s.q05), (x + 0.15, s.q05)],
        ] {
            chart
                .draw_series([PathElement::new(seg, BLACK.stroke_width(2))])
                .map_err(|r| anyhow!("{r}"))?;
        }
        chart
            .draw_series([PathElement::new(
                vec![(x + 0.36, s.ci_lo), (x + 0.36, s.ci_hi)],
                RED.stroke_width(4),
            )])
            .map_err(|r| anyhow!("{r}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// The paper's Figure 4 claim, stated beside the tuned sweep (in the plot and the text).
pub const FIGURE4_CLAIM: &str =
    "paper, Figure 4: the yaw error grows with alpha; the smallest alpha (0.01) is best";

/// Held-out cost (mean and its 95 % CI) against alpha, with the paper's Figure 4 claim in
/// the legend. Writes `cost-vs-alpha.svg` / `.png`.
pub fn cost_vs_alpha(dir: &Path, title: &str, pts: &[(f64, Summary)]) -> anyhow::Result<()> {
    ensure_font()?;
    let lo = pts.iter().map(|p| p.1.ci_lo).fold(f64::INFINITY, f64::min);
    let hi = pts
        .iter()
        .map(|p| p.1.ci_hi)
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = span(lo, hi);
    let amin = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let amax = pts.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let (amin, amax) = span(amin, amax);
    let r = ((amin, amax), (lo, hi));
    draw_alpha(
        SVGBackend::new(&dir.join("cost-vs-alpha.svg"), (W, H)).into_drawing_area(),
        title,
        pts,
        r,
    )?;
    draw_alpha(
        BitMapBackend::new(&dir.join("cost-vs-alpha.png"), (W, H)).into_drawing_area(),
        title,
        pts,
        r,
    )
}

type Ranges = ((f64, f64), (f64, f64));

fn draw_alpha<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    pts: &[(f64, Summary)],
    ((amin, amax), (lo, hi)): Ranges,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(amin..amax, lo..hi)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("alpha")
        .y_desc("held-out cost J (mean, 95 % CI)")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1.mean)),
            BLUE.stroke_width(2),
        ))
        .map_err(|e| anyhow!("{e}"))?
        .label("ours: FOBSMC re-tuned at each alpha, held-out cost")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    // The paper's claim beside ours: its Figure 4 shows the yaw error growing with alpha,
    // the smallest alpha (0.01) best. It gives no numbers we could plot on this cost.
    chart
        .draw_series([PathElement::new(vec![(amin, hi), (amin, hi)], RED)])
        .map_err(|e| anyhow!("{e}"))?
        .label(FIGURE4_CLAIM)
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
    chart
        .configure_series_labels()
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for p in pts {
        chart
            .draw_series([PathElement::new(
                vec![(p.0, p.1.ci_lo), (p.0, p.1.ci_hi)],
                BLUE.stroke_width(2),
            )])
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .draw_series([Circle::new((p.0, p.1.mean), 4, BLUE.filled())])
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
