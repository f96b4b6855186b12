//! The host's facts as read from the running system (/proc, /sys, getrlimit, uname,
//! sched_getscheduler, CPUID, a SCHED_FIFO attempt on a throw-away thread), parsed by
//! [`super::parse`] and not yet judged ([`super::verdict`] does that).
//!
//! Reading never fails: a file that is absent or unreadable is `None` ("unknown").

use super::parse::{
    cpuinfo_has_flag, parse_cap_eff, parse_cpu_list, parse_preempt_debugfs, parse_rt_throttle,
    RtThrottle,
};
use quadrig_runtime::sched;

/// Everything `rig doctor` reads about this machine.
#[derive(Debug, Clone)]
pub struct HostFacts {
    /// This process's scheduling, its limits and privileges.
    pub scheduling: Scheduling,
    /// The kernel: command line, RT throttling, preemption model, clock source.
    pub kernel: Kernel,
    /// The CPUs: allowed, online, isolated, nohz_full, the one the rig pins to.
    pub cpus: Cpus,
    /// Frequency governors and idle states.
    pub power: Power,
    /// Signs of a hypervisor.
    pub platform: Platform,
}

/// A resource limit, `(soft, hard)`.
pub type Limit = (libc::rlim_t, libc::rlim_t);

/// The launcher's scheduling and what it may obtain.
#[derive(Debug, Clone)]
pub struct Scheduling {
    /// The policy this process runs under (`SCHED_OTHER`, ...).
    pub policy: String,
    /// Its priority.
    pub priority: i32,
    /// The SCHED_FIFO priority a short-lived thread obtained (80, else 1).
    pub fifo: FifoGrant,
    /// RLIMIT_RTPRIO; `None` when getrlimit failed.
    pub rtprio: Option<Limit>,
    /// RLIMIT_MEMLOCK in bytes; `None` when getrlimit failed.
    pub memlock: Option<Limit>,
    /// Effective user id.
    pub euid: u32,
    /// `CapEff` of /proc/self/status.
    pub cap_eff: Option<u64>,
}

/// What SCHED_FIFO a thread of this process obtains: 80 (the plant's priority) is tried
/// first, 1 only when 80 is refused; each read back after it was set.
#[derive(Debug, Clone, PartialEq)]
pub enum FifoGrant {
    /// SCHED_FIFO 80 granted.
    At80,
    /// 80 refused (the OS error), 1 granted.
    At1 {
        /// Why 80 was refused.
        refused_80: String,
    },
    /// Both refused.
    Refused {
        /// Why 1 was refused (80 was too).
        refused_1: String,
    },
}

/// What the kernel says about itself.
#[derive(Debug, Clone)]
pub struct Kernel {
    /// /proc/cmdline.
    pub cmdline: Option<String>,
    /// RT throttling: `None` when /proc/sys/kernel/sched_rt_* are absent, `Some(None)` when
    /// their values do not parse.
    pub rt_throttle: Option<Option<RtThrottle>>,
    /// /sys/kernel/realtime (`1` on PREEMPT_RT), trimmed.
    pub realtime: Option<String>,
    /// `uname -v`.
    pub uname_version: Option<String>,
    /// The mode selected in /sys/kernel/debug/sched/preempt.
    pub preempt_debugfs: Option<String>,
    /// The current clock source.
    pub clocksource: Option<String>,
}

/// The CPUs.
#[derive(Debug, Clone)]
pub struct Cpus {
    /// The CPUs this process may run on (empty when the affinity mask cannot be read).
    pub allowed: Vec<usize>,
    /// /sys/devices/system/cpu/online.
    pub online: Option<Vec<usize>>,
    /// The CPU `rig run` pins its processes to (the last allowed).
    pub rig_cpu: Option<usize>,
    /// /sys/devices/system/cpu/isolated.
    pub isolated: Option<Vec<usize>>,
    /// /sys/devices/system/cpu/nohz_full: `None` when absent, `Some(None)` when it does not
    /// parse.
    pub nohz_full: Option<Option<Vec<usize>>>,
}

/// Frequency and idle states.
#[derive(Debug, Clone)]
pub struct Power {
    /// The cpufreq governor of each online CPU that has one.
    pub governors: Vec<(usize, String)>,
    /// The cpuidle driver.
    pub cpuidle_driver: Option<String>,
    /// The CPU whose idle states were read (the rig's, else 0).
    pub idle_cpu: usize,
    /// Its idle states, shallowest first.
    pub idle_states: Vec<IdleState>,
}

/// One cpuidle state of a CPU.
#[derive(Debug, Clone, PartialEq)]
pub struct IdleState {
    /// Its name (`POLL`, `C1`, ...).
    pub name: String,
    /// Exit latency, us.
    pub latency_us: Option<u64>,
    /// Disabled by the administrator.
    pub disabled: bool,
}

