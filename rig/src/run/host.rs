//! The host beside the rig: the probe windows before, during and after a flight
//! ([`quadrig_runtime::probe`]), the rig's misses per process of its own cycles, the one
//! verdict sentence (`rig run` and `rig bench` both print it), and the cycles not run.

use super::timing::TimingReport;
use quadrig_runtime::probe::{fraction, ProbeResult};
use quadrig_runtime::shell::ProcTiming;
use serde::{Deserialize, Serialize};

/// The host measured just before, during and just after the flight, judged against the
/// rig's worst process (`host` in `timing.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostReport {
    /// The probe window just before the flight.
    pub before: ProbeResult,
    /// The probe beside the flight, from its start to its end: above the rig's priorities,
    /// its grid between their phases (None if it could not run).
    pub during: Option<ProbeResult>,
    /// The probe window just after the flight.
    pub after: ProbeResult,
    /// Wake-up lateness p50 of the windows pooled ([`ProbeResult::worse`]: the worst
    /// window's), ns.
    pub p50_ns: u64,
    /// Wake-up lateness p99, the worst window's, ns.
    pub p99_ns: u64,
    /// Wake-up lateness max of all windows, ns.
    pub max_ns: u64,
    /// The LARGEST of the windows' late fractions (not the pooled one: a quiet window must
    /// not dilute a bad one; the window during the flight saw the flight's own stalls).
    pub late_fraction: f64,
    /// The lateness threshold: the rig's slot (T/3 with the default phases), ns.
    pub late_ns: u64,
    /// The CPU the probe ran on (the rig's: the plant's pinned CPU).
    pub cpu: Option<usize>,
    /// The policy the probe thread obtained (`SCHED_FIFO`, `SCHED_OTHER`).
    pub policy: String,
    /// The process with the largest share of missed deadlines: plant, ctrl or mixer.
    pub worst_process: String,
    /// Its deadline misses divided by its own planned cycles.
    pub worst_miss_fraction: f64,
    /// `worst_miss_fraction <= 2 * late_fraction + 0.002`.
    pub host_explains_misses: bool,
    /// One plain sentence saying all of the above.
    pub verdict: String,
}

impl HostReport {
    /// Pools the windows and judges the rig's timing against them; None when no process
    /// wrote a timing summary.
    pub fn new(
        before: ProbeResult,
        during: Option<ProbeResult>,
        after: ProbeResult,
        timing: &TimingReport,
    ) -> Option<Self> {
        let worst = worst_misses(timing)?;
        let mut pooled = before.worse(&after);
        let mut late_fraction = before.late_fraction.max(after.late_fraction);
        if let Some(d) = &during {
            pooled = pooled.worse(d);
            late_fraction = late_fraction.max(d.late_fraction);
        }
        Some(HostReport {
            p50_ns: pooled.wake_ns.p50,
            p99_ns: pooled.wake_ns.p99,
            max_ns: pooled.wake_ns.max,
            late_fraction,
            late_ns: pooled.late_ns,
            cpu: pooled.cpu,
            policy: pooled.policy.clone(),
            worst_process: worst.process.to_string(),
            worst_miss_fraction: worst.fraction,
            host_explains_misses: host_explains(worst.fraction, late_fraction),
            verdict: host_verdict(&pooled, late_fraction, &worst),
            before,
            during,
            after,
        })
    }
}

/// One process's deadline misses, of its own cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcMisses {
    /// plant, ctrl or mixer.
    pub process: &'static str,
    /// Deadline misses (skipped slots included).
    pub misses: u64,
    /// Its planned cycles (the plant's include x_N).
    pub cycles: u64,
    /// `misses / cycles`.
    pub fraction: f64,
}

/// The misses of each process that wrote a timing summary, in plant, ctrl, mixer order.
pub fn proc_misses(t: &TimingReport) -> Vec<ProcMisses> {
    t.each()
        .into_iter()
        .filter_map(|(role, t)| {
            t.as_ref().map(|t| ProcMisses {
                process: role.name(),
                misses: t.deadline_misses,
                cycles: t.cycles_planned,
                fraction: fraction(t.deadline_misses, t.cycles_planned),
            })
        })
        .collect()
}

