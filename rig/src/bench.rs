//! `rig bench`: the real-time rig's wake-up latency, deadline misses and sensor-to-actuator
//! latency across loop rates, schedulers (SCHED_OTHER, SCHED_FIFO) and background load
//! (idle, `stress-ng`), with the host probe ([`quadrig_runtime::probe`]) and, where
//! installed, `cyclictest` run in the same session, one after the other, at the same
//! priority, interval and CPU, so the rig's figures stand beside the machine's own.
//!
//! Each rig point is one [`crate::run::execute`] (realtime mode, fixed-point FOBSMC); its
//! run directory lands inside the bench directory, next to `bench.csv`, `bench.json` and
//! the latency plots.
//!
//! Definitions (also in `--help`):
//! - rig wake: wake-up latency (actual wake minus the slot start), the worst of the three
//!   processes at each percentile;
//! - misses: deadline misses per process (work that ended after the next phase's start,
//!   plus slots skipped after a late wake-up), each of its own planned cycles; miss % is
//!   the worst process's;
//! - cyclictest late: wake-ups later than the rig's slot (T/3, the budget a process has
//!   before the next phase starts), overflows of its histogram included. One cyclictest
//!   thread wakes once per period, like each rig process, so its late count compares with
//!   the misses of the worst single process (`worst_misses`);
//! - probe late: the same for the host probe, a plain loop built from the workspace, run
//!   whether or not cyclictest is installed; the host verdict
//!   ([`crate::run::host_verdict`], the sentence `rig run` prints) judges the worst process
//!   against it.
//!
//! This module holds the flags, their resolution ([`Plan`]) and the sequence; one module
//! per job below it: [`sweep`] (the points), [`probe`] (the host probe of a point),
//! [`report`] (rows, summaries, `bench.csv` and `bench.json`), [`render`] (the text),
//! [`bridges`] (the bridge round trips), [`cyclictest`] and [`stress`] (the outside tools).

mod bridges;
mod cyclictest;
mod probe;
mod render;
mod report;
mod stress;
mod sweep;

use crate::cli::{choice, named_choice, ControllerChoice, FlightOptions, OutputOptions};
use crate::output;
use crate::progress::Progress;
use crate::report::plot;
use crate::run::{RunArgs, Scheduling};
use quadrig::control::ControllerKind;
use quadrig_bridge::BackendKind;
use quadrig_runtime::signals::{install_termination_handlers, termination_requested};
use quadrig_runtime::Mode;
use std::path::{Path, PathBuf};

const DEFAULT_RATES: [f64; 5] = [250.0, 500.0, 1000.0, 2000.0, 4000.0];
const MAX_RATE_HZ: f64 = 100_000.0;

/// A scheduling policy of the three processes (and of cyclictest).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sched {
    /// SCHED_OTHER (the rig sets a 1 ns timer slack; cyclictest gets the same).
    Other,
    /// SCHED_FIFO at `--prio`.
    Fifo,
}

impl Sched {
    fn name(self) -> &'static str {
        match self {
            Sched::Other => "other",
            Sched::Fifo => "fifo",
        }
    }
}

/// The background load during a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Load {
    /// Nothing else started.
    Idle,
    /// `stress-ng --cpu N --cpu-load L` around the point.
    Stress,
}

impl Load {
    fn name(self) -> &'static str {
        match self {
            Load::Idle => "idle",
            Load::Stress => "stress",
        }
    }
}

fn parse_rate(s: &str) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| {
        format!("`{s}` is not a number (allowed: rates in Hz, 0 < rate <= {MAX_RATE_HZ})")
    })?;
    if !(v.is_finite() && v > 0.0 && v <= MAX_RATE_HZ) {
        return Err(format!(
            "rate {s} is out of range (allowed: 0 < rate <= {MAX_RATE_HZ} Hz)"
        ));
    }
    Ok(v)
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    crate::cli::seconds_arg("--seconds", s, 0.0, 604_800.0)
}

fn parse_prio(s: &str) -> Result<u8, String> {
    match s.trim().parse::<u8>() {
        Ok(p) if (3..=99).contains(&p) => Ok(p),
        _ => Err(format!(
            "`{s}` is not a valid priority (allowed: 3..=99; the rig uses P, P-1, P-2)"
        )),
    }
}

