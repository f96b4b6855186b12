//! Fault injection against the real processes: real signals (`kill -9`, `SIGSTOP`), real
//! shared memory, the real launcher. Each test flies a short realtime flight and checks
//! what the user would see: the faulty process named, its role's failsafe, the restart,
//! and nothing left behind.

use quadrig_e2e::*;
use quadrig_msg::{flags, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::log as cyclelog;
use std::path::Path;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

fn signal(pid: u32, sig: i32) {
    // SAFETY: plain kill(2) on a process this test started (through the launcher).
    let r = unsafe { libc::kill(pid as i32, sig) };
    assert_eq!(r, 0, "kill({pid}, {sig})");
}

/// Starts a realtime flight of `secs` with `extra` arguments and waits for its processes.
fn fly(dir: &Path, secs: &str, extra: &[&str]) -> (std::process::Child, Vec<u32>) {
    let d = dir.display().to_string();
    let mut args = vec![
        "run",
        "--duration",
        secs,
        "--probe-seconds",
        "0",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ];
    args.extend_from_slice(extra);
    let child = spawn_rig(&args);
    let kids = wait_children(
        child.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    (child, kids)
}

fn faults(r: &serde_json::Value) -> Vec<serde_json::Value> {
    r["faults"].as_array().cloned().unwrap_or_default()
}

#[test]
fn sigstop_of_ctrl_is_named_hung_within_its_bound_and_a_restart_recovers() {
    let _g = serial();
    let dir = scratch("sigstop");
    let (child, kids) = fly(&dir, "6", &["--restart", "on-failure"]);
    std::thread::sleep(Duration::from_millis(2000));
    let stopped_at = now_ns();
    signal(kids[1], libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(400));
    // It was killed as hung by now; SIGCONT to a dead pid is refused, which is fine.
    // SAFETY: plain kill(2).
    unsafe { libc::kill(kids[1] as i32, libc::SIGCONT) };
    let r = wait_output(child, T).ok_json("the flight");
    let f = faults(&r);
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0]["process"], "ctrl-proc");
    assert_eq!(f[0]["kind"], "hung");
    assert_eq!(f[0]["pid"].as_u64(), Some(kids[1] as u64));
    // Named within the bound (100 ms of silence; the last heartbeat may be up to 10 ms
    // older than the SIGSTOP), plus the launcher's own 10 ms poll and a generous
    // allowance for a noisy host.
    let noticed = u(&r["t0_ns"]) + (f[0]["at_s"].as_f64().unwrap() * 1e9) as u64;
    let delay_ms = noticed.saturating_sub(stopped_at) as f64 * 1e-6;
    eprintln!(
        "sigstop: hung named {delay_ms:.1} ms after SIGSTOP; {}",
        f[0]["detail"]
    );
    assert!((90.0..=100.0 + 400.0).contains(&delay_ms), "{delay_ms} ms");
    assert!(f[0]["restarted_pid"].as_u64().is_some(), "{f:?}");
    assert!(f[0]["rejoined_at_s"].as_f64().is_some(), "{f:?}");
    // Tracking resumes: over the last second the position error is small again.
    let rows = telemetry_of(&r);
    let tail = &rows[rows.len() - 1000..];
    let worst = tail
        .iter()
        .map(|row| {
            let e: f64 = (0..3).map(|i| (row.pos[i] - row.pos_ref[i]).powi(2)).sum();
            e.sqrt()
        })
        .fold(0.0, f64::max);
    eprintln!("sigstop: worst position error over the last second {worst:.4} m");
    assert!(worst < 0.1, "position error {worst} m after the restart");
    assert!(children(std::process::id())
        .iter()
        .all(|(p, _)| !kids.contains(p)));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kill9_of_the_plant_is_named_exits_non_zero_and_leaves_nothing() {
    let _g = serial();
    let dir = scratch("kill9-plant");
    let (child, kids) = fly(&dir, "6", &[]);
    let rig_pid = child.id();
    std::thread::sleep(Duration::from_millis(1500));
    signal(kids[0], libc::SIGKILL);
    let o = wait_output(child, T);
    assert_ne!(o.code, Some(0), "stdout:\n{}", o.stdout);
    assert!(
        o.stderr.contains("plant-proc") && o.stderr.contains("signal 9"),
        "stderr: {}",
        o.stderr
    );
    assert!(children(rig_pid).is_empty());
    assert_gone(&kids, Duration::from_secs(5));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kill9_of_the_mixer_engages_the_plants_age_limit_after_exactly_k_periods() {
    let _g = serial();
    let dir = scratch("kill9-mixer");
    let (child, kids) = fly(&dir, "5", &[]);
    std::thread::sleep(Duration::from_millis(1500));
    signal(kids[2], libc::SIGKILL);
    let o = wait_output(child, T);
    assert_ne!(o.code, Some(0), "stdout:\n{}", o.stdout);
    assert!(o.stderr.contains("mixer-proc"), "stderr: {}", o.stderr);
    let r = o.json();
    let f = faults(&r);
    assert!(f.iter().any(|f| f["process"] == "mixer-proc"), "{f:?}");
    // The plant flew on and wrote its own log: its age limit engaged exactly K periods
    // after the last motor command it received, and stayed engaged.
    let run = Path::new(r["run_dir"].as_str().unwrap());
    let log = cyclelog::read::<PlantState>(&run.join("plant.csv")).expect("plant log");
    let k_limit = 10; // failsafe.plant_age_periods, default
    let first = log
        .iter()
        .position(|c| c.flags & flags::CMD_EXPIRED != 0)
        .expect("the age limit engaged");
    let last_fresh = log[..first]
        .iter()
        .rev()
        .find(|c| c.input.seq != 0 || c.input.tick != 0)
        .map(|c| c.input.tick)
        .expect("commands before");
    eprintln!("kill9 mixer: last command for period {last_fresh}, age limit from cycle {first}");
    assert_eq!(first as u64, last_fresh + k_limit + 1);
    assert!(log[first..]
        .iter()
        .filter(|c| c.is_present())
        .all(|c| c.flags & flags::CMD_EXPIRED != 0 && c.msg.flags & flags::CMD_EXPIRED != 0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn twenty_kill9_and_restarts_in_a_row_all_rejoin() {
    let _g = serial();
    let dir = scratch("restart20");
    let (child, kids) = fly(
        &dir,
        "16",
        &["--restart", "on-failure", "--max-restarts", "20"],
    );
    let rig_pid = child.id();
    std::thread::sleep(Duration::from_millis(1500));
    let mut ctrl = kids[1];
    let mut killed = Vec::new();
    for _ in 0..20 {
        signal(ctrl, libc::SIGKILL);
        killed.push(ctrl);
        // The launcher starts a new ctrl-proc: wait for it, then give it time to rejoin.
        let start = Instant::now();
        ctrl = loop {
            if let Some((p, _)) = children(rig_pid)
                .into_iter()
                .find(|(p, c)| c == "ctrl-proc" && !killed.contains(p))
            {
                break p;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "no restart");
            std::thread::sleep(Duration::from_millis(5));
        };
        std::thread::sleep(Duration::from_millis(500));
    }
    let r = wait_output(child, T).ok_json("the flight");
    let f = faults(&r);
    assert_eq!(f.len(), 20, "{f:?}");
    for x in &f {
        assert_eq!(x["kind"], "exited");
        assert!(x["rejoined_at_s"].as_f64().is_some(), "{x}");
    }
    assert!(children(rig_pid).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The plant stopped for 100 ms (SIGSTOP, SIGCONT) catches up on the slots it lost, each
/// run at once: those cycles are counted as catch-ups (CATCH_UP, `catch_up_ns`), not as
/// wake-ups, so its wake-up percentiles still describe its wake-ups.
#[test]
fn a_stopped_plant_catches_up_and_its_catch_ups_are_kept_apart_from_its_wake_ups() {
    let _g = serial();
    let dir = scratch("plant-catch-up");
    // Not declared hung while stopped: the hang bound raised past the stop.
    let (child, kids) = fly(&dir, "4", &["--hang-timeout-ms", "2000"]);
    std::thread::sleep(Duration::from_millis(1500));
    signal(kids[0], libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(100));
    signal(kids[0], libc::SIGCONT);
    let o = wait_output(child, Duration::from_secs(60));
    let r = o.json();
    let t: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(r["run_dir"].as_str().expect("run_dir")).join("plant.timing.json"),
        )
        .expect("plant.timing.json"),
    )
    .expect("JSON");
    let c = &t["catch_up_ns"];
    eprintln!("plant catch-ups: {c}; wake-ups: {}", t["wake_ns"]);
    // About 100 slots lost; the first catch-up ran about 100 ms after its slot began.
    assert!((80..=400).contains(&u(&c["count"])), "{c}");
    assert!(u(&c["max"]) >= 80_000_000, "{c}");
    // Every cycle is either a wake-up or a catch-up.
    assert_eq!(
        u(&c["count"]) + u(&t["wake_ns"]["count"]),
        u(&t["cycles"]),
        "{t}"
    );
}