/// The process with the largest miss fraction (the first in plant, ctrl, mixer order on a
/// tie); None when none wrote a timing summary.
pub fn worst_misses(t: &TimingReport) -> Option<ProcMisses> {
    proc_misses(t)
        .into_iter()
        .fold(None, |acc: Option<ProcMisses>, p| match acc {
            Some(a) if a.fraction >= p.fraction => Some(a),
            _ => Some(p),
        })
}

/// Whether the host's lateness accounts for the rig's worst process: its miss fraction is
/// at most twice the host's late fraction plus 0.2 % (a process can catch a host stall at
/// each of its wake-ups, and one stall can cost it a few cycles).
pub fn host_explains(worst_miss_fraction: f64, host_late_fraction: f64) -> bool {
    worst_miss_fraction <= 2.0 * host_late_fraction + 0.002
}

/// A duration for a sentence: `12.3 us`, `333 us`, `1.2 ms`, `55 ms`.
pub fn fmt_duration(ns: u64) -> String {
    let us = ns as f64 / 1e3;
    if us >= 10_000.0 {
        format!("{:.0} ms", us / 1e3)
    } else if us >= 1000.0 {
        format!("{:.1} ms", us / 1e3)
    } else if us >= 10.0 {
        format!("{us:.0} us")
    } else {
        format!("{us:.1} us")
    }
}

/// A fraction as a percentage with enough digits to stay non-zero: `7.0 %`, `0.32 %`,
/// `0.033 %`, `0.0 %`.
pub fn fmt_pct(f: f64) -> String {
    let p = 100.0 * f;
    if p == 0.0 || p >= 1.0 {
        format!("{p:.1} %")
    } else if p >= 0.1 {
        format!("{p:.2} %")
    } else {
        format!("{p:.3} %")
    }
}

/// The host verdict, one sentence: how late the host woke a plain loop (`probe`, pooled
/// or a single window; `late_fraction` the one to quote), how much the rig's worst process
/// missed, and whether the first explains the second ([`host_explains`]).
pub fn host_verdict(probe: &ProbeResult, late_fraction: f64, worst: &ProcMisses) -> String {
    let on = probe
        .cpu
        .map_or_else(|| "unpinned".to_string(), |c| format!("on CPU {c}"));
    let slot = fmt_duration(probe.late_ns);
    let host = if probe.late == 0 {
        format!(
            "the host woke a plain {} loop {on} within {} (p99, max {}), none of its {} wake-ups later than the {slot} slot",
            probe.policy,
            fmt_duration(probe.wake_ns.p99),
            fmt_duration(probe.wake_ns.max),
            probe.wake_ns.count
        )
    } else {
        format!(
            "the host delayed a plain {} loop {on} by up to {} (p99 {}), {} of its wake-ups later than the {slot} slot",
            probe.policy,
            fmt_duration(probe.wake_ns.max),
            fmt_duration(probe.wake_ns.p99),
            fmt_pct(late_fraction)
        )
    };
    let rig = format!(
        "the rig's worst process ({}) missed {} of its deadlines",
        worst.process,
        fmt_pct(worst.fraction)
    );
    let judgement = if worst.misses == 0 {
        "nothing to explain"
    } else if host_explains(worst.fraction, late_fraction) {
        "the host explains the misses"
    } else {
        "the rig missed more than the host explains"
    };
    format!("{host}; {rig}: {judgement}.")
}

/// The cycles one process did not run (`not_run` in `timing.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NotRun {
    /// Cycles not run.
    pub count: u64,
    /// Gaps (runs of consecutive cycles not run).
    pub gaps: u64,
    /// The longest gap, cycles.
    pub longest: u64,
    /// The first (up to three) gaps, `[first, last]`; all of them are in `not_run.csv`.
    pub first_ranges: Vec<[u64; 2]>,
}

/// How many of the first gaps [`NotRun`] and the report quote.
pub const FIRST_RANGES: usize = 3;

impl NotRun {
    /// Summarises a process's gaps.
    pub fn of(t: &ProcTiming) -> Self {
        let len = |[lo, hi]: [u64; 2]| hi.saturating_sub(lo) + 1;
        let r = &t.missing_cycles;
        NotRun {
            count: r.iter().copied().map(len).sum(),
            gaps: r.len() as u64,
            longest: r.iter().copied().map(len).max().unwrap_or(0),
            first_ranges: r.iter().take(FIRST_RANGES).copied().collect(),
        }
    }