fn parse_stress_cpus(s: &str) -> Result<u32, String> {
    match s.trim().parse::<u32>() {
        Ok(n) if (1..=1024).contains(&n) => Ok(n),
        _ => Err(format!(
            "`{s}` is not a valid worker count (allowed: 1..=1024)"
        )),
    }
}

fn parse_stress_load(s: &str) -> Result<u32, String> {
    match s.trim().parse::<u32>() {
        Ok(n) if (1..=100).contains(&n) => Ok(n),
        _ => Err(format!(
            "`{s}` is not a valid load (allowed: 1..=100 percent)"
        )),
    }
}

/// Options of `rig bench`.
///
/// Each point (rate x scheduler x load) runs the rig once (realtime mode, fixed-point
/// FOBSMC, for --seconds), then, where installed, `cyclictest -m [-p PRIO] -i 1e6/RATE -l
/// RATE*S -q -h MAXUS` for as long, then the host probe for as long. "rig wake" is the
/// wake-up latency (wake minus slot start), the worst of the three processes at each
/// percentile; "misses" are deadline misses per process (skipped slots included), each of
/// its own planned cycles, "miss %" the worst process's; "ct late" and "probe late" count
/// cyclictest's and the probe's wake-ups later than the slot (T/3), compared with the worst
/// single process's misses.
#[derive(clap::Args, Debug, Default)]
#[command(after_help = AFTER_HELP)]
pub struct BenchArgs {
    /// Loop rates in Hz, comma-separated, each in (0, 100000] [default: 250,500,1000,2000,4000].
    #[arg(long, value_name = "HZ,...", value_delimiter = ',', value_parser = parse_rate, allow_negative_numbers = true)]
    pub rates: Option<Vec<f64>>,
    /// Seconds per point, for the rig and again for cyclictest and the host probe, in
    /// (0, 3600] [default: 10].
    #[arg(long, value_name = "S", value_parser = parse_seconds, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
    /// Scheduling policies, comma-separated: other (SCHED_OTHER, 1 ns timer slack), fifo
    /// (SCHED_FIFO at --prio) [default: other,fifo].
    #[arg(long, value_name = "POLICY,...", value_delimiter = ',',
          value_parser = choice(&[Sched::Other, Sched::Fifo], Sched::name))]
    pub schedulers: Option<Vec<Sched>>,
    /// Background load, comma-separated: idle, stress (`stress-ng --cpu N --cpu-load L`
    /// around each point; skipped with a note when stress-ng is not installed)
    /// [default: idle,stress].
    #[arg(long, value_name = "LOAD,...", value_delimiter = ',',
          value_parser = choice(&[Load::Idle, Load::Stress], Load::name))]
    pub load: Option<Vec<Load>>,
    /// SCHED_FIFO priority P in 3..=99: plant P, controller P-1, mixer P-2, cyclictest P
    /// [default: 80].
    #[arg(long, value_name = "P", value_parser = parse_prio)]
    pub prio: Option<u8>,
    /// stress-ng CPU workers for --load stress, 1..=1024 [default: 2].
    #[arg(long, value_name = "N", value_parser = parse_stress_cpus)]
    pub stress_cpus: Option<u32>,
    /// stress-ng load per worker in percent for --load stress, 1..=100 [default: 50].
    #[arg(long, value_name = "PCT", value_parser = parse_stress_load)]
    pub stress_load: Option<u32>,
    /// Do not run cyclictest even if it is installed.
    #[arg(long)]
    pub no_cyclictest: bool,
    /// Do not keep the rig's CPU awake (see `rig run --help`). By default the rig runs with
    /// its SCHED_IDLE keep-awake thread, and cyclictest then runs pinned to the same CPU
    /// with the same keep-awake thread, so that both are measured alike.
    #[arg(long)]
    pub no_keep_awake: bool,
    #[command(flatten)]
    /// The bench directory's root, `--json`, `--no-plots` (the latency plots).
    pub output: OutputOptions,
    /// Where plant-proc, ctrl-proc and mixer-proc are [default: next to this executable].
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// Also time the round trip over these plant bridges on loopback, comma-separated:
    /// native (against plant-native-sim), px4-mavlink and ardupilot-json (against RotorPy,
    /// which needs --peer-python). One lockstep fixed-point flight of
    /// rotorpy-hummingbird each, at 250 Hz for --seconds.
    #[arg(long, value_name = "BRIDGE,...", value_delimiter = ',',
          value_parser = named_choice(BRIDGES, BackendKind::parse))]
    pub bridges: Option<Vec<BackendKind>>,
    /// Only the bridge rows (--bridges): no rate points.
    #[arg(long, requires = "bridges")]
    pub only_bridges: bool,
    /// The Python with rotorpy and pymavlink for the RotorPy peers [default:
    /// .venv-ci/bin/python if it exists].
    #[arg(long, value_name = "PYTHON")]
    pub peer_python: Option<PathBuf>,
    /// The directory of rotorpy_px4.py and rotorpy_json.py [default: tests/python].
    #[arg(long, value_name = "DIR")]
    pub peer_scripts: Option<PathBuf>,
}

