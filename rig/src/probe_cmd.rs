//! `rig probe`: the host probe ([`crate::host::probe`]) on its own, with the rig's
//! scheduling and keep-awake thread, printed as a latency summary or JSON.

use crate::host::facts::allowed_cpus;
use crate::host::parse::format_cpu_list;
use crate::host::probe::{check_cycles, run_probe, ProbeRun};
use quadrig_runtime::probe::ProbeResult;
use quadrig_runtime::sched::{self, Policy};
use serde::Serialize;

/// Measure how late this machine wakes a plain SCHED_FIFO loop (cyclictest-like) on the
/// rig's CPU: the floor under the rig's own timing figures.
///
/// One thread, pinned to --cpu and in SCHED_FIFO at --priority (the scheduling `rig run`
/// gives its processes), sleeps to absolute deadlines t0 + kT with
/// `clock_nanosleep(TIMER_ABSTIME)` and records how late each wake-up was. It does no work,
/// so what it sees is the host's own lateness (hypervisor, interrupts, other load, idle
/// exits): the floor under any figure `rig run` or `rig bench` reports on this machine.
/// A wake-up later than the slot (T/3, where the controller's phase starts) counts as
/// late: in `rig run` it would be a missed deadline.
#[derive(clap::Args, Debug)]
#[command(after_help = PROBE_AFTER_HELP)]
pub struct ProbeArgs {
    /// Wake-up rate in Hz, 1..=100000 (the rig's loop rate).
    #[arg(long, value_name = "HZ", default_value = "1000", value_parser = parse_rate, allow_negative_numbers = true)]
    pub rate: f64,
    /// Seconds to measure, in (0, 3600].
    #[arg(long, value_name = "S", default_value = "5", value_parser = parse_seconds, allow_negative_numbers = true)]
    pub seconds: f64,
    /// CPU to pin the probe to, one this process may use [default: the last allowed CPU,
    /// where `rig run` pins its processes].
    #[arg(long, value_name = "N", value_parser = parse_cpu, allow_negative_numbers = true)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority, 1..=99 (the rig's plant runs at 80).
    #[arg(long, value_name = "P", default_value = "80", value_parser = parse_priority, allow_negative_numbers = true)]
    pub priority: u8,
    /// Scheduling policy: fifo (SCHED_FIFO at --priority; falls back to SCHED_OTHER with a
    /// warning where refused) or other (SCHED_OTHER, 1 ns timer slack).
    #[arg(long, value_name = "POLICY", default_value = "fifo",
          value_parser = crate::cli::named_choice(&["fifo", "other"], Policy::parse))]
    pub policy: Policy,
    /// Keep the probe's CPU awake for the measurement with a SCHED_IDLE spinning thread, as
    /// `rig run` does for its CPU [default].
    #[arg(long, overrides_with = "no_keep_awake")]
    pub keep_awake: bool,
    /// Let the CPU idle between wake-ups (on a VM each wake-up then pays a host
    /// reschedule: compare the two to see what keep-awake buys here).
    #[arg(long, overrides_with = "keep_awake")]
    pub no_keep_awake: bool,
    /// Print only the result JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

const PROBE_AFTER_HELP: &str = "\
Examples:
  rig probe                         # 5 s at 1 kHz, SCHED_FIFO 80 on the rig's CPU, keep-awake
  rig probe --rate 4000 --seconds 60 --json
  rig probe --no-keep-awake         # what an idle CPU costs each wake-up
  rig probe --policy other          # what SCHED_FIFO buys

JSON: the probe result (wake_ns {p50, p90, p99, p999, max, mean, count} in ns, late,
late_fraction, late_ns, period_ns, policy, cpu) plus rate_hz, seconds, priority and
keep_awake. `rig doctor` runs the same probe as its last finding.";

/// Parses a rate in 1..=100000 Hz.
pub fn parse_rate(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (1.0..=100_000.0).contains(&v) => Ok(v),
        _ => Err(format!(
            "`{s}` is not a valid rate (allowed: 1..=100000 Hz)"
        )),
    }
}

/// Parses seconds in (0, 3600].
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    crate::cli::seconds_arg("--seconds", s, 0.0, 3600.0)
}

/// Parses a SCHED_FIFO priority in 1..=99.
pub fn parse_priority(s: &str) -> Result<u8, String> {
    match s.trim().parse::<u8>() {
        Ok(p) if (1..=99).contains(&p) => Ok(p),
        _ => Err(format!("`{s}` is not a valid priority (allowed: 1..=99)")),
    }
}

/// Parses a CPU number this process is allowed to run on.
pub fn parse_cpu(s: &str) -> Result<usize, String> {
    let allowed = allowed_cpus();
    let list = if allowed.is_empty() {
        "unknown".to_string()
    } else {
        format_cpu_list(&allowed)
    };
    match s.trim().parse::<usize>() {
        Ok(c) if allowed.contains(&c) => Ok(c),
        _ => Err(format!(
            "`{s}` is not a CPU this process may use (allowed: {list})"
        )),
    }
}

