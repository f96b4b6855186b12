//! The host's findings: each fact of [`HostFacts`] judged (ok, warn, info) with one line of
//! advice, and the host probe's verdict. Pure: no file is read here, so every finding is
//! tested on facts built in the test.

use super::facts::{FifoGrant, HostFacts, IdleState};
use super::parse::{
    cmdline_has, cmdline_value, format_cpu_list, parse_cpu_list, preempt_words,
    summarize_governors, RtThrottle, CAP_IPC_LOCK, CAP_SYS_NICE,
};
use quadrig_runtime::probe::ProbeResult;
use serde::Serialize;

/// How a finding bears on the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// No limit found.
    Ok,
    /// Limits the rig's timing on this machine.
    Warn,
    /// Worth knowing.
    Info,
}

impl Status {
    /// The status as `rig doctor` prints it.
    pub fn label(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Warn => "warn",
            Status::Info => "info",
        }
    }
}

/// One finding.
#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    /// Short name (snake_case).
    pub name: &'static str,
    /// Its status.
    pub status: Status,
    /// What was read.
    pub value: String,
    /// One line of advice.
    pub advice: String,
}

/// A finding from its parts.
pub fn finding(
    name: &'static str,
    status: Status,
    value: impl Into<String>,
    advice: impl Into<String>,
) -> Finding {
    Finding {
        name,
        status,
        value: value.into(),
        advice: advice.into(),
    }
}

/// Every finding but the probe's, in the order `rig doctor` prints them.
pub fn findings(f: &HostFacts) -> Vec<Finding> {
    let mut out = Vec::new();
    scheduling(f, &mut out);
    throttling(f, &mut out);
    isolation(f, &mut out);
    frequency_and_idle(f, &mut out);
    preemption(f, &mut out);
    virtualization(f, &mut out);
    clocksource(f, &mut out);
    cpus(f, &mut out);
    out
}

/// A resource limit, shown as `unlimited` or its number.
pub fn fmt_limit(v: libc::rlim_t) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".into()
    } else {
        v.to_string()
    }
}

/// A memory limit in bytes, shown as `unlimited` or in KiB / MiB.
pub fn fmt_bytes(v: libc::rlim_t) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".into()
    } else if v >= 1 << 20 && v.is_multiple_of(1 << 20) {
        format!("{} MiB", v >> 20)
    } else if v >= 1 << 10 && v.is_multiple_of(1 << 10) {
        format!("{} KiB", v >> 10)
    } else {
        format!("{v} B")
    }
}

/// The probe's verdict: warn when more than 0.1 % of wake-ups are late (>= T/3) or the
/// worst one is later than the slot.
pub fn probe_verdict(r: &ProbeResult) -> (Status, String, String) {
    let us = |ns: u64| ns as f64 / 1000.0;
    let w = &r.wake_ns;
    let value = format!(
        "{} wake-ups at {:.0} Hz on {}, {}: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us; late (>= {:.0} us) {:.3} %",
        w.count,
        1e9 / r.period_ns as f64,
        r.cpu.map_or("no fixed CPU".into(), |c| format!("CPU {c}")),
        r.policy,
        us(w.p50),
        us(w.p99),
        us(w.p999),
        us(w.max),
        us(r.late_ns),
        r.late_fraction * 100.0
    );
    let late = r.late_fraction > 0.001;
    let over = w.max > r.late_ns;
    let fifo = r.policy == "SCHED_FIFO";
    let (status, advice) = match (late, over) {
        (true, _) => (
            Status::Warn,
            format!(
                "{:.2} % of a plain loop's wake-ups miss the slot: expect the rig to miss as often; isolate a CPU (isolcpus=, nohz_full=), use a PREEMPT_RT kernel{}, or a dedicated host",
                r.late_fraction * 100.0,
                if fifo { "" } else { ", get SCHED_FIFO" }
            ),
        ),
        (false, true) => (
            Status::Warn,
            format!(
                "rare stalls longer than the slot ({:.0} us max): occasional misses are to be expected; an isolated CPU, a PREEMPT_RT kernel or a dedicated (not virtual) host makes them rarer",
                us(w.max)
            ),
        ),
        (false, false) if !fifo => (
            Status::Info,
            "every wake-up met the slot, but under SCHED_OTHER: under load it will not; get SCHED_FIFO (see the privilege findings)".to_string(),
        ),
        (false, false) => (
            Status::Ok,
            "every wake-up met the slot: the host is no limit at this rate; rerun with `rig probe --seconds 60` for rarer stalls".to_string(),
        ),
    };
    (status, value, advice)
}

