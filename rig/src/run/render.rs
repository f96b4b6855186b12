//! The text report of a run, as `rig run` prints it (and `rig report` for a run
//! directory): the metrics table, each process's timing, counts and scheduling, the
//! machine, then whatever the flight had to say (logs cut short, cycles not run, the host
//! verdict, the failsafe, the live view, faults, missing outputs) and whether it is
//! complete.

use super::report::RunReport;
use quadrig_runtime::probe::ProbeResult;
use quadrig_runtime::timing::Summary;
use std::fmt::Write as _;

fn fmt_us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The human-readable report of a run.
pub fn render(r: &RunReport) -> String {
    let mut s = crate::report::table::metrics_table(&r.metrics);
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
    for (role, t) in r.timing.each() {
        let name = role.name();
        let Some(t) = t else {
            let _ = writeln!(s, "{name:<8}(no timing summary)");
            continue;
        };
        line(&mut s, name, "wake", &t.wake_ns);
        if t.catch_up_ns.count > 0 {
            line(&mut s, name, "catch-up", &t.catch_up_ns);
        }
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
        if let Some(h) = &t.loop_hygiene {
            let n = |v: Option<u64>| v.map_or("not counted".to_string(), |v| v.to_string());
            let _ = writeln!(
                counts,
                "{name:<8}in flight (after cycle {}): allocations {} (iceoryx2's {}), frees {}, page faults {} minor {} major, context switches {} voluntary {} involuntary",
                h.from_cycle,
                n(h.allocations),
                n(h.ipc_allocations),
                n(h.frees),
                h.minor_faults,
                h.major_faults,
                h.voluntary_switches,
                h.involuntary_switches
            );
        }
    }
    if let Some(f) = &r.foreign {
        line(&mut s, "outside", "wake", &f.wake_ns);
        line(&mut s, "outside", "exec", &f.exec_ns);
        line(&mut s, "outside", "round trip", &f.round_trip_ns);
    }
    line(
        &mut s,
        "loop",
        "sens->act",
        &r.timing.loop_.sensor_to_actuator_ns,
    );
    s.push_str(&counts);
    if let Some(l) = r.timing.plant.as_ref().and_then(|t| t.link.as_ref()) {
        let st = &l.stats;
        let _ = writeln!(
            s,
            "link {}: first state after {:.1} ms, start-up round trip p50 {} us p90 {} us; {} states fresh, {} missing, {} bad, {} unauthenticated; {} steps the far end flew without a command, {} late commands dropped; round trip p50 {} us p99 {} us",
            l.backend,
            st.first_state_us as f64 / 1000.0,
            st.setup_rtt_p50_us,
            st.setup_rtt_p90_us,
            st.fresh,
            st.missing,
            st.bad,
            st.unauthenticated,
            st.unanswered,
            st.late_dropped,
            st.rtt_p50_us,
            st.rtt_p99_us
        );
    }
    if let Some(f) = &r.foreign {
        let _ = writeln!(
            s,
            "outside controller `{}` (ABI v{}), timed from its own stamps: {} requests, {} answered in time, {} unanswered (nothing published those cycles), {} late replies dropped",
            f.command, f.abi, f.requests, f.answered, f.unanswered, f.late
        );
    }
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
    for u in r.timing.unclean() {
        let _ = writeln!(s, "unclean loop: {u}");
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

#[cfg(test)]
mod tests {
    use super::super::fixture;
    use super::super::host::NotRunReport;
    use super::super::logs::LogsReport;
    use super::*;

    /// The text of [`fixture::report`] after its metrics table.
    const FULL: &str = r#"
rig mode realtime, 0 flagged cycles; timing in us:
process what             p50      p90      p99    p99.9       max   count
plant   wake             2.0      4.0      6.0      8.0      10.0     201
plant   exec            30.0     60.0     90.0    120.0     150.0     201
plant   input age       10.0     20.0     30.0     40.0      50.0     201
plant   ipc              1.2      2.4      3.6      4.8       6.0     201
ctrl    wake             4.0      8.0     12.0     16.0      20.0     190
ctrl    exec            60.0    120.0    180.0    240.0     300.0     190
ctrl    input age       20.0     40.0     60.0     80.0     100.0     190
ctrl    ipc              2.4      4.8      7.2      9.6      12.0     190
mixer   (no timing summary)
loop    sens->act      600.0   1200.0   1800.0   2400.0    3000.0     200
plant   cycles    201/201    misses     4 overruns     0 stale     2 lost     3   SCHED_OTHER prio 0 cpu 1 mlock yes
ctrl    cycles    190/200    misses     7 overruns     1 stale     4 lost     6   SCHED_OTHER prio 0 cpu 1 mlock no
machine: Test CPU @ 2.0GHz, 2 cores, Linux 6.8.0-test (#1 SMP PREEMPT_DYNAMIC), preemption PREEMPT_DYNAMIC
keep-awake: SCHED_IDLE spinner on CPU [1] during the flight and the probe windows (--no-keep-awake to turn off)
pids: plant 4001, ctrl 4002, mixer 4003
ctrl-proc log ends: 120 of 200 cycles complete, last cycle 119, 0 torn, 80 unwritten; rebuilt by the launcher from ctrl.cycles (the process wrote no log of its own)
ctrl-proc: 10 cycles not run in 2 gaps, longest 6 (first: 120..=125, 150..=153)
host probe (plain SCHED_FIFO loop, CPU 1, late = 333.3 us or more), us: before p50 4.0 p99 12.0 max 40.0, 0/1000 late; during p50 4.0 p99 25.0 max 400.0, 3/200 late; after p50 4.0 p99 14.0 max 350.0, 1/1000 late
host: the host delayed a plain SCHED_FIFO loop on CPU 1 by up to 400 us (p99 25 us), 1.5 % of its wake-ups later than the 333 us slot; the rig's worst process (ctrl) missed 3.5 % of its deadlines: the rig missed more than the host explains.
failsafe: enter at tick 125 (0.125 s): hold, stale
live: 1 client(s), 960 messages sent, 800 samples read
fault: ctrl-proc (pid 4002) exited early with signal 9 at t = 0.120 s after 120 cycles; not restarted, its failsafe held
missing: mixer-proc: no timing summary
INCOMPLETE run: ctrl-proc (pid 4002) was lost during the flight (complete = every process ran to its end and wrote all its outputs; misses and cycles not run are reported above, not folded in)
run directory: runs/run-fixed-point-fobsmc-realtime
"#;

    fn after_table(r: &RunReport) -> String {
        let text = render(r);
        let table = crate::report::table::metrics_table(&r.metrics);
        assert!(text.starts_with(&table), "{text}");
        text[table.len()..].to_string()
    }

    #[test]
    fn every_section_of_a_report() {
        assert_eq!(after_table(&fixture::report()), FULL);
    }

    #[test]
    fn a_complete_flight_says_only_what_it_has() {
        let mut r = fixture::report();
        r.complete = true;
        r.failure = None;
        r.missing.clear();
        r.live = None;
        r.faults.clear();
        r.not_run = NotRunReport::default();
        r.logs = LogsReport::default();
        r.failsafe.clear();
        r.host = None;
        r.keep_awake_cpus.clear();
        let text = after_table(&r);
        let tail: Vec<&str> = text.lines().rev().take(4).collect();
        assert_eq!(
            tail,
            [
                "run directory: runs/run-fixed-point-fobsmc-realtime",
                "flight complete (complete = every process ran to its end and wrote all its outputs; misses and cycles not run are reported above, not folded in)",
                "pids: plant 4001, ctrl 4002, mixer 4003",
                "machine: Test CPU @ 2.0GHz, 2 cores, Linux 6.8.0-test (#1 SMP PREEMPT_DYNAMIC), preemption PREEMPT_DYNAMIC",
            ]
        );
        for absent in ["keep-awake", "host", "failsafe", "live", "fault", "missing"] {
            assert!(
                !text.lines().any(|l| l.starts_with(absent)),
                "{absent}: {text}"
            );
        }
        assert!(!text.contains("not run in"), "{text}");
        assert!(!text.contains("log ends"), "{text}");
    }

    #[test]
    fn an_incomplete_run_says_why() {
        let mut r = fixture::report();
        r.failure = None;
        let why = |r: &RunReport| {
            render(r)
                .lines()
                .find(|l| l.starts_with("INCOMPLETE run: "))
                .map(|l| {
                    l.split(" (complete = ")
                        .next()
                        .unwrap_or_default()
                        .to_string()
                })
        };
        assert_eq!(why(&r).as_deref(), Some("INCOMPLETE run: outputs missing"));
        r.missing.clear();
        assert_eq!(
            why(&r).as_deref(),
            Some("INCOMPLETE run: not every process ran to its end")
        );
        r.complete = true;
        assert_eq!(why(&r), None);
    }

    #[test]
    fn a_restarted_process_and_a_probe_without_its_middle_window() {
        let mut r = fixture::report();
        r.faults[0].restarted_pid = Some(4100);
        r.faults[0].rejoined_at_s = Some(0.5);
        if let Some(h) = &mut r.host {
            h.during = None;
        }
        let text = render(&r);
        assert!(text.contains("\nfault: ctrl-proc (pid 4002) exited early with signal 9 at t = 0.120 s after 120 cycles; restarted as pid 4100, rejoined at t = 0.500 s\n"), "{text}");
        assert!(
            text.contains("0/1000 late; during -; after p50 4.0"),
            "{text}"
        );
    }

    #[test]
    fn loop_hygiene_is_shown_and_an_unclean_loop_named() {
        use quadrig_runtime::hygiene::LoopHygiene;
        let mut r = fixture::report();
        let clean = LoopHygiene {
            from_cycle: 0,
            to_cycle: 200,
            allocations: Some(0),
            frees: Some(0),
            alloc_bytes: Some(0),
            ipc_allocations: Some(210),
            ipc_frees: Some(210),
            minor_faults: 0,
            major_faults: 0,
            voluntary_switches: 200,
            involuntary_switches: 3,
        };
        r.timing.plant.as_mut().unwrap().loop_hygiene = Some(clean);
        r.timing.plant.as_mut().unwrap().link = Some(quadrig_runtime::shell::LinkReport {
            backend: "native udp:127.0.0.1:9100".into(),
            stats: quadrig::node::LinkStats {
                fresh: 4962,
                missing: 39,
                unauthenticated: 7,
                first_state_us: 451,
                setup_rtt_p50_us: 51,
                setup_rtt_p90_us: 176,
                ..Default::default()
            },
        });
        let text = render(&r);
        assert!(text.contains("\nlink native udp:127.0.0.1:9100: first state after 0.5 ms, start-up round trip p50 51 us p90 176 us; 4962 states fresh, 39 missing, 0 bad, 7 unauthenticated; 0 steps the far end flew without a command, 0 late commands dropped; round trip p50 0 us p99 0 us\n"), "{text}");
        assert!(text.contains("\nplant   in flight (after cycle 0): allocations 0 (iceoryx2's 210), frees 0, page faults 0 minor 0 major, context switches 200 voluntary 3 involuntary\n"), "{text}");
        assert!(!text.contains("unclean loop"), "{text}");
        assert!(r.timing.unclean().is_empty());
        r.timing.ctrl.as_mut().unwrap().loop_hygiene = Some(LoopHygiene {
            allocations: None,
            frees: None,
            ipc_allocations: None,
            minor_faults: 12,
            from_cycle: 5,
            to_cycle: 189,
            ..clean
        });
        let text = render(&r);
        assert!(
            text.contains("allocations not counted (iceoryx2's not counted)"),
            "{text}"
        );
        assert!(
            text.contains("\nunclean loop: ctrl-proc: 12 minor page faults in cycles 6..=189\n"),
            "{text}"
        );
        assert_eq!(r.timing.unclean().len(), 1);
    }
}
