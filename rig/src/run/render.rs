//! The text report of a run, as `rig run` prints it (and `rig report` for a run
//! directory): the metrics table, each process's timing, counts and scheduling, the
//! machine, then whatever the flight had to say (logs cut short, cycles not run, the host
//! verdict, the failsafe, the live view, faults, missing outputs) and whether it is
//! complete.

use super::report::RunReport;
use crate::output;
use quadrig_runtime::probe::ProbeResult;
use quadrig_runtime::timing::Summary;
use std::fmt::Write as _;

fn fmt_us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The human-readable report of a run.
pub fn render(r: &RunReport) -> String {
    let mut s = output::metrics_table(&r.metrics);
    let _ = writeln!(
        s,
        "\nrig mode {}, {} flagged cycles; timing in us:",
        r.mode, r.metrics.flagged_cycles
    );
    let _ = writeln!(
        s,
        "{:<8}{:<11}{:>9}{:>9}{:>9}{:>9}{:>10}{:>8}",
        "process", "what", "p50", "p90", "p99", "p99.9", "max", "count"
    );
    let line = |s: &mut String, who: &str, what: &str, m: &Summary| {
        let _ = writeln!(
            s,
            "{:<8}{:<11}{:>9}{:>9}{:>9}{:>9}{:>10}{:>8}",
            who,
            what,
            fmt_us(m.p50),
            fmt_us(m.p90),
            fmt_us(m.p99),
            fmt_us(m.p999),
            fmt_us(m.max),
            m.count
        );
    };
    let mut counts = String::new();
    for (name, t) in [
        ("plant", &r.timing.plant),
        ("ctrl", &r.timing.ctrl),
        ("mixer", &r.timing.mixer),
    ] {
        let Some(t) = t else {
            let _ = writeln!(s, "{name:<8}(no timing summary)");
            continue;
        };
        line(&mut s, name, "wake", &t.wake_ns);
        line(&mut s, name, "exec", &t.exec_ns);
        line(&mut s, name, "input age", &t.input_age_ns);
        line(&mut s, name, "ipc", &t.ipc_ns);
        let sc = &t.scheduler;
        let _ = writeln!(
            counts,
            "{name:<8}cycles {:>6}/{:<6} misses {:>5} overruns {:>5} stale {:>5} lost {:>5}   {} prio {} cpu {} mlock {}",
            t.cycles,
            t.cycles_planned,
            t.deadline_misses,
            t.overruns,
            t.stale_inputs,
            t.lost_samples,
            sc.policy,
            sc.priority,
            sc.cpu.map_or("-".to_string(), |c| c.to_string()),
            if sc.mlocked { "yes" } else { "no" }
        );
    }
    line(
        &mut s,
        "loop",
        "sens->act",
        &r.timing.loop_.sensor_to_actuator_ns,
    );
    s.push_str(&counts);
    let m = &r.machine;
    let _ = writeln!(
        s,
        "machine: {}, {} cores, Linux {} ({}), preemption {}",
        m.cpu_model, m.cores, m.kernel, m.kernel_version, m.preemption
    );
    if !r.keep_awake_cpus.is_empty() {
        let _ = writeln!(
            s,
            "keep-awake: SCHED_IDLE spinner on CPU {:?} during the flight and the probe windows (--no-keep-awake to turn off)",
            r.keep_awake_cpus
        );
    }
    let _ = writeln!(
        s,
        "pids: plant {}, ctrl {}, mixer {}",
        r.pids.plant, r.pids.ctrl, r.pids.mixer
    );
    for (name, l) in r.logs.each() {
        if let Some(l) = l.as_ref().filter(|l| l.notable()) {
            let _ = write!(s, "{name} log ends: {}", l.end.line());
            if l.recovered {
                let _ = write!(
                    s,
                    "; rebuilt by the launcher from {} (the process wrote no log of its own)",
                    l.file
                );
            }
            s.push('\n');
        }
    }
    for (name, n) in [
        ("plant-proc", &r.not_run.plant),
        ("ctrl-proc", &r.not_run.ctrl),
        ("mixer-proc", &r.not_run.mixer),
    ] {
        if let Some(n) = n.as_ref().filter(|n| n.count > 0) {
            let _ = writeln!(s, "{name}: {}", n.line());
        }
    }
    if let Some(h) = &r.host {
        let w = |p: &ProbeResult| {
            format!(
                "p50 {} p99 {} max {}, {}/{} late",
                fmt_us(p.wake_ns.p50),
                fmt_us(p.wake_ns.p99),
                fmt_us(p.wake_ns.max),
                p.late,
                p.wake_ns.count
            )
        };
        let _ = writeln!(
            s,
            "host probe (plain {} loop, CPU {}, late = {} us or more), us: before {}; during {}; after {}",
            h.policy,
            h.cpu.map_or("-".to_string(), |c| c.to_string()),
            fmt_us(h.late_ns),
            w(&h.before),
            h.during.as_ref().map_or_else(|| "-".to_string(), w),
            w(&h.after)
        );
        let _ = writeln!(s, "host: {}", h.verdict);
    }
    for e in &r.failsafe {
        let _ = writeln!(
            s,
            "failsafe: {} at tick {} ({:.3} s): {}, {}",
            e.kind, e.tick, e.t_s, e.action, e.reason
        );
    }
    if let Some(l) = &r.live {
        let _ = writeln!(
            s,
            "live: {} client(s), {} messages sent, {} samples read",
            l.clients, l.messages, l.samples
        );
    }
    for f in &r.faults {
        let _ = writeln!(s, "{}", f.line());
    }
    for miss in &r.missing {
        let _ = writeln!(s, "missing: {miss}");
    }
    const COMPLETE: &str =
        "complete = every process ran to its end and wrote all its outputs; misses and cycles not run are reported above, not folded in";
    if r.complete {
        let _ = writeln!(s, "flight complete ({COMPLETE})");
    } else {
        let why = match (&r.failure, r.missing.is_empty()) {
            (Some(f), _) => f.clone(),
            (None, false) => "outputs missing".into(),
            (None, true) => "not every process ran to its end".into(),
        };
        let _ = writeln!(s, "INCOMPLETE run: {why} ({COMPLETE})");
    }
    let _ = writeln!(s, "run directory: {}", r.run_dir);
    s
}
