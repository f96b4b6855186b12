//! After the flight: the processes' outputs in the run directory (their logs, or what is
//! recovered from their cycle files, and their timing summaries) merged into the run's
//! telemetry and metrics, joined with what the launcher saw into the report, and the
//! run's own files written beside them (`not_run.csv`, `cycle_timing.csv`, the loop's
//! histogram, `flight.mcap`, `metrics.json`, `timing.json`, the plots).

use super::host::{self, HostReport, NotRunReport};
use super::host_probe::Windows;
use super::logs::{self, LogsReport};
use super::machine;
use super::merge::{self, Merged};
use super::report::{Pids, RunReport};
use super::supervise::Fault;
use super::timing::TimingReport;
use crate::cli::RecordingOptions;
use crate::output;
use quadrig::config::RunConfig;
use quadrig::msg::{ControlCmd, MotorCmd, PlantState};
use quadrig::sim::evaluate;
use quadrig_runtime::log::CycleRecord;
use quadrig_runtime::shell::Outcome;
use quadrig_runtime::{Mode, Role};
use std::path::Path;

/// The flight as the launcher saw it: what the report holds besides the processes' own
/// outputs.
pub(super) struct Flown<'a> {
    /// The configuration flown.
    pub cfg: &'a RunConfig,
    /// realtime, lockstep or event.
    pub mode: Mode,
    /// The run directory, with the processes' outputs in it.
    pub dir: &'a Path,
    /// iceoryx2 service prefix (the flight's run id in the cycle files derives from it).
    pub prefix: &'a str,
    /// Period, phases of ctrl and mixer, ns.
    pub schedule_ns: [u64; 3],
    /// Start epoch, ns (0: the run failed before START).
    pub t0_ns: u64,
    /// The processes' ids.
    pub pids: Pids,
    /// Why the launch failed, if it did (a process ending before DONE fails it too).
    pub failure: Option<String>,
    /// Processes lost during the flight.
    pub faults: Vec<Fault>,
    /// What the live view did, if it ran.
    pub live: Option<crate::live::LiveStats>,
    /// CPUs kept awake during the flight.
    pub keep_awake_cpus: Vec<usize>,
    /// The host probe's windows, if they all ran.
    pub probes: Option<Windows>,
}

/// The files each process writes in its run directory.
fn proc_files(r: Role) -> Vec<String> {
    let n = r.name();
    let mut v = vec![
        format!("{n}.csv"),
        format!("{n}.timing.json"),
        logs::cycle_file_name(r),
    ];
    for h in ["wake", "exec", "input_age", "ipc"] {
        v.push(format!("{n}.{h}.hgrm"));
    }
    v
}

/// Copies the outputs of hand-started processes (`--external`) from their directory
/// `from` into the run directory `dir`; those not there are skipped.
pub(super) fn collect_external(from: &Path, dir: &Path) {
    for r in Role::ALL {
        for f in proc_files(r) {
            let src = from.join(&f);
            if src.exists() {
                let _ = std::fs::copy(&src, dir.join(&f));
            }
        }
    }
}

/// The three processes' logs.
struct Logs {
    plant: Vec<CycleRecord<PlantState>>,
    ctrl: Vec<CycleRecord<ControlCmd>>,
    mixer: Vec<CycleRecord<MotorCmd>>,
    /// Where each ends.
    report: LogsReport,
}

/// Each log from its CSV, or recovered from its cycle file (a killed process); one found
/// in neither is added to `missing`.
fn load_logs(
    dir: &Path,
    cfg: &RunConfig,
    prefix: &str,
    missing: &mut Vec<String>,
) -> anyhow::Result<Logs> {
    let flight = (cfg.hash(), quadrig_runtime::cycle_file::run_id(prefix));
    let plant = logs::load::<PlantState>(dir, Role::Plant, flight, missing)?;
    let ctrl = logs::load::<ControlCmd>(dir, Role::Ctrl, flight, missing)?;
    let mixer = logs::load::<MotorCmd>(dir, Role::Mixer, flight, missing)?;
    Ok(Logs {
        report: LogsReport {
            plant: plant.log,
            ctrl: ctrl.log,
            mixer: mixer.log,
        },
        plant: plant.records,
        ctrl: ctrl.records,
        mixer: mixer.records,
    })
}

/// `<binary>: no timing summary` for each process that wrote none.
fn no_summary(timing: &TimingReport) -> impl Iterator<Item = String> + '_ {
    timing
        .each()
        .into_iter()
        .filter(|(_, t)| t.is_none())
        .map(|(r, _)| format!("{}: no timing summary", r.binary()))
}

