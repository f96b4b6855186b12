//! Plots like the paper's Figures 3-6, the latency percentiles of `rig bench` and the
//! campaign plots (SVG and PNG, with an embedded font).
//!
//! Every figure is written twice, as `<name>.svg` and `<name>.png`. Text is laid out (and, in
//! the PNG, rasterised) with DejaVu Sans compiled into the binary, so no system font library is
//! needed. Long series are decimated with a min/max-preserving bucketing before drawing, and
//! non-finite samples break a line instead of being drawn.
//!
//! One module per figure family ([`flight`]: Figures 3, 5 and 6; [`alpha`]: Figure 4;
//! [`latency`]: percentiles; [`campaign`]: box plots and cost against alpha), on a figure
//! model ([`figure`]) that [`draw`] renders, with the data helpers of [`data`].

mod alpha;
pub mod campaign;
mod data;
mod draw;
mod figure;
mod flight;
mod latency;

pub use alpha::alpha_sweep_plot;
pub use flight::{flight_plots, Series};
pub use latency::{latency_histogram, latency_plot, LogBins};

#[cfg(test)]
mod tests {
    use super::*;
    use quadrig::telemetry::TelemetryRow;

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
}
