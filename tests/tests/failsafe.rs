//! The mixer's failsafe in the three-process rig, on the real release binaries: the
//! controller goes silent (it exits with `--exit-after`, or sleeps inside a cycle) and the
//! mixer's own log must show the failsafe engaged in the 3rd period without a command
//! (`stale_periods` = 3), with every motor command finite and within the motor limits.
//!
//! Every test takes the global lock, bounds every wait, and checks by PID that no process
//! outlives it.

use quadrig_e2e::*;
use quadrig_msg::CycleRecord;
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::log::read;
use std::path::{Path, PathBuf};
use std::time::Duration;

const T: Duration = Duration::from_secs(90);

/// Runs `rig run` with `args` (plus JSON output into `dir`); returns the report, whatever
/// the exit status (a run cut short still prints its report).
fn run(args: &[&str], dir: &Path) -> (Option<i32>, serde_json::Value) {
    let d = dir.display().to_string();
    let mut all = vec![
        "run",
        "--airframe",
        "hummingbird",
        "--no-plots",
        "--csv",
        "--json",
    ];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--out", &d]);
    let o = rig(&all, T);
    let r = o.json();
    assert_gone(&pids_of(&r), Duration::from_secs(2));
    eprintln!("rig {args:?}: exit {:?}\n{}", o.code, o.stderr);
    (o.code, r)
}

struct Logs {
    plant: Vec<CycleRecord<PlantState>>,
    ctrl: Vec<CycleRecord<ControlCmd>>,
    mixer: Vec<CycleRecord<MotorCmd>>,
}

fn logs(r: &serde_json::Value) -> Logs {
    let dir = PathBuf::from(r["run_dir"].as_str().expect("run_dir"));
    Logs {
        plant: read(&dir.join("plant.csv")).expect("plant.csv"),
        ctrl: read(&dir.join("ctrl.csv")).expect("ctrl.csv"),
        mixer: read(&dir.join("mixer.csv")).expect("mixer.csv"),
    }
}

/// Every motor command the mixer sent is finite and within the hummingbird's 0..838 rad/s,
/// and carries the cycle it ran as its tick.
fn every_command_is_sane(mixer: &[CycleRecord<MotorCmd>]) {
    for (k, r) in mixer.iter().enumerate().filter(|(_, r)| r.is_present()) {
        assert!(
            r.is_published(),
            "cycle {k}: the mixer publishes every cycle it runs"
        );
        assert_eq!(r.msg.header.tick, k as u64, "cycle {k}");
        for w in r.msg.omega {
            assert!(
                w.is_finite() && (0.0..=838.0).contains(&w),
                "cycle {k}: {w}"
            );
        }
        assert!(
            r.msg.wrench_applied.iter().all(|v| v.is_finite()),
            "cycle {k}"
        );
    }
}

/// Whether the mixer's cycle ran with a fresh command (the log keeps the input's header,
/// publish stamp included, only then).
fn had_command(r: &CycleRecord<MotorCmd>) -> bool {
    r.is_present() && r.input.t_ns != 0
}

/// The last cycle the mixer ran from a fresh command, before `before`.
fn last_fresh(mixer: &[CycleRecord<MotorCmd>], before: usize) -> usize {
    (0..before)
        .rev()
        .find(|&k| had_command(&mixer[k]))
        .expect("a fresh command before the controller went silent")
}

/// From the last fresh command `l`: the mixer's next cycles without one are not engaged
/// for the first 2 periods and engaged from the 3rd on (counted in ticks); returns the
/// tick it engaged.
fn engages_in_the_third_period(mixer: &[CycleRecord<MotorCmd>], l: usize, what: &str) -> usize {
    let f = (l + 1..mixer.len())
        .find(|&k| mixer[k].is_present() && mixer[k].msg.flags & flags::FAILSAFE != 0)
        .unwrap_or_else(|| panic!("{what}: the failsafe never engaged after cycle {l}"));
    assert_eq!(
        f,
        l + 3,
        "{what}: engaged at {f}, last fresh command at {l} (stale_periods = 3)"
    );
    for (k, r) in mixer.iter().enumerate().take(f).skip(l + 1) {
        if r.is_present() {
            assert_eq!(
                r.msg.flags & flags::FAILSAFE,
                0,
                "{what}: engaged early at {k}"
            );
            assert!(!had_command(r), "{what}: {k} had a command");
            assert_ne!(r.flags & flags::STALE, 0, "{what}: {k} flagged STALE");
        }
    }
    let m = &mixer[f].msg;
    assert_ne!(m.flags & flags::FAILSAFE_STALE, 0, "{what}: reason stale");
    f
}