/// A process whose run did not end DONE (`<binary> ended Terminated`; the last of them).
fn ended_early(timing: &TimingReport) -> Option<String> {
    timing
        .each()
        .into_iter()
        .filter_map(|(r, t)| {
            t.as_ref()
                .filter(|t| t.outcome != Outcome::Done)
                .map(|t| format!("{} ended {:?}", r.binary(), t.outcome))
        })
        .last()
}

/// Gathers the run directory of a flight into its report, and writes the run's own
/// files: the recording with `rec`'s options, and the plots with `plots`.
pub(super) fn gather(f: Flown, rec: &RecordingOptions, plots: bool) -> anyhow::Result<RunReport> {
    let (cfg, dir) = (f.cfg, f.dir);
    let mut missing = Vec::new();
    let logs = load_logs(dir, cfg, f.prefix, &mut missing)?;
    let mut timing = TimingReport::read(dir);
    missing.extend(no_summary(&timing));
    let not_run = NotRunReport::of(&timing);
    output::write_atomic(
        &dir.join("not_run.csv"),
        host::not_run_csv(&timing).as_bytes(),
    )?;
    let host = f
        .probes
        .and_then(|(b, d, a)| HostReport::new(b, d, a, &timing));
    let merged = merge::merge(cfg, &logs.plant, &logs.ctrl, &logs.mixer)?;
    let metrics = evaluate(cfg, &merged.rows, &merged.final_state);
    output::write_atomic(
        &dir.join("cycle_timing.csv"),
        merge::cycle_timing_csv(&merged.rows, &logs.plant, &logs.ctrl, &logs.mixer).as_bytes(),
    )?;
    timing.loop_.sensor_to_actuator_ns = merged.sensor_to_actuator.summary();
    output::write_atomic(
        &dir.join("loop.sensor_to_actuator.hgrm"),
        merged
            .sensor_to_actuator
            .hgrm("loop sensor-to-actuator latency (plant publish x_k to mixer publish m_k)")
            .as_bytes(),
    )?;
    let failure = f.failure.or_else(|| ended_early(&timing));
    // Complete: the flight ran to its end (every process ran to DONE, which `failure`
    // covers, and every output is there). Misses and cycles not run are reported beside.
    let complete = failure.is_none() && missing.is_empty();
    let report = RunReport {
        schema_version: quadrig::config::SCHEMA_VERSION,
        metrics,
        mode: f.mode.name().into(),
        complete,
        failure,
        missing,
        live: f.live,
        faults: f.faults,
        not_run,
        logs: logs.report.clone(),
        failsafe: crate::recording::failsafe_events(cfg, &logs.mixer),
        host,
        timing,
        pids: f.pids,
        machine: machine::machine(),
        prefix: f.prefix.into(),
        schedule_ns: f.schedule_ns,
        t0_ns: f.t0_ns,
        keep_awake_cpus: f.keep_awake_cpus,
        run_dir: dir.display().to_string(),
    };
    write_outputs(dir, cfg, &report, &merged, &logs, rec, plots)?;
    Ok(report)
}

/// The recording (after the flight, from the processes' own logs), telemetry.csv with
/// `--csv`, metrics.json, timing.json and the plots.
fn write_outputs(
    dir: &Path,
    cfg: &RunConfig,
    report: &RunReport,
    merged: &Merged,
    logs: &Logs,
    rec: &RecordingOptions,
    plots: bool,
) -> anyhow::Result<()> {
    crate::recording::write(
        dir,
        cfg,
        &merged.rows,
        Some(&crate::recording::ProcLogs {
            plant: &logs.plant,
            ctrl: &logs.ctrl,
            mixer: &logs.mixer,
            verdict: report.host.as_ref().map(|h| h.verdict.clone()),
        }),
        rec.compression,
    )?;
    if rec.csv {
        output::write_telemetry(&dir.join("telemetry.csv"), &merged.rows)?;
    }
    output::write_atomic(
        &dir.join("metrics.json"),
        serde_json::to_string_pretty(&report.metrics)?.as_bytes(),
    )?;
    output::write_atomic(
        &dir.join("timing.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )?;
    if plots && !merged.rows.is_empty() {
        let title = format!(
            "{} / {} / rig {}",
            cfg.scenario.name, cfg.airframe.preset, report.mode
        );
        if let Err(e) = crate::plot::flight_plots(
            dir,
            &title,
            &[crate::plot::Series {
                label: cfg.controller.kind.as_str(),
                rows: &merged.rows,
            }],
        ) {
            eprintln!("warning: plots failed: {e:#}");
        }
    }
    Ok(())
}
