//! `rig compare`: closed-loop controllers (the five built-in ones by default, and any
//! plug-in law) on one flight, each in its own
//! sub-directory of one run directory, and a Table-2-style table of them.

use crate::cli::{check_in_process, FlightOptions, LawChoice, OutputOptions, RecordingOptions};
use crate::fly::{batch, BatchPlot};
use crate::report::paper;

/// Options of `rig compare`.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    flight: FlightOptions,
    /// Controllers to fly, comma-separated, in table order: built-in families and the
    /// names of plug-in laws this program registered (docs/controllers.md).
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          default_value = "bc,smc,bsmc,fobsmc,pid", value_parser = LawChoice::parse)]
    controllers: Vec<LawChoice>,
    #[command(flatten)]
    output: OutputOptions,
    #[command(flatten)]
    rec: RecordingOptions,
}

/// Entry point of `rig compare`.
pub fn main(a: CompareArgs) -> anyhow::Result<()> {
    if let Some(open) = a.controllers.iter().find(|c| c.as_str() == "open-loop") {
        anyhow::bail!(
            "--controllers: {} is not a closed-loop controller",
            open.as_str()
        );
    }
    let cfgs = a
        .controllers
        .iter()
        .map(|k| {
            let cfg = a.flight.resolve(Some(k), None)?;
            check_in_process(&cfg)?;
            Ok((k.as_str().to_string(), cfg))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    batch(
        &a.output,
        "compare",
        &cfgs,
        &a.rec,
        BatchPlot::Flights,
        |flown| paper::comparison_table(&flown.iter().map(|f| &f.2).collect::<Vec<_>>()),
    )
}
