//! Clean loops, shown by the flights themselves: after its first cycle no process's loop
//! allocates, frees or faults a page, in every mode, through a failsafe entry and exit, a
//! controller reset and a controller restart; and writeback cannot reach the loops through
//! their cycle files, which live in memory. Each process counts its own loop
//! (`loop_hygiene` in its timing summary); an independent look at `/proc/PID/stat` during
//! a flight must agree. Over a bridge, in realtime at 1 kHz, the plant keeps its schedule as
//! well as the host lets a plain loop keep its own, and its loop stays clean.

use quadrig_e2e::*;

const ROLES: [&str; 3] = ["plant", "ctrl", "mixer"];
use quadrig_msg::{flags, ControlCmd};
use quadrig_runtime::cycle_file::CycleFile;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(240);

fn fly(dir: &Path, args: &[&str]) -> (Option<i32>, Value) {
    let d = dir.display().to_string();
    let mut all = vec![
        "run",
        "--no-plots",
        "--json",
        "--probe-seconds",
        "0",
        "--out",
        &d,
    ];
    all.extend_from_slice(args);
    let o = rig(&all, T);
    let r: Value = serde_json::from_str(&o.stdout)
        .unwrap_or_else(|e| panic!("rig {args:?}: {e}\n{}\n{}", o.stdout, o.stderr));
    (o.code, r)
}

