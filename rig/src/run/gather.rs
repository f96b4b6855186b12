//! After the flight: what the drain recorded during it (the merged telemetry, its metrics,
//! where each log ends) and the processes' own timing summaries (or, for a process killed
//! mid-flight, the ones rebuilt from its records), joined with what the launcher saw into
//! the report; and the run's own files written beside them (`not_run.csv`, the loop's
//! histogram, `flight.mcap` closed with the host verdict, `metrics.json`, `timing.json`,
//! the plots).

use super::drain::Recording;
use super::host::{self, HostReport, NotRunReport};
use super::host_probe::Windows;
use super::logs;
use super::machine;
use super::report::{Pids, RunReport};
use super::supervise::Fault;
use super::timing::TimingReport;
use crate::output;
use quadrig::config::RunConfig;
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
    let mut v = vec![format!("{n}.timing.json"), logs::cycle_file_name(r)];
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
    timing.each().into_iter().rev().find_map(|(r, t)| {
        t.as_ref()
            .filter(|t| t.outcome != Outcome::Done)
            .map(|t| format!("{} ended {:?}", r.binary(), t.outcome))
    })
}

/// For a process that wrote no timing summary (killed mid-flight), the one rebuilt from
/// its records as the drain read them, and its histograms; its log is then `recovered`.
fn write_rebuilt(dir: &Path, rec: &mut Recording) -> anyhow::Result<()> {
    let logs = &mut rec.logs;
    let lanes = [&mut logs.plant, &mut logs.ctrl, &mut logs.mixer];
    for ((role, log), rebuilt) in Role::ALL.into_iter().zip(lanes).zip(&rec.rebuilt) {
        let path = dir.join(format!("{}.timing.json", role.name()));
        let (Some(log), Some(rebuilt), false) = (log.as_mut(), rebuilt, path.exists()) else {
            continue;
        };
        output::write_atomic(
            &path,
            serde_json::to_string_pretty(&rebuilt.timing)?.as_bytes(),
        )?;
        for (name, text) in &rebuilt.hgrm {
            output::write_atomic(&dir.join(name), text.as_bytes())?;
        }
        log.recovered = true;
    }
    Ok(())
}

/// Gathers the run directory of a flight and what its drain recorded (`rec`) into its
/// report, and writes the run's own files: the recording closed with the host verdict,
/// and the plots with `plots`.
pub(super) fn gather(f: Flown, mut rec: Recording, plots: bool) -> anyhow::Result<RunReport> {
    let (cfg, dir) = (f.cfg, f.dir);
    write_rebuilt(dir, &mut rec)?;
    let mut missing = rec.unread.clone();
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
    let metrics = rec.evaluator.clone().finish(&rec.final_state);
    timing.loop_.sensor_to_actuator_ns = rec.sensor_to_actuator.summary();
    output::write_atomic(
        &dir.join("loop.sensor_to_actuator.hgrm"),
        rec.sensor_to_actuator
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
        logs: rec.logs.clone(),
        failsafe: rec.failsafe.clone(),
        drain: rec.stats.clone(),
        host,
        timing,
        foreign: read_foreign(dir),
        pids: f.pids,
        machine: machine::machine(),
        prefix: f.prefix.into(),
        schedule_ns: f.schedule_ns,
        t0_ns: f.t0_ns,
        keep_awake_cpus: f.keep_awake_cpus,
        run_dir: dir.display().to_string(),
    };
    let verdict = report.host.as_ref().map(|h| h.verdict.clone());
    rec.streamer.finish_run(verdict.as_deref())?;
    write_outputs(dir, cfg, &report, &rec.plot_rows, plots)?;
    if plots {
        let series: Vec<(String, &crate::report::plot::LogBins)> =
            rec.latency.iter().map(|(l, b)| (l.clone(), b)).collect();
        let title = format!(
            "latency, rig {} at {} Hz (log axes)",
            report.mode, cfg.sim.rate_hz
        );
        if let Err(e) = crate::report::plot::latency_histogram(dir, "latency", &title, &series) {
            eprintln!("warning: latency plot failed: {e:#}");
        }
    }
    Ok(report)
}

