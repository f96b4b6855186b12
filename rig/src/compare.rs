//! `rig compare`: the five closed-loop controllers on one flight, each in its own
//! sub-directory of one run directory, and a Table-2-style table of them.

use crate::cli::{FlightOptions, OutputOptions, RecordingOptions};
use crate::fly::{batch, BatchPlot};
use crate::report::paper;
use quadrig::control::ControllerKind;

/// Options of `rig compare`.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    #[command(flatten)]
    flight: FlightOptions,
    #[command(flatten)]
    output: OutputOptions,
    #[command(flatten)]
    rec: RecordingOptions,
}

/// Entry point of `rig compare`.
pub fn main(a: CompareArgs) -> anyhow::Result<()> {
    let cfgs = ControllerKind::COMPARED
        .into_iter()
        .map(|k| Ok((k.as_str().to_string(), a.flight.resolve(Some(k), None)?)))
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
