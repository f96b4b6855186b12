//! Scheduling setup of a rig process: SCHED_FIFO (through `thread-priority`), `mlockall`,
//! CPU pinning and timer slack, with a clear fallback to SCHED_OTHER; a prefaulted stack;
//! and the way back to SCHED_OTHER once the cycle loop is over ([`leave_realtime`]).
//!
//! [`apply`] never fails: each step that lacks a privilege adds a warning and the process
//! carries on; the [`SchedReport`] says what was really obtained (read back from the kernel).

use serde::{Deserialize, Serialize};
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// The policy a process asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// SCHED_FIFO at a fixed priority (falls back to SCHED_OTHER without the privilege).
    Fifo,
    /// SCHED_OTHER with a 1 ns timer slack.
    #[default]
    Other,
}

impl Policy {
    /// Parses `fifo` or `other`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "fifo" => Some(Policy::Fifo),
            "other" => Some(Policy::Other),
            _ => None,
        }
    }
}

/// What scheduling to set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SchedRequest {
    /// Policy.
    pub policy: Policy,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// Pin to this CPU.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
}

impl Default for SchedRequest {
    fn default() -> Self {
        SchedRequest {
            policy: Policy::Other,
            priority: 80,
            cpu: None,
            lock_memory: true,
        }
    }
}

/// One scheduling step that did not work.
#[derive(Debug, thiserror::Error)]
pub enum SchedError {
    /// SCHED_FIFO was refused (usually no CAP_SYS_NICE / RLIMIT_RTPRIO).
    #[error("SCHED_FIFO priority {priority} refused: {reason}; staying in SCHED_OTHER")]
    Fifo {
        /// The priority asked for.
        priority: u8,
        /// The library's message.
        reason: String,
    },
    /// `sched_setaffinity` failed.
    #[error("pinning to CPU {cpu} failed: {source}")]
    Affinity {
        /// The CPU asked for.
        cpu: usize,
        /// The OS error.
        source: std::io::Error,
    },
    /// `mlockall` failed.
    #[error("mlockall failed: {0}")]
    MemoryLock(std::io::Error),
    /// `prctl(PR_SET_TIMERSLACK)` failed.
    #[error("PR_SET_TIMERSLACK failed: {0}")]
    TimerSlack(std::io::Error),
    /// Going back to SCHED_OTHER after the loop failed.
    #[error("returning to SCHED_OTHER failed: {0}")]
    Other(std::io::Error),
    /// A keep-awake thread could not be started or set to SCHED_IDLE.
    #[error("keep-awake thread for CPU {cpu} failed: {source}")]
    KeepAwake {
        /// The CPU it was for.
        cpu: usize,
        /// The OS error.
        source: std::io::Error,
    },
}

/// The scheduling a process really obtained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchedReport {
    /// `SCHED_FIFO`, `SCHED_OTHER`, ... as read back with `sched_getscheduler`.
    pub policy: String,
    /// The real-time priority read back (0 under SCHED_OTHER).
    pub priority: i32,
    /// The CPU the process is pinned to, if pinned.
    pub cpu: Option<usize>,
    /// Whether `mlockall` succeeded.
    pub mlocked: bool,
    /// Timer slack read back with `PR_GET_TIMERSLACK`, ns.
    pub timer_slack_ns: u64,
    /// What could not be set up (each printed once by the process).
    pub warnings: Vec<String>,
}

/// Sets up the calling thread's scheduling as asked, falling back where refused.
pub fn apply(req: &SchedRequest) -> SchedReport {
    let mut warnings = Vec::new();
    let mut pinned = None;
    if let Some(cpu) = req.cpu {
        match pin(cpu) {
            Ok(()) => pinned = Some(cpu),
            Err(e) => warnings.push(e.to_string()),
        }
    }
    if req.lock_memory {
        // SAFETY: plain syscall without pointers.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            warnings.push(SchedError::MemoryLock(std::io::Error::last_os_error()).to_string());
        }
    }
    prefault_stack();
    if req.policy == Policy::Fifo {
        if let Err(e) = fifo(req.priority) {
            warnings.push(e.to_string());
        }
    }
    let (policy, priority) = current();
    if policy != "SCHED_FIFO" {
        // SAFETY: prctl with integer arguments.
        if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } != 0 {
            warnings.push(SchedError::TimerSlack(std::io::Error::last_os_error()).to_string());
        }
    }
    // SAFETY: prctl with integer arguments.
    let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    SchedReport {
        policy,
        priority,
        cpu: pinned,
        mlocked: req.lock_memory && !warnings.iter().any(|w| w.starts_with("mlockall")),
        timer_slack_ns: slack.max(0) as u64,
        warnings,
    }
}

