//! A process killed with SIGKILL in the middle of a realtime flight loses no cycle it
//! completed: the launcher recovers its log from its memory-mapped cycle file, rebuilds
//! its CSV log and timing summary, and the report says where the log ends.
//!
//! Takes the global lock, bounds every wait, and checks by PID that no process outlives
//! the test.

use quadrig_e2e::*;
use quadrig_msg::Topic;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::cycle_file::{CycleFile, Recovered};
use quadrig_runtime::log::read;
use quadrig_runtime::shell::{rebuild_timing, ProcTiming};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The run directory `rig run` made under `root` (the one holding `ctrl.cycles`).
fn run_dir(root: &Path, timeout: Duration) -> PathBuf {
    let start = Instant::now();
    loop {
        if let Ok(rd) = std::fs::read_dir(root) {
            if let Some(d) = rd
                .flatten()
                .map(|e| e.path())
                .find(|p| p.join("ctrl.cycles").is_file())
            {
                return d;
            }
        }
        assert!(
            start.elapsed() < timeout,
            "no run directory with ctrl.cycles under {} within {timeout:?}",
            root.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Polls a live cycle file until it holds more than `n` complete records.
fn wait_progress(path: &Path, n: u64, timeout: Duration) -> Recovered<ControlCmd> {
    let start = Instant::now();
    loop {
        if let Ok(r) = CycleFile::<ControlCmd>::recover(path) {
            if r.end.completed > n {
                return r;
            }
        }
        assert!(
            start.elapsed() < timeout,
            "{} did not pass {n} complete records within {timeout:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn own_timing(dir: &Path, role: &str) -> ProcTiming {
    let p = dir.join(format!("{role}.timing.json"));
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The timing a surviving process wrote equals the one rebuilt from its cycle file, in
/// every figure the records hold (the rebuild is what a killed process gets).
fn rebuilt_matches_own<M: Topic>(dir: &Path, role: &str) {
    let log = CycleFile::<M>::recover(&dir.join(format!("{role}.cycles"))).expect(role);
    let own = own_timing(dir, role);
    let t = rebuild_timing(&log).expect("histograms").timing;
    assert_eq!(
        (t.cycles, t.cycles_planned, &t.missing_cycles),
        (own.cycles, own.cycles_planned, &own.missing_cycles),
        "{role}: cycles"
    );
    assert_eq!(
        (
            t.deadline_misses,
            t.overruns,
            t.stale_inputs,
            t.lost_samples
        ),
        (
            own.deadline_misses,
            own.overruns,
            own.stale_inputs,
            own.lost_samples
        ),
        "{role}: counts"
    );
    assert_eq!(t.wake_ns, own.wake_ns, "{role}: wake");
    assert_eq!(t.exec_ns, own.exec_ns, "{role}: exec");
    assert_eq!(t.input_age_ns, own.input_age_ns, "{role}: input age");
    assert_eq!(t.ipc_ns, own.ipc_ns, "{role}: ipc");
    assert_eq!(t.sent, own.sent, "{role}: sent digest");
    assert_eq!(
        (t.t0_ns, t.period_ns, &t.mode, &t.config_hash, t.pid),
        (
            own.t0_ns,
            own.period_ns,
            &own.mode,
            &own.config_hash,
            own.pid
        ),
        "{role}: header"
    );
    assert_eq!(
        (t.first_wake_ns, t.last_end_ns),
        (own.first_wake_ns, own.last_end_ns),
        "{role}: first and last"
    );
    assert_eq!(t.scheduler.policy, own.scheduler.policy, "{role}: policy");
    assert_eq!(t.scheduler.cpu, own.scheduler.cpu, "{role}: cpu");
}

#[test]
fn kill9_of_ctrl_mid_flight_loses_no_completed_cycle() {
    let _g = serial();
    let root = scratch("kill9-ctrl");
    let r = root.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--scenario",
        "fixed-point",
        "--duration",
        "6",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &r,
    ]);
    let rig_pid = child.id();
    let pids = wait_children(
        rig_pid,
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    let ctrl_pid = pids[1];
    let dir = run_dir(&root, Duration::from_secs(20));
    let cycles = dir.join("ctrl.cycles");
    let before = wait_progress(&cycles, 1000, Duration::from_secs(40));
    // SAFETY: kill(2) on a child of our child, whose pid we just read from /proc.
    assert_eq!(unsafe { libc::kill(ctrl_pid as i32, libc::SIGKILL) }, 0);
    let seen = before.end.completed;

    let o = wait_output(child, Duration::from_secs(90));
    assert_ne!(
        o.code,
        Some(0),
        "a killed process fails the run: {}",
        o.stdout
    );
    assert!(
        o.stderr.contains("ctrl-proc") && o.stderr.contains("signal 9"),
        "stderr names the killed process: {}",
        o.stderr
    );
    let rep = o.json();
    assert_gone(&pids, Duration::from_secs(2));
    assert!(children(rig_pid).is_empty());
    assert_eq!(rep["complete"], false);
    assert_eq!(u(&rep["pids"]["ctrl"]), u64::from(ctrl_pid));

    // The log as recovered: every record seen before the kill, unchanged, and more.
    let after = CycleFile::<ControlCmd>::recover(&cycles).expect("ctrl.cycles");
    let end = &after.end;
    assert!(
        end.completed >= seen,
        "{} < {seen} seen before the kill",
        end.completed
    );
    assert!(
        end.completed < end.capacity,
        "killed before its end: {end:?}"
    );
    assert!(end.torn <= 1, "at most the record being written: {end:?}");
    for (k, r) in before.records.iter().enumerate() {
        if r.is_present() {
            assert_eq!(after.records[k], *r, "record {k} changed after the kill");
        }
    }
    let last = end.last_cycle.expect("a last cycle");
    assert!(last + 1 >= seen, "last cycle {last}, {seen} seen");

    // The report names where it ends, and that the launcher recovered it.
    let l = &rep["logs"]["ctrl"];
    assert_eq!(l["recovered"], true, "{l}");
    assert_eq!(l["file"], "ctrl.cycles");
    assert_eq!(u(&l["completed"]), end.completed, "{l}");
    assert_eq!(u(&l["last_cycle"]), last, "{l}");
    assert_eq!(u(&l["torn"]), end.torn, "{l}");
    assert_eq!(u(&l["unwritten"]), end.unwritten, "{l}");
    assert_eq!(
        rep["logs"]["plant"]["recovered"], false,
        "the plant wrote its own"
    );
    assert!(
        rep["missing"].as_array().is_some_and(Vec::is_empty),
        "nothing missing: the ctrl outputs were rebuilt: {}",
        rep["missing"]
    );

    // The rebuilt CSV log and timing summary.
    let csv = read::<ControlCmd>(&dir.join("ctrl.csv")).expect("ctrl.csv rebuilt");
    // One row per cycle the ring held up to its newest (the drain read them all).
    assert_eq!(csv.len() as u64, last + 1);
    assert_eq!(
        csv.iter().filter(|r| r.is_present()).count() as u64,
        end.completed
    );
    for (k, (c, r)) in csv.iter().zip(&after.records).enumerate() {
        let mut r = *r;
        r.lost = 0; // not a CSV column
        assert_eq!(*c, r, "ctrl.csv row {k}");
    }
    let t = own_timing(&dir, "ctrl");
    assert_eq!(t.cycles, end.completed);
    assert_eq!(t.pid, ctrl_pid);
    assert_eq!(t.mode, "realtime");
    assert_ne!(
        t.scheduler.policy, "unknown",
        "the header holds its scheduling"
    );
    assert_eq!(u(&rep["timing"]["ctrl"]["cycles"]), end.completed);
    for h in ["wake", "exec", "input_age", "ipc"] {
        assert!(
            dir.join(format!("ctrl.{h}.hgrm")).is_file(),
            "ctrl.{h}.hgrm"
        );
    }
    // The merged telemetry carries the ctrl's recovered cycles, and flags the rest.
    let rows = telemetry_of(&rep);
    assert!(rows.len() as u64 > last, "{} rows", rows.len());

    // `rig report` says the same, from the run directory alone.
    let d = dir.display().to_string();
    let o = rig(&["report", &d, "--no-plots"], Duration::from_secs(60));
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let line = o
        .stdout
        .lines()
        .find(|l| l.starts_with("ctrl-proc log ends"))
        .unwrap_or_else(|| panic!("no log line: {}", o.stdout));
    assert!(
        line.contains(&format!("last cycle {last}")) && line.contains("rebuilt"),
        "{line}"
    );

    // The survivors' own timing equals the rebuild from their cycle files.
    rebuilt_matches_own::<PlantState>(&dir, "plant");
    rebuilt_matches_own::<MotorCmd>(&dir, "mixer");
    let _ = std::fs::remove_dir_all(&root);
}
