//! The bench's sweep: every point of rates x schedulers x loads, one after the other. A
//! point runs `stress-ng` around it where asked, flies the rig once ([`crate::run::execute`],
//! realtime mode), then, on the rig's CPU with the same keep-awake thread, cyclictest where
//! installed and the host probe ([`super::probe`]) for as long; it gives one [`Row`] and
//! the curves of its latency plot.

use super::report::{us, Row};
use super::{cyclictest, probe, rig_args, stress, BenchArgs, Load, Plan, Sched};
use crate::progress::Progress;
use crate::run::{self, RunOutcome};
use quadrig_runtime::probe as host_probe;
use quadrig_runtime::shell::ProcTiming;
use quadrig_runtime::signals::termination_requested;
use quadrig_runtime::timing::Summary;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The outside tools a bench uses, found on this machine.
pub struct Tools {
    /// cyclictest (none with --no-cyclictest).
    pub ct_exe: Option<PathBuf>,
    /// stress-ng, looked for when a point asks for it.
    pub stress_exe: Option<PathBuf>,
    /// The loads to run: --load stress is dropped without stress-ng.
    pub loads: Vec<Load>,
}

impl Tools {
    /// Looks for cyclictest and stress-ng; what is missing or skipped becomes a note.
    pub fn find(a: &BenchArgs, plan: &Plan, notes: &mut Vec<String>) -> Tools {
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
        Tools {
            ct_exe,
            stress_exe,
            loads,
        }
    }
}

/// What the sweep measured.
#[derive(Default)]
pub struct Points {
    /// One row per point run.
    pub rows: Vec<Row>,
    /// The latency plot of each point that measured something.
    pub curves: Vec<Curves>,
    /// The machine facts of the first rig run (null when none flew).
    pub machine: serde_json::Value,
}

/// Distributions kept for the plots (percentile 0..100, ns).
pub struct Curves {
    /// The plot's file stem (`wake-<rate>hz-<sched>-<load>`).
    pub name: String,
    /// Its title.
    pub title: String,
    /// `(label, (percentile, ns) points)` per line.
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

/// Runs every point (`total` of them, counted on `progress`), load by load, scheduler by
/// scheduler, rate by rate; a termination signal stops it between points (with a note).
pub fn run(
    a: &BenchArgs,
    plan: &Plan,
    tools: &Tools,
    dir: &Path,
    total: usize,
    progress: &Progress,
    notes: &mut Vec<String>,
) -> Points {
    let mut points = Points::default();
    let mut done = 0;
    'points: for &load in tools.loads.iter().filter(|_| !a.only_bridges) {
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
                let label = format!(
                    "{rate} Hz, {}, {} ({done}/{total})",
                    sched.name(),
                    load.name()
                );
                let (row, curves) = point(
                    a,
                    plan,
                    tools,
                    dir,
                    (rate, sched, load),
                    &|what: &str| progress.set_message(format!("{label} · {what}")),
                    &mut points.machine,
                );
                points.curves.extend(curves);
                points.rows.push(row);
                progress.inc(1);
            }
        }
    }
    points
}

/// One point: its row, and its latency plot's curves if it measured any. `phase` names
/// what runs now; `machine` is filled from the first rig run.
fn point(
    a: &BenchArgs,
    plan: &Plan,
    tools: &Tools,
    dir: &Path,
    (rate, sched, load): (f64, Sched, Load),
    phase: &dyn Fn(&str),
    machine: &mut serde_json::Value,
) -> (Row, Option<Curves>) {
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
    let stress = match (load, &tools.stress_exe) {
        (Load::Stress, Some(exe)) => {
            let timeout = (2.0 * plan.seconds + 90.0).ceil() as u64;
            match stress::Stress::start(exe, plan.stress_cpus, plan.stress_load, timeout) {
                Ok(s) => {
                    row.stress_command = Some(s.command_line.clone());
                    Some(s)
                }
                Err(e) => {
                    row.rig_error = Some(format!("stress-ng did not start: {e:#}"));
                    return (row, None);
                }
            }
        }
        _ => None,
    };
    let mut series = Vec::new();
    let mut worst = None;
    match run::execute(&rig_args(a, plan, dir, rate, sched)) {
        Ok(out) => {
            if machine.is_null() {
                *machine = serde_json::to_value(&out.report.machine).unwrap_or_default();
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
    match &tools.ct_exe {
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
        let cfg = probe::config(plan, rate, sched, cycles, rig_cpu);
        phase("host probe");
        match host_probe::run(&cfg) {
            Ok(p) => {
                probe::fill(&mut row, &p, worst.as_ref());
                series.push(("host probe".to_string(), summary_curve(&p.wake_ns)));
            }
            Err(e) => row.probe_note = Some(e.to_string()),
        }
    }
    drop(awake);
    if let Some(s) = stress {
        s.stop();
    }
    let curves = (!series.is_empty()).then(|| Curves {
        name: format!("wake-{rate}hz-{}-{}", sched.name(), load.name()),
        title: format!(
            "wake-up latency, {rate} Hz, SCHED_{}, {}",
            sched.name().to_uppercase(),
            load.name()
        ),
        series,
    });
    (row, curves)
}

/// The percentiles of a summary as a curve (none when it counted nothing).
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
    let hyg: Option<Vec<_>> = procs.iter().map(|t| t.loop_hygiene).collect();
    if let Some(h) = hyg.filter(|h| h.len() == 3) {
        row.allocations = h.iter().map(|h| h.allocations).sum();
        row.ipc_allocations = h.iter().map(|h| h.ipc_allocations).sum();
        row.page_faults = Some(h.iter().map(|h| h.minor_faults + h.major_faults).sum());
    }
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

/// The wake-up curve of each process: its `.hgrm` file, else its summary.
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

/// Fills the cyclictest columns.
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

#[cfg(test)]
mod tests {
    use super::*;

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
