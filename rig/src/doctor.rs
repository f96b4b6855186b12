//! `rig doctor`: what on this machine limits the rig's real-time behaviour, read from the
//! real system (/proc, /sys, getrlimit, sched_getscheduler), each finding with a status and
//! one line of advice, and a short host probe on the rig's CPU to close with.
//!
//! Reading never fails: a file that is absent or unreadable gives "unknown". The parsing of
//! file contents is kept in small pure functions (tested on sample strings below).

use crate::probe_cmd::{self, allowed_cpus, ProbeRun};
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
    fn label(self) -> &'static str {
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

fn finding(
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

#[derive(Serialize)]
struct Report<'a> {
    findings: &'a [Finding],
    probe: Option<&'a ProbeResult>,
}

// ---------------------------------------------------------------- pure parsing

/// Parses a kernel CPU list (`0-3,5,8-9`); `None` when it is not one. Empty (or
/// `(null)`, what some kernels print for an unset nohz_full) is the empty list.
pub fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let s = s.trim();
    if s.is_empty() || s == "(null)" {
        return Some(Vec::new());
    }
    let mut out = Vec::new();
    for part in s.split(',') {
        let part = part.trim();
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if b < a || b - a > 65_536 {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    out.sort_unstable();
    out.dedup();
    Some(out)
}

/// Formats CPUs as a kernel CPU list (`0-3,5`); `none` when empty.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut v = cpus.to_vec();
    v.sort_unstable();
    v.dedup();
    let mut out = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if j == i {
            v[i].to_string()
        } else {
            format!("{}-{}", v[i], v[j])
        });
        i = j + 1;
    }
    if out.is_empty() {
        "none".into()
    } else {
        out.join(",")
    }
}

/// The kernel's own part of a command line: everything before a lone `--` (what follows
/// goes to init).
fn kernel_args(cmdline: &str) -> impl Iterator<Item = &str> {
    cmdline.split_whitespace().take_while(|w| *w != "--")
}

/// The value of `key=value` on a kernel command line (the last one wins, as in the kernel).
pub fn cmdline_value<'a>(cmdline: &'a str, key: &str) -> Option<&'a str> {
    kernel_args(cmdline)
        .filter_map(|w| w.split_once('='))
        .filter(|(k, _)| *k == key)
        .map(|(_, v)| v)
        .last()
}

/// Whether a bare flag (no `=`) or `key=...` is on a kernel command line.
pub fn cmdline_has(cmdline: &str, key: &str) -> bool {
    kernel_args(cmdline).any(|w| w == key || w.split_once('=').is_some_and(|(k, _)| k == key))
}

/// RT throttling as read from `sched_rt_runtime_us` and `sched_rt_period_us`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtThrottle {
    /// `sched_rt_runtime_us` = -1: real-time tasks may take the whole CPU.
    Off,
    /// Real-time tasks may take `runtime_us` of every `period_us`.
    Limited {
        /// Runtime, us.
        runtime_us: u64,
        /// Period, us.
        period_us: u64,
    },
}

/// Parses the two RT throttling files; `None` when either is unreadable or malformed.
pub fn parse_rt_throttle(runtime: &str, period: &str) -> Option<RtThrottle> {
    let rt: i64 = runtime.trim().parse().ok()?;
    let p: u64 = period.trim().parse().ok()?;
    if rt < 0 {
        return Some(RtThrottle::Off);
    }
    if p == 0 {
        return None;
    }
    Some(RtThrottle::Limited {
        runtime_us: rt as u64,
        period_us: p,
    })
}

