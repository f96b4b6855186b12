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
//!   whether or not cyclictest is installed; the host verdict ([`run::host_verdict`], the
//!   sentence `rig run` prints) judges the worst process against it.

mod bridges;
mod cyclictest;
mod stress;

use crate::cli::{choice, named_choice, ControllerChoice, FlightOptions, OutputOptions};
use crate::progress::Progress;
use crate::run::{self, ProcMisses, RunArgs, RunOutcome, Scheduling};
use crate::{output, plot};
use anyhow::Context;
use quadrig::control::ControllerKind;
use quadrig_runtime::bridge::BackendKind;
use quadrig_runtime::probe::{self, ProbeConfig, ProbeResult};
use quadrig_runtime::sched::Policy;
use quadrig_runtime::shell::ProcTiming;
use quadrig_runtime::signals::{install_termination_handlers, termination_requested};
use quadrig_runtime::timing::Summary;
use quadrig_runtime::Mode;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

const DEFAULT_RATES: [f64; 5] = [250.0, 500.0, 1000.0, 2000.0, 4000.0];
const MAX_RATE_HZ: f64 = 100_000.0;
const MISS_LIMIT_PCT: f64 = 0.1;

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
    crate::cli::seconds_arg("--seconds", s, 0.0, 3600.0)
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

/// One point of the bench (a row of the table, `bench.csv` and `bench.json`). Latencies in
/// microseconds; `None` (empty in CSV, null in JSON) where not measured.
#[derive(Debug, Clone, Default, Serialize)]
struct Row {
    rate_hz: f64,
    scheduler: &'static str,
    load: &'static str,
    seconds: f64,
    /// Loop cycles planned, N = round(rate * seconds).
    cycles: u64,
    /// The policy the processes really obtained (read back by each; `mixed` if they differ).
    policy_obtained: Option<String>,
    /// Every process flew every cycle and ended normally.
    complete: bool,
    /// Why the rig run failed (or could not start).
    rig_error: Option<String>,
    wake_p50_us: Option<f64>,
    wake_p90_us: Option<f64>,
    wake_p99_us: Option<f64>,
    wake_p999_us: Option<f64>,
    wake_max_us: Option<f64>,
    /// Deadline misses summed over the three processes (a count; see miss_pct).
    deadline_misses: Option<u64>,
    plant_misses: Option<u64>,
    /// % of the plant's own planned cycles.
    plant_miss_pct: Option<f64>,
    ctrl_misses: Option<u64>,
    ctrl_miss_pct: Option<f64>,
    mixer_misses: Option<u64>,
    mixer_miss_pct: Option<f64>,
    /// The process with the largest miss fraction.
    worst_process: Option<&'static str>,
    worst_misses: Option<u64>,
    /// The worst process's misses, % of its own planned cycles.
    miss_pct: Option<f64>,
    overruns: Option<u64>,
    stale_inputs: Option<u64>,
    s2a_p50_us: Option<f64>,
    s2a_p99_us: Option<f64>,
    s2a_max_us: Option<f64>,
    rig_run_dir: Option<String>,
    ct_command: Option<String>,
    ct_interval_us: Option<u64>,
    ct_count: Option<u64>,
    ct_p50_us: Option<f64>,
    ct_p90_us: Option<f64>,
    ct_p99_us: Option<f64>,
    ct_p999_us: Option<f64>,
    ct_max_us: Option<f64>,
    ct_late: Option<u64>,
    ct_overflows: Option<u64>,
    /// Why cyclictest figures are missing.
    ct_note: Option<String>,
    probe_policy: Option<String>,
    probe_count: Option<u64>,
    probe_p50_us: Option<f64>,
    probe_p90_us: Option<f64>,
    probe_p99_us: Option<f64>,
    probe_p999_us: Option<f64>,
    probe_max_us: Option<f64>,
    probe_late: Option<u64>,
    probe_late_pct: Option<f64>,
    /// Why the probe figures are missing.
    probe_note: Option<String>,
    /// The worst process's miss fraction <= 2 x the probe's late fraction + 0.002.
    host_explains_misses: Option<bool>,
    /// The host verdict sentence (the one `rig run` prints).
    host_verdict: Option<String>,
    stress_command: Option<String>,
}

