//! `rig sim`: one controller's flight in one process (lockstep, no real time), with its
//! recording, metrics and plots in a fresh run directory.

use crate::cli::{ControllerChoice, FlightOptions, OutputOptions, RecordingOptions};
use crate::fly::{fly_recorded, with_dir};
use crate::output;
use crate::report::plot;
use quadrig::sim::evaluate;

/// Options of `rig sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    flight: FlightOptions,
    #[command(flatten)]
    controller: ControllerChoice,
    #[command(flatten)]
    output: OutputOptions,
    #[command(flatten)]
    rec: RecordingOptions,
}

/// Entry point of `rig sim`.
pub fn main(a: SimArgs) -> anyhow::Result<()> {
    let cfg = a.controller.resolve(&a.flight)?;
    crate::cli::check_in_process(&cfg)?;
    let dir = output::fresh_run_dir(
        &a.output.out,
        &format!("{}-{}", cfg.scenario.name, cfg.controller.label()),
    )?;
    let (flight, rec) = fly_recorded(&dir, &cfg, a.rec.compression)?;
    let m = evaluate(&cfg, &flight.rows, &flight.final_state);
    output::write_flight(&dir, &cfg, &flight.rows, &m, a.rec.csv, rec)?;
    if a.output.plots() {
        plot::flight_plots(
            &dir,
            &format!("{} / {}", cfg.scenario.name, cfg.airframe.preset),
            &[plot::Series {
                label: cfg.controller.label(),
                rows: &flight.rows,
            }],
        )?;
    }
    if a.output.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&with_dir(serde_json::to_value(&m)?, &dir))?
        );
    } else {
        print!("{}", crate::report::table::metrics_table(&m));
        println!("run directory: {}", dir.display());
    }
    Ok(())
}
