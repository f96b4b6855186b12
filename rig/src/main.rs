//! `rig`: the quadrig launcher. Runs the paper's experiments in one process (`sim`,
//! `compare`, `sweep-alpha`), the real-time three-process rig (`run`, `bench`), and
//! re-renders reports (`report`), checks the host (`doctor`, `probe`), and runs tuning and
//! Monte Carlo campaigns (`tune`, `montecarlo`, `merge`).

mod bench;
mod campaign;
mod clean;
mod cli;
mod doctor;
mod host;
mod live;
mod merge;
mod montecarlo;
mod output;
mod probe_cmd;
mod progress;
mod report;
mod run;
mod tune;

use anyhow::Context;
use clap::{Parser, Subcommand};
use cli::{parse_controller, parse_motor_speeds, FlightOptions, RecordingOptions};
use quadrig::control::ControllerKind;
use quadrig::sim::{evaluate, MetricsReport};
use report::{paper, plot, table};
use std::path::{Path, PathBuf};

/// quadrig: a hardware-in-the-loop style rig for quadrotor flight control (FOBSMC and
/// baselines over iceoryx2).
#[derive(Parser, Debug)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

// Parsed once per process: the size difference between variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Cmd {
    /// Fly one controller in one process (lockstep, no real time); write telemetry and metrics.
    Sim(SimArgs),
    /// Fly all five controllers (bc, smc, bsmc, fobsmc, pid) and print a Table-2-style table.
    Compare(CompareArgs),
    /// The paper's Figure 4 study: FOBSMC yaw error against alpha.
    SweepAlpha(SweepArgs),
    /// Run the real-time rig: plant, controller and mixer as three processes over iceoryx2.
    /// With no arguments: the fixed-point FOBSMC flight, 10 s at 1 kHz, in real time.
    Run(run::RunArgs),
    /// Benchmark the rig's latency and jitter across rates and schedulers (with cyclictest
    /// beside it where installed).
    Bench(bench::BenchArgs),
    /// Re-render the report and plots of an existing run directory (from its flight.mcap).
    Report(ReportArgs),
    /// Export the recording of a run directory (flight.mcap) to other formats.
    Export(ExportArgs),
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

#[derive(clap::Args, Debug)]
struct SimArgs {
    #[command(flatten)]
    flight: FlightOptions,
    /// Controller: bc, smc, bsmc, fobsmc, pid, or open-loop (with --motor-speeds) [default: fobsmc].
    #[arg(long, value_parser = parse_controller)]
    controller: Option<ControllerKind>,
    /// Constant motor speeds W1,W2,W3,W4 in rad/s for --controller open-loop (implies it).
    #[arg(long, value_name = "W1,W2,W3,W4", value_parser = parse_motor_speeds)]
    motor_speeds: Option<[f64; 4]>,
    /// Root folder for the fresh run directory.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    out: PathBuf,
    /// Print only the metrics JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
    #[command(flatten)]
    rec: RecordingOptions,
}

#[derive(clap::Args, Debug)]
struct CompareArgs {
    #[command(flatten)]
    flight: FlightOptions,
    /// Root folder for the fresh run directory.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    out: PathBuf,
    /// Print only a JSON array of the five metrics objects on stdout.
    #[arg(long)]
    json: bool,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
    #[command(flatten)]
    rec: RecordingOptions,
}

#[derive(clap::Args, Debug)]
struct SweepArgs {
    #[command(flatten)]
    flight: FlightOptions,
    /// The orders to compare, comma-separated, each in (0, 1).
    #[arg(long, value_delimiter = ',', default_value = "0.01,0.05,0.1,0.2")]
    alphas: Vec<f64>,
    /// Root folder for the fresh run directory.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    out: PathBuf,
    /// Print only a JSON array of the metrics objects on stdout.
    #[arg(long)]
    json: bool,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
    #[command(flatten)]
    rec: RecordingOptions,
    /// Re-tune FOBSMC at each alpha (rig tune's options) and plot the held-out cost with its
    /// CI against alpha; needs --out-dir.
    #[arg(long)]
    tuned: bool,
    #[command(flatten)]
    tune: tune::TuneOptions,
    /// Seed, --shard, --threads of the --tuned campaign.
    #[arg(long, value_name = "DIR")]
    out_dir: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_name = "I/N", value_parser = campaign::parse_shard)]
    shard: Option<campaign::Shard>,
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
}