/// Signs of a hypervisor.
#[derive(Debug, Clone)]
pub struct Platform {
    /// The `hypervisor` CPU flag in /proc/cpuinfo (`None`: cpuinfo unreadable).
    pub hypervisor_flag: Option<bool>,
    /// The hypervisor's CPUID vendor, read only when the flag is set.
    pub cpuid_vendor: Option<String>,
    /// /sys/class/dmi/id/sys_vendor.
    pub dmi_vendor: Option<String>,
    /// /sys/class/dmi/id/product_name.
    pub dmi_product: Option<String>,
    /// /sys/hypervisor/type.
    pub hypervisor_type: Option<String>,
}

impl HostFacts {
    /// Reads every fact from the running system.
    pub fn read() -> HostFacts {
        let cpus = Cpus::read();
        HostFacts {
            scheduling: Scheduling::read(),
            kernel: Kernel::read(),
            power: Power::read(&cpus),
            platform: Platform::read(),
            cpus,
        }
    }
}

impl Scheduling {
    fn read() -> Scheduling {
        let (policy, priority) = sched::current();
        let fifo = match try_fifo(80) {
            Ok(()) => FifoGrant::At80,
            Err(refused_80) => match try_fifo(1) {
                Ok(()) => FifoGrant::At1 { refused_80 },
                Err(refused_1) => FifoGrant::Refused { refused_1 },
            },
        };
        Scheduling {
            policy,
            priority,
            fifo,
            rtprio: rlimit(libc::RLIMIT_RTPRIO),
            memlock: rlimit(libc::RLIMIT_MEMLOCK),
            // SAFETY: plain syscall.
            euid: unsafe { libc::geteuid() },
            cap_eff: read("/proc/self/status").as_deref().and_then(parse_cap_eff),
        }
    }
}

impl Kernel {
    fn read() -> Kernel {
        let rt = read("/proc/sys/kernel/sched_rt_runtime_us");
        let p = read("/proc/sys/kernel/sched_rt_period_us");
        Kernel {
            cmdline: read("/proc/cmdline"),
            rt_throttle: match (rt.as_deref(), p.as_deref()) {
                (Some(rt), Some(p)) => Some(parse_rt_throttle(rt, p)),
                _ => None,
            },
            realtime: read_trim("/sys/kernel/realtime"),
            uname_version: uname_version(),
            preempt_debugfs: read("/sys/kernel/debug/sched/preempt")
                .as_deref()
                .and_then(parse_preempt_debugfs),
            clocksource: read_trim(
                "/sys/devices/system/clocksource/clocksource0/current_clocksource",
            ),
        }
    }
}

impl Cpus {
    fn read() -> Cpus {
        Cpus {
            allowed: allowed_cpus(),
            online: read("/sys/devices/system/cpu/online")
                .as_deref()
                .and_then(parse_cpu_list),
            rig_cpu: sched::last_allowed_cpu(),
            isolated: read("/sys/devices/system/cpu/isolated")
                .as_deref()
                .and_then(parse_cpu_list),
            nohz_full: read("/sys/devices/system/cpu/nohz_full")
                .as_deref()
                .map(parse_cpu_list),
        }
    }
}

impl Power {
    /// The governors of the online CPUs (else the allowed ones) and the idle states of the
    /// rig's CPU.
    fn read(cpus: &Cpus) -> Power {
        let list: Vec<usize> = cpus
            .online
            .clone()
            .filter(|v| !v.is_empty())
            .unwrap_or_else(|| cpus.allowed.clone());
        let governors = list
            .iter()
            .filter_map(|&c| {
                read_trim(&format!(
                    "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
                ))
                .map(|g| (c, g))
            })
            .collect();
        let idle_cpu = cpus.rig_cpu.unwrap_or(0);
        let mut idle_states = Vec::new();
        for k in 0..32 {
            let base = format!("/sys/devices/system/cpu/cpu{idle_cpu}/cpuidle/state{k}");
            let Some(name) = read_trim(&format!("{base}/name")) else {
                break;
            };
            idle_states.push(IdleState {
                name,
                latency_us: read_trim(&format!("{base}/latency")).and_then(|s| s.parse().ok()),
                disabled: read_trim(&format!("{base}/disable")).is_some_and(|s| s == "1"),
            });
        }
        Power {
            governors,
            cpuidle_driver: read_trim("/sys/devices/system/cpu/cpuidle/current_driver"),
            idle_cpu,
            idle_states,
        }
    }
}

impl Platform {
    fn read() -> Platform {
        let hypervisor_flag = read("/proc/cpuinfo")
            .as_deref()
            .map(|c| cpuinfo_has_flag(c, "hypervisor"));
        Platform {
            hypervisor_flag,
            cpuid_vendor: if hypervisor_flag == Some(true) {
                cpuid_hypervisor()
            } else {
                None
            },
            dmi_vendor: read_trim("/sys/class/dmi/id/sys_vendor"),
            dmi_product: read_trim("/sys/class/dmi/id/product_name"),
            hypervisor_type: read_trim("/sys/hypervisor/type"),
        }
    }
}

/// The CPUs in the calling thread's affinity mask (empty when it cannot be read).
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid out-buffer of the size passed.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok()
}

fn read_trim(path: &str) -> Option<String> {
    read(path).map(|s| s.trim().to_string())
}

fn rlimit(res: libc::__rlimit_resource_t) -> Option<Limit> {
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