    /// `89 cycles not run in 31 gaps, longest 12 (first: 5302..=5304, 5410..=5411, ...)`.
    pub fn line(&self) -> String {
        let s = |n: u64, one: &str, many: &str| {
            if n == 1 {
                format!("{n} {one}")
            } else {
                format!("{n} {many}")
            }
        };
        let mut first: Vec<String> = self
            .first_ranges
            .iter()
            .map(|[lo, hi]| format!("{lo}..={hi}"))
            .collect();
        if self.gaps as usize > first.len() {
            first.push("...".into());
        }
        format!(
            "{} not run in {}, longest {} (first: {})",
            s(self.count, "cycle", "cycles"),
            s(self.gaps, "gap", "gaps"),
            self.longest,
            first.join(", ")
        )
    }
}

/// The cycles not run, per process (None: the process wrote no timing summary).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NotRunReport {
    /// plant-proc.
    pub plant: Option<NotRun>,
    /// ctrl-proc.
    pub ctrl: Option<NotRun>,
    /// mixer-proc.
    pub mixer: Option<NotRun>,
}

impl NotRunReport {
    /// Summarises each process's gaps.
    pub fn of(t: &TimingReport) -> Self {
        NotRunReport {
            plant: t.plant.as_ref().map(NotRun::of),
            ctrl: t.ctrl.as_ref().map(NotRun::of),
            mixer: t.mixer.as_ref().map(NotRun::of),
        }
    }
}

