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
mod tests {
    use super::*;
    use crate::host::facts::{Cpus, Kernel, Platform, Power, Scheduling};
    use quadrig_runtime::timing::Summary;

    /// The findings in order (`rig doctor` adds the probe's last).
    const NAMES: [&str; 15] = [
        "scheduler",
        "sched_fifo",
        "rlimit_rtprio",
        "privilege",
        "rlimit_memlock",
        "rt_throttling",
        "isolated_cpus",
        "nohz_full",
        "cpufreq_governor",
        "cpuidle",
        "preemption",
        "virtualization",
        "clocksource",
        "cpus_allowed",
        "rig_cpu",
    ];

    fn state(name: &str, latency_us: u64) -> IdleState {
        IdleState {
            name: name.into(),
            latency_us: Some(latency_us),
            disabled: false,
        }
    }

    /// A bare-metal host set up for real time: root, an isolated nohz_full CPU 3 for the rig,
    /// the performance governor, idle=poll, PREEMPT_RT.
    fn tuned() -> HostFacts {
        HostFacts {
            scheduling: Scheduling {
                policy: "SCHED_OTHER".into(),
                priority: 0,
                fifo: FifoGrant::At80,
                rtprio: Some((95, 95)),
                memlock: Some((libc::RLIM_INFINITY, libc::RLIM_INFINITY)),
                euid: 0,
                cap_eff: Some(0x1ff_ffff_ffff),
            },
            kernel: Kernel {
                cmdline: Some("root=/dev/sda1 isolcpus=3 nohz_full=3 idle=poll".into()),
                rt_throttle: Some(Some(RtThrottle::Off)),
                realtime: Some("1".into()),
                uname_version: Some("#1 SMP PREEMPT_RT".into()),
                preempt_debugfs: None,
                clocksource: Some("tsc".into()),
            },
            cpus: Cpus {
                allowed: vec![0, 1, 2, 3],
                online: Some(vec![0, 1, 2, 3]),
                rig_cpu: Some(3),
                isolated: Some(vec![3]),
                nohz_full: Some(Some(vec![3])),
            },
            power: Power {
                governors: (0..4).map(|c| (c, "performance".to_string())).collect(),
                cpuidle_driver: Some("none".into()),
                idle_cpu: 3,
                idle_states: vec![state("POLL", 0)],
            },
            platform: Platform {
                hypervisor_flag: Some(false),
                cpuid_vendor: None,
                dmi_vendor: Some("Dell Inc.".into()),
                dmi_product: Some("PowerEdge R650".into()),
                hypervisor_type: None,
            },
        }
    }

    /// A user's VM with none of it: no privilege, shared CPUs, deep idle states.
    fn untuned_vm() -> HostFacts {
        HostFacts {
            scheduling: Scheduling {
                policy: "SCHED_OTHER".into(),
                priority: 0,
                fifo: FifoGrant::Refused {
                    refused_1: "Operation not permitted (os error 1)".into(),
                },
                rtprio: Some((0, 0)),
                memlock: Some((8 << 20, 8 << 20)),
                euid: 1000,
                cap_eff: Some(0),
            },
            kernel: Kernel {
                cmdline: Some("root=/dev/vda1 isolcpus=2".into()),
                rt_throttle: Some(Some(RtThrottle::Limited {
                    runtime_us: 950_000,
                    period_us: 1_000_000,
                })),
                realtime: None,
                uname_version: Some("#1 SMP PREEMPT_DYNAMIC".into()),
                preempt_debugfs: Some("voluntary".into()),
                clocksource: Some("hpet".into()),
            },
            cpus: Cpus {
                allowed: vec![3],
                online: Some(vec![0, 1, 2, 3]),
                rig_cpu: Some(3),
                isolated: Some(vec![2]),
                nohz_full: Some(Some(vec![])),
            },
            power: Power {
                governors: vec![(0, "powersave".into()), (1, "performance".into())],
                cpuidle_driver: Some("intel_idle".into()),
                idle_cpu: 3,
                idle_states: vec![state("POLL", 0), state("C1", 2), state("C6", 133)],
            },
            platform: Platform {
                hypervisor_flag: Some(true),
                cpuid_vendor: Some("KVMKVMKVM".into()),
                dmi_vendor: Some("QEMU".into()),
                dmi_product: Some("Standard PC (Q35 + ICH9, 2009)".into()),
                hypervisor_type: None,
            },
        }
    }

