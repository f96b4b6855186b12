//! The launcher killed with SIGKILL in the middle of a realtime flight: every chunk its
//! drain wrote is whole in `flight.mcap.tmp`, which the official MCAP reader (PyPI
//! `mcap`'s stream reader) decodes up to the kill; `rig recover` closes it as
//! `flight.mcap` (checked again by `check_flight.py`: schemas, statistics, the metrics
//! recomputed from the messages) and moves the cycle files out of memory.
//!
//! Takes the global lock, bounds every wait, and checks by PID that no process outlives
//! the test.

use quadrig_e2e::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn python_json(py: &Path, script: &str, args: &[&str]) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let o = std::process::Command::new(py)
        .arg(root.join("tests/python").join(script))
        .args(args)
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{script} failed\nstdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(stdout.lines().last().unwrap_or("")).unwrap_or(serde_json::Value::Null)
}

/// The only run directory under `root`.
fn the_run_dir(root: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .expect("the output root")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

#[test]
fn a_launcher_killed_mid_flight_leaves_a_recording_the_official_reader_reads_and_recover_closes() {
    let Some(py) = ci_python("the launcher kill -9 recording check") else {
        return;
    };
    let _g = serial();
    let root = scratch("kill-launcher");
    let out = root.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--duration",
        "30",
        "--probe-seconds",
        "0",
        "--no-plots",
        "--json",
        "--out",
        &out,
    ]);
    let rig_pid = child.id();
    let kids = wait_children(
        rig_pid,
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    // 12 s of flight: two chunks of 4096 cycles written whole, the third under way.
    std::thread::sleep(Duration::from_secs(12));
    // SAFETY: kill(2) on this test's own child and on its children.
    unsafe {
        assert_eq!(libc::kill(rig_pid as i32, libc::SIGKILL), 0);
        for k in &kids {
            libc::kill(*k as i32, libc::SIGKILL);
        }
    }
    let o = wait_output(child, Duration::from_secs(10));
    assert_eq!(o.code, None, "killed by a signal");
    let mut pids = kids.clone();
    pids.push(rig_pid);
    assert_gone(&pids, Duration::from_secs(5));
    let dir = the_run_dir(&root);
    let tmp = dir.join("flight.mcap.tmp");
    assert!(
        tmp.is_file() && !dir.join("flight.mcap").exists(),
        "{}",
        dir.display()
    );

    let read = python_json(&py, "read_cut_short.py", &[tmp.to_str().unwrap()]);
    let n = u(&read["counts"]["/plant/state"]);
    eprintln!("cut short: {read}");
    assert!(n >= 2 * 4096 && n.is_multiple_of(4096), "{read}");
    for t in [
        "/control/command",
        "/motor/command",
        "/reference",
        "/timing/plant",
        "/timing/ctrl",
        "/timing/mixer",
    ] {
        assert_eq!(u(&read["counts"][t]), n, "{t}: {read}");
    }
    assert_eq!(u(&read["last_state_ns"]), (n - 1) * 1_000_000, "{read}");

    let o = rig(
        &["recover", dir.to_str().unwrap(), "--json"],
        Duration::from_secs(60),
    );
    assert_eq!(o.code, Some(0), "rig recover: {}\n{}", o.stdout, o.stderr);
    let r = o.json();
    assert_eq!(u(&r["rows"]), n, "{r}");
    assert_eq!(u(&r["chunks"]), n / 4096, "{r}");
    assert_eq!(u(&r["metrics"]["cycles"]), n, "{r}");
    assert_eq!(
        r["metrics"]["status"], "diverged",
        "stopped at the kill: {r}"
    );
    assert!(dir.join("flight.mcap").is_file() && !tmp.exists());
    assert!(dir.join("metrics.json").is_file());
    for role in ["plant", "ctrl", "mixer"] {
        let c = dir.join(format!("{role}.cycles"));
        let m = std::fs::symlink_metadata(&c).expect("the cycle file");
        assert!(m.file_type().is_file(), "{role}.cycles moved out of memory");
    }
    python_json(&py, "check_flight.py", &[dir.to_str().unwrap()]);
    // Recovering a whole recording is refused, naming why.
    let o = rig(&["recover", dir.to_str().unwrap()], Duration::from_secs(30));
    assert_ne!(o.code, Some(0));
    assert!(o.stderr.contains("whole already"), "{}", o.stderr);
    let _ = std::fs::remove_dir_all(&root);
}