/// The bridges `--bridges` takes (every plant backend but the simulator).
const BRIDGES: &[&str] = &["native", "px4-mavlink", "ardupilot-json"];

const AFTER_HELP: &str = "\
Each point (rate x scheduler x load) runs the rig once (realtime mode, fixed-point FOBSMC, for
--seconds, the three processes pinned together on the last allowed CPU as `rig run` does by
default; its run directory lands inside the bench directory), then, where installed,
`cyclictest -m [-p PRIO] -i 1e6/RATE -l RATE*S -q -h MAXUS` for as long (SCHED_OTHER: no -p),
then the host probe (a plain loop of the same policy and priority) for as long, both on the
rig's CPU with the same keep-awake thread.
Columns (us): wake = rig wake-up latency (wake minus slot start), the worst of the three
processes at each percentile; misses p/c/m = deadline misses of plant, ctrl and mixer (work
ending after the next phase's start, skipped slots included); worst% = the worst process's
misses, % of its own planned cycles; ovr = overruns (work ending after the next period);
ct = cyclictest, pr = the host probe, late = their wake-ups later than the slot T/3
(cyclictest's histogram overflows included), to compare with the worst process's misses;
s2a = sensor-to-actuator latency. Below the table, per point: each process's misses of its
own cycles and the host verdict (the sentence `rig run` prints).
Writes bench.csv, bench.json and wake-*.svg/png plots into <OUT>/<stamp>-bench-<unique>/.
Run it as root (or with CAP_SYS_NICE) for SCHED_FIFO; without, the processes fall back to
SCHED_OTHER and the table says so.";

/// The resolved options.
struct Plan {
    rates: Vec<f64>,
    seconds: f64,
    schedulers: Vec<Sched>,
    loads: Vec<Load>,
    prio: u8,
    stress_cpus: u32,
    stress_load: u32,
}

impl Plan {
    fn new(a: &BenchArgs) -> anyhow::Result<Plan> {
        let non_empty = |what: &str, n: usize| -> anyhow::Result<()> {
            if n == 0 {
                anyhow::bail!("--{what}: needs at least one value");
            }
            Ok(())
        };
        let p = Plan {
            rates: a.rates.clone().unwrap_or_else(|| DEFAULT_RATES.to_vec()),
            seconds: a.seconds.unwrap_or(10.0),
            schedulers: a
                .schedulers
                .clone()
                .unwrap_or_else(|| vec![Sched::Other, Sched::Fifo]),
            loads: a
                .load
                .clone()
                .unwrap_or_else(|| vec![Load::Idle, Load::Stress]),
            prio: a.prio.unwrap_or(80),
            stress_cpus: a.stress_cpus.unwrap_or(2),
            stress_load: a.stress_load.unwrap_or(50),
        };
        non_empty("rates", p.rates.len())?;
        non_empty("schedulers", p.schedulers.len())?;
        non_empty("load", p.loads.len())?;
        for &r in &p.rates {
            if (r * p.seconds).round() < 1.0 {
                anyhow::bail!(
                    "--rates {r} with --seconds {}: less than one cycle",
                    p.seconds
                );
            }
        }
        Ok(p)
    }
}

/// The `rig run` options of one point: realtime, fixed-point FOBSMC for --seconds at
/// `rate` under `sched`, its run directory inside the bench directory `dir`.
fn rig_args(a: &BenchArgs, plan: &Plan, dir: &Path, rate: f64, sched: Sched) -> RunArgs {
    RunArgs {
        flight: FlightOptions {
            scenario: Some("fixed-point".into()),
            rate: Some(rate),
            duration: Some(plan.seconds),
            ..FlightOptions::default()
        },
        controller: ControllerChoice::closed_loop(ControllerKind::Fobsmc),
        mode: Some(Mode::Realtime),
        sched: Some(match sched {
            Sched::Other => Scheduling::Other,
            Sched::Fifo => Scheduling::Fifo,
        }),
        prio: Some([Some(plan.prio), Some(plan.prio - 1), Some(plan.prio - 2)]),
        // The bench draws its own progress; the runs it makes stay quiet. Each draws its
        // own plots when the bench does: its latency histogram on log axes among them.
        output: OutputOptions {
            out: dir.to_path_buf(),
            json: true,
            no_plots: !a.output.plots(),
        },
        bin_dir: a.bin_dir.clone(),
        no_keep_awake: a.no_keep_awake,
        // The bench probes the host itself, beside cyclictest, for as long as the rig flew.
        probe_seconds: Some(0.0),
        ..RunArgs::default()
    }
}

/// Where the bridge peers are: --bin-dir (else next to this executable), --peer-python
/// (else .venv-ci/bin/python if it exists), --peer-scripts (else tests/python).
fn peers(a: &BenchArgs) -> anyhow::Result<bridges::Peers> {
    Ok(bridges::Peers {
        bin_dir: match &a.bin_dir {
            Some(d) => d.clone(),
            None => std::env::current_exe()?
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default(),
        },
        python: a.peer_python.clone().or_else(|| {
            let p = PathBuf::from(".venv-ci/bin/python");
            p.exists().then_some(p)
        }),
        scripts: a
            .peer_scripts
            .clone()
            .unwrap_or_else(|| PathBuf::from("tests/python")),
    })
}

/// Entry point of `rig bench`.
pub fn main(a: BenchArgs) -> anyhow::Result<()> {
    let plan = Plan::new(&a)?;
    install_termination_handlers()?;
    let root = a.output.out.clone();
    let dir = output::fresh_run_dir(&root, "bench")?;
    let mut notes = Vec::new();
    let tools = sweep::Tools::find(&a, &plan, &mut notes);
    let total = if a.only_bridges {
        0
    } else {
        tools.loads.len() * plan.schedulers.len() * plan.rates.len()
    };
    let progress = Progress::new(total as u64, a.output.json);
    let points = sweep::run(&a, &plan, &tools, &dir, total, &progress, &mut notes);
    let bridge_rows = match &a.bridges {
        Some(kinds) if !termination_requested() => {
            progress.set_message("bridge round trips");
            bridges::rows(kinds, &peers(&a)?, &dir, 250.0, plan.seconds)
        }
        _ => Vec::new(),
    };
    if a.output.plots() {
        progress.set_message("plots");
        for c in &points.curves {
            if let Err(e) = plot::latency_plot(&dir, &c.name, &c.title, &c.series) {
                notes.push(format!("plot {} failed: {e:#}", c.name));
            }
        }
    }
    let rep = report::BenchReport {
        schema_version: 1,
        run_dir: dir.display().to_string(),
        machine: points.machine,
        rates_hz: plan.rates.clone(),
        seconds: plan.seconds,
        schedulers: plan.schedulers.iter().map(|s| s.name()).collect(),
        loads: plan.loads.iter().map(|l| l.name()).collect(),
        prio: plan.prio,
        cyclictest: tools.ct_exe.map(|p| p.display().to_string()),
        stress_ng: tools.stress_exe.map(|p| p.display().to_string()),
        highest_rate_under_0_1pct_misses: report::highest(&points.rows, &plan),
        fifo_1khz_idle_vs_cyclictest: report::comparison(&points.rows),
        bridges: bridge_rows,
        rows: points.rows,
        notes,
    };
    report::write(&dir, &rep)?;
    progress.finish();
    if a.output.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", render::render(&rep));
        if !rep.bridges.is_empty() {
            print!("{}", bridges::render(&rep.bridges));
        }
    }
    if termination_requested() {
        anyhow::bail!("interrupted (partial results in {})", dir.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_are_checked() {
        assert!(parse_rate("0").unwrap_err().contains("allowed"));
        assert!(parse_rate("-5").is_err());
        assert!(parse_rate("nan").is_err());
        assert!(parse_rate("abc").is_err());
        assert_eq!(parse_rate("1000"), Ok(1000.0));
        assert!(parse_seconds("0").is_err());
        assert!(parse_prio("2").is_err());
        assert_eq!(parse_prio("80"), Ok(80));
    }
}