/// Distributions kept for the plots (percentile 0..100, ns).
struct Curves {
    name: String,
    title: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn summary_curve(s: &Summary) -> Vec<(f64, f64)> {
    if s.count == 0 {
        return Vec::new();
    }
    vec![
        (50.0, s.p50 as f64),
        (90.0, s.p90 as f64),
        (99.0, s.p99 as f64),
        (99.9, s.p999 as f64),
        (100.0, s.max as f64),
    ]
}

/// Reads an HdrHistogram percentile file (values in microseconds) as (percentile, ns).
fn hgrm_curve(path: &Path) -> Option<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).ok()?;
    let scale = if text
        .lines()
        .next()
        .is_some_and(|l| l.contains("microseconds"))
    {
        1000.0
    } else {
        1.0
    };
    let pts: Vec<(f64, f64)> = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let v: f64 = w.next()?.parse().ok()?;
            let p: f64 = w.next()?.parse().ok()?;
            (v.is_finite() && (0.0..=1.0).contains(&p)).then_some((100.0 * p, v * scale))
        })
        .collect();
    (!pts.is_empty()).then_some(pts)
}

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
        // The bench draws its own progress; the runs it makes stay quiet.
        output: OutputOptions {
            out: dir.to_path_buf(),
            json: true,
            no_plots: true,
        },
        bin_dir: a.bin_dir.clone(),
        no_keep_awake: a.no_keep_awake,
        // The bench probes the host itself, beside cyclictest, for as long as the rig flew.
        probe_seconds: Some(0.0),
        ..RunArgs::default()
    }
}

/// Fills the rig columns from a finished run.
fn fill_rig(row: &mut Row, out: &RunOutcome) {
    let r = &out.report;
    row.rig_run_dir = Some(out.dir.display().to_string());
    row.complete = r.complete;
    row.rig_error = r.failure.clone();
    let procs: Vec<&ProcTiming> = [&r.timing.plant, &r.timing.ctrl, &r.timing.mixer]
        .into_iter()
        .flatten()
        .collect();
    if procs.len() < 3 {
        let note = format!("{} of 3 processes wrote no timing summary", 3 - procs.len());
        row.rig_error = Some(
            row.rig_error
                .take()
                .map_or(note.clone(), |e| format!("{e}; {note}")),
        );
    }
    if procs.is_empty() {
        return;
    }
    let worst =
        |f: fn(&Summary) -> u64| procs.iter().map(|t| us(f(&t.wake_ns))).fold(0.0, f64::max);
    row.wake_p50_us = Some(worst(|s| s.p50));
    row.wake_p90_us = Some(worst(|s| s.p90));
    row.wake_p99_us = Some(worst(|s| s.p99));
    row.wake_p999_us = Some(worst(|s| s.p999));
    row.wake_max_us = Some(worst(|s| s.max));
    row.deadline_misses = Some(procs.iter().map(|t| t.deadline_misses).sum());
    for m in run::host::proc_misses(&r.timing) {
        let (count, pct) = match m.process {
            "plant" => (&mut row.plant_misses, &mut row.plant_miss_pct),
            "ctrl" => (&mut row.ctrl_misses, &mut row.ctrl_miss_pct),
            _ => (&mut row.mixer_misses, &mut row.mixer_miss_pct),
        };
        *count = Some(m.misses);
        *pct = Some(100.0 * m.fraction);
    }
    if let Some(w) = run::worst_misses(&r.timing) {
        row.worst_process = Some(w.process);
        row.worst_misses = Some(w.misses);
        row.miss_pct = Some(100.0 * w.fraction);
    }
    row.overruns = Some(procs.iter().map(|t| t.overruns).sum());
    row.stale_inputs = Some(procs.iter().map(|t| t.stale_inputs).sum());
    let policies: Vec<&str> = procs.iter().map(|t| t.scheduler.policy.as_str()).collect();
    row.policy_obtained = Some(if policies.iter().all(|p| *p == policies[0]) {
        policies[0].to_string()
    } else {
        "mixed".into()
    });
    let s2a = &r.timing.loop_.sensor_to_actuator_ns;
    if s2a.count > 0 {
        row.s2a_p50_us = Some(us(s2a.p50));
        row.s2a_p99_us = Some(us(s2a.p99));
        row.s2a_max_us = Some(us(s2a.max));
    }
}