/// Stack the cycle loop may grow into, prefaulted by [`apply`].
pub const PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// Touches [`PREFAULT_STACK_BYTES`] of stack below the caller, so that (with `mlockall`'s
/// `MCL_FUTURE`) those pages are mapped and locked before the loop instead of faulting in
/// its first cycles.
#[inline(never)]
pub fn prefault_stack() {
    let mut buf = [0u8; PREFAULT_STACK_BYTES];
    core::hint::black_box(&mut buf);
}

/// Puts the calling thread back to SCHED_OTHER (nice 0). A process calls it when its
/// cycle loop is over, before writing its outputs: writing a log at a SCHED_FIFO priority
/// would starve a lower-priority rig process still flying on the same CPU.
pub fn leave_realtime() -> Result<(), SchedError> {
    // SAFETY: a zeroed sched_param is priority 0, the only one SCHED_OTHER accepts.
    let rc = unsafe {
        let param: libc::sched_param = core::mem::zeroed();
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param)
    };
    if rc != 0 {
        return Err(SchedError::Other(std::io::Error::last_os_error()));
    }
    Ok(())
}

/// The last CPU the calling thread may run on (its affinity mask), if it can be read.
/// `rig run` pins the three processes there by default in realtime and event mode.
pub fn last_allowed_cpu() -> Option<usize> {
    // SAFETY: a zeroed cpu_set_t is a valid out-buffer of the size passed.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        (0..libc::CPU_SETSIZE as usize)
            .rev()
            .find(|&c| libc::CPU_ISSET(c, &set))
    }
}

/// Keeps CPUs out of idle while the rig flies: one SCHED_IDLE thread per CPU that only
/// spins. Any other thread preempts it at once, so it takes nothing from the rig's
/// SCHED_FIFO processes (nor from normal work); what it prevents is the CPU halting
/// between ticks. On a virtual machine a halted vCPU is descheduled by the host, and its
/// next timer wake-up pays for the host to run it again (measured on a 2-vCPU VM at 1 kHz:
/// wake-up p50 32 us -> 4 us, p99 150 us -> 10 us). It is the guest-side counterpart of
/// `idle=poll`, for the rig's CPUs only, and costs those CPUs' idle time. Stops on drop.
pub struct KeepAwake {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl KeepAwake {
    /// Starts one spinning SCHED_IDLE thread pinned to each CPU in `cpus` (duplicates once).
    pub fn start(cpus: &[usize]) -> Result<Self, SchedError> {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let mut me = KeepAwake {
            stop: stop.clone(),
            threads: Vec::new(),
        };
        let mut seen = Vec::new();
        for &cpu in cpus {
            if seen.contains(&cpu) {
                continue;
            }
            seen.push(cpu);
            let (tx, rx) = std::sync::mpsc::channel();
            let stop = stop.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("keep-awake-{cpu}"))
                .spawn(move || {
                    let param = libc::sched_param { sched_priority: 0 };
                    // SAFETY: sets the calling thread's policy; `param` is a valid sched_param.
                    let idle = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
                    let ready = if idle != 0 {
                        Err(std::io::Error::last_os_error())
                    } else {
                        pin(cpu).map_err(|e| std::io::Error::other(e.to_string()))
                    };
                    let ok = ready.is_ok();
                    let _ = tx.send(ready);
                    while ok && !stop.load(Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                });
            let handle = spawned.map_err(|source| SchedError::KeepAwake { cpu, source })?;
            me.threads.push(handle);
            match rx.recv() {
                Ok(Ok(())) => {}
                Ok(Err(source)) => return Err(SchedError::KeepAwake { cpu, source }),
                Err(_) => {
                    return Err(SchedError::KeepAwake {
                        cpu,
                        source: std::io::Error::other("thread ended"),
                    })
                }
            }
        }
        Ok(me)
    }

    /// The CPUs kept awake.
    pub fn len(&self) -> usize {
        self.threads.len()
    }

    /// Whether no CPU is kept awake.
    pub fn is_empty(&self) -> bool {
        self.threads.is_empty()
    }
}

impl Drop for KeepAwake {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn fifo(priority: u8) -> Result<(), SchedError> {
    let err = |reason: String| SchedError::Fifo { priority, reason };
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| err(e.to_string()))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| err(format!("{e:?}")))
}

fn pin(cpu: usize) -> Result<(), SchedError> {
    // SAFETY: a zeroed cpu_set_t is empty; CPU_SET writes within it (cpu is bounds-checked).
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(SchedError::Affinity {
                cpu,
                source: std::io::Error::from_raw_os_error(libc::EINVAL),
            });
        }
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        return Err(SchedError::Affinity {
            cpu,
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(())
}

/// The calling thread's policy name and real-time priority, read back from the kernel.
pub fn current() -> (String, i32) {
    // SAFETY: plain syscalls; `param` is a valid out-pointer.
    let (pol, prio) = unsafe {
        let pol = libc::sched_getscheduler(0);
        let mut param: libc::sched_param = core::mem::zeroed();
        libc::sched_getparam(0, &mut param);
        (pol, param.sched_priority)
    };
    let name = match pol {
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    };
    (name.into(), prio)
}
