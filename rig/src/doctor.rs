//! `rig doctor`: what on this machine limits the rig's real-time behaviour, read from the
//! real system (/proc, /sys, getrlimit, sched_getscheduler), each finding with a status and
//! one line of advice, and a short host probe on the rig's CPU to close with.
//!
//! The facts, their parsing and their verdicts live in [`crate::host`]; this module is the
//! subcommand: its flags, the probe at the end, and the text or JSON it prints.

use crate::host::facts::HostFacts;
use crate::host::probe::{run_probe, ProbeRun};
use crate::host::verdict::{self, finding, probe_verdict, Finding, Status};
use crate::probe_cmd;
use quadrig_runtime::probe::ProbeResult;
use quadrig_runtime::sched::{self, Policy};
use serde::Serialize;
use std::fmt::Write as _;

/// Report what limits real-time behaviour on this machine (privileges, RT throttling,
/// isolated CPUs, frequency and idle states, preemption model, virtualization), each
/// finding with advice, then a short host probe on the rig's CPU. Always exits 0.
///
/// Reads, from the running system: the scheduling policy of this process and whether
/// SCHED_FIFO can be obtained (tried on a short-lived thread), RLIMIT_RTPRIO and
/// RLIMIT_MEMLOCK, root / CAP_SYS_NICE, RT throttling, isolated and nohz_full CPUs, the
/// cpufreq governors, the idle states and idle= / max_cstate limits, the preemption model
/// (PREEMPT_RT or not), virtualization, the clock source, the CPUs this process may use and
/// the one `rig run` would pin to. Then it runs the host probe (`rig probe`) on that CPU
/// for --probe-seconds with the keep-awake thread, as `rig run` flies, and judges it: a
/// plain loop that wakes late here bounds what the rig can do here.
///
/// Each finding is ok, warn (this limits the rig) or info (worth knowing), with one line of
/// advice. The exit status is 0 whatever is found: findings are advice, not failure.
#[derive(clap::Args, Debug)]
#[command(after_help = DOCTOR_AFTER_HELP)]
pub struct DoctorArgs {
    /// Seconds of host probe at the end, in [0, 3600]; 0 skips it.
    #[arg(long, value_name = "S", default_value = "5", value_parser = parse_probe_seconds, allow_negative_numbers = true)]
    pub probe_seconds: f64,
    /// Rate of the host probe, Hz, 1..=100000 (its slot, T/3, is the lateness threshold).
    #[arg(long, value_name = "HZ", default_value = "1000", value_parser = probe_cmd::parse_rate, allow_negative_numbers = true)]
    pub probe_rate: f64,
    /// Print only JSON: {"findings": [{"name", "status", "value", "advice"}], "probe":
    /// probe result or null}.
    #[arg(long)]
    pub json: bool,
}

const DOCTOR_AFTER_HELP: &str = "\
Statuses: ok (no limit found), warn (this limits the rig's timing here), info (worth
knowing; not necessarily a problem). `rig doctor` always exits 0.

The probe finding warns when more than 0.1 % of wake-ups are later than the slot (T/3)
or the worst one is; `rig probe` runs the same probe with every knob (rate, CPU, policy,
priority, keep-awake).";

fn parse_probe_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if (0.0..=3600.0).contains(&v) => Ok(v),
        _ => Err(format!(
            "`{s}` is not a valid probe duration (allowed: [0, 3600] seconds, 0 skips)"
        )),
    }
}

#[derive(Serialize)]
struct Report<'a> {
    findings: &'a [Finding],
    probe: Option<&'a ProbeResult>,
}

/// Reads the system and judges it: every finding except the probe's.
pub fn findings() -> Vec<Finding> {
    verdict::findings(&HostFacts::read())
}

/// The text report.
pub fn text(findings: &[Finding]) -> String {
    let width = findings.iter().map(|f| f.name.len()).max().unwrap_or(0);
    let mut s = String::new();
    for f in findings {
        let _ = writeln!(
            s,
            "[{:<4}] {:<width$}  {}",
            f.status.label(),
            f.name,
            f.value
        );
        let _ = writeln!(s, "       {:<width$}  -> {}", "", f.advice);
    }
    let n = |st| findings.iter().filter(|f| f.status == st).count();
    let _ = writeln!(
        s,
        "\n{} ok, {} warn, {} info (findings are advice; `rig doctor` exits 0)",
        n(Status::Ok),
        n(Status::Warn),
        n(Status::Info)
    );
    s
}

/// `rig doctor`.
pub fn main(a: DoctorArgs) -> anyhow::Result<()> {
    let mut list = findings();
    let mut probe = None;
    if a.probe_seconds > 0.0 {
        let cpu = sched::last_allowed_cpu();
        if !a.json {
            eprintln!(
                "running the host probe: {} s at {} Hz, SCHED_FIFO 80 on {} with keep-awake...",
                a.probe_seconds,
                a.probe_rate,
                cpu.map_or("no fixed CPU".into(), |c| format!("CPU {c}"))
            );
        }
        let run = ProbeRun {
            rate_hz: a.probe_rate,
            seconds: a.probe_seconds,
            cpu,
            priority: 80,
            policy: Policy::Fifo,
            keep_awake: true,
        };
        match run_probe(&run) {
            Ok(o) => {
                let (status, mut value, advice) = probe_verdict(&o.result);
                if !o.kept_awake {
                    value.push_str(" (without keep-awake)");
                }
                list.push(finding("host_probe", status, value, advice));
                probe = Some(o.result);
            }
            Err(e) => list.push(finding(
                "host_probe",
                Status::Warn,
                format!("failed: {e:#}"),
                "run `rig probe` to see why the probe thread could not run",
            )),
        }
    } else {
        list.push(finding(
            "host_probe",
            Status::Info,
            "skipped (--probe-seconds 0)",
            "run `rig doctor` without --probe-seconds 0, or `rig probe`, to measure the host",
        ));
    }
    if a.json {
        let r = Report {
            findings: &list,
            probe: probe.as_ref(),
        };
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", text(&list));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_real_system_gives_every_finding_a_status_and_advice() {
        let f = findings();
        for name in [
            "sched_fifo",
            "rt_throttling",
            "isolated_cpus",
            "cpuidle",
            "preemption",
            "virtualization",
            "rig_cpu",
        ] {
            assert!(f.iter().any(|x| x.name == name), "{name} missing");
        }
        assert!(f
            .iter()
            .all(|x| !x.advice.is_empty() && !x.value.is_empty()));
        let t = text(&f);
        assert!(f.iter().all(|x| t.contains(x.name)));
    }

    #[test]
    fn the_text_gives_each_finding_two_lines_and_counts_the_statuses() {
        let f = [
            finding("sched_fifo", Status::Ok, "SCHED_FIFO 80", "fine"),
            finding("cpuidle", Status::Warn, "C6 (133 us)", "limit them"),
        ];
        let pad = " ".repeat(7 + "sched_fifo".len() + 2);
        assert_eq!(
            text(&f),
            format!(
                "[ok  ] sched_fifo  SCHED_FIFO 80\n{pad}-> fine\n\
                 [warn] cpuidle     C6 (133 us)\n{pad}-> limit them\n\
                 \n1 ok, 1 warn, 0 info (findings are advice; `rig doctor` exits 0)\n"
            )
        );
    }
}
