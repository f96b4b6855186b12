//! Flights in the simulator with their recordings, as `sim`, `compare` and `sweep-alpha`
//! fly them: one ([`fly_recorded`]), or a batch into the sub-directories of one fresh run
//! directory ([`batch`]).

use crate::cli::{OutputOptions, RecordingOptions};
use crate::report::plot;
use crate::{output, progress};
use anyhow::Context;
use quadrig::config::RunConfig;
use quadrig::sim::{evaluate, Flight, MetricsReport};
use quadrig::telemetry::TelemetryRow;
use std::path::Path;

/// A metrics JSON object with the run directory it was written to (`run_dir`).
pub fn with_dir(mut v: serde_json::Value, dir: &Path) -> serde_json::Value {
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("run_dir".into(), dir.display().to_string().into());
    }
    v
}

/// Flies `cfg` in the simulator while another thread writes the recording's chunks into
/// `dir` ([`output::write_flight`] finishes it).
pub fn fly_recorded(
    dir: &Path,
    cfg: &RunConfig,
    compression: quadrig_mcap::Compression,
) -> anyhow::Result<(Flight, quadrig_mcap::Streamer)> {
    let mut rec = quadrig_mcap::Streamer::start(dir, cfg, compression)?;
    let flight =
        quadrig::sim::simulate_blocks(cfg, quadrig_mcap::CYCLES_PER_CHUNK, &mut |b| rec.push(b));
    Ok((flight, rec))
}

/// One flight of a batch: its label (sub-directory), telemetry and metrics.
pub type Flown = (String, Vec<TelemetryRow>, MetricsReport);

/// What a batch command (`compare`, `sweep-alpha`) draws.
pub enum BatchPlot {
    /// Figures 3 and 5-6 of every flight ([`plot::flight_plots`]).
    Flights,
    /// The yaw error of every flight against alpha ([`plot::alpha_sweep_plot`]).
    YawError,
}

/// Flies each configuration into its own sub-directory of a fresh run directory under
/// `--out`, writes `<stem>.txt` (the table `table` makes) and `<stem>.json`, draws `plots`
/// (unless `--no-plots`) and prints either the table or (`--json`) the array of metrics.
pub fn batch(
    output: &OutputOptions,
    stem: &str,
    cfgs: &[(String, RunConfig)],
    rec: &RecordingOptions,
    plots: BatchPlot,
    table: impl Fn(&[Flown]) -> String,
) -> anyhow::Result<()> {
    let first = &cfgs.first().context("nothing to fly")?.1;
    let dir = output::fresh_run_dir(&output.out, &format!("{}-{stem}", first.scenario.name))?;
    let mut flown: Vec<Flown> = Vec::new();
    let progress = progress::Progress::new(cfgs.len() as u64, output.json);
    for (label, cfg) in cfgs {
        progress.step(label.replacen('-', " ", 1));
        let sub = dir.join(label);
        std::fs::create_dir(&sub).with_context(|| format!("creating {}", sub.display()))?;
        let (flight, streamer) = fly_recorded(&sub, cfg, rec.compression)?;
        let m = evaluate(cfg, &flight.rows, &flight.final_state);
        output::write_flight(&sub, cfg, &flight.rows, &m, rec.csv, streamer)?;
        flown.push((label.clone(), flight.rows, m));
        progress.inc(1);
    }
    let text = table(&flown);
    let metrics: Vec<serde_json::Value> = flown
        .iter()
        .map(|f| serde_json::to_value(&f.2).map(|v| with_dir(v, &dir)))
        .collect::<Result<_, _>>()?;
    let json_text = serde_json::to_string_pretty(&metrics)?;
    output::write_atomic(&dir.join(format!("{stem}.txt")), text.as_bytes())?;
    output::write_atomic(&dir.join(format!("{stem}.json")), json_text.as_bytes())?;
    if output.plots() {
        progress.set_message("plots");
        let series: Vec<plot::Series> = flown
            .iter()
            .map(|f| plot::Series {
                label: &f.0,
                rows: &f.1,
            })
            .collect();
        let what = format!("{} / {}", first.scenario.name, first.airframe.preset);
        match plots {
            BatchPlot::Flights => plot::flight_plots(&dir, &what, &series)?,
            BatchPlot::YawError => {
                plot::alpha_sweep_plot(&dir, &format!("yaw error against alpha, {what}"), &series)?
            }
        };
    }
    progress.finish();
    if output.json {
        println!("{json_text}");
    } else {
        print!("{text}");
        println!("run directory: {}", dir.display());
    }
    Ok(())
}