/// `not_run.csv`: every gap, `process,first,last`.
pub fn not_run_csv(t: &TimingReport) -> String {
    let mut s = String::from("process,first,last\n");
    for (role, t) in t.each() {
        for [lo, hi] in t.iter().flat_map(|t| t.missing_cycles.iter()) {
            s.push_str(&format!("{},{lo},{hi}\n", role.name()));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::super::fixture::{self, probe};
    use super::*;

    fn worst(misses: u64, cycles: u64) -> ProcMisses {
        ProcMisses {
            process: "plant",
            misses,
            cycles,
            fraction: fraction(misses, cycles),
        }
    }

    #[test]
    fn verdicts() {
        let noisy = probe(70, 1000, 30_000_000, 55_000_000);
        let v = host_verdict(&noisy, 0.07, &worst(23, 1000));
        assert_eq!(
            v,
            "the host delayed a plain SCHED_FIFO loop on CPU 1 by up to 55 ms (p99 30 ms), 7.0 % of its wake-ups later than the 333 us slot; the rig's worst process (plant) missed 2.3 % of its deadlines: the host explains the misses."
        );
        let v = host_verdict(&noisy, 0.01, &worst(300, 1000));
        assert!(
            v.ends_with("the rig missed more than the host explains."),
            "{v}"
        );
        let quiet = probe(0, 2000, 12_300, 80_000);
        let v = host_verdict(&quiet, 0.0, &worst(0, 1001));
        assert!(
            v.starts_with("the host woke a plain SCHED_FIFO loop on CPU 1 within 12 us (p99"),
            "{v}"
        );
        assert!(
            v.ends_with("missed 0.0 % of its deadlines: nothing to explain."),
            "{v}"
        );
        assert!(host_explains(0.002, 0.0));
        assert!(!host_explains(0.0021, 0.0));
        assert!(host_explains(0.12, 0.059));
    }

    #[test]
    fn not_run_lines() {
        let n = NotRun {
            count: 89,
            gaps: 31,
            longest: 12,
            first_ranges: vec![[5302, 5304], [5410, 5411], [5500, 5500]],
        };
        assert_eq!(
            n.line(),
            "89 cycles not run in 31 gaps, longest 12 (first: 5302..=5304, 5410..=5411, 5500..=5500, ...)"
        );
        let one = NotRun {
            count: 1,
            gaps: 1,
            longest: 1,
            first_ranges: vec![[7, 7]],
        };
        assert_eq!(
            one.line(),
            "1 cycle not run in 1 gap, longest 1 (first: 7..=7)"
        );
        assert_eq!(fmt_pct(0.00033), "0.033 %");
        assert_eq!(fmt_duration(333_333), "333 us");
        assert_eq!(fmt_duration(1_234_000), "1.2 ms");
    }

    fn timing(misses: [Option<(u64, u64)>; 3]) -> TimingReport {
        let t = |m: Option<(u64, u64)>| {
            m.map(|(misses, planned)| {
                let mut t =
                    fixture::timing(quadrig_runtime::Role::Ctrl, planned, misses, Vec::new());
                t.cycles_planned = planned;
                t
            })
        };
        TimingReport {
            plant: t(misses[0]),
            ctrl: t(misses[1]),
            mixer: t(misses[2]),
            ..TimingReport::default()
        }
    }

    #[test]
    fn the_worst_process_is_the_largest_fraction_first_on_a_tie() {
        let t = timing([Some((2, 1001)), Some((5, 1000)), Some((5, 1000))]);
        let m = proc_misses(&t);
        assert_eq!(m.len(), 3);
        assert_eq!(m[0].process, "plant");
        assert_eq!(m[0].cycles, 1001);
        let w = worst_misses(&t).unwrap();
        assert_eq!((w.process, w.misses, w.cycles), ("ctrl", 5, 1000));
        assert_eq!(w.fraction, 0.005);
        let t = timing([Some((0, 1001)), None, Some((0, 1000))]);
        assert_eq!(worst_misses(&t).map(|w| w.process), Some("plant"));
        assert_eq!(proc_misses(&t).len(), 2);
        assert_eq!(worst_misses(&timing([None, None, None])), None);
    }

    #[test]
    fn the_host_report_pools_its_windows_and_judges_the_worst_process() {
        let t = timing([Some((1, 1001)), Some((30, 1000)), Some((2, 1000))]);
        let (before, during, after) = (
            probe(2, 1000, 20_000, 90_000),
            probe(12, 1000, 50_000, 700_000),
            probe(0, 1000, 15_000, 60_000),
        );
        let h = HostReport::new(before.clone(), Some(during.clone()), after.clone(), &t).unwrap();
        // The worst window's p99 and max, the largest late fraction (the one beside the
        // flight), not the pooled one.
        assert_eq!((h.p99_ns, h.max_ns), (50_000, 700_000));
        assert_eq!(h.late_fraction, 0.012);
        assert_eq!(h.late_ns, 333_333);
        assert_eq!((h.cpu, h.policy.as_str()), (Some(1), "SCHED_FIFO"));
        assert_eq!(h.worst_process, "ctrl");
        assert_eq!(h.worst_miss_fraction, 0.03);
        // 0.03 > 2 x 0.012 + 0.002.
        assert!(!h.host_explains_misses);
        assert!(
            h.verdict.ends_with("the rig's worst process (ctrl) missed 3.0 % of its deadlines: the rig missed more than the host explains."),
            "{}",
            h.verdict
        );
        assert!(
            h.verdict
                .contains("by up to 700 us (p99 50 us), 1.2 % of its wake-ups"),
            "{}",
            h.verdict
        );
        assert_eq!(
            (h.before, h.during, h.after),
            (before.clone(), Some(during), after.clone())
        );
        // Without the window beside the flight, the quiet ones explain fewer misses.
        let h = HostReport::new(before.clone(), None, after.clone(), &t).unwrap();
        assert_eq!(h.late_fraction, 0.002);
        assert_eq!(h.max_ns, 90_000);
        let small = timing([Some((1, 1001)), Some((5, 1000)), None]);
        let h = HostReport::new(before.clone(), None, after.clone(), &small).unwrap();
        assert!(h.host_explains_misses, "{}", h.verdict);
        assert_eq!(
            HostReport::new(before, None, after, &timing([None, None, None])),
            None
        );
    }

    #[test]
    fn the_cycles_not_run_per_process_and_in_the_csv() {
        let mut t = timing([Some((0, 1001)), Some((0, 1000)), None]);
        if let Some(c) = &mut t.ctrl {
            c.missing_cycles = vec![[3, 3], [10, 14], [20, 21], [40, 40]];
        }
        let n = NotRunReport::of(&t);
        assert_eq!(n.plant, Some(NotRun::default()));
        assert_eq!(n.mixer, None);
        assert_eq!(
            n.ctrl,
            Some(NotRun {
                count: 9,
                gaps: 4,
                longest: 5,
                first_ranges: vec![[3, 3], [10, 14], [20, 21]],
            })
        );
        assert_eq!(
            not_run_csv(&t),
            "process,first,last\nctrl,3,3\nctrl,10,14\nctrl,20,21\nctrl,40,40\n"
        );
    }
}