/// Root, or CAP_SYS_NICE: any priority may be set.
fn privileged(f: &HostFacts) -> bool {
    let s = &f.scheduling;
    s.euid == 0 || s.cap_eff.is_some_and(|c| c & (1 << CAP_SYS_NICE) != 0)
}

fn scheduling(f: &HostFacts, out: &mut Vec<Finding>) {
    let s = &f.scheduling;
    out.push(finding(
        "scheduler",
        Status::Info,
        format!("this process runs {} (priority {})", s.policy, s.priority),
        "normal for a launcher: `rig run` sets SCHED_FIFO in each process, not in itself",
    ));

    let (status, value, advice) = match &s.fifo {
        FifoGrant::At80 => (
            Status::Ok,
            "SCHED_FIFO 80 obtained on a test thread".to_string(),
            "the rig's processes will get their real-time priorities (80, 79, 78)".to_string(),
        ),
        FifoGrant::At1 { refused_80 } => (
            Status::Warn,
            format!("SCHED_FIFO 80 refused ({refused_80}); SCHED_FIFO 1 obtained"),
            "raise RLIMIT_RTPRIO to 80 or more (rtprio in /etc/security/limits.d), or run `rig run --prio` within it".to_string(),
        ),
        FifoGrant::Refused { refused_1 } => (
            Status::Warn,
            format!("SCHED_FIFO refused ({refused_1}): the rig will run under SCHED_OTHER"),
            "set `youruser - rtprio 90` in /etc/security/limits.d/quadrig.conf, or `setcap cap_sys_nice+ep` the *-proc binaries".to_string(),
        ),
    };
    out.push(finding("sched_fifo", status, value, advice));

    let privileged = privileged(f);
    let (status, value, advice) = match s.rtprio {
        None => (
            Status::Info,
            "unknown".to_string(),
            "getrlimit failed; see sched_fifo for what was obtained".to_string(),
        ),
        Some((soft, hard)) => {
            let v = format!("soft {}, hard {}", fmt_limit(soft), fmt_limit(hard));
            if soft >= 80 {
                (
                    Status::Ok,
                    v,
                    "allows the rig's default priorities without privilege".to_string(),
                )
            } else if privileged {
                (
                    Status::Ok,
                    v,
                    "not needed: root / CAP_SYS_NICE may set any priority".to_string(),
                )
            } else {
                (Status::Warn, v, "below the rig's priority 80: add `youruser - rtprio 90` to /etc/security/limits.d/quadrig.conf and log in again".to_string())
            }
        }
    };
    out.push(finding("rlimit_rtprio", status, value, advice));

    let euid = s.euid;
    let nice = s.cap_eff.map(|c| c & (1 << CAP_SYS_NICE) != 0);
    let value = format!(
        "euid {euid}{}, CAP_SYS_NICE {}",
        if euid == 0 { " (root)" } else { "" },
        match nice {
            Some(true) => "yes",
            Some(false) => "no",
            None => "unknown",
        }
    );
    let (status, advice) = if privileged {
        (
            Status::Ok,
            "may set SCHED_FIFO at any priority and lock memory",
        )
    } else if s.rtprio.is_some_and(|(s, _)| s >= 80) {
        (
            Status::Ok,
            "no privilege, but RLIMIT_RTPRIO covers the rig's priorities",
        )
    } else {
        (Status::Warn, "no CAP_SYS_NICE: `sudo setcap cap_sys_nice,cap_ipc_lock+ep target/release/{plant,ctrl,mixer}-proc`, or raise rtprio")
    };
    out.push(finding("privilege", status, value, advice));

    let caps_lock = s.cap_eff.is_some_and(|c| c & (1 << CAP_IPC_LOCK) != 0);
    let (status, value, advice) = match s.memlock {
        None => (
            Status::Info,
            "unknown".to_string(),
            "getrlimit failed".to_string(),
        ),
        Some((soft, hard)) => {
            let v = format!("soft {}, hard {}", fmt_bytes(soft), fmt_bytes(hard));
            if soft == libc::RLIM_INFINITY || euid == 0 || caps_lock {
                (
                    Status::Ok,
                    v,
                    "mlockall will succeed: no page faults in the loops".to_string(),
                )
            } else {
                (Status::Warn, v, format!("only {} may be locked: the processes' mlockall may fail (they warn and go on); add `youruser - memlock unlimited` to limits.d", fmt_bytes(soft)))
            }
        }
    };
    out.push(finding("rlimit_memlock", status, value, advice));
}

