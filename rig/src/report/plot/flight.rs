//! The flight figures (the paper's Figures 3, 5 and 6): position and attitude against
//! their references, control inputs, motor speeds and the 3D path, one line per flight.

use super::draw::save;
use super::figure::{color, Body, Figure, LegendEntry, Line, Panel, REF_COLOR};
use plotters::style::RGBColor;
use quadrig::telemetry::TelemetryRow;
use std::path::{Path, PathBuf};

/// One labelled flight to draw.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The flight's telemetry.
    pub rows: &'a [TelemetryRow],
}

/// The legend entry for references drawn per series (they differ between flights).
const OWN_REF_LABEL: &str = "own reference (dashed, series colour)";

/// Position, attitude, control inputs, motor speeds and the 3D path.
pub fn flight_plots(dir: &Path, title: &str, flights: &[Series]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let legend_base = legend(flights);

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

fn series_points(rows: &[TelemetryRow], f: impl Fn(&TelemetryRow) -> f64) -> Vec<(f64, f64)> {
    rows.iter().map(|r| (r.t, f(r))).collect()
}

/// One legend entry per flight, in the flights' colours (solid lines).
pub(super) fn legend(flights: &[Series]) -> Vec<LegendEntry> {
    flights
        .iter()
        .enumerate()
        .map(|(i, f)| LegendEntry {
            label: f.label.to_string(),
            color: color(i),
            dashed: false,
        })
        .collect()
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

/// A panel of `f` against time, one line per flight, no reference.
pub(super) fn plain_panel(
    y_label: &str,
    flights: &[Series],
    f: impl Fn(&TelemetryRow) -> f64,
) -> Panel {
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
