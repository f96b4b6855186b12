//! The bench's text report: the table of points, the notes of each, the summaries and the
//! machine.

use super::report::{BenchReport, MISS_LIMIT_PCT};
use std::fmt::Write as _;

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
pub fn render(rep: &BenchReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "rig bench: realtime fixed-point FOBSMC, {} s per point, prio {} (plant; ctrl -1, mixer -2); latencies in us",
        rep.seconds, rep.prio
    );
    let _ = writeln!(
        s,
        "rig wake = worst of the 3 processes; misses p/c/m = deadline misses of plant/ctrl/mixer (skipped slots included); worst% = the worst process's misses, % of its own cycles; al/pf = the loops' own allocations / page faults in flight (after cycle 0; iceoryx2's allocations apart); ct = cyclictest, pr = host probe, late = wake-ups later than the slot T/3"
    );
    let _ = writeln!(
        s,
        "{:>6} {:<6} {:<6} | {:>7} {:>7} {:>7} {:>8} | {:>14} {:>7} {:>5} {:>7} | {:>6} {:>6} {:>7} {:>6} | {:>6} {:>6} {:>7} {:>6} | {:>7} {:>7}",
        "Hz", "sched", "load", "wake50", "wake99", "w99.9", "wakemax", "misses p/c/m", "worst%", "ovr", "al/pf", "ct50", "ct99", "ctmax", "late", "pr50", "pr99", "prmax", "late", "s2a50", "s2a99"
    );
    for r in &rep.rows {
        let pcm = match (r.plant_misses, r.ctrl_misses, r.mixer_misses) {
            (None, None, None) => "-".to_string(),
            (p, c, m) => format!("{}/{}/{}", n(p), n(c), n(m)),
        };
        let _ = writeln!(
            s,
            "{:>6} {:<6} {:<6} | {:>7} {:>7} {:>7} {:>8} | {:>14} {:>7} {:>5} {:>7} | {:>6} {:>6} {:>7} {:>6} | {:>6} {:>6} {:>7} {:>6} | {:>7} {:>7}",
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
            match (r.allocations, r.page_faults) {
                (None, None) => "-".to_string(),
                (a, f) => format!("{}/{}", n(a), n(f)),
            },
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::report::tests::sample;

    #[test]
    fn the_table_has_a_line_per_point_then_the_summaries() {
        let mut rep = sample();
        rep.rows[3].rig_error = Some("the plant exited".into());
        rep.rows[3].policy_obtained = Some("SCHED_FIFO".into());
        rep.notes.push("stress-ng not installed".into());
        let t = render(&rep);
        let lines: Vec<&str> = t.lines().collect();
        assert!(
            lines[0].starts_with("rig bench: realtime fixed-point FOBSMC, 1 s per point, prio 80")
        );
        assert!(
            lines[2].trim_start().starts_with("Hz sched  load"),
            "{}",
            lines[2]
        );
        assert!(
            lines[3].trim_start().starts_with("500 fifo   idle   |"),
            "{}",
            lines[3]
        );
        assert_eq!(lines.iter().filter(|l| l.contains(" | ")).count(), 5);
        for s in [
            "note: 500 Hz other idle: rig: the plant exited",
            "note: 500 Hz other idle: asked for SCHED_OTHER, the processes obtained SCHED_FIFO",
            "note: stress-ng not installed",
            "highest rate with < 0.1 % misses (fifo, idle): 1000 Hz",
            "highest rate with < 0.1 % misses (other, idle): none of the rates measured",
            "1 kHz fifo idle: worst process's deadline misses 1 <= cyclictest wake-ups later than T/3 0: no",
            "1 kHz fifo idle: rig wake p99 30.0 us within 1.5x cyclictest p99 25 us (ratio 1.20): yes",
            "bench directory: x",
        ] {
            assert!(t.contains(s), "`{s}` missing in:\n{t}");
        }
        assert!(!t.contains("machine:"), "no machine without a rig run");
    }
}
