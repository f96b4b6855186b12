//! What a process reports about its run: its timing summary (`<role>.timing.json`) and the
//! digests of what it sent and received.

use super::Outcome;
use crate::sched::SchedReport;
use crate::timing::Summary;
use quadrig_msg::Digest;
use serde::{Deserialize, Serialize};

/// A digest as reported.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DigestReport {
    /// The topic.
    pub topic: String,
    /// FNV-1a 64 over the bytes of every message, hex.
    pub fnv: String,
    /// Number of messages.
    pub count: u64,
}

impl DigestReport {
    pub(super) fn new(topic: &str, d: &Digest) -> Self {
        DigestReport {
            topic: topic.into(),
            fnv: format!("{:016x}", d.value()),
            count: d.count(),
        }
    }
}

/// The plant's bridge over a flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkReport {
    /// The bridge: protocol and address.
    pub backend: String,
    /// Its counters.
    #[serde(flatten)]
    pub stats: quadrig::node::LinkStats,
}

/// A process's own timing summary (`<role>.timing.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcTiming {
    /// Schema version.
    pub schema_version: u32,
    /// plant, ctrl or mixer.
    pub role: String,
    /// Process id.
    pub pid: u32,
    /// realtime, lockstep or event.
    pub mode: String,
    /// How the run ended for this process.
    pub outcome: Outcome,
    /// Hash of the configuration flown.
    pub config_hash: String,
    /// Start epoch, CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles planned (N; the plant adds the final step to x_N).
    pub cycles_planned: u64,
    /// Cycle ranges `[first, last]` this process did not run (the first
    /// [`crate::cycle::MissingCycles::KEPT`]).
    pub missing_cycles: Vec<[u64; 2]>,
    /// All the cycles it did not run: count, gaps and the longest (None in a summary of
    /// an older rig: then `missing_cycles` holds every gap).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub missing_total: Option<MissingTotal>,
    /// Cycles whose work ended after the next phase's start.
    pub deadline_misses: u64,
    /// Cycles whose work ended after the next period's start.
    pub overruns: u64,
    /// Cycles with no new input.
    pub stale_inputs: u64,
    /// Input samples never used (sequence gaps and superseded samples).
    pub lost_samples: u64,
    /// A restarted process that joined a running flight: its first cycle (0 otherwise).
    #[serde(default)]
    pub joined_at_cycle: u64,
    /// Plant: cycles in which the command age limit applied the safe output.
    #[serde(default)]
    pub cmd_expired: u64,
    /// Plant: states whose far-end clock went backwards.
    #[serde(default)]
    pub remote_time_backwards: u64,
    /// Plant over a bridge: what its link did (absent for the built-in simulator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<LinkReport>,
    /// Wake-up latency: actual wake minus deadline (lockstep/event stages: minus the
    /// upstream publish stamp).
    pub wake_ns: Summary,
    /// Work time: wake to end of publish.
    pub exec_ns: Summary,
    /// Input age at read: read time minus the input's publish stamp.
    pub input_age_ns: Summary,
    /// iceoryx2 cost per cycle: receive plus publish.
    pub ipc_ns: Summary,
    /// iceoryx2 publish cost (loan, write, send).
    pub ipc_publish_ns: Summary,
    /// iceoryx2 receive cost (draining the subscriber).
    pub ipc_receive_ns: Summary,
    /// Event notify cost (lockstep and event mode).
    pub notify_ns: Summary,
    /// The plant's catch-up cycles after a stall (CATCH_UP: run at once, its slot begun
    /// already), their lateness; not in `wake_ns`.
    #[serde(default)]
    pub catch_up_ns: Summary,
    /// Scheduling obtained.
    pub scheduler: SchedReport,
    /// Commands ignored because they carried another run's nonce (see
    /// [`crate::nonce`]).
    #[serde(default)]
    pub foreign_commands: u64,
    /// What this process sent.
    pub sent: DigestReport,
    /// What this process received.
    pub received: DigestReport,
    /// First wake, ns.
    pub first_wake_ns: u64,
    /// Last end of work, ns.
    pub last_end_ns: u64,
    /// What the loop did besides its work, from its first cycle to its last: allocations,
    /// page faults, context switches ([`crate::hygiene`]). `None`: the loop flew no cycle,
    /// failed, or the summary was rebuilt from the cycle file.
    #[serde(default)]
    pub loop_hygiene: Option<crate::hygiene::LoopHygiene>,
    /// The process's peak resident set size at exit, KiB (0: not known).
    #[serde(default)]
    pub max_rss_kib: u64,
}

/// The cycles a process did not run, all counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MissingTotal {
    /// Cycles not run.
    pub count: u64,
    /// Gaps.
    pub gaps: u64,
    /// The longest gap, cycles.
    pub longest: u64,
}

impl MissingTotal {
    /// The totals of `m`.
    pub fn of(m: &crate::cycle::MissingCycles) -> Self {
        MissingTotal {
            count: m.count,
            gaps: m.gaps,
            longest: m.longest,
        }
    }
}
