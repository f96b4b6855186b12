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
    /// What the launcher's drain thread did: its passes, CPU time, the rings' largest
    /// backlog and the cycles lost from the record.
    #[serde(default)]
    pub drain: super::drain::DrainStats,
    /// The host probed just before and after the flight, judged against the rig's misses
    /// (null in lockstep, with --probe-seconds 0, or when the probe could not run).
    #[serde(default)]
    pub host: Option<HostReport>,
    /// Per-process and loop timing.
    pub timing: TimingReport,
    /// An outside controller (`--ctrl-cmd`), timed from its own stamps by the relay in
    /// ctrl-proc (`foreign.timing.json`); null for every other controller.
    #[serde(default)]
    pub foreign: Option<quadrig_runtime::foreign::ForeignTiming>,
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

#[cfg(test)]
mod tests {
    use super::super::fixture;
    use super::*;

    /// The keys of a JSON object, sorted.
    fn keys(v: &serde_json::Value) -> Vec<&str> {
        let mut k: Vec<&str> = v
            .as_object()
            .expect("an object")
            .keys()
            .map(String::as_str)
            .collect();
        k.sort_unstable();
        k
    }

    #[test]
    fn the_report_json_keeps_its_keys_in_order() {
        let text = serde_json::to_string_pretty(&fixture::report()).unwrap();
        let top: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("  \""))
            .filter_map(|l| l.split('"').next())
            .collect();
        assert_eq!(
            top,
            [
                "schema_version",
                "metrics",
                "mode",
                "complete",
                "failure",
                "missing",
                "live",
                "faults",
                "not_run",
                "logs",
                "failsafe",
                "drain",
                "host",
                "timing",
                "foreign",
                "pids",
                "machine",
                "prefix",
                "schedule_ns",
                "t0_ns",
                "keep_awake_cpus",
                "run_dir",
            ]
        );
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(keys(&v["timing"]), ["ctrl", "loop", "mixer", "plant"]);
        assert_eq!(keys(&v["timing"]["loop"]), ["sensor_to_actuator_ns"]);
        assert_eq!(keys(&v["pids"]), ["ctrl", "mixer", "plant"]);
        assert_eq!(
            keys(&v["machine"]),
            [
                "cores",
                "cpu_model",
                "hostname",
                "kernel",
                "kernel_version",
                "preemption"
            ]
        );
        assert_eq!(
            keys(&v["logs"]["ctrl"]),
            [
                "capacity",
                "completed",
                "file",
                "generations",
                "last_cycle",
                "lost",
                "lost_ranges",
                "planned",
                "recovered",
                "torn",
                "torn_cycles",
                "unwritten",
                "unwritten_before_end"
            ]
        );
        assert_eq!(
            keys(&v["not_run"]["ctrl"]),
            ["count", "first_ranges", "gaps", "longest"]
        );
        assert_eq!(
            keys(&v["faults"][0]),
            [
                "at_s",
                "cycles",
                "detail",
                "ended_run",
                "kind",
                "pid",
                "process",
                "rejoined_at_s",
                "restarted_pid"
            ]
        );
        assert_eq!(v["timing"]["mixer"], serde_json::Value::Null);
        assert_eq!(
            v["schedule_ns"],
            serde_json::json!([1_000_000, 333_333, 666_667])
        );
    }

    #[test]
    fn a_report_reads_back_and_an_older_one_without_the_later_sections_too() {
        let r = fixture::report();
        let text = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<RunReport>(&text).unwrap(), r);
        // timing.json of a run written before faults, logs, not_run, the failsafe, the
        // host probe, the live view and keep-awake were reported.
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in [
            "live",
            "faults",
            "not_run",
            "logs",
            "failsafe",
            "host",
            "keep_awake_cpus",
        ] {
            o.remove(k);
        }
        let old: RunReport = serde_json::from_value(v).unwrap();
        assert_eq!(old.faults, Vec::new());
        assert_eq!(old.host, None);
        assert_eq!(old.logs, LogsReport::default());
        assert_eq!(old.metrics, r.metrics);
        assert_eq!(old.timing, r.timing);
    }
}