/// Groups per-CPU governors: `performance on 0-3; powersave on 4-7`, and whether every CPU
/// runs `performance`.
pub fn summarize_governors(per_cpu: &[(usize, String)]) -> (String, bool) {
    let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
    for (cpu, g) in per_cpu {
        match groups.iter_mut().find(|(n, _)| n == g) {
            Some((_, v)) => v.push(*cpu),
            None => groups.push((g.clone(), vec![*cpu])),
        }
    }
    let all_perf = !per_cpu.is_empty() && per_cpu.iter().all(|(_, g)| g == "performance");
    let text = groups
        .iter()
        .map(|(g, v)| format!("{g} on CPU {}", format_cpu_list(v)))
        .collect::<Vec<_>>()
        .join("; ");
    (text, all_perf)
}

/// The selected mode in `/sys/kernel/debug/sched/preempt` (`none voluntary (full) lazy`).
pub fn parse_preempt_debugfs(s: &str) -> Option<String> {
    s.split_whitespace()
        .find(|w| w.starts_with('(') && w.ends_with(')') && w.len() > 2)
        .map(|w| w[1..w.len() - 1].to_string())
}

/// The preemption words of `uname -v` (`PREEMPT_RT`, `PREEMPT_DYNAMIC`, `PREEMPT`, ...).
pub fn preempt_words(uname_version: &str) -> Vec<String> {
    uname_version
        .split_whitespace()
        .filter(|w| w.starts_with("PREEMPT"))
        .map(str::to_string)
        .collect()
}

/// `CapEff` of `/proc/<pid>/status`.
pub fn parse_cap_eff(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

/// Bit of CAP_SYS_NICE in a capability mask.
pub const CAP_SYS_NICE: u32 = 23;

/// Whether `/proc/cpuinfo` lists `flag` among a CPU's flags.
pub fn cpuinfo_has_flag(cpuinfo: &str, flag: &str) -> bool {
    cpuinfo
        .lines()
        .filter(|l| l.starts_with("flags"))
        .filter_map(|l| l.split_once(':'))
        .any(|(_, v)| v.split_whitespace().any(|f| f == flag))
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

// ---------------------------------------------------------------- reading the system

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

fn read_trim(path: &str) -> Option<String> {
    read(path).map(|s| s.trim().to_string())
}

fn rlimit(res: libc::__rlimit_resource_t) -> Option<(libc::rlim_t, libc::rlim_t)> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `r` is a valid out-pointer for getrlimit.
    if unsafe { libc::getrlimit(res, &mut r) } != 0 {
        return None;
    }
    Some((r.rlim_cur, r.rlim_max))
}

fn uname_version() -> Option<String> {
    // SAFETY: a zeroed utsname is a valid out-buffer for uname.
    let mut u: libc::utsname = unsafe { core::mem::zeroed() };
    // SAFETY: `u` is a valid, writable utsname.
    if unsafe { libc::uname(&mut u) } != 0 {
        return None;
    }
    let bytes: Vec<u8> = u
        .version
        .iter()
        .take_while(|c| **c != 0)
        .map(|c| *c as u8)
        .collect();
    Some(String::from_utf8_lossy(&bytes).into_owned())
}

/// Tries SCHED_FIFO at `priority` on a short-lived thread: `Ok` when the kernel granted it
/// (read back), else the OS error.
fn try_fifo(priority: i32) -> Result<(), String> {
    std::thread::spawn(move || {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: sets the calling (throw-away) thread's policy; `param` is valid.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            return Err(std::io::Error::last_os_error().to_string());
        }
        let (pol, prio) = sched::current();
        if pol == "SCHED_FIFO" && prio == priority {
            Ok(())
        } else {
            Err(format!("read back {pol} {prio}"))
        }
    })
    .join()
    .unwrap_or_else(|_| Err("test thread panicked".into()))
}

/// The hypervisor's CPUID vendor (leaf 0x4000_0000), e.g. `KVMKVMKVM`.
#[cfg(target_arch = "x86_64")]
fn cpuid_hypervisor() -> Option<String> {
    #[allow(unused_unsafe)]
    // SAFETY: CPUID is available on every x86_64 CPU; leaf 0x4000_0000 is only read when
    // the hypervisor flag says a hypervisor defines it.
    let r = unsafe { core::arch::x86_64::__cpuid(0x4000_0000) };
    let mut b = Vec::with_capacity(12);
    for w in [r.ebx, r.ecx, r.edx] {
        b.extend_from_slice(&w.to_le_bytes());
    }
    let s: String = String::from_utf8_lossy(&b)
        .trim_matches(char::from(0))
        .trim()
        .to_string();
    (!s.is_empty() && s.chars().all(|c| c.is_ascii_graphic() || c == ' ')).then_some(s)
}