fn rig_curves(out: &RunOutcome) -> Vec<(String, Vec<(f64, f64)>)> {
    let t = &out.report.timing;
    let mut v = Vec::new();
    for (name, pt) in [("plant", &t.plant), ("ctrl", &t.ctrl), ("mixer", &t.mixer)] {
        let curve = hgrm_curve(&out.dir.join(format!("{name}.wake.hgrm")))
            .or_else(|| pt.as_ref().map(|p| summary_curve(&p.wake_ns)))
            .unwrap_or_default();
        v.push((format!("rig {name} wake-up"), curve));
    }
    v
}

fn fill_probe(row: &mut Row, p: &ProbeResult, worst: Option<&ProcMisses>) {
    row.probe_policy = Some(p.policy.clone());
    row.probe_count = Some(p.wake_ns.count);
    row.probe_p50_us = Some(us(p.wake_ns.p50));
    row.probe_p90_us = Some(us(p.wake_ns.p90));
    row.probe_p99_us = Some(us(p.wake_ns.p99));
    row.probe_p999_us = Some(us(p.wake_ns.p999));
    row.probe_max_us = Some(us(p.wake_ns.max));
    row.probe_late = Some(p.late);
    row.probe_late_pct = Some(100.0 * p.late_fraction);
    if let Some(w) = worst {
        row.host_explains_misses = Some(run::host::host_explains(w.fraction, p.late_fraction));
        row.host_verdict = Some(run::host_verdict(p, p.late_fraction, w));
    }
}

fn fill_ct(row: &mut Row, r: &cyclictest::CtResult) {
    row.ct_count = Some(r.count);
    row.ct_p50_us = Some(r.p50_us);
    row.ct_p90_us = Some(r.p90_us);
    row.ct_p99_us = Some(r.p99_us);
    row.ct_p999_us = Some(r.p999_us);
    row.ct_max_us = Some(r.max_us);
    row.ct_late = Some(r.late);
    row.ct_overflows = Some(r.overflows);
}

/// The highest rate with fewer than 0.1 % misses, per scheduler and load.
#[derive(Debug, Clone, Serialize)]
struct Highest {
    scheduler: &'static str,
    load: &'static str,
    /// None: no rate measured met the limit.
    rate_hz: Option<f64>,
}

/// 1 kHz, SCHED_FIFO, idle: the rig beside cyclictest (reported, never a failure).
#[derive(Debug, Clone, Serialize)]
struct Comparison {
    rig_worst_process_misses: Option<u64>,
    ct_late: Option<u64>,
    /// rig misses <= cyclictest's late wake-ups.
    misses_within_ct_late: Option<bool>,
    rig_wake_p99_us: Option<f64>,
    ct_p99_us: Option<f64>,
    /// rig p99 / cyclictest p99.
    p99_ratio: Option<f64>,
    /// rig wake p99 <= 1.5 x cyclictest p99.
    p99_within_1_5x: Option<bool>,
    /// The host probe's wake-ups later than T/3, beside cyclictest's.
    probe_late: Option<u64>,
    probe_p99_us: Option<f64>,
}