#[derive(clap::Args, Debug)]
struct ReportArgs {
    /// A run directory written by rig sim, compare, sweep-alpha or run.
    run_dir: PathBuf,
    /// Print only JSON.
    #[arg(long)]
    json: bool,
    /// Skip the plots.
    #[arg(long)]
    no_plots: bool,
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// A run directory written by rig sim, compare, sweep-alpha or run.
    run_dir: PathBuf,
    /// Write telemetry.csv (the same bytes `--csv` writes) into the run directory and each
    /// flight's sub-directory.
    #[arg(long)]
    csv: bool,
}

fn main() {
    // Behave like a Unix tool when stdout is closed early (`rig compare | head`).
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let result = match cli.cmd {
        None => run::main(run::RunArgs::default()),
        Some(Cmd::Sim(a)) => sim(a),
        Some(Cmd::Compare(a)) => compare(a),
        Some(Cmd::SweepAlpha(a)) => sweep(a),
        Some(Cmd::Run(a)) => run::main(a),
        Some(Cmd::Bench(a)) => bench::main(a),
        Some(Cmd::Report(a)) => report(a),
        Some(Cmd::Export(a)) => export(a),
        Some(Cmd::Doctor(a)) => doctor::main(a),
        Some(Cmd::Probe(a)) => probe_cmd::main(a),
        Some(Cmd::Tune(a)) => tune::main(a),
        Some(Cmd::Montecarlo(a)) => montecarlo::main(a),
        Some(Cmd::Merge(a)) => merge::main(a),
        Some(Cmd::Clean(a)) => clean::main(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

fn with_dir(mut v: serde_json::Value, dir: &Path) -> serde_json::Value {
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("run_dir".into(), dir.display().to_string().into());
    }
    v
}

/// Flies `cfg` in the simulator while another thread writes the recording's chunks into
/// `dir` ([`output::write_flight`] finishes it).
fn fly_recorded(
    dir: &Path,
    cfg: &quadrig::config::RunConfig,
    compression: quadrig_mcap::Compression,
) -> anyhow::Result<(quadrig::sim::Flight, quadrig_mcap::Streamer)> {
    let mut rec = quadrig_mcap::Streamer::start(dir, cfg, compression)?;
    let flight =
        quadrig::sim::simulate_blocks(cfg, quadrig_mcap::CYCLES_PER_CHUNK, &mut |b| rec.push(b));
    Ok((flight, rec))
}

fn sim(a: SimArgs) -> anyhow::Result<()> {
    let controller = match (a.controller, a.motor_speeds) {
        (None, Some(_)) => Some(ControllerKind::OpenLoop),
        (Some(k), Some(_)) if k != ControllerKind::OpenLoop => {
            anyhow::bail!(
                "--motor-speeds is only for --controller open-loop (got {})",
                k.as_str()
            )
        }
        (Some(ControllerKind::OpenLoop), None) => {
            anyhow::bail!("--controller open-loop needs --motor-speeds W1,W2,W3,W4 (rad/s)")
        }
        (k, _) => k,
    };
    let cfg = a.flight.resolve(controller, a.motor_speeds)?;
    let dir = output::fresh_run_dir(
        &a.out,
        &format!("{}-{}", cfg.scenario.name, cfg.controller.kind.as_str()),
    )?;
    let (flight, rec) = fly_recorded(&dir, &cfg, a.rec.compression)?;
    let m = evaluate(&cfg, &flight.rows, &flight.final_state);
    output::write_flight(&dir, &cfg, &flight.rows, &m, a.rec.csv, rec)?;
    if !a.no_plots {
        plot::flight_plots(
            &dir,
            &format!("{} / {}", cfg.scenario.name, cfg.airframe.preset),
            &[plot::Series {
                label: cfg.controller.kind.as_str(),
                rows: &flight.rows,
            }],
        )?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&with_dir(serde_json::to_value(&m)?, &dir))?
        );
    } else {
        print!("{}", table::metrics_table(&m));
        println!("run directory: {}", dir.display());
    }
    Ok(())
}

/// One flight of a batch: its label (sub-directory), telemetry and metrics.
type Flown = (String, Vec<quadrig::telemetry::TelemetryRow>, MetricsReport);

/// What a batch command (`compare`, `sweep-alpha`) draws.
enum BatchPlot {
    Flights,
    YawError,
}

