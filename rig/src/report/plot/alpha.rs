//! The alpha study's figure (the paper's Figure 4): the yaw error against time for several
//! alphas, with a panel zoomed on the part after the transient.

use super::data::Finite;
use super::draw::save;
use super::figure::{Body, Figure, Line, Panel};
use super::flight::{legend, plain_panel, Series};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Yaw error against time for several alphas (Figure 4).
pub fn alpha_sweep_plot(
    dir: &Path,
    title: &str,
    flights: &[Series],
) -> anyhow::Result<Vec<PathBuf>> {
    let legend = legend(flights);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_errors_wrap_into_the_half_open_circle() {
        assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
        assert_eq!(wrap_angle(-PI), PI);
        assert!(wrap_angle(f64::NAN).is_nan());
    }
}
