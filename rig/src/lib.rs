//! `rig`: the quadrig launcher, as a library with a thin `main`. It runs the paper's
//! experiments in one process (`sim`, `compare`, `sweep-alpha`), the real-time
//! three-process rig (`run`, `bench`), re-renders and exports recordings (`report`,
//! `export`), checks the host (`doctor`, `probe`), runs tuning and Monte Carlo campaigns
//! (`tune`, `montecarlo`, `merge`) and cleans up after dead processes (`clean`).
//!
//! The entry point is [`Cli`] (the command line, parsed with clap) and [`run`] (which
//! runs the command it names). A program of its own can do what the `rig` binary does, and
//! hand over to the rig after its own set-up:
//!
//! ```no_run
//! use clap::Parser;
//!
//! fn main() {
//!     // ... the program's own set-up ...
//!     if let Err(e) = rig::run(rig::Cli::parse()) {
//!         eprintln!("error: {e:#}");
//!         std::process::exit(2);
//!     }
//! }
//! ```
//!
//! Each subcommand is one module (`sim`, `compare`, `sweep_alpha`, `run`, `bench`,
//! `report_cmd`, `export`, `doctor`, `probe_cmd`, `tune`, `montecarlo`, `merge`, `clean`); the option groups several of them share are declared once, in
//! `cli`.

mod bench;
mod campaign;
mod clean;
mod cli;
mod compare;
mod doctor;
mod export;
mod fly;
mod host;
mod live;
mod merge;
mod montecarlo;
mod output;
mod probe_cmd;
mod progress;
mod recover;
mod report;
mod report_cmd;
mod run;
mod sim;
mod sweep_alpha;
mod tune;

use clap::{Parser, Subcommand};

/// The command line of `rig`: one subcommand and its options.
///
/// A bare `rig` prints the short usage (the subcommands, one line each, and the command
/// of a first flight) on stderr and exits with status 2, as for any other usage error;
/// it starts nothing.
#[derive(Parser, Debug)]
#[command(
    version,
    about,
    long_about = None,
    arg_required_else_help = true,
    after_help = FIRST_FLIGHT
)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// The last lines of `rig --help` (and of a bare `rig`): how to start.
const FIRST_FLIGHT: &str = "\
First flight: `rig run` (plant, controller and mixer as three real-time processes: the
fixed-point FOBSMC flight, 10 s at 1 kHz), or `rig sim` for the same flight in one process,
without real time. `rig <COMMAND> --help` gives a command's options.";

// Parsed once per process: the size difference between variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Cmd {
    /// Fly one controller in one process (lockstep, no real time); write telemetry and metrics.
    Sim(sim::SimArgs),
    /// Fly all five controllers (bc, smc, bsmc, fobsmc, pid) and print a Table-2-style table.
    Compare(compare::CompareArgs),
    /// The paper's Figure 4 study: FOBSMC yaw error against alpha.
    SweepAlpha(sweep_alpha::SweepArgs),
    /// Run the real-time rig: plant, controller and mixer as three processes over iceoryx2.
    ///
    /// With no options: the fixed-point FOBSMC flight, 10 s at 1 kHz, in real time.
    Run(run::RunArgs),
    /// Benchmark the rig's latency and jitter across rates and schedulers (with cyclictest
    /// beside it where installed).
    Bench(bench::BenchArgs),
    /// Re-render the report and plots of an existing run directory (from its flight.mcap).
    Report(report_cmd::ReportArgs),
    /// Export the recording of a run directory (flight.mcap) to other formats.
    Export(export::ExportArgs),
    /// Finish a run whose launcher was killed mid-flight: close its recording cut short
    /// (flight.mcap.tmp, every chunk written whole) as flight.mcap, compute its metrics.
    Recover(recover::RecoverArgs),
    // `doctor` and `probe` take their help (short and long) from their argument structs.
    Doctor(doctor::DoctorArgs),
    Probe(probe_cmd::ProbeArgs),
    /// Tune every controller's gains with CMA-ES on one cost, same budget and seeds.
    Tune(tune::TuneArgs),
    /// N seeded flights per controller over model, wind, noise, motor and initial-state draws.
    Montecarlo(montecarlo::MonteCarloArgs),
    /// Combine the shard files of a tune, montecarlo or sweep-alpha --tuned campaign.
    Merge(campaign::MergeArgs),
    // Help from its argument struct, like `doctor` and `probe`.
    Clean(clean::CleanArgs),
}

/// Runs the command `cli` names, to its end: what it prints goes to stdout (and progress
/// and warnings to stderr); an error says what went wrong (the `rig` binary prints it and
/// exits with status 2).
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim(a) => sim::main(a),
        Cmd::Compare(a) => compare::main(a),
        Cmd::SweepAlpha(a) => sweep_alpha::main(a),
        Cmd::Run(a) => run::main(a),
        Cmd::Bench(a) => bench::main(a),
        Cmd::Report(a) => report_cmd::main(a),
        Cmd::Export(a) => export::main(a),
        Cmd::Recover(a) => recover::main(a),
        Cmd::Doctor(a) => doctor::main(a),
        Cmd::Probe(a) => probe_cmd::main(a),
        Cmd::Tune(a) => tune::main(a),
        Cmd::Montecarlo(a) => montecarlo::main(a),
        Cmd::Merge(a) => merge::main(a),
        Cmd::Clean(a) => clean::main(a),
    }
}

#[cfg(test)]
mod cli_tests;