fn throttling(f: &HostFacts, out: &mut Vec<Finding>) {
    let f = match f.kernel.rt_throttle {
        Some(Some(RtThrottle::Off)) => finding(
            "rt_throttling",
            Status::Ok,
            "off (sched_rt_runtime_us = -1)",
            "real-time tasks are never throttled; a runaway SCHED_FIFO loop can then hang its CPU",
        ),
        Some(Some(RtThrottle::Limited { runtime_us, period_us })) => finding(
            "rt_throttling",
            Status::Info,
            format!(
                "{runtime_us} us of every {period_us} us ({:.0} %)",
                100.0 * runtime_us as f64 / period_us as f64
            ),
            "harmless for the rig (its loops sleep, they never spin); `sysctl kernel.sched_rt_runtime_us=-1` only for a loop that must hold its CPU",
        ),
        Some(None) => finding("rt_throttling", Status::Info, "unknown (unreadable values)", "check /proc/sys/kernel/sched_rt_runtime_us"),
        None => finding(
            "rt_throttling",
            Status::Info,
            "unknown (/proc/sys/kernel/sched_rt_* absent)",
            "cannot tell whether real-time tasks are throttled",
        ),
    };
    out.push(f);
}

fn isolation(f: &HostFacts, out: &mut Vec<Finding>) {
    let rig = f.cpus.rig_cpu;
    let cmdline = f.kernel.cmdline.as_deref();
    let fi = match &f.cpus.isolated {
        None => finding(
            "isolated_cpus",
            Status::Info,
            "unknown (/sys/devices/system/cpu/isolated absent)",
            "boot with isolcpus=N to give the rig a CPU nothing else is scheduled on",
        ),
        Some(v) if v.is_empty() => finding(
            "isolated_cpus",
            Status::Info,
            if cmdline.is_some_and(|c| cmdline_has(c, "isolcpus")) {
                "none, although isolcpus= is on the command line (check its syntax)"
            } else {
                "none"
            },
            "the rig's CPU is shared with every other task; boot with isolcpus=N nohz_full=N rcu_nocbs=N and start the rig under `taskset -c N`",
        ),
        Some(v) if rig.is_some_and(|c| v.contains(&c)) => finding(
            "isolated_cpus",
            Status::Ok,
            format!("{} (the rig's CPU is one of them)", format_cpu_list(v)),
            "the rig has a CPU to itself",
        ),
        Some(v) => finding(
            "isolated_cpus",
            Status::Warn,
            format!("{}, but the rig would pin to CPU {}", format_cpu_list(v), rig.map_or("?".into(), |c| c.to_string())),
            format!("start the rig under `taskset -c {}` so that it pins to an isolated CPU", v[v.len() - 1]),
        ),
    };
    out.push(fi);

    let sys = &f.cpus.nohz_full;
    let cmd = cmdline.and_then(|c| cmdline_value(c, "nohz_full"));
    let list = sys
        .clone()
        .flatten()
        .filter(|v| !v.is_empty())
        .or_else(|| cmd.and_then(parse_cpu_list));
    let fi = match (sys.is_some() || cmdline.is_some(), list) {
        (false, _) => finding("nohz_full", Status::Info, "unknown", "nohz_full=N stops the scheduler tick on an isolated CPU running one task"),
        (true, Some(v)) if !v.is_empty() => {
            let on = rig.is_some_and(|c| v.contains(&c));
            finding(
                "nohz_full",
                if on { Status::Ok } else { Status::Info },
                format!("{}{}", format_cpu_list(&v), if on { " (includes the rig's CPU)" } else { "" }),
                if on { "no scheduler tick interrupts the rig's CPU while it runs one task" } else { "the rig's CPU still takes the scheduler tick; pin the rig to a nohz_full CPU" },
            )
        }
        (true, _) => finding(
            "nohz_full",
            Status::Info,
            "none",
            "the scheduler tick interrupts every CPU (a few us each); nohz_full=N with isolcpus=N removes it on the rig's CPU",
        ),
    };
    out.push(fi);
}

