//! What machine a run was measured on.

use serde::{Deserialize, Serialize};

/// The machine, as reported beside every timing figure.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// CPU model name (`/proc/cpuinfo`).
    pub cpu_model: String,
    /// Online CPUs.
    pub cores: usize,
    /// Kernel release (`uname -r`).
    pub kernel: String,
    /// Kernel version string (`uname -v`).
    pub kernel_version: String,
    /// Preemption model: PREEMPT_RT (from `/sys/kernel/realtime`), or what `uname -v` says
    /// (PREEMPT_DYNAMIC, PREEMPT, ...), or `none`.
    pub preemption: String,
    /// Host name.
    pub hostname: String,
}

fn field(b: &[libc::c_char]) -> String {
    let bytes: Vec<u8> = b
        .iter()
        .take_while(|c| **c != 0)
        .map(|c| *c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Reads the machine description.
pub fn machine() -> Machine {
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    // SAFETY: a zeroed utsname is a valid out-buffer for uname.
    let mut u: libc::utsname = unsafe { core::mem::zeroed() };
    // SAFETY: `u` is a valid, writable utsname.
    let ok = unsafe { libc::uname(&mut u) } == 0;
    let (kernel, kernel_version, hostname) = if ok {
        (field(&u.release), field(&u.version), field(&u.nodename))
    } else {
        Default::default()
    };
    let rt = std::fs::read_to_string("/sys/kernel/realtime").is_ok_and(|s| s.trim() == "1");
    let preemption = if rt {
        "PREEMPT_RT".to_string()
    } else if let Some(w) = kernel_version
        .split_whitespace()
        .find(|w| w.starts_with("PREEMPT"))
    {
        w.to_string()
    } else {
        "none".to_string()
    };
    Machine {
        cpu_model,
        cores,
        kernel,
        kernel_version,
        preemption,
        hostname,
    }
}