/// The relay's timing of an outside controller, if ctrl-proc flew one and wrote it.
fn read_foreign(dir: &Path) -> Option<quadrig_runtime::foreign::ForeignTiming> {
    let text = std::fs::read_to_string(dir.join("foreign.timing.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// metrics.json, timing.json and the plots (of the rows kept for them).
fn write_outputs(
    dir: &Path,
    cfg: &RunConfig,
    report: &RunReport,
    plot_rows: &[quadrig::telemetry::TelemetryRow],
    plots: bool,
) -> anyhow::Result<()> {
    output::write_atomic(
        &dir.join("metrics.json"),
        serde_json::to_string_pretty(&report.metrics)?.as_bytes(),
    )?;
    output::write_atomic(
        &dir.join("timing.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )?;
    if plots && !plot_rows.is_empty() {
        let title = format!(
            "{} / {} / rig {}",
            cfg.scenario.name, cfg.airframe.preset, report.mode
        );
        if let Err(e) = crate::report::plot::flight_plots(
            dir,
            &title,
            &[crate::report::plot::Series {
                label: cfg.controller.label(),
                rows: plot_rows,
            }],
        ) {
            eprintln!("warning: plots failed: {e:#}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::drain::Drain;
    use super::super::fixture::{self, TempDir, PREFIX};
    use super::super::host::NotRun;
    use super::super::logs::LogsReport;
    use super::*;
    use crate::cli::RecordingOptions;
    use quadrig::sim::{evaluate, MetricsReport};
    use quadrig_msg::{ControlCmd, PlantState};
    use quadrig_runtime::cycle_file::run_id;
    use quadrig_runtime::shell::ProcTiming;
    use quadrig_runtime::timing::Hist;

    fn flown<'a>(cfg: &'a RunConfig, dir: &'a Path, failure: Option<String>) -> Flown<'a> {
        Flown {
            cfg,
            mode: Mode::Lockstep,
            dir,
            prefix: PREFIX,
            schedule_ns: [1_000_000, 333_333, 666_667],
            t0_ns: fixture::T0,
            pids: Pids {
                plant: 4001,
                ctrl: 4002,
                mixer: 4003,
            },
            failure,
            faults: Vec::new(),
            live: None,
            keep_awake_cpus: Vec::new(),
            probes: None,
        }
    }

    /// The drain over the rings in `dir` (the flight over at once: one last pass), then
    /// the gathering.
    fn gather_dir(f: Flown, rec: &RecordingOptions) -> RunReport {
        let d = Drain::start(f.dir, f.dir, f.cfg, f.prefix, rec, &[]).unwrap();
        gather(f, d.finish().unwrap(), false).unwrap()
    }

    fn timings() -> [ProcTiming; 3] {
        [
            fixture::timing(Role::Plant, 201, 0, Vec::new()),
            fixture::timing(Role::Ctrl, 200, 0, Vec::new()),
            fixture::timing(Role::Mixer, 200, 0, Vec::new()),
        ]
    }

    fn read(dir: &Path, name: &str) -> String {
        std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    fn csv() -> RecordingOptions {
        RecordingOptions {
            csv: true,
            ..RecordingOptions::default()
        }
    }

    #[test]
    fn a_complete_flight_is_gathered_into_its_report_and_files() {
        let d = TempDir::new("gather-complete");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let t = timings();
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), Some(&t[1]), Some(&t[2])],
            [true; 3],
        );
        let r = gather_dir(flown(&cfg, d.path(), None), &csv());

        assert!(r.complete, "{:?} {:?}", r.failure, r.missing);
        assert_eq!(r.failure, None);
        assert!(r.missing.is_empty(), "{:?}", r.missing);
        assert_eq!(r.mode, "lockstep");
        let sim = quadrig::sim::simulate(&cfg);
        assert_eq!(r.metrics, evaluate(&cfg, &sim.rows, &sim.final_state));
        assert_eq!(r.metrics.cycles, 200);
        assert_eq!(r.metrics.flagged_cycles, 0);
        assert_eq!(r.timing.plant.as_ref(), Some(&t[0]));
        assert_eq!(r.timing.mixer.as_ref(), Some(&t[2]));
        let mut s2a = Hist::new().unwrap();
        (0..200).for_each(|k| s2a.record(fixture::s2a(k)));
        assert_eq!(r.timing.loop_.sensor_to_actuator_ns, s2a.summary());
        assert_eq!(r.not_run.ctrl, Some(NotRun::default()));
        let ctrl = r.logs.ctrl.as_ref().expect("read");
        assert!(!ctrl.recovered && ctrl.end.is_full(), "{ctrl:?}");
        assert_eq!((ctrl.end.completed, ctrl.end.lost), (200, 0));
        assert_eq!(r.logs.plant.as_ref().unwrap().end.completed, 201);
        assert!(r.failsafe.is_empty());
        assert_eq!(r.host, None);
        assert_eq!(r.pids.ctrl, 4002);
        assert_eq!(r.prefix, PREFIX);
        assert_eq!(r.t0_ns, fixture::T0);
        assert_eq!(r.schedule_ns, [1_000_000, 333_333, 666_667]);
        assert_eq!(r.run_dir, d.path().display().to_string());
        assert!(r.drain.passes >= 1);

        // The files beside the processes' own.
        let back: RunReport = serde_json::from_str(&read(d.path(), "timing.json")).unwrap();
        assert_eq!(back, r);
        let metrics: MetricsReport = serde_json::from_str(&read(d.path(), "metrics.json")).unwrap();
        assert_eq!(metrics, r.metrics);
        assert_eq!(read(d.path(), "not_run.csv"), "process,first,last\n");
        let ct = read(d.path(), "cycle_timing.csv");
        assert_eq!(ct.lines().count(), 201);
        assert_eq!(
            ct.lines().nth(4),
            Some("3,0,2300,33700,20000,81000,20000,484000")
        );
        assert_eq!(read(d.path(), "telemetry.csv").lines().count(), 201);
        // What the drain wrote during the flight is what `rig export` writes from the
        // recording after it.
        let exported = d.path().join("exported.csv");
        output::write_telemetry(&exported, &quadrig_mcap::read_rows(d.path()).unwrap()).unwrap();
        assert!(read(d.path(), "telemetry.csv") == read(d.path(), "exported.csv"));
        let csv = quadrig_runtime::log::read::<ControlCmd>(&d.path().join("ctrl.csv")).unwrap();
        assert_eq!(csv, logs.ctrl);
        assert!(read(d.path(), "loop.sensor_to_actuator.hgrm")
            .contains("loop sensor-to-actuator latency"));
        let rows = quadrig_mcap::read_rows(d.path()).unwrap();
        assert_eq!(rows.len(), 200);
        assert!(rows
            .iter()
            .zip(&sim.rows)
            .all(|(a, b)| a.compared_bits().eq(b.compared_bits())));
        assert!(!d.path().join("trajectory_3d.png").exists());
    }

    #[test]
    fn missing_outputs_and_processes_that_did_not_end_are_reported() {
        let d = TempDir::new("gather-missing");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let mut t = timings();
        t[0].missing_cycles = vec![[5, 7], [20, 20]];
        t[1].outcome = Outcome::ExitedEarly;
        t[2].outcome = Outcome::Terminated;
        // ctrl-proc wrote its timing summary but has no cycle file.
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), Some(&t[1]), Some(&t[2])],
            [true, false, true],
        );
        let r = gather_dir(flown(&cfg, d.path(), None), &csv());

        assert!(!r.complete);
        // The last process that did not end DONE.
        assert_eq!(r.failure.as_deref(), Some("mixer-proc ended Terminated"));
        assert_eq!(r.missing.len(), 1, "{:?}", r.missing);
        assert!(
            r.missing[0].starts_with("ctrl-proc: no log (") && r.missing[0].contains("ctrl.cycles"),
            "{}",
            r.missing[0]
        );
        assert_eq!(r.logs.ctrl, None);
        // Every row without the controller's command is flagged.
        assert_eq!(r.metrics.flagged_cycles, 200);
        assert_eq!(
            r.not_run.plant,
            Some(NotRun {
                count: 4,
                gaps: 2,
                longest: 3,
                first_ranges: vec![[5, 7], [20, 20]],
            })
        );
        assert_eq!(
            read(d.path(), "not_run.csv"),
            "process,first,last\nplant,5,7\nplant,20,20\n"
        );
        let flagged = quadrig_msg::flags::MISSED | quadrig_msg::flags::STALE;
        assert_eq!(
            read(d.path(), "cycle_timing.csv").lines().nth(1),
            Some(format!("0,{flagged},2000,34000,,,20000,481000").as_str())
        );
    }

    #[test]
    fn without_csv_the_run_directory_holds_the_recording_and_no_csv() {
        let d = TempDir::new("gather-nocsv");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let t = timings();
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), Some(&t[1]), Some(&t[2])],
            [true; 3],
        );
        let r = gather_dir(flown(&cfg, d.path(), None), &RecordingOptions::default());
        assert!(r.complete);
        for f in [
            "telemetry.csv",
            "cycle_timing.csv",
            "plant.csv",
            "ctrl.csv",
            "mixer.csv",
        ] {
            assert!(!d.path().join(f).exists(), "{f}");
        }
        assert_eq!(quadrig_mcap::read_rows(d.path()).unwrap().len(), 200);
    }

    #[test]
    fn a_failed_launch_keeps_its_own_failure_and_names_absent_summaries() {
        let d = TempDir::new("gather-failed");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let mut t = timings();
        t[2].outcome = Outcome::Terminated;
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), None, Some(&t[2])],
            [true, false, true],
        );
        let why = "no READY within 20 s from ctrl-proc (pid 4002)".to_string();
        let r = gather_dir(
            flown(&cfg, d.path(), Some(why.clone())),
            &RecordingOptions::default(),
        );
        assert_eq!(r.failure, Some(why));
        assert!(
            r.missing
                .contains(&"ctrl-proc: no timing summary".to_string()),
            "{:?}",
            r.missing
        );
        assert_eq!(r.timing.ctrl, None);
        assert_eq!(r.not_run.ctrl, None);
        assert!(!r.complete);
    }

    #[test]
    fn a_killed_process_is_recovered_from_its_ring() {
        let d = TempDir::new("gather-recovered");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let t = timings();
        // ctrl-proc killed after 120 cycles: no timing summary, its ring.
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), None, Some(&t[2])],
            [true, false, true],
        );
        fixture::write_ring(
            d.path(),
            &cfg,
            Role::Ctrl,
            &logs.ctrl[..120],
            run_id(PREFIX),
        );
        let r = gather_dir(flown(&cfg, d.path(), None), &csv());

        let log = r.logs.ctrl.as_ref().expect("the ring was read");
        assert!(log.recovered);
        assert_eq!(log.file, "ctrl.cycles");
        assert_eq!(log.end.completed, 120);
        assert_eq!(log.end.last_cycle, Some(119));
        assert_eq!(log.end.unwritten, 80);
        assert!(r.missing.is_empty(), "{:?}", r.missing);
        // Its timing summary, rebuilt: the cycles it ran, ended `failed`.
        let ctrl = r.timing.ctrl.as_ref().expect("rebuilt");
        assert_eq!(ctrl.cycles, 120);
        assert_eq!(ctrl.missing_cycles, vec![[120, 199]]);
        assert_eq!(r.failure.as_deref(), Some("ctrl-proc ended Failed"));
        assert_eq!(r.metrics.flagged_cycles, 80);
        // The files the process did not write, written for it.
        let csv = quadrig_runtime::log::read::<ControlCmd>(&d.path().join("ctrl.csv")).unwrap();
        assert_eq!(&csv[..120], &logs.ctrl[..120]);
        assert!(d.path().join("ctrl.timing.json").exists());
        assert!(d.path().join("ctrl.wake.hgrm").exists());
    }

    #[test]
    fn a_ring_that_wrapped_unread_counts_the_cycles_lost_from_the_record() {
        let d = TempDir::new("gather-lost");
        let mut cfg = fixture::config(0.2);
        cfg.sim.ring_s = 0.05; // 50 slots
        let logs = fixture::logs(&cfg);
        let t = timings();
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), Some(&t[1]), Some(&t[2])],
            [false; 3],
        );
        let id = run_id(PREFIX);
        fixture::write_ring(d.path(), &cfg, Role::Plant, &logs.plant, id);
        fixture::write_ring(d.path(), &cfg, Role::Ctrl, &logs.ctrl, id);
        fixture::write_ring(d.path(), &cfg, Role::Mixer, &logs.mixer, id);
        let r = gather_dir(flown(&cfg, d.path(), None), &RecordingOptions::default());
        // Written with nobody draining: all but the last 50 of each ring were overwritten.
        let p = r.logs.plant.as_ref().unwrap();
        assert_eq!((p.end.completed, p.end.lost), (50, 151));
        assert_eq!(p.end.lost_ranges, vec![[0, 150]]);
        assert!(
            p.end.line().contains("151 lost from the record"),
            "{}",
            p.end.line()
        );
        assert_eq!(r.drain.lost, 151 + 150 + 150);
        // The rows stop where the plant's record does.
        assert_eq!(r.metrics.cycles, 0);
        let _ = PlantState::default();
    }

    #[test]
    fn a_cycle_file_of_another_flight_is_refused() {
        let d = TempDir::new("gather-foreign");
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        let t = timings();
        fixture::write_run_dir(
            d.path(),
            &logs,
            [Some(&t[0]), Some(&t[1]), Some(&t[2])],
            [true, false, true],
        );
        fixture::write_ring(
            d.path(),
            &cfg,
            Role::Ctrl,
            &logs.ctrl,
            run_id("another-run"),
        );
        let r = gather_dir(flown(&cfg, d.path(), None), &RecordingOptions::default());
        assert_eq!(r.logs.ctrl, None);
        assert_eq!(r.missing.len(), 1, "{:?}", r.missing);
        assert!(
            r.missing[0].contains("is of another flight"),
            "{}",
            r.missing[0]
        );
        let _: LogsReport = r.logs;
    }

    #[test]
    fn external_outputs_are_copied_into_the_run_directory() {
        let from = TempDir::new("external-from");
        let to = TempDir::new("external-to");
        for f in [
            "plant.csv",
            "ctrl.timing.json",
            "mixer.cycles",
            "mixer.ipc.hgrm",
            "other.txt",
        ] {
            std::fs::write(from.path().join(f), f).unwrap();
        }
        collect_external(from.path(), to.path());
        let mut got: Vec<String> = std::fs::read_dir(to.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        got.sort();
        assert_eq!(got, ["ctrl.timing.json", "mixer.cycles", "mixer.ipc.hgrm"]);
        assert_eq!(read(to.path(), "mixer.cycles"), "mixer.cycles");
    }
}