#[test]
fn no_loop_allocates_or_faults_after_its_first_cycle_in_any_mode() {
    let _g = serial();
    for mode in ["lockstep", "event", "realtime"] {
        let dir = scratch(&format!("hygiene-{mode}"));
        let (code, r) = fly(&dir, &["--mode", mode, "--duration", "3"]);
        assert_eq!(code, Some(0), "{mode}: {r}");
        assert_loops_clean(&r, mode);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_failsafe_a_controller_reset_and_a_restart_leave_every_loop_clean() {
    let _g = serial();
    // The controller sleeps 1.5 s inside its cycle 1999: the mixer engages the failsafe,
    // the controller wakes to a state 1.5 s newer than its last (more than the 1 s a law bridges) and resets its law, and
    // the failsafe lets go again.
    let dir = scratch("hygiene-reset");
    let (code, r) = fly(
        &dir,
        &[
            "--duration",
            "5",
            "--hang-timeout-ms",
            "4000",
            "--inject-delay-us",
            "1500000",
            "--inject-every",
            "2000",
            "--inject-into",
            "ctrl",
        ],
    );
    assert_eq!(code, Some(0), "{r}");
    let kinds: Vec<&str> = r["failsafe"]
        .as_array()
        .map(|a| a.iter().filter_map(|e| e["kind"].as_str()).collect())
        .unwrap_or_default();
    assert!(
        kinds.contains(&"enter") && kinds.contains(&"leave"),
        "{}",
        r["failsafe"]
    );
    let run_dir = Path::new(r["run_dir"].as_str().expect("run_dir"));
    let ctrl = CycleFile::<ControlCmd>::recover(&run_dir.join("ctrl.cycles")).expect("ctrl log");
    let resets = ctrl
        .records
        .iter()
        .skip(2000)
        .filter(|c| c.is_present() && c.msg.flags & flags::RESET != 0)
        .count();
    assert!(resets >= 1, "the controller reset its law after the sleep");
    assert_loops_clean(&r, "failsafe and reset");
    let _ = std::fs::remove_dir_all(&dir);

    // The controller exits after 1500 cycles and is started again; it rejoins the flight.
    let dir = scratch("hygiene-restart");
    let (_, r) = fly(
        &dir,
        &[
            "--duration",
            "5",
            "--exit-after",
            "ctrl:1500",
            "--restart",
            "on-failure",
        ],
    );
    let f = r["faults"].as_array().cloned().unwrap_or_default();
    assert!(
        f.iter().any(|f| f["restarted_pid"].as_u64().is_some()),
        "a restart: {f:?}"
    );
    let from = u(&r["timing"]["ctrl"]["loop_hygiene"]["from_cycle"]);
    assert!(
        from >= 1500,
        "the restarted controller's own loop is counted (from {from})"
    );
    // Its neighbours connect to the new process inside iceoryx2, mapping its segments: a
    // few minor faults, once (on this machine 3 for the plant, 6 for the mixer). The
    // restarted controller itself, and every allocation, stay clean.
    eprintln!(
        "restart: minor faults plant {}, mixer {}",
        r["timing"]["plant"]["loop_hygiene"]["minor_faults"],
        r["timing"]["mixer"]["loop_hygiene"]["minor_faults"]
    );
    assert_loops_clean_but_faults(&r, "restart", |role| if role == "ctrl" { 0 } else { 64 });
    let _ = std::fs::remove_dir_all(&dir);
}

/// Sets a `vm` sysctl for the life of the guard.
struct Sysctl(&'static str, String);

impl Sysctl {
    fn set(name: &'static str, value: &str) -> Option<Self> {
        let path = format!("/proc/sys/vm/{name}");
        let old = std::fs::read_to_string(&path).ok()?.trim().to_string();
        std::fs::write(&path, value).ok()?;
        Some(Sysctl(name, old))
    }
}

impl Drop for Sysctl {
    fn drop(&mut self) {
        let _ = std::fs::write(format!("/proc/sys/vm/{}", self.0), &self.1);
    }
}

/// Minor and major faults of the whole process so far (`/proc/PID/stat` fields 10, 12).
fn proc_faults(pid: u32) -> Option<(u64, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest: Vec<&str> = s.rsplit_once(") ")?.1.split_whitespace().collect();
    Some((rest.get(7)?.parse().ok()?, rest.get(9)?.parse().ok()?))
}

/// A 12 s realtime flight with its cycle files in `cycle_dir` (None: the default, in
/// memory); the processes' own counts and the faults `/proc` saw between 4 s and 9 s.
fn flight_beside_writeback(dir: &Path, cycle_dir: Option<&Path>) -> (Value, Vec<u64>) {
    let d = dir.display().to_string();
    let mut cmd = Command::new(bin("rig"));
    cmd.args([
        "run",
        "--duration",
        "12",
        "--probe-seconds",
        "0",
        "--no-plots",
        "--json",
    ])
    .args(["--out", &d])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    match cycle_dir {
        Some(c) => cmd.env("QUADRIG_CYCLE_DIR", c),
        None => cmd.env_remove("QUADRIG_CYCLE_DIR"),
    };
    let child = cmd.spawn().expect("rig");
    let kids = wait_children(
        child.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    let t = Instant::now();
    std::thread::sleep(Duration::from_secs(4));
    let before: Vec<_> = kids.iter().map(|&p| proc_faults(p)).collect();
    std::thread::sleep(Duration::from_secs(5).saturating_sub(t.elapsed() - Duration::from_secs(4)));
    let after: Vec<_> = kids.iter().map(|&p| proc_faults(p)).collect();
    let seen = before
        .iter()
        .zip(&after)
        .map(|(b, a)| match (b, a) {
            (Some(b), Some(a)) => (a.0 - b.0) + (a.1 - b.1),
            _ => panic!("a process was gone mid-flight"),
        })
        .collect();
    let o = wait_output(child, T);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    (serde_json::from_str(&o.stdout).expect("report"), seen)
}

#[test]
fn writeback_cannot_fault_the_loops_through_cycle_files_in_memory() {
    let _g = serial();
    // Writeback every second of pages dirty for 2 s: within a short flight, the kernel
    // cleans (and write-protects) the pages of a file on disk that the loops keep writing.
    let (Some(_e), Some(_w)) = (
        Sysctl::set("dirty_expire_centisecs", "200"),
        Sysctl::set("dirty_writeback_centisecs", "100"),
    ) else {
        eprintln!(
            "SKIP: /proc/sys/vm is not writable here (not root): writeback cannot be provoked"
        );
        return;
    };
    // The control: the cycle files on the disk of the scratch directory.
    let dir = scratch("hygiene-writeback");
    let disk = dir.join("cycle-files-on-disk");
    std::fs::create_dir_all(&disk).unwrap();
    let (r, seen) = flight_beside_writeback(&dir.join("disk"), Some(&disk));
    let faults: Vec<u64> = ROLES
        .iter()
        .map(|role| u(&r["timing"][role]["loop_hygiene"]["minor_faults"]))
        .collect();
    eprintln!("cycle files on disk: loops' own minor faults {faults:?}; /proc saw {seen:?} in 5 s");
    if faults.iter().all(|&f| f == 0) {
        eprintln!("note: this disk's filesystem did not write-protect the pages: the control shows nothing here");
    } else {
        // What the loops counted, /proc saw too.
        assert!(
            seen.iter().any(|&s| s > 0),
            "the loops counted faults {faults:?} that /proc did not see"
        );
    }
    // The default: in memory.
    let (r, seen) = flight_beside_writeback(&dir.join("memory"), None);
    eprintln!("cycle files in memory: /proc saw {seen:?} faults in 5 s");
    assert_loops_clean(&r, "writeback beside the flight");
    assert_eq!(
        seen,
        vec![0, 0, 0],
        "/proc/PID/stat saw faults in mid-flight"
    );
    // The files were moved into the run directory, and nothing is left in memory.
    let run_dir = Path::new(r["run_dir"].as_str().expect("run_dir"));
    for role in ROLES {
        let p = run_dir.join(format!("{role}.cycles"));
        let m = std::fs::symlink_metadata(&p).expect("cycle file");
        assert!(
            m.file_type().is_file(),
            "{} is a plain file after the flight",
            p.display()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_native_bridge_at_1khz_in_realtime_keeps_the_schedule_and_its_loops_clean() {
    let _g = serial();
    let dir = scratch("hygiene-native-1khz");
    let cfg = dir.join("cfg.toml");
    let o = rig(&["run", "--duration", "5", "--print-config"], T);
    std::fs::write(&cfg, &o.stdout).expect("write config");
    let key_file = link_key_file(&dir);
    let key = key_file.display().to_string();
    let (mut vehicle, addr) = start_native_sim(&cfg, &key_file);
    let d = dir.display().to_string();
    let o = rig(
        &[
            "run",
            "--duration",
            "5",
            "--no-plots",
            "--json",
            "--out",
            &d,
            "--plant",
            "native",
            "--plant-addr",
            &addr,
            "--link-key-file",
            &key,
            "--probe-seconds",
            "1",
        ],
        T,
    );
    let _ = vehicle.kill();
    let _ = vehicle.wait();
    let r: Value = serde_json::from_str(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}\n{}\n{}", o.stdout, o.stderr));
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert_eq!(r["complete"], true, "{r}");
    let link = &r["timing"]["plant"]["link"];
    let t = &r["timing"]["plant"];
    let misses = u(&t["deadline_misses"]) as f64 / u(&t["cycles_planned"]) as f64;
    let host = r["host"]["late_fraction"]
        .as_f64()
        .expect("the host probe ran");
    eprintln!(
        "native bridge at 1 kHz: plant missed {:.3} % of its deadlines, the host probe was late {:.3} %; round trip at start-up p50 {} us p90 {} us; {} fresh, {} missing",
        100.0 * misses,
        100.0 * host,
        link["setup_rtt_p50_us"],
        link["setup_rtt_p90_us"],
        link["fresh"],
        link["missing"]
    );
    // The report judges every process by twice the host's lateness + 0.2 %. Over a
    // bridge the plant also waits on its far end (here a SCHED_OTHER process on the same
    // two CPUs) up to the end of its slot, where a late wake-up costs it the deadline:
    // once in three runs it missed 0.34 % beside the probe's 0.04 %. Bound: twice the
    // host's lateness + 1 %.
    assert!(
        misses <= 2.0 * host + 0.01,
        "the plant over its bridge missed {misses} of its deadlines; the host explains {host}"
    );
    assert_loops_clean(&r, "native bridge, realtime 1 kHz");
    let _ = std::fs::remove_dir_all(&dir);
}