fn frequency_and_idle(f: &HostFacts, out: &mut Vec<Finding>) {
    let p = &f.power;
    let fi = if p.governors.is_empty() {
        finding(
            "cpufreq_governor",
            Status::Info,
            "unknown (no cpufreq: a VM, or frequency left to the firmware)",
            "nothing to set from here; on bare metal select the performance governor",
        )
    } else {
        let (text, all_perf) = summarize_governors(&p.governors);
        if all_perf {
            finding(
                "cpufreq_governor",
                Status::Ok,
                text,
                "the CPUs stay at full clock between ticks",
            )
        } else {
            finding(
                "cpufreq_governor",
                Status::Warn,
                text,
                "a CPU that slows down between ticks wakes slower: `cpupower frequency-set -g performance`",
            )
        }
    };
    out.push(fi);

    let cpu = p.idle_cpu;
    let states = &p.idle_states;
    let cmdline = f.kernel.cmdline.as_deref().unwrap_or("");
    let limits: Vec<String> = ["idle", "intel_idle.max_cstate", "processor.max_cstate"]
        .iter()
        .filter_map(|k| cmdline_value(cmdline, k).map(|v| format!("{k}={v}")))
        .collect();
    let idle_poll = cmdline_value(cmdline, "idle") == Some("poll");
    let enabled: Vec<&IdleState> = states.iter().filter(|s| !s.disabled).collect();
    let deepest = enabled.iter().filter_map(|s| s.latency_us).max();
    let value = format!(
        "driver {}; CPU {cpu} states: {}; cmdline: {}",
        p.cpuidle_driver.as_deref().unwrap_or("unknown"),
        if states.is_empty() {
            "none listed".to_string()
        } else {
            states
                .iter()
                .map(|s| {
                    format!(
                        "{} ({}{})",
                        s.name,
                        s.latency_us.map_or("? us".into(), |l| format!("{l} us")),
                        if s.disabled { ", disabled" } else { "" }
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        },
        if limits.is_empty() {
            "no idle limits".to_string()
        } else {
            limits.join(" ")
        }
    );
    let (status, advice) = if idle_poll
        || (!enabled.is_empty() && enabled.iter().all(|s| s.name == "POLL"))
    {
        (Status::Ok, "the CPUs never halt: no idle exit latency")
    } else if deepest.is_some_and(|l| l >= 50) {
        (Status::Warn, "deep idle states take long to leave: `rig run` keeps its CPU awake; else limit them (intel_idle.max_cstate=1, processor.max_cstate=1 or idle=poll)")
    } else {
        (Status::Info, "the CPUs halt between ticks (on a VM a halted vCPU costs a host reschedule): `rig run` and `rig probe` keep their CPU awake with a SCHED_IDLE spinner")
    };
    out.push(finding("cpuidle", status, value, advice));
}

fn preemption(f: &HostFacts, out: &mut Vec<Finding>) {
    let k = &f.kernel;
    let words = k
        .uname_version
        .as_deref()
        .map(preempt_words)
        .unwrap_or_default();
    let debugfs = &k.preempt_debugfs;
    let cmd = k
        .cmdline
        .as_deref()
        .and_then(|c| cmdline_value(c, "preempt").map(str::to_string));
    let rt = k.realtime.as_deref() == Some("1") || words.iter().any(|w| w == "PREEMPT_RT");
    let mode = debugfs.clone().or_else(|| cmd.clone());
    let value = format!(
        "{}; uname -v: {}; mode: {}",
        if rt { "PREEMPT_RT" } else { "not PREEMPT_RT" },
        if words.is_empty() {
            "no PREEMPT word".to_string()
        } else {
            words.join(" ")
        },
        match (debugfs, &cmd) {
            (Some(d), _) => format!("{d} (debugfs)"),
            (None, Some(c)) => format!("{c} (preempt= on the command line)"),
            (None, None) => "unknown (debugfs not readable, no preempt=)".to_string(),
        }
    );
    let (status, advice) = if rt {
        (
            Status::Ok,
            "fully preemptible kernel: the best wake-up tails Linux offers",
        )
    } else {
        match mode.as_deref() {
            Some("none") | Some("voluntary") => (
                Status::Warn,
                "kernel code is not preempted for the rig: boot with preempt=full, or better a PREEMPT_RT kernel",
            ),
            _ if words.iter().any(|w| w == "PREEMPT_DYNAMIC") => (
                Status::Info,
                "a PREEMPT_RT kernel bounds the tails better; meanwhile preempt=full on the command line",
            ),
            _ => (Status::Info, "a PREEMPT_RT kernel bounds the wake-up tails better"),
        }
    };
    out.push(finding("preemption", status, value, advice));
}

/// Words of a DMI vendor or product name that mean a virtual machine.
const VM_VENDORS: [&str; 10] = [
    "qemu",
    "kvm",
    "vmware",
    "virtualbox",
    "xen",
    "microsoft",
    "amazon ec2",
    "google compute",
    "bochs",
    "firecracker",
];

fn virtualization(f: &HostFacts, out: &mut Vec<Finding>) {
    let p = &f.platform;
    let (vendor, product) = (&p.dmi_vendor, &p.dmi_product);
    let flag = p.hypervisor_flag;
    let value = format!(
        "hypervisor flag {}; CPUID vendor {}; DMI {} / {}; /sys/hypervisor/type {}",
        match flag {
            Some(true) => "yes",
            Some(false) => "no",
            None => "unknown",
        },
        p.cpuid_vendor.as_deref().unwrap_or("-"),
        vendor.as_deref().unwrap_or("unknown"),
        product.as_deref().unwrap_or("unknown"),
        p.hypervisor_type.as_deref().unwrap_or("unknown")
    );
    let dmi_vm = [vendor, product].iter().any(|s| {
        s.as_deref().is_some_and(|s| {
            let l = s.to_ascii_lowercase();
            VM_VENDORS.iter().any(|k| l.contains(k))
        })
    });
    let vm = flag == Some(true) || p.hypervisor_type.is_some() || dmi_vm;
    let fi = if vm {
        finding(
            "virtualization",
            Status::Warn,
            value,
            "a virtual machine: the host can deschedule a vCPU at any time (tails of ms); for hard timing use a dedicated host, or pinned, dedicated vCPUs",
        )
    } else if flag.is_none() && vendor.is_none() {
        finding(
            "virtualization",
            Status::Info,
            value,
            "cannot tell whether this is a virtual machine",
        )
    } else {
        finding(
            "virtualization",
            Status::Ok,
            value,
            "bare metal: no hypervisor between the rig and its CPU",
        )
    };
    out.push(fi);
}

fn clocksource(f: &HostFacts, out: &mut Vec<Finding>) {
    let fi = match f.kernel.clocksource.as_deref() {
        None => finding("clocksource", Status::Info, "unknown", "cannot tell how cheap clock reads are"),
        Some(c @ ("tsc" | "kvm-clock" | "arch_sys_counter")) => {
            finding("clocksource", Status::Ok, c, "read in user space (vDSO): a clock read costs tens of ns")
        }
        Some(c) => finding(
            "clocksource",
            Status::Warn,
            c,
            "a slow clock source makes every clock read a system call: check `dmesg | grep -i tsc` (unstable TSC?)",
        ),
    };
    out.push(fi);
}

fn cpus(f: &HostFacts, out: &mut Vec<Finding>) {
    let c = &f.cpus;
    let value = format!(
        "{} allowed ({}) of {} online",
        c.allowed.len(),
        format_cpu_list(&c.allowed),
        c.online
            .as_ref()
            .map_or("unknown".into(), |v| v.len().to_string())
    );
    let fi = match c.allowed.len() {
        0 => finding(
            "cpus_allowed",
            Status::Info,
            "unknown (sched_getaffinity failed)",
            "cannot tell which CPUs the rig may use",
        ),
        1 => finding(
            "cpus_allowed",
            Status::Warn,
            value,
            "one CPU: the rig, its launcher and everything else share it; give it two or more",
        ),
        _ => finding(
            "cpus_allowed",
            Status::Ok,
            value,
            "the rig needs one CPU for its three processes; the others take the rest of the load",
        ),
    };
    out.push(fi);

    let fi = match c.rig_cpu {
        None => finding(
            "rig_cpu",
            Status::Info,
            "unknown",
            "the processes will run unpinned",
        ),
        Some(cpu) => {
            let iso = c.isolated.as_ref().is_some_and(|v| v.contains(&cpu));
            finding(
                "rig_cpu",
                if iso { Status::Ok } else { Status::Info },
                format!(
                    "CPU {cpu} (the last allowed){}",
                    if iso { ", isolated" } else { "" }
                ),
                if iso {
                    "`rig run` pins plant, controller and mixer there".to_string()
                } else {
                    format!("`rig run` pins plant, controller and mixer there; keep other busy work off CPU {cpu} (or `taskset` the rig elsewhere)")
                },
            )
        }
    };
    out.push(fi);
}

#[cfg(test)]
mod tests;
