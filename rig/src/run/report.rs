//! The report of one `rig run` (`timing.json` in the run directory; `--json` prints it).

use super::host::{HostReport, NotRunReport};
use super::logs::LogsReport;
use super::machine::Machine;
use super::supervise::Fault;
use super::timing::TimingReport;
use quadrig::sim::MetricsReport;
use quadrig_runtime::Role;
use serde::{Deserialize, Serialize};

/// Process ids.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pids {
    /// plant-proc.
    pub plant: u32,
    /// ctrl-proc.
    pub ctrl: u32,
    /// mixer-proc.
    pub mixer: u32,
}

impl Pids {
    /// The ids from the role of each process (`pid` of a role not found: 0).
    pub fn of(pid: impl Fn(Role) -> u32) -> Self {
        Pids {
            plant: pid(Role::Plant),
            ctrl: pid(Role::Ctrl),
            mixer: pid(Role::Mixer),
        }
    }
}

/// The report of one `rig run` (`timing.json` in the run directory; `--json` prints it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// Schema version.
    pub schema_version: u32,
    /// Tracking metrics of the merged telemetry.
    pub metrics: MetricsReport,
    /// realtime, lockstep or event.
    pub mode: String,
    /// Whether the flight ran to its end: every process ran to DONE and wrote all its
    /// outputs. Deadline misses and cycles not run are reported beside it (`timing`,
    /// `not_run`, `host`), not folded into it.
    pub complete: bool,
    /// Why the run failed, if it did.
    pub failure: Option<String>,
    /// Outputs that are missing (a process wrote no log or no timing summary).
    pub missing: Vec<String>,
    /// What the live view did (`--live`), if it ran.
    #[serde(default)]
    pub live: Option<crate::live::LiveStats>,
    /// Processes that died or hung during the flight, and what became of them.
    #[serde(default)]
    pub faults: Vec<Fault>,
    /// The cycles each process did not run (all of them in `not_run.csv`).
    #[serde(default)]
    pub not_run: NotRunReport,
    /// Where each process's log ends, read from its cycle file (`<role>.cycles`), and
    /// whether the launcher recovered it (a process killed before it wrote its log).
    #[serde(default)]
    pub logs: LogsReport,
    /// The failsafe's entries and exits, from the mixer's own log (tick, time, action,
    /// reason).
    #[serde(default)]
    pub failsafe: Vec<quadrig::failsafe::FailsafeEvent>,
    /// The host probed just before and after the flight, judged against the rig's misses
    /// (null in lockstep, with --probe-seconds 0, or when the probe could not run).
    #[serde(default)]
    pub host: Option<HostReport>,
    /// Per-process and loop timing.
    pub timing: TimingReport,
    /// Process ids.
    pub pids: Pids,
    /// The machine.
    pub machine: Machine,
    /// iceoryx2 service prefix.
    pub prefix: String,
    /// Period, phases of ctrl and mixer, ns.
    pub schedule_ns: [u64; 3],
    /// Start epoch, CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// CPUs kept out of idle by a SCHED_IDLE spinner during the flight (see --no-keep-awake).
    #[serde(default)]
    pub keep_awake_cpus: Vec<usize>,
    /// The run directory.
    pub run_dir: String,
}