#[cfg(not(target_arch = "x86_64"))]
fn cpuid_hypervisor() -> Option<String> {
    None
}

/// The rig's CPU and its settings, shared by several findings.
struct Ctx {
    cmdline: Option<String>,
    allowed: Vec<usize>,
    rig_cpu: Option<usize>,
    isolated: Option<Vec<usize>>,
    privileged: bool,
}

fn scheduling(ctx: &Ctx, out: &mut Vec<Finding>) {
    let (pol, prio) = sched::current();
    out.push(finding(
        "scheduler",
        Status::Info,
        format!("this process runs {pol} (priority {prio})"),
        "normal for a launcher: `rig run` sets SCHED_FIFO in each process, not in itself",
    ));

    let rtprio = rlimit(libc::RLIMIT_RTPRIO);
    let fifo80 = try_fifo(80);
    let (status, value, advice) = match &fifo80 {
        Ok(()) => (
            Status::Ok,
            "SCHED_FIFO 80 obtained on a test thread".to_string(),
            "the rig's processes will get their real-time priorities (80, 79, 78)".to_string(),
        ),
        Err(e80) => match try_fifo(1) {
            Ok(()) => (
                Status::Warn,
                format!("SCHED_FIFO 80 refused ({e80}); SCHED_FIFO 1 obtained"),
                "raise RLIMIT_RTPRIO to 80 or more (rtprio in /etc/security/limits.d), or run `rig run --prio` within it".to_string(),
            ),
            Err(e1) => (
                Status::Warn,
                format!("SCHED_FIFO refused ({e1}): the rig will run under SCHED_OTHER"),
                "set `youruser - rtprio 90` in /etc/security/limits.d/quadrig.conf, or `setcap cap_sys_nice+ep` the *-proc binaries".to_string(),
            ),
        },
    };
    out.push(finding("sched_fifo", status, value, advice));

    let (status, value, advice) = match rtprio {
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
            } else if ctx.privileged {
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

    // SAFETY: plain syscall.
    let euid = unsafe { libc::geteuid() };
    let caps = read("/proc/self/status").as_deref().and_then(parse_cap_eff);
    let nice = caps.map(|c| c & (1 << CAP_SYS_NICE) != 0);
    let value = format!(
        "euid {euid}{}, CAP_SYS_NICE {}",
        if euid == 0 { " (root)" } else { "" },
        match nice {
            Some(true) => "yes",
            Some(false) => "no",
            None => "unknown",
        }
    );
    let (status, advice) = if ctx.privileged {
        (
            Status::Ok,
            "may set SCHED_FIFO at any priority and lock memory",
        )
    } else if rtprio.is_some_and(|(s, _)| s >= 80) {
        (
            Status::Ok,
            "no privilege, but RLIMIT_RTPRIO covers the rig's priorities",
        )
    } else {
        (Status::Warn, "no CAP_SYS_NICE: `sudo setcap cap_sys_nice,cap_ipc_lock+ep target/release/{plant,ctrl,mixer}-proc`, or raise rtprio")
    };
    out.push(finding("privilege", status, value, advice));

    let caps_lock = caps.is_some_and(|c| c & (1 << 14) != 0); // CAP_IPC_LOCK
    let (status, value, advice) = match rlimit(libc::RLIMIT_MEMLOCK) {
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

fn throttling(out: &mut Vec<Finding>) {
    let rt = read("/proc/sys/kernel/sched_rt_runtime_us");
    let p = read("/proc/sys/kernel/sched_rt_period_us");
    let f = match (rt.as_deref(), p.as_deref()) {
        (Some(rt), Some(p)) => match parse_rt_throttle(rt, p) {
            Some(RtThrottle::Off) => finding(
                "rt_throttling",
                Status::Ok,
                "off (sched_rt_runtime_us = -1)",
                "real-time tasks are never throttled; a runaway SCHED_FIFO loop can then hang its CPU",
            ),
            Some(RtThrottle::Limited { runtime_us, period_us }) => finding(
                "rt_throttling",
                Status::Info,
                format!(
                    "{runtime_us} us of every {period_us} us ({:.0} %)",
                    100.0 * runtime_us as f64 / period_us as f64
                ),
                "harmless for the rig (its loops sleep, they never spin); `sysctl kernel.sched_rt_runtime_us=-1` only for a loop that must hold its CPU",
            ),
            None => finding("rt_throttling", Status::Info, "unknown (unreadable values)", "check /proc/sys/kernel/sched_rt_runtime_us"),
        },
        _ => finding(
            "rt_throttling",
            Status::Info,
            "unknown (/proc/sys/kernel/sched_rt_* absent)",
            "cannot tell whether real-time tasks are throttled",
        ),
    };
    out.push(f);
}

fn isolation(ctx: &Ctx, out: &mut Vec<Finding>) {
    let rig = ctx.rig_cpu;
    let f = match &ctx.isolated {
        None => finding(
            "isolated_cpus",
            Status::Info,
            "unknown (/sys/devices/system/cpu/isolated absent)",
            "boot with isolcpus=N to give the rig a CPU nothing else is scheduled on",
        ),
        Some(v) if v.is_empty() => finding(
            "isolated_cpus",
            Status::Info,
            if ctx.cmdline.as_deref().is_some_and(|c| cmdline_has(c, "isolcpus")) {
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
    out.push(f);

    let sys = read("/sys/devices/system/cpu/nohz_full");
    let cmd = ctx
        .cmdline
        .as_deref()
        .and_then(|c| cmdline_value(c, "nohz_full").map(str::to_string));
    let list = sys
        .as_deref()
        .and_then(parse_cpu_list)
        .filter(|v| !v.is_empty())
        .or_else(|| cmd.as_deref().and_then(parse_cpu_list));
    let f = match (sys.is_some() || ctx.cmdline.is_some(), list) {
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
    out.push(f);
}

fn frequency_and_idle(ctx: &Ctx, out: &mut Vec<Finding>) {
    let cpus: Vec<usize> = read("/sys/devices/system/cpu/online")
        .as_deref()
        .and_then(parse_cpu_list)
        .filter(|v| !v.is_empty())
        .unwrap_or_else(|| ctx.allowed.clone());
    let per_cpu: Vec<(usize, String)> = cpus
        .iter()
        .filter_map(|&c| {
            read_trim(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .map(|g| (c, g))
        })
        .collect();
    let f = if per_cpu.is_empty() {
        finding(
            "cpufreq_governor",
            Status::Info,
            "unknown (no cpufreq: a VM, or frequency left to the firmware)",
            "nothing to set from here; on bare metal select the performance governor",
        )
    } else {
        let (text, all_perf) = summarize_governors(&per_cpu);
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
    out.push(f);

    let driver = read_trim("/sys/devices/system/cpu/cpuidle/current_driver");
    let cpu = ctx.rig_cpu.unwrap_or(0);
    let mut states = Vec::new();
    for k in 0..32 {
        let base = format!("/sys/devices/system/cpu/cpu{cpu}/cpuidle/state{k}");
        let Some(name) = read_trim(&format!("{base}/name")) else {
            break;
        };
        let latency: Option<u64> =
            read_trim(&format!("{base}/latency")).and_then(|s| s.parse().ok());
        let disabled = read_trim(&format!("{base}/disable")).is_some_and(|s| s == "1");
        states.push((name, latency, disabled));
    }
    let cmdline = ctx.cmdline.as_deref().unwrap_or("");
    let limits: Vec<String> = ["idle", "intel_idle.max_cstate", "processor.max_cstate"]
        .iter()
        .filter_map(|k| cmdline_value(cmdline, k).map(|v| format!("{k}={v}")))
        .collect();
    let idle_poll = cmdline_value(cmdline, "idle") == Some("poll");
    let enabled: Vec<&(String, Option<u64>, bool)> = states.iter().filter(|s| !s.2).collect();
    let deepest = enabled.iter().filter_map(|s| s.1).max();
    let value = format!(
        "driver {}; CPU {cpu} states: {}; cmdline: {}",
        driver.as_deref().unwrap_or("unknown"),
        if states.is_empty() {
            "none listed".to_string()
        } else {
            states
                .iter()
                .map(|(n, l, d)| {
                    format!(
                        "{n} ({}{})",
                        l.map_or("? us".into(), |l| format!("{l} us")),
                        if *d { ", disabled" } else { "" }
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
        || (!enabled.is_empty() && enabled.iter().all(|s| s.0 == "POLL"))
    {
        (Status::Ok, "the CPUs never halt: no idle exit latency")
    } else if deepest.is_some_and(|l| l >= 50) {
        (Status::Warn, "deep idle states take long to leave: `rig run` keeps its CPU awake; else limit them (intel_idle.max_cstate=1, processor.max_cstate=1 or idle=poll)")
    } else {
        (Status::Info, "the CPUs halt between ticks (on a VM a halted vCPU costs a host reschedule): `rig run` and `rig probe` keep their CPU awake with a SCHED_IDLE spinner")
    };
    out.push(finding("cpuidle", status, value, advice));
}

fn preemption(ctx: &Ctx, out: &mut Vec<Finding>) {
    let realtime = read_trim("/sys/kernel/realtime");
    let version = uname_version();
    let words = version.as_deref().map(preempt_words).unwrap_or_default();
    let debugfs = read("/sys/kernel/debug/sched/preempt")
        .as_deref()
        .and_then(parse_preempt_debugfs);
    let cmd = ctx
        .cmdline
        .as_deref()
        .and_then(|c| cmdline_value(c, "preempt").map(str::to_string));
    let rt = realtime.as_deref() == Some("1") || words.iter().any(|w| w == "PREEMPT_RT");
    let mode = debugfs.clone().or_else(|| cmd.clone());
    let value = format!(
        "{}; uname -v: {}; mode: {}",
        if rt { "PREEMPT_RT" } else { "not PREEMPT_RT" },
        if words.is_empty() {
            "no PREEMPT word".to_string()
        } else {
            words.join(" ")
        },
        match (&debugfs, &cmd) {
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

fn virtualization(out: &mut Vec<Finding>) {
    let vendor = read_trim("/sys/class/dmi/id/sys_vendor");
    let product = read_trim("/sys/class/dmi/id/product_name");
    let hv_type = read_trim("/sys/hypervisor/type");
    let cpuinfo = read("/proc/cpuinfo");
    let flag = cpuinfo
        .as_deref()
        .map(|c| cpuinfo_has_flag(c, "hypervisor"));
    let cpuid = if flag == Some(true) {
        cpuid_hypervisor()
    } else {
        None
    };
    let value = format!(
        "hypervisor flag {}; CPUID vendor {}; DMI {} / {}; /sys/hypervisor/type {}",
        match flag {
            Some(true) => "yes",
            Some(false) => "no",
            None => "unknown",
        },
        cpuid.as_deref().unwrap_or("-"),
        vendor.as_deref().unwrap_or("unknown"),
        product.as_deref().unwrap_or("unknown"),
        hv_type.as_deref().unwrap_or("unknown")
    );
    let dmi_vm = [&vendor, &product].iter().any(|s| {
        s.as_deref().is_some_and(|s| {
            let l = s.to_ascii_lowercase();
            [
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
            ]
            .iter()
            .any(|k| l.contains(k))
        })
    });
    let vm = flag == Some(true) || hv_type.is_some() || dmi_vm;
    let f = if vm {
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
    out.push(f);
}

fn clocksource(out: &mut Vec<Finding>) {
    let cs = read_trim("/sys/devices/system/clocksource/clocksource0/current_clocksource");
    let f = match cs.as_deref() {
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
    out.push(f);
}

fn cpus(ctx: &Ctx, out: &mut Vec<Finding>) {
    let online = read("/sys/devices/system/cpu/online")
        .as_deref()
        .and_then(parse_cpu_list);
    let value = format!(
        "{} allowed ({}) of {} online",
        ctx.allowed.len(),
        format_cpu_list(&ctx.allowed),
        online
            .as_ref()
            .map_or("unknown".into(), |v| v.len().to_string())
    );
    let f = match ctx.allowed.len() {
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
    out.push(f);

    let f = match ctx.rig_cpu {
        None => finding(
            "rig_cpu",
            Status::Info,
            "unknown",
            "the processes will run unpinned",
        ),
        Some(c) => {
            let iso = ctx.isolated.as_ref().is_some_and(|v| v.contains(&c));
            finding(
                "rig_cpu",
                if iso { Status::Ok } else { Status::Info },
                format!(
                    "CPU {c} (the last allowed){}",
                    if iso { ", isolated" } else { "" }
                ),
                if iso {
                    "`rig run` pins plant, controller and mixer there".to_string()
                } else {
                    format!("`rig run` pins plant, controller and mixer there; keep other busy work off CPU {c} (or `taskset` the rig elsewhere)")
                },
            )
        }
    };
    out.push(f);
}

/// Reads every finding except the probe.
pub fn findings() -> Vec<Finding> {
    let cmdline = read("/proc/cmdline");
    let allowed = allowed_cpus();
    // SAFETY: plain syscall.
    let euid = unsafe { libc::geteuid() };
    let caps = read("/proc/self/status").as_deref().and_then(parse_cap_eff);
    let ctx = Ctx {
        cmdline,
        rig_cpu: sched::last_allowed_cpu(),
        isolated: read("/sys/devices/system/cpu/isolated")
            .as_deref()
            .and_then(parse_cpu_list),
        allowed,
        privileged: euid == 0 || caps.is_some_and(|c| c & (1 << CAP_SYS_NICE) != 0),
    };
    let mut out = Vec::new();
    scheduling(&ctx, &mut out);
    throttling(&mut out);
    isolation(&ctx, &mut out);
    frequency_and_idle(&ctx, &mut out);
    preemption(&ctx, &mut out);
    virtualization(&mut out);
    clocksource(&mut out);
    cpus(&ctx, &mut out);
    out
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
        match probe_cmd::run_probe(&run) {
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
    use quadrig_runtime::timing::Summary;

    #[test]
    fn cpu_lists_parse_and_format() {
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("\n"), Some(vec![]));
        assert_eq!(parse_cpu_list("(null)\n"), Some(vec![]));
        assert_eq!(parse_cpu_list("3"), Some(vec![3]));
        assert_eq!(
            parse_cpu_list("0-3,5,8-9\n"),
            Some(vec![0, 1, 2, 3, 5, 8, 9])
        );
        assert_eq!(parse_cpu_list("2,1,2"), Some(vec![1, 2]));
        assert_eq!(parse_cpu_list("x"), None);
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 5, 8, 9]), "0-3,5,8-9");
        assert_eq!(format_cpu_list(&[1]), "1");
        assert_eq!(format_cpu_list(&[]), "none");
    }

    const CMDLINE: &str = "BOOT_IMAGE=/vmlinuz root=/dev/sda1 ro quiet isolcpus=2,3 nohz_full=2-3 \
        intel_idle.max_cstate=1 idle=poll preempt=full mitigations=off -- --init-flag idle=halt";

    #[test]
    fn cmdline_flags_stop_at_the_init_separator() {
        assert_eq!(cmdline_value(CMDLINE, "nohz_full"), Some("2-3"));
        assert_eq!(cmdline_value(CMDLINE, "intel_idle.max_cstate"), Some("1"));
        assert_eq!(
            cmdline_value(CMDLINE, "idle"),
            Some("poll"),
            "init's idle=halt is not the kernel's"
        );
        assert_eq!(cmdline_value(CMDLINE, "preempt"), Some("full"));
        assert_eq!(cmdline_value(CMDLINE, "processor.max_cstate"), None);
        assert!(cmdline_has(CMDLINE, "quiet"));
        assert!(cmdline_has(CMDLINE, "isolcpus"));
        assert!(!cmdline_has(CMDLINE, "--init-flag"));
        assert_eq!(cmdline_value("a=1 a=2", "a"), Some("2"));
    }

    #[test]
    fn rt_throttling_parses() {
        assert_eq!(
            parse_rt_throttle("-1\n", "1000000\n"),
            Some(RtThrottle::Off)
        );
        assert_eq!(
            parse_rt_throttle("950000\n", "1000000\n"),
            Some(RtThrottle::Limited {
                runtime_us: 950_000,
                period_us: 1_000_000
            })
        );
        assert_eq!(parse_rt_throttle("x", "1000000"), None);
        assert_eq!(parse_rt_throttle("950000", "0"), None);
    }

    #[test]
    fn governors_group_by_name() {
        let g = |v: &[(usize, &str)]| {
            summarize_governors(
                &v.iter()
                    .map(|(c, s)| (*c, s.to_string()))
                    .collect::<Vec<_>>(),
            )
        };
        assert_eq!(
            g(&[(0, "performance"), (1, "performance")]),
            ("performance on CPU 0-1".to_string(), true)
        );
        assert_eq!(
            g(&[
                (0, "powersave"),
                (1, "performance"),
                (2, "powersave"),
                (3, "powersave")
            ]),
            (
                "powersave on CPU 0,2-3; performance on CPU 1".to_string(),
                false
            )
        );
        assert_eq!(g(&[]), (String::new(), false));
    }

    #[test]
    fn preemption_model_parses() {
        assert_eq!(
            parse_preempt_debugfs("none voluntary (full) lazy\n"),
            Some("full".into())
        );
        assert_eq!(
            parse_preempt_debugfs("(none) voluntary full\n"),
            Some("none".into())
        );
        assert_eq!(parse_preempt_debugfs("none voluntary full"), None);
        assert_eq!(
            preempt_words("#1 SMP PREEMPT_DYNAMIC @0"),
            vec!["PREEMPT_DYNAMIC"]
        );
        assert_eq!(
            preempt_words("#1 SMP PREEMPT_RT Thu Jan 1"),
            vec!["PREEMPT_RT"]
        );
        assert!(preempt_words("#1 SMP Thu Jan 1").is_empty());
    }

    #[test]
    fn capabilities_and_cpu_flags_parse() {
        let status = "Name:\trig\nCapInh:\t0000000000000000\nCapEff:\t000001fffeffffff\n";
        let c = parse_cap_eff(status).unwrap();
        assert!(c & (1 << CAP_SYS_NICE) != 0);
        assert_eq!(parse_cap_eff("CapEff:\t0000000000000000\n"), Some(0));
        assert_eq!(parse_cap_eff("Name: x\n"), None);
        let cpuinfo =
            "processor\t: 0\nflags\t\t: fpu vme tsc hypervisor lahf_lm\n\nprocessor\t: 1\n";
        assert!(cpuinfo_has_flag(cpuinfo, "hypervisor"));
        assert!(!cpuinfo_has_flag(cpuinfo, "hyper"));
        assert!(!cpuinfo_has_flag("flags : fpu\n", "hypervisor"));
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
}