#[derive(Serialize)]
struct ProbeJson<'a> {
    #[serde(flatten)]
    result: &'a ProbeResult,
    rate_hz: f64,
    seconds: f64,
    priority: u8,
    keep_awake: bool,
}

/// The human summary of one probe (several lines, each ending in a newline).
pub fn summary_text(r: &ProbeResult, rate_hz: f64, kept_awake: bool) -> String {
    let us = |ns: u64| ns as f64 / 1000.0;
    let w = &r.wake_ns;
    let cpu = r.cpu.map_or("unpinned".to_string(), |c| format!("CPU {c}"));
    format!(
        "{} wake-ups at {rate_hz} Hz (period {:.1} us), {} on {cpu}, keep-awake {}\n\
         wake-up latency, us: p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  (mean {:.1})\n\
         late (>= {:.1} us, the slot T/3): {} of {} = {:.3} %\n",
        w.count,
        us(r.period_ns),
        r.policy,
        if kept_awake { "on" } else { "off" },
        us(w.p50),
        us(w.p90),
        us(w.p99),
        us(w.p999),
        us(w.max),
        w.mean / 1000.0,
        us(r.late_ns),
        r.late,
        w.count,
        r.late_fraction * 100.0,
    )
}

/// `rig probe`.
pub fn main(a: ProbeArgs) -> anyhow::Result<()> {
    let cpu = a.cpu.or_else(sched::last_allowed_cpu);
    let run = ProbeRun {
        rate_hz: a.rate,
        seconds: a.seconds,
        cpu,
        priority: a.priority,
        policy: a.policy,
        keep_awake: !a.no_keep_awake,
    };
    check_cycles(a.rate, a.seconds)?;
    if !a.json {
        eprintln!(
            "probing for {} s at {} Hz on {}...",
            a.seconds,
            a.rate,
            cpu.map_or("no fixed CPU".to_string(), |c| format!("CPU {c}"))
        );
    }
    let out = run_probe(&run)?;
    if a.json {
        let j = ProbeJson {
            result: &out.result,
            rate_hz: a.rate,
            seconds: a.seconds,
            priority: a.priority,
            keep_awake: out.kept_awake,
        };
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        print!("{}", summary_text(&out.result, a.rate, out.kept_awake));
        if a.policy == Policy::Fifo && out.result.policy != "SCHED_FIFO" {
            println!(
                "note: SCHED_FIFO {} was refused, this ran under {} (see `rig doctor`)",
                a.priority, out.result.policy
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_refuse_out_of_range_values_with_the_range() {
        assert_eq!(parse_rate("1000"), Ok(1000.0));
        assert_eq!(parse_rate("100000"), Ok(100_000.0));
        for bad in ["0", "0.5", "100001", "nan", "-3", "x"] {
            assert!(parse_rate(bad).unwrap_err().contains("1..=100000"), "{bad}");
        }
        assert_eq!(parse_seconds("0.5"), Ok(0.5));
        assert_eq!(parse_seconds("3600"), Ok(3600.0));
        for bad in ["0", "-1", "3600.5", "inf", "nan"] {
            assert!(
                parse_seconds(bad).unwrap_err().contains("(0, 3600]"),
                "{bad}"
            );
        }
        assert_eq!(parse_priority("1"), Ok(1));
        assert_eq!(parse_priority("99"), Ok(99));
        for bad in ["0", "100", "-1", "300"] {
            assert!(parse_priority(bad).unwrap_err().contains("1..=99"), "{bad}");
        }
        assert!(parse_cpu("99999").unwrap_err().contains("allowed"));
        if let Some(c) = sched::last_allowed_cpu() {
            assert_eq!(parse_cpu(&c.to_string()), Ok(c));
        }
    }

    #[test]
    fn summary_names_percentiles_late_fraction_policy_and_cpu() {
        let r = ProbeResult {
            wake_ns: quadrig_runtime::timing::Summary {
                p50: 4_000,
                p90: 6_000,
                p99: 12_000,
                p999: 40_000,
                max: 1_200_000,
                mean: 4_500.0,
                count: 5000,
            },
            late: 2,
            late_fraction: 0.0004,
            late_ns: 333_333,
            period_ns: 1_000_000,
            policy: "SCHED_FIFO".into(),
            cpu: Some(1),
        };
        let t = summary_text(&r, 1000.0, true);
        for s in [
            "p50 4.0",
            "p99.9 40.0",
            "max 1200.0",
            "0.040 %",
            "SCHED_FIFO",
            "CPU 1",
            "333.3 us",
        ] {
            assert!(t.contains(s), "`{s}` missing in:\n{t}");
        }
    }
}