    fn get<'a>(v: &'a [Finding], name: &str) -> &'a Finding {
        v.iter()
            .find(|f| f.name == name)
            .unwrap_or_else(|| panic!("{name} missing"))
    }

    #[test]
    fn every_finding_comes_once_in_order_with_a_value_and_advice() {
        for facts in [tuned(), untuned_vm()] {
            let v = findings(&facts);
            let names: Vec<&str> = v.iter().map(|f| f.name).collect();
            assert_eq!(names, NAMES);
            assert!(v
                .iter()
                .all(|f| !f.value.is_empty() && !f.advice.is_empty()));
        }
    }

    #[test]
    fn a_tuned_bare_metal_host_is_no_limit() {
        let v = findings(&tuned());
        for f in &v {
            let want = if f.name == "scheduler" {
                Status::Info
            } else {
                Status::Ok
            };
            assert_eq!(f.status, want, "{f:?}");
        }
        assert_eq!(get(&v, "rlimit_rtprio").value, "soft 95, hard 95");
        assert_eq!(
            get(&v, "rlimit_memlock").value,
            "soft unlimited, hard unlimited"
        );
        assert_eq!(
            get(&v, "isolated_cpus").value,
            "3 (the rig's CPU is one of them)"
        );
        assert_eq!(get(&v, "nohz_full").value, "3 (includes the rig's CPU)");
        assert_eq!(get(&v, "cpufreq_governor").value, "performance on CPU 0-3");
        assert_eq!(
            get(&v, "cpuidle").value,
            "driver none; CPU 3 states: POLL (0 us); cmdline: idle=poll"
        );
        assert!(get(&v, "preemption").value.starts_with("PREEMPT_RT;"));
        assert_eq!(
            get(&v, "rig_cpu").value,
            "CPU 3 (the last allowed), isolated"
        );
        assert_eq!(get(&v, "cpus_allowed").value, "4 allowed (0-3) of 4 online");
    }

    #[test]
    fn an_untuned_vm_warns_with_advice_for_each_limit() {
        let v = findings(&untuned_vm());
        for name in [
            "sched_fifo",
            "rlimit_rtprio",
            "privilege",
            "rlimit_memlock",
            "isolated_cpus",
            "cpufreq_governor",
            "cpuidle",
            "preemption",
            "virtualization",
            "clocksource",
            "cpus_allowed",
        ] {
            assert_eq!(get(&v, name).status, Status::Warn, "{:?}", get(&v, name));
        }
        for name in ["scheduler", "rt_throttling", "nohz_full", "rig_cpu"] {
            assert_eq!(get(&v, name).status, Status::Info, "{:?}", get(&v, name));
        }
        let f = get(&v, "sched_fifo");
        assert_eq!(
            f.value,
            "SCHED_FIFO refused (Operation not permitted (os error 1)): the rig will run under SCHED_OTHER"
        );
        assert!(f.advice.contains("rtprio 90"), "{}", f.advice);
        assert_eq!(get(&v, "privilege").value, "euid 1000, CAP_SYS_NICE no");
        assert!(get(&v, "rlimit_memlock")
            .advice
            .starts_with("only 8 MiB may be locked"));
        assert_eq!(
            get(&v, "rt_throttling").value,
            "950000 us of every 1000000 us (95 %)"
        );
        let f = get(&v, "isolated_cpus");
        assert_eq!(f.value, "2, but the rig would pin to CPU 3");
        assert!(f.advice.contains("taskset -c 2"), "{}", f.advice);
        assert_eq!(
            get(&v, "cpufreq_governor").value,
            "powersave on CPU 0; performance on CPU 1"
        );
        assert_eq!(
            get(&v, "cpuidle").value,
            "driver intel_idle; CPU 3 states: POLL (0 us), C1 (2 us), C6 (133 us); cmdline: no idle limits"
        );
        assert_eq!(
            get(&v, "preemption").value,
            "not PREEMPT_RT; uname -v: PREEMPT_DYNAMIC; mode: voluntary (debugfs)"
        );
        assert!(get(&v, "virtualization")
            .value
            .contains("CPUID vendor KVMKVMKVM; DMI QEMU"));
        assert_eq!(get(&v, "cpus_allowed").value, "1 allowed (3) of 4 online");
    }

    #[test]
    fn what_cannot_be_read_is_unknown_and_info() {
        let mut f = untuned_vm();
        f.scheduling.rtprio = None;
        f.scheduling.memlock = None;
        f.scheduling.cap_eff = None;
        f.kernel = Kernel {
            cmdline: None,
            rt_throttle: None,
            realtime: None,
            uname_version: None,
            preempt_debugfs: None,
            clocksource: None,
        };
        f.cpus = Cpus {
            allowed: vec![],
            online: None,
            rig_cpu: None,
            isolated: None,
            nohz_full: None,
        };
        f.power = Power {
            governors: vec![],
            cpuidle_driver: None,
            idle_cpu: 0,
            idle_states: vec![],
        };
        f.platform = Platform {
            hypervisor_flag: None,
            cpuid_vendor: None,
            dmi_vendor: None,
            dmi_product: None,
            hypervisor_type: None,
        };
        let v = findings(&f);
        for name in &NAMES[2..] {
            if *name == "privilege" {
                continue;
            }
            let x = get(&v, name);
            assert_eq!(x.status, Status::Info, "{x:?}");
            assert!(
                x.value.contains("unknown") || x.value.contains("none"),
                "{x:?}"
            );
        }
        assert_eq!(
            get(&v, "privilege").value,
            "euid 1000, CAP_SYS_NICE unknown"
        );
        f.kernel.rt_throttle = Some(None);
        assert_eq!(
            get(&findings(&f), "rt_throttling").value,
            "unknown (unreadable values)"
        );
    }

    #[test]
    fn fifo_1_without_80_and_a_raised_rtprio_are_told_apart() {
        let mut f = untuned_vm();
        f.scheduling.fifo = FifoGrant::At1 {
            refused_80: "Operation not permitted (os error 1)".into(),
        };
        let v = findings(&f);
        assert_eq!(
            get(&v, "sched_fifo").value,
            "SCHED_FIFO 80 refused (Operation not permitted (os error 1)); SCHED_FIFO 1 obtained"
        );
        f.scheduling.rtprio = Some((90, 90));
        let v = findings(&f);
        assert_eq!(get(&v, "rlimit_rtprio").status, Status::Ok);
        let p = get(&v, "privilege");
        assert_eq!(p.status, Status::Ok);
        assert!(p.advice.contains("RLIMIT_RTPRIO covers"), "{}", p.advice);
        f.scheduling.cap_eff = Some(1 << CAP_IPC_LOCK);
        assert_eq!(get(&findings(&f), "rlimit_memlock").status, Status::Ok);
    }

    #[test]
    fn nohz_full_falls_back_to_the_command_line_and_isolcpus_syntax_is_flagged() {
        let mut f = untuned_vm();
        f.kernel.cmdline = Some("isolcpus=3x nohz_full=1-3".into());
        f.cpus.isolated = Some(vec![]);
        let v = findings(&f);
        let n = get(&v, "nohz_full");
        assert_eq!(
            (n.status, n.value.as_str()),
            (Status::Ok, "1-3 (includes the rig's CPU)")
        );
        assert_eq!(
            get(&v, "isolated_cpus").value,
            "none, although isolcpus= is on the command line (check its syntax)"
        );
        f.cpus.rig_cpu = Some(0);
        let n = get(&findings(&f), "nohz_full").clone();
        assert_eq!((n.status, n.value.as_str()), (Status::Info, "1-3"));
    }

    #[test]
    fn limits_are_formatted() {
        assert_eq!(fmt_limit(libc::RLIM_INFINITY), "unlimited");
        assert_eq!(fmt_limit(95), "95");
        assert_eq!(fmt_bytes(8 << 20), "8 MiB");
        assert_eq!(fmt_bytes(64 << 10), "64 KiB");
        assert_eq!(fmt_bytes(1000), "1000 B");
        assert_eq!(fmt_bytes(libc::RLIM_INFINITY), "unlimited");
    }

    fn probe(late: u64, max: u64, policy: &str) -> ProbeResult {
        ProbeResult {
            wake_ns: Summary {
                p50: 4_000,
                max,
                count: 10_000,
                ..Summary::default()
            },
            late,
            late_fraction: late as f64 / 10_000.0,
            late_ns: 333_333,
            period_ns: 1_000_000,
            policy: policy.into(),
            cpu: Some(1),
        }
    }

    #[test]
    fn probe_verdict_warns_on_late_fraction_or_max_above_the_slot() {
        assert_eq!(probe_verdict(&probe(0, 50_000, "SCHED_FIFO")).0, Status::Ok);
        assert_eq!(
            probe_verdict(&probe(0, 50_000, "SCHED_OTHER")).0,
            Status::Info
        );
        let (s, v, a) = probe_verdict(&probe(5, 2_000_000, "SCHED_FIFO"));
        assert_eq!(s, Status::Warn, "0.05 % late but a 2 ms stall");
        assert!(v.contains("max 2000.0 us") && v.contains("0.050 %"), "{v}");
        assert!(a.contains("PREEMPT_RT"), "{a}");
        let (s, _, a) = probe_verdict(&probe(11, 2_000_000, "SCHED_FIFO"));
        assert_eq!(s, Status::Warn);
        assert!(a.contains("isolate") && a.contains("dedicated host"), "{a}");
    }
}