/// Flies each configuration into its own sub-directory of a fresh run directory, writes
/// `<stem>.txt` (the table `table` makes) and `<stem>.json`, draws the plots and prints
/// either the table or (`--json`) the array of metrics.
fn batch(
    out: &Path,
    stem: &str,
    cfgs: &[(String, quadrig::config::RunConfig)],
    json: bool,
    rec: &RecordingOptions,
    plots: Option<BatchPlot>,
    table: impl Fn(&[Flown]) -> String,
) -> anyhow::Result<()> {
    let first = &cfgs.first().context("nothing to fly")?.1;
    let dir = output::fresh_run_dir(out, &format!("{}-{stem}", first.scenario.name))?;
    let mut flown: Vec<Flown> = Vec::new();
    let progress = progress::Progress::new(cfgs.len() as u64, json);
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
    if let Some(kind) = plots {
        progress.set_message("plots");
        let series: Vec<plot::Series> = flown
            .iter()
            .map(|f| plot::Series {
                label: &f.0,
                rows: &f.1,
            })
            .collect();
        let what = format!("{} / {}", first.scenario.name, first.airframe.preset);
        match kind {
            BatchPlot::Flights => plot::flight_plots(&dir, &what, &series)?,
            BatchPlot::YawError => {
                plot::alpha_sweep_plot(&dir, &format!("yaw error against alpha, {what}"), &series)?
            }
        };
    }
    progress.finish();
    if json {
        println!("{json_text}");
    } else {
        print!("{text}");
        println!("run directory: {}", dir.display());
    }
    Ok(())
}

fn compare(a: CompareArgs) -> anyhow::Result<()> {
    let cfgs = ControllerKind::COMPARED
        .into_iter()
        .map(|k| Ok((k.as_str().to_string(), a.flight.resolve(Some(k), None)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let plots = (!a.no_plots).then_some(BatchPlot::Flights);
    batch(&a.out, "compare", &cfgs, a.json, &a.rec, plots, |flown| {
        paper::comparison_table(&flown.iter().map(|f| &f.2).collect::<Vec<_>>())
    })
}

fn sweep(a: SweepArgs) -> anyhow::Result<()> {
    if a.tuned {
        let c = campaign::CampaignOptions {
            seed: a.seed,
            shard: a.shard,
            threads: a.threads,
            output: campaign::Finish {
                out: a.out_dir.clone().context("--tuned needs --out-dir DIR")?,
                json: a.json,
                no_plots: a.no_plots,
            },
        };
        return tune::sweep_main(&a.flight, &a.alphas, &a.tune, &c);
    }
    let cfgs = a
        .alphas
        .iter()
        .map(|&alpha| {
            let mut f = a.flight.clone();
            f.alpha = Some(alpha);
            Ok((
                format!("alpha-{alpha}"),
                f.resolve(Some(ControllerKind::Fobsmc), None)?,
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let plots = (!a.no_plots).then_some(BatchPlot::YawError);
    batch(
        &a.out,
        "sweep-alpha",
        &cfgs,
        a.json,
        &a.rec,
        plots,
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

fn report(a: ReportArgs) -> anyhow::Result<()> {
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
        let m: MetricsReport =
            serde_json::from_str(&std::fs::read_to_string(sub.join("metrics.json"))?)
                .with_context(|| format!("reading {}", sub.join("metrics.json").display()))?;
        let rows = output::read_flight_rows(sub)?;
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
        print!("{}", table::metrics_table(metrics[0]));
    } else {
        print!("{}", paper::comparison_table(&metrics));
    }
    Ok(())
}

/// The flight directories of a run directory: itself, or its sub-directories (batches).
fn flight_dirs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dir.join(quadrig_mcap::FILE).exists() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(quadrig_mcap::FILE).exists())
        .collect();
    v.sort();
    if v.is_empty() {
        anyhow::bail!(
            "{}: no {} found (not a run directory)",
            dir.display(),
            quadrig_mcap::FILE
        );
    }
    Ok(v)
}

fn export(a: ExportArgs) -> anyhow::Result<()> {
    if !a.csv {
        anyhow::bail!("nothing to export: pass --csv");
    }
    for d in flight_dirs(&a.run_dir)? {
        let rows = quadrig_mcap::read_rows(&d)?;
        let path = d.join("telemetry.csv");
        output::write_telemetry(&path, &rows)?;
        println!("{}", path.display());
    }
    Ok(())
}