#[derive(Debug, Serialize)]
struct BenchReport {
    schema_version: u32,
    run_dir: String,
    machine: serde_json::Value,
    rates_hz: Vec<f64>,
    seconds: f64,
    schedulers: Vec<&'static str>,
    loads: Vec<&'static str>,
    prio: u8,
    cyclictest: Option<String>,
    stress_ng: Option<String>,
    rows: Vec<Row>,
    highest_rate_under_0_1pct_misses: Vec<Highest>,
    fifo_1khz_idle_vs_cyclictest: Option<Comparison>,
    bridges: Vec<bridges::BridgeRow>,
    notes: Vec<String>,
}

fn highest(rows: &[Row], plan: &Plan) -> Vec<Highest> {
    let mut v = Vec::new();
    for &l in &plan.loads {
        for &s in &plan.schedulers {
            let measured: Vec<&Row> = rows
                .iter()
                .filter(|r| r.scheduler == s.name() && r.load == l.name())
                .collect();
            if measured.is_empty() {
                continue;
            }
            let rate = measured
                .iter()
                .filter(|r| r.rig_error.is_none() && r.miss_pct.is_some_and(|m| m < MISS_LIMIT_PCT))
                .map(|r| r.rate_hz)
                .fold(None, |acc: Option<f64>, x| {
                    Some(acc.map_or(x, |a| a.max(x)))
                });
            v.push(Highest {
                scheduler: s.name(),
                load: l.name(),
                rate_hz: rate,
            });
        }
    }
    v
}

fn comparison(rows: &[Row]) -> Option<Comparison> {
    let r = rows
        .iter()
        .find(|r| r.rate_hz == 1000.0 && r.scheduler == "fifo" && r.load == "idle")?;
    let within = match (r.worst_misses, r.ct_late) {
        (Some(m), Some(l)) => Some(m <= l),
        _ => None,
    };
    let (ratio, p99_ok) = match (r.wake_p99_us, r.ct_p99_us) {
        (Some(a), Some(b)) => ((b > 0.0).then(|| a / b), Some(a <= 1.5 * b)),
        _ => (None, None),
    };
    Some(Comparison {
        rig_worst_process_misses: r.worst_misses,
        ct_late: r.ct_late,
        misses_within_ct_late: within,
        rig_wake_p99_us: r.wake_p99_us,
        ct_p99_us: r.ct_p99_us,
        p99_ratio: ratio,
        p99_within_1_5x: p99_ok,
        probe_late: r.probe_late,
        probe_p99_us: r.probe_p99_us,
    })
}

fn f1(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.1}"))
}

fn f0(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.0}"))
}

fn n(v: Option<u64>) -> String {
    v.map_or_else(|| "-".into(), |x| x.to_string())
}

fn yes_no(b: Option<bool>) -> &'static str {
    match b {
        Some(true) => "yes",
        Some(false) => "no",
        None => "not measured",
    }
}