/// The report names the entry at tick `f`: time, action and reason. (A host stall of a few
/// periods before it may have engaged and released the failsafe already: that is an
/// earlier entry.)
fn reported(r: &serde_json::Value, f: usize) {
    let e = r["failsafe"]
        .as_array()
        .and_then(|v| v.iter().find(|e| u(&e["tick"]) == f as u64))
        .unwrap_or_else(|| panic!("no failsafe event at tick {f}: {}", r["failsafe"]));
    assert_eq!(e["kind"], "enter", "{}", r["failsafe"]);
    assert_eq!(u(&e["tick"]), f as u64);
    assert_eq!(e["action"], "land");
    assert_eq!(e["reason"], "stale");
    assert!((e["t_s"].as_f64().expect("t_s") - f as f64 * 1e-3).abs() < 1e-12);
}

/// Shared by the realtime and event cases: the controller exits after 2000 cycles; the
/// launcher ends the run once it sees that (its business, not the mixer's), but the
/// mixer flies on in the meantime and must engage the failsafe on its own.
fn controller_exit(mode: &str) {
    let _g = serial();
    let dir = scratch(&format!("failsafe-exit-{mode}"));
    let (code, r) = run(
        &[
            "--mode",
            mode,
            "--duration",
            "4",
            "--exit-after",
            "ctrl:2000",
        ],
        &dir,
    );
    assert_ne!(code, Some(0), "the controller exited early");
    let l = logs(&r);
    let ctrl_last = l
        .ctrl
        .iter()
        .rposition(|c| c.is_present())
        .expect("the controller ran");
    let fresh = last_fresh(&l.mixer, l.mixer.len());
    assert!(
        fresh <= ctrl_last,
        "{mode}: fresh command at {fresh} after the controller's last cycle {ctrl_last}"
    );
    let ran_after = l.mixer[fresh + 1..]
        .iter()
        .filter(|c| c.is_present())
        .count();
    eprintln!(
        "{mode}: controller's last cycle {ctrl_last}, mixer's last fresh {fresh}, then {ran_after} cycles without a command"
    );
    assert!(
        ran_after >= 3,
        "{mode}: the run was ended {ran_after} periods after the controller's last command: too soon to see the failsafe"
    );
    let f = engages_in_the_third_period(&l.mixer, fresh, mode);
    every_command_is_sane(&l.mixer);
    reported(&r, f);
    // The plant flew on under the failsafe: finite states past the last command.
    let past = l
        .plant
        .iter()
        .skip(fresh + 1)
        .filter(|p| p.is_present())
        .count();
    assert!(
        past >= 3,
        "{mode}: plant cycles past the last command: {past}"
    );
    assert!(l.plant.iter().filter(|p| p.is_present()).all(|p| p
        .msg
        .pos
        .iter()
        .all(|v| v.is_finite())));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_mixer_engages_the_failsafe_when_the_controller_exits() {
    controller_exit("realtime");
}

#[test]
fn event_mixer_runs_without_commands_and_engages_the_failsafe() {
    controller_exit("event");
}

#[test]
fn lockstep_flies_through_a_sleeping_controller_on_the_failsafe_and_recovers() {
    // The controller sleeps 450 ms inside cycle 999: the lockstep mixer runs each cycle
    // without its command once the plant state has waited 100 ms, engages in the 3rd,
    // drops the late command, and lets go after 10 fresh ones; the flight completes.
    let _g = serial();
    let dir = scratch("failsafe-lockstep");
    let (code, r) = run(
        &[
            "--mode",
            "lockstep",
            "--duration",
            "1.5",
            "--inject-delay-us",
            "450000",
            "--inject-every",
            "1000",
            "--inject-into",
            "ctrl",
        ],
        &dir,
    );
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["complete"], true, "{r}");
    let l = logs(&r);
    assert!(
        l.mixer.iter().all(|c| c.is_present()),
        "the mixer ran every cycle"
    );
    let without: Vec<usize> = (0..l.mixer.len())
        .filter(|&k| !had_command(&l.mixer[k]))
        .collect();
    eprintln!("lockstep: cycles run without a command: {without:?}");
    assert_eq!(without.first(), Some(&999), "the injected cycle");
    assert!(
        (3..=6).contains(&without.len()),
        "450 ms at 100 ms each: {without:?}"
    );
    assert!(
        without.windows(2).all(|w| w[1] == w[0] + 1),
        "one run of stand-ins"
    );
    let f = engages_in_the_third_period(&l.mixer, 998, "lockstep");
    reported(&r, f);
    // The late command for 999 was dropped and counted lost.
    let back = without.last().expect("some") + 1;
    assert_ne!(
        l.mixer[back].flags & flags::LOST,
        0,
        "late command counted lost"
    );
    // Recovery: normal again in the 10th consecutive fresh valid period.
    let leave = back + 9;
    assert_ne!(l.mixer[leave - 1].msg.flags & flags::FAILSAFE, 0);
    assert_eq!(l.mixer[leave].msg.flags & flags::FAILSAFE, 0);
    let e = &r["failsafe"][1];
    assert_eq!(e["kind"], "leave", "{}", r["failsafe"]);
    assert_eq!(u(&e["tick"]), leave as u64);
    assert_eq!(r["failsafe"].as_array().map(Vec::len), Some(2));
    every_command_is_sane(&l.mixer);
    let text = rig(
        &["report", r["run_dir"].as_str().expect("dir"), "--no-plots"],
        T,
    );
    assert!(
        text.stdout.contains(&format!(
            "failsafe: enter at tick {f} ({:.3} s): land, stale",
            f as f64 * 1e-3
        )),
        "{}",
        text.stdout
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The controller killed with SIGKILL mid-flight in realtime: the mixer engages `land` in
/// the 3rd period without a command, every motor command stays finite and within limits,
/// and the vehicle, flown on by the mixer's levelling law alone, reaches the ground slower
/// than 1 m/s without crashing. The launcher names the killed process and fails the run.
#[test]
fn kill9_of_ctrl_in_realtime_lands_under_the_failsafe_below_1_mps() {
    let _g = serial();
    let dir = scratch("failsafe-kill9-land");
    let d = dir.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--airframe",
        "hummingbird",
        "--duration",
        "14",
        "--probe-seconds",
        "0",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let kids = wait_children(
        child.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    std::thread::sleep(Duration::from_millis(4000));
    // SAFETY: kill(2) on a process of this test's rig.
    assert_eq!(unsafe { libc::kill(kids[1] as i32, libc::SIGKILL) }, 0);
    let o = wait_output(child, T);
    assert_ne!(o.code, Some(0), "{}", o.stdout);
    assert!(
        o.stderr.contains("ctrl-proc") && o.stderr.contains("signal 9"),
        "stderr: {}",
        o.stderr
    );
    let r = o.json();
    assert_gone(&kids, Duration::from_secs(2));
    let l = logs(&r);
    every_command_is_sane(&l.mixer);
    let fresh = last_fresh(&l.mixer, l.mixer.len());
    let f = engages_in_the_third_period(&l.mixer, fresh, "kill -9");
    reported(&r, f);
    // The plant applied only those commands (or its own idle): nothing else reached it.
    for (k, p) in l
        .plant
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, p)| p.is_present())
    {
        assert!(
            p.msg.pos.iter().chain(&p.msg.vel).all(|v| v.is_finite()),
            "cycle {k}"
        );
        assert_eq!(p.msg.flags & flags::CRASHED, 0, "cycle {k}: crashed");
    }
    let ground = (f..l.plant.len())
        .find(|&k| l.plant[k].is_present() && l.plant[k].msg.flags & flags::ON_GROUND != 0)
        .unwrap_or_else(|| panic!("never landed after the failsafe engaged at {f}"));
    // Touchdown speed: the descent rate just before the contact.
    let vz = l.plant[ground - 1].msg.vel[2];
    let z0 = l.plant[f].msg.pos[2];
    eprintln!(
        "kill -9: failsafe at cycle {f} (z {z0:.3} m), on the ground at cycle {ground}, touchdown vz {vz:.3} m/s"
    );
    assert!(
        z0 > 0.5,
        "the vehicle was flying when the controller died: z {z0}"
    );
    assert!(
        vz.abs() < 1.0,
        "touchdown at {vz} m/s (land_speed_mps 0.5, bound 1 m/s)"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
