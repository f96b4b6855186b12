//! `rig report`: the report and plots of an existing run directory, again. The metrics
//! are recomputed from the recording (`flight.mcap`) and the flown configuration
//! (`config.toml`), not read back from `metrics.json`, which is checked against them (a
//! `rig run` directory: its timing from `timing.json`, [`crate::run::report`]).

use crate::report::{paper, plot};
use crate::{output, run};
use anyhow::Context;
use quadrig::config::RunConfig;
use quadrig::control::ControllerKind;
use quadrig::sim::MetricsReport;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::PlantState;
use std::path::{Path, PathBuf};

/// Options of `rig report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A run directory written by rig sim, compare, sweep-alpha or run.
    run_dir: PathBuf,
    /// Print only the result as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
}

/// Entry point of `rig report`.
pub fn main(a: ReportArgs) -> anyhow::Result<()> {
    let dir = &a.run_dir;
    if !dir.is_dir() {
        anyhow::bail!("run directory {} does not exist", dir.display());
    }
    if dir.join("timing.json").exists() {
        return run::report(dir, a.json, a.no_plots);
    }
    let mut flights = Vec::new();
    let single = dir.join("metrics.json").exists();
    let subdirs: Vec<PathBuf> = if single {
        vec![dir.clone()]
    } else {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("metrics.json").exists())
            .collect();
        // The order `compare` flies them in, then by name (sweeps: by alpha label).
        let rank = |p: &PathBuf| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            (
                ControllerKind::COMPARED
                    .iter()
                    .position(|k| k.as_str() == name)
                    .unwrap_or(usize::MAX),
                name,
            )
        };
        v.sort_by_key(rank);
        v
    };
    if subdirs.is_empty() {
        anyhow::bail!(
            "{}: no metrics.json found (not a run directory)",
            dir.display()
        );
    }
    for sub in &subdirs {
        let stored: MetricsReport =
            serde_json::from_str(&std::fs::read_to_string(sub.join("metrics.json"))?)
                .with_context(|| format!("reading {}", sub.join("metrics.json").display()))?;
        let rows = output::read_flight_rows(sub)?;
        let m = recompute(sub, &rows, &stored)?;
        let label = if single {
            m.controller.clone()
        } else {
            sub.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        };
        flights.push((label, rows, m));
    }
    if !a.no_plots {
        let series: Vec<plot::Series> = flights
            .iter()
            .map(|f| plot::Series {
                label: &f.0,
                rows: &f.1,
            })
            .collect();
        plot::flight_plots(
            dir,
            &format!("{} / {}", flights[0].2.scenario, flights[0].2.airframe),
            &series,
        )?;
    }
    let metrics: Vec<&MetricsReport> = flights.iter().map(|f| &f.2).collect();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&metrics)?);
    } else if single {
        print!("{}", crate::report::table::metrics_table(metrics[0]));
    } else {
        print!("{}", paper::comparison_table(&metrics));
    }
    Ok(())
}

/// The metrics of the flight in `dir`, recomputed from its `rows` (its recording) and its
/// `config.toml` with [`quadrig::sim::evaluate`]. The recording has no state after the
/// last row, so the plant's final state (which only decides a diverged or crashed status)
/// is `stored`'s. Warns when `stored` (`metrics.json`) tells another story.
pub fn recompute(
    dir: &Path,
    rows: &[TelemetryRow],
    stored: &MetricsReport,
) -> anyhow::Result<MetricsReport> {
    let path = dir.join("config.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = RunConfig::from_toml(&path.display().to_string(), &text)?;
    let f = &stored.final_state;
    let last = PlantState {
        pos: f.pos,
        vel: f.vel,
        euler: f.euler,
        body_rates: f.rates,
        motor_speeds: rows.last().map_or([0.0; 4], |r| r.motor_speeds),
        flags: rows
            .last()
            .map_or(0, |r| r.flags & quadrig_msg::flags::CRASHED),
        ..PlantState::default()
    };
    let m = quadrig::sim::evaluate(&cfg, rows, &last);
    if m.channels != stored.channels || m.status != stored.status {
        eprintln!(
            "rig report: warning: {} disagrees with the recording; reporting the recording's metrics",
            dir.join("metrics.json").display()
        );
    }
    Ok(m)
}