/// The human-readable table and its summary lines.
fn render(rep: &BenchReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "rig bench: realtime fixed-point FOBSMC, {} s per point, prio {} (plant; ctrl -1, mixer -2); latencies in us",
        rep.seconds, rep.prio
    );
    let _ = writeln!(
        s,
        "rig wake = worst of the 3 processes; misses p/c/m = deadline misses of plant/ctrl/mixer (skipped slots included); worst% = the worst process's misses, % of its own cycles; ct = cyclictest, pr = host probe, late = wake-ups later than the slot T/3"
    );
    let _ = writeln!(
        s,
        "{:>6} {:<6} {:<6} | {:>7} {:>7} {:>7} {:>8} | {:>14} {:>7} {:>5} | {:>6} {:>6} {:>7} {:>6} | {:>6} {:>6} {:>7} {:>6} | {:>7} {:>7}",
        "Hz", "sched", "load", "wake50", "wake99", "w99.9", "wakemax", "misses p/c/m", "worst%", "ovr", "ct50", "ct99", "ctmax", "late", "pr50", "pr99", "prmax", "late", "s2a50", "s2a99"
    );
    for r in &rep.rows {
        let pcm = match (r.plant_misses, r.ctrl_misses, r.mixer_misses) {
            (None, None, None) => "-".to_string(),
            (p, c, m) => format!("{}/{}/{}", n(p), n(c), n(m)),
        };
        let _ = writeln!(
            s,
            "{:>6} {:<6} {:<6} | {:>7} {:>7} {:>7} {:>8} | {:>14} {:>7} {:>5} | {:>6} {:>6} {:>7} {:>6} | {:>6} {:>6} {:>7} {:>6} | {:>7} {:>7}",
            r.rate_hz,
            r.scheduler,
            r.load,
            f1(r.wake_p50_us),
            f1(r.wake_p99_us),
            f1(r.wake_p999_us),
            f1(r.wake_max_us),
            pcm,
            r.miss_pct.map_or_else(|| "-".into(), |m| format!("{m:.3}")),
            n(r.overruns),
            f0(r.ct_p50_us),
            f0(r.ct_p99_us),
            f0(r.ct_max_us),
            n(r.ct_late),
            f0(r.probe_p50_us),
            f0(r.probe_p99_us),
            f0(r.probe_max_us),
            n(r.probe_late),
            f1(r.s2a_p50_us),
            f1(r.s2a_p99_us),
        );
    }
    for r in &rep.rows {
        let tag = format!("{} Hz {} {}", r.rate_hz, r.scheduler, r.load);
        let per: Vec<String> = [
            ("plant", r.plant_misses, r.plant_miss_pct),
            ("ctrl", r.ctrl_misses, r.ctrl_miss_pct),
            ("mixer", r.mixer_misses, r.mixer_miss_pct),
        ]
        .into_iter()
        .filter_map(|(who, m, p)| Some(format!("{who} {} ({:.3} %)", m?, p?)))
        .collect();
        if !per.is_empty() {
            let _ = writeln!(
                s,
                "{tag}: deadline misses of each process's own cycles: {}",
                per.join(", ")
            );
        }
        if let Some(v) = &r.host_verdict {
            let _ = writeln!(s, "{tag}: host: {v}");
        }
        if let Some(c) = &r.probe_note {
            let _ = writeln!(s, "note: {tag}: host probe: {c}");
        }
        if let Some(e) = &r.rig_error {
            let _ = writeln!(s, "note: {tag}: rig: {e}");
        }
        if let Some(p) = &r.policy_obtained {
            let want = if r.scheduler == "fifo" {
                "SCHED_FIFO"
            } else {
                "SCHED_OTHER"
            };
            if p != want {
                let _ = writeln!(
                    s,
                    "note: {tag}: asked for {want}, the processes obtained {p}"
                );
            }
        }
        if let Some(c) = &r.ct_note {
            let _ = writeln!(s, "note: {tag}: cyclictest: {c}");
        }
    }
    for note in &rep.notes {
        let _ = writeln!(s, "note: {note}");
    }
    for h in &rep.highest_rate_under_0_1pct_misses {
        let _ = writeln!(
            s,
            "highest rate with < {MISS_LIMIT_PCT} % misses ({}, {}): {}",
            h.scheduler,
            h.load,
            h.rate_hz.map_or_else(
                || "none of the rates measured".into(),
                |r| format!("{r} Hz")
            )
        );
    }
    match &rep.fifo_1khz_idle_vs_cyclictest {
        Some(c) => {
            let _ = writeln!(
                s,
                "1 kHz fifo idle: worst process's deadline misses {} <= cyclictest wake-ups later than T/3 {}: {} (host probe: {} late, p99 {} us)",
                n(c.rig_worst_process_misses),
                n(c.ct_late),
                yes_no(c.misses_within_ct_late),
                n(c.probe_late),
                f1(c.probe_p99_us)
            );
            let _ = writeln!(
                s,
                "1 kHz fifo idle: rig wake p99 {} us within 1.5x cyclictest p99 {} us{}: {}",
                f1(c.rig_wake_p99_us),
                f0(c.ct_p99_us),
                c.p99_ratio
                    .map_or(String::new(), |r| format!(" (ratio {r:.2})")),
                yes_no(c.p99_within_1_5x)
            );
        }
        None => {
            let _ = writeln!(
                s,
                "1 kHz fifo idle: not in this bench (no comparison with cyclictest)"
            );
        }
    }
    let m = &rep.machine;
    let g = |k: &str| {
        m.get(k).map_or_else(
            || "?".to_string(),
            |v| v.as_str().map_or_else(|| v.to_string(), String::from),
        )
    };
    if m.is_object() {
        let _ = writeln!(
            s,
            "machine: {}, {} cores, Linux {} ({}), preemption {}",
            g("cpu_model"),
            g("cores"),
            g("kernel"),
            g("kernel_version"),
            g("preemption")
        );
    }
    let _ = writeln!(s, "bench directory: {}", rep.run_dir);
    s
}

fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut w =
            csv::Writer::from_path(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        for r in rows {
            w.serialize(r)
                .with_context(|| format!("writing {}", tmp.display()))?;
        }
        w.flush()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Entry point of `rig bench`.
pub fn main(a: BenchArgs) -> anyhow::Result<()> {
    let plan = Plan::new(&a)?;
    install_termination_handlers()?;
    let root = a.output.out.clone();
    let dir = output::fresh_run_dir(&root, "bench")?;
    let mut notes = Vec::new();

    let ct_exe = if a.no_cyclictest {
        notes.push("cyclictest skipped (--no-cyclictest)".to_string());
        None
    } else {
        let f = cyclictest::find();
        if f.is_none() {
            notes.push(
                "cyclictest not installed (Debian: apt-get install rt-tests): the host probe alone is the machine baseline"
                    .into(),
            );
        }
        f
    };
    let mut loads = plan.loads.clone();
    let stress_exe = if loads.contains(&Load::Stress) {
        let f = stress::find();
        if f.is_none() {
            notes.push("stress-ng not installed (Debian: apt-get install stress-ng): --load stress skipped".into());
            loads.retain(|l| *l != Load::Stress);
        }
        f
    } else {
        None
    };

    let mut rows = Vec::new();
    let mut curves = Vec::new();
    let mut machine = serde_json::Value::Null;
    let total = if a.only_bridges {
        0
    } else {
        loads.len() * plan.schedulers.len() * plan.rates.len()
    };
    let mut done = 0;
    let progress = Progress::new(total as u64, a.output.json);
    'points: for &load in loads.iter().filter(|_| !a.only_bridges) {
        for &sched in &plan.schedulers {
            for &rate in &plan.rates {
                if termination_requested() {
                    notes.push("interrupted by a signal: the remaining points were not run".into());
                    break 'points;
                }
                done += 1;
                progress.println(format!(
                    "rig bench [{done}/{total}]: {rate} Hz, {}, {} ...",
                    sched.name(),
                    load.name()
                ));
                let point = format!(
                    "{rate} Hz, {}, {} ({done}/{total})",
                    sched.name(),
                    load.name()
                );
                let phase = |what: &str| progress.set_message(format!("{point} · {what}"));
                phase("rig");
                let cycles = (rate * plan.seconds).round() as u64;
                // Where `rig run` pins its processes by default (realtime mode).
                let rig_cpu = quadrig_runtime::sched::last_allowed_cpu();
                let mut row = Row {
                    rate_hz: rate,
                    scheduler: sched.name(),
                    load: load.name(),
                    seconds: plan.seconds,
                    cycles,
                    ..Row::default()
                };
                let stress = match (load, &stress_exe) {
                    (Load::Stress, Some(exe)) => {
                        let timeout = (2.0 * plan.seconds + 90.0).ceil() as u64;
                        match stress::Stress::start(
                            exe,
                            plan.stress_cpus,
                            plan.stress_load,
                            timeout,
                        ) {
                            Ok(s) => {
                                row.stress_command = Some(s.command_line.clone());
                                Some(s)
                            }
                            Err(e) => {
                                row.rig_error = Some(format!("stress-ng did not start: {e:#}"));
                                rows.push(row);
                                progress.inc(1);
                                continue;
                            }
                        }
                    }
                    _ => None,
                };
                let mut series = Vec::new();
                let mut worst = None;
                match run::execute(&rig_args(&a, &plan, &dir, rate, sched)) {
                    Ok(out) => {
                        if machine.is_null() {
                            machine = serde_json::to_value(&out.report.machine).unwrap_or_default();
                        }
                        fill_rig(&mut row, &out);
                        series = rig_curves(&out);
                        worst = run::worst_misses(&out.report.timing);
                    }
                    Err(e) => row.rig_error = Some(format!("{e:#}")),
                }
                // cyclictest and the probe are measured like the rig: same CPU, same
                // keep-awake thread.
                let awake = match (a.no_keep_awake, rig_cpu) {
                    (false, Some(c)) if !termination_requested() => {
                        quadrig_runtime::sched::KeepAwake::start(&[c]).ok()
                    }
                    _ => None,
                };
                match &ct_exe {
                    Some(exe) if !termination_requested() => {
                        let interval_us = ((1e6 / rate).round() as u64).max(1);
                        let ct = cyclictest::CtRun {
                            exe: exe.clone(),
                            prio: (sched == Sched::Fifo).then_some(plan.prio),
                            interval_us,
                            // The rig's slot with the default phases: T/3.
                            late_us: (interval_us / 3).max(1),
                            loops: cycles.max(1),
                            max_us: (4 * interval_us).max(10_000),
                            cpu: rig_cpu,
                        };
                        row.ct_command = Some(ct.command_line());
                        row.ct_interval_us = Some(interval_us);
                        phase("cyclictest");
                        let timeout = Duration::from_secs_f64(2.0 * plan.seconds + 30.0);
                        match cyclictest::run(&ct, timeout, termination_requested) {
                            Ok(r) => {
                                fill_ct(&mut row, &r);
                                series.push(("cyclictest".to_string(), r.curve));
                            }
                            Err(e) => row.ct_note = Some(e),
                        }
                    }
                    Some(_) => row.ct_note = Some("not run (interrupted)".into()),
                    None => row.ct_note = Some("not run (not installed or --no-cyclictest)".into()),
                }
                if termination_requested() {
                    row.probe_note = Some("not run (interrupted)".into());
                } else {
                    let period_ns = (1e9 / rate).round() as u64;
                    let mut cfg = ProbeConfig::for_rig(rate, plan.seconds, rig_cpu);
                    cfg.period_ns = period_ns;
                    cfg.cycles = cycles.max(1);
                    cfg.late_ns = period_ns / 3;
                    cfg.sched.priority = plan.prio;
                    if sched == Sched::Other {
                        cfg.sched.policy = Policy::Other;
                    }
                    phase("host probe");
                    match probe::run(&cfg) {
                        Ok(p) => {
                            fill_probe(&mut row, &p, worst.as_ref());
                            series.push(("host probe".to_string(), summary_curve(&p.wake_ns)));
                        }
                        Err(e) => row.probe_note = Some(e.to_string()),
                    }
                }
                drop(awake);
                if let Some(s) = stress {
                    s.stop();
                }
                if !series.is_empty() {
                    curves.push(Curves {
                        name: format!("wake-{rate}hz-{}-{}", sched.name(), load.name()),
                        title: format!(
                            "wake-up latency, {rate} Hz, SCHED_{}, {}",
                            sched.name().to_uppercase(),
                            load.name()
                        ),
                        series,
                    });
                }
                rows.push(row);
                progress.inc(1);
            }
        }
    }
    let bridge_rows = match &a.bridges {
        Some(kinds) if !termination_requested() => {
            progress.set_message("bridge round trips");
            let peers = bridges::Peers {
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
            };
            bridges::rows(kinds, &peers, &dir, 250.0, plan.seconds)
        }
        _ => Vec::new(),
    };
    if a.output.plots() {
        progress.set_message("plots");
    }

    if a.output.plots() {
        for c in &curves {
            if let Err(e) = plot::latency_plot(&dir, &c.name, &c.title, &c.series) {
                notes.push(format!("plot {} failed: {e:#}", c.name));
            }
        }
    }
    let rep = BenchReport {
        schema_version: 1,
        run_dir: dir.display().to_string(),
        machine,
        rates_hz: plan.rates.clone(),
        seconds: plan.seconds,
        schedulers: plan.schedulers.iter().map(|s| s.name()).collect(),
        loads: plan.loads.iter().map(|l| l.name()).collect(),
        prio: plan.prio,
        cyclictest: ct_exe.map(|p| p.display().to_string()),
        stress_ng: stress_exe.map(|p| p.display().to_string()),
        highest_rate_under_0_1pct_misses: highest(&rows, &plan),
        fifo_1khz_idle_vs_cyclictest: comparison(&rows),
        bridges: bridge_rows,
        rows,
        notes,
    };
    write_csv(&dir.join("bench.csv"), &rep.rows)?;
    output::write_atomic(
        &dir.join("bench.json"),
        serde_json::to_string_pretty(&rep)?.as_bytes(),
    )?;
    progress.finish();
    if a.output.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", render(&rep));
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

    fn row(rate: f64, sched: &'static str, miss: f64) -> Row {
        Row {
            rate_hz: rate,
            scheduler: sched,
            load: "idle",
            miss_pct: Some(miss),
            deadline_misses: Some(1),
            worst_misses: Some(1),
            wake_p99_us: Some(30.0),
            ct_p99_us: Some(25.0),
            ct_late: Some(0),
            ..Row::default()
        }
    }

    #[test]
    fn summaries() {
        let plan = Plan {
            rates: vec![500.0, 1000.0, 2000.0],
            seconds: 1.0,
            schedulers: vec![Sched::Fifo, Sched::Other],
            loads: vec![Load::Idle],
            prio: 80,
            stress_cpus: 2,
            stress_load: 50,
        };
        let rows = vec![
            row(500.0, "fifo", 0.0),
            row(1000.0, "fifo", 0.05),
            row(2000.0, "fifo", 0.5),
            row(500.0, "other", 1.0),
        ];
        let h = highest(&rows, &plan);
        assert_eq!(h.len(), 2);
        assert_eq!(h[0].rate_hz, Some(1000.0));
        assert_eq!(h[1].rate_hz, None);
        let c = comparison(&rows).unwrap();
        assert_eq!(c.misses_within_ct_late, Some(false));
        assert_eq!(c.p99_within_1_5x, Some(true));
        assert!(render(&BenchReport {
            schema_version: 1,
            run_dir: "x".into(),
            machine: serde_json::Value::Null,
            rates_hz: plan.rates.clone(),
            seconds: 1.0,
            schedulers: vec!["fifo"],
            loads: vec!["idle"],
            prio: 80,
            cyclictest: None,
            stress_ng: None,
            rows,
            highest_rate_under_0_1pct_misses: h,
            fifo_1khz_idle_vs_cyclictest: Some(c),
            bridges: vec![],
            notes: vec![],
        })
        .contains("1 kHz fifo idle"));
    }

    #[test]
    fn reads_hgrm() {
        let d = std::env::temp_dir().join(format!("quadrig-bench-hgrm-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("x.hgrm");
        std::fs::write(
            &p,
            "# wake; unit: microseconds\n       Value     Percentile TotalCount 1/(1-Percentile)\n\n       5.000 0.500000000000        5           2.00\n      10.000 1.000000000000       10\n#[Mean    =        7.000, StdDeviation   =        2.000]\n",
        )
        .unwrap();
        assert_eq!(
            hgrm_curve(&p),
            Some(vec![(50.0, 5000.0), (100.0, 10_000.0)])
        );
        assert_eq!(hgrm_curve(&d.join("missing.hgrm")), None);
        let _ = std::fs::remove_dir_all(&d);
    }
}
