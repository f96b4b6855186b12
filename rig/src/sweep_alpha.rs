//! `rig sweep-alpha`: the paper's Figure 4 study, FOBSMC's yaw error against its order
//! alpha (one flight per alpha); with `--tuned`, FOBSMC re-tuned at each alpha as a
//! campaign ([`crate::tune::sweep_main`]).

use crate::campaign::CampaignOptions;
use crate::cli::LawChoice;
use crate::cli::{FlightOptions, RecordingOptions};
use crate::fly::{batch, BatchPlot};
use crate::report::paper;
use crate::tune;
use quadrig::control::ControllerKind;

/// Options of `rig sweep-alpha`. Its `--out` is the root of a fresh run directory, or with
/// `--tuned` the campaign's directory, then required (`--out-dir`, its older name, is a
/// hidden alias).
#[derive(clap::Args, Debug)]
#[command(mut_arg("out", |a| a.alias("out-dir").required_if_eq("tuned", "true")))]
pub struct SweepArgs {
    #[command(flatten)]
    flight: FlightOptions,
    /// The orders to compare, comma-separated, each in (0, 1).
    #[arg(long, value_delimiter = ',', default_value = "0.01,0.05,0.1,0.2")]
    alphas: Vec<f64>,
    #[command(flatten)]
    rec: RecordingOptions,
    /// Re-tune FOBSMC at each alpha (rig tune's options) and plot the held-out cost with its
    /// CI against alpha, as a campaign (--seed, --shard, --threads; written into --out).
    #[arg(long)]
    tuned: bool,
    #[command(flatten)]
    tune: tune::TuneOptions,
    #[command(flatten)]
    campaign: CampaignOptions,
}

/// Entry point of `rig sweep-alpha`.
pub fn main(a: SweepArgs) -> anyhow::Result<()> {
    if a.tuned {
        return tune::sweep_main(&a.flight, &a.alphas, &a.tune, &a.campaign);
    }
    let cfgs = a
        .alphas
        .iter()
        .map(|&alpha| {
            let mut f = a.flight.clone();
            f.alpha = Some(alpha);
            Ok((
                format!("alpha-{alpha}"),
                f.resolve(Some(&LawChoice::Builtin(ControllerKind::Fobsmc)), None)?,
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    batch(
        &a.campaign.output,
        "sweep-alpha",
        &cfgs,
        &a.rec,
        BatchPlot::YawError,
        |flown| {
            paper::sweep_table(
                &flown
                    .iter()
                    .map(|f| (f.2.fo.alpha, &f.1[..], &f.2))
                    .collect::<Vec<_>>(),
            )
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    /// `rig sweep-alpha` alone.
    #[derive(Parser)]
    struct Sweep {
        #[command(flatten)]
        a: SweepArgs,
    }

    fn out(args: &[&str]) -> std::path::PathBuf {
        Sweep::try_parse_from(std::iter::once("sweep-alpha").chain(args.iter().copied()))
            .expect("parses")
            .a
            .campaign
            .output
            .out
    }

    #[test]
    fn one_output_option_whose_older_name_still_works() {
        assert_eq!(out(&[]), std::path::Path::new("runs"));
        assert_eq!(out(&["--out", "d"]), std::path::Path::new("d"));
        assert_eq!(
            out(&["--tuned", "--out-dir", "d"]),
            std::path::Path::new("d")
        );
        let help = Sweep::command().render_help().to_string();
        assert!(!help.contains("--out-dir"), "{help}");
    }
}
