//! The PX4 MAVLink bridge flown against RotorPy's PX4 vehicle
//! (`rotorpy.vehicles.px4_multirotor.PX4Multirotor`, unchanged, driven by
//! `tests/python/rotorpy_px4.py`): lockstep and realtime at 250 Hz, fixed point; lockstep
//! at 1 kHz (no step flies a stale command); a simulator slow to send its first state; a
//! far end too slow for realtime refused before it flies.
//!
//! The airframe is the `rotorpy-hummingbird` preset: RotorPy's hummingbird parameters with
//! its own rotor order, positions and spins, so RotorPy's rotor i is the rig's motor i
//! (the default `[bridge] channels`) and RotorPy's vehicle is flown exactly as it ships.

use quadrig_e2e::{
    assert_link_lost, assert_loops_clean, ci_python, free_tcp_port, rig, rig_json, scratch, serial,
    spawn_rig, u, wait_output,
};
use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

fn driver(py: &Path, port: u16, seconds: f64, aero: bool) -> Child {
    driver_with(py, port, seconds, aero, &["--rate", "250"])
}

/// The driver with its own options (`--rate` among them).
fn driver_with(py: &Path, port: u16, seconds: f64, aero: bool, extra: &[&str]) -> Child {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/rotorpy_px4.py");
    Command::new(py)
        .arg(script)
        .args(["--port", &port.to_string()])
        .args(extra)
        .args([
            "--seconds",
            &seconds.to_string(),
            "--vehicle",
            "hummingbird",
        ])
        .args((!aero).then_some("--no-aero"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the RotorPy driver")
}

/// The driver's closing JSON line (it exits once its steps are done or the rig is gone);
/// killed after `timeout`.
fn driver_report(mut child: Child, timeout: Duration) -> serde_json::Value {
    let end = Instant::now() + timeout;
    while child.try_wait().ok().flatten().is_none() {
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the RotorPy driver did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut out = String::new();
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    let line = out.lines().last().unwrap_or_default();
    serde_json::from_str(line).unwrap_or_else(|e| panic!("driver output `{out}`: {e}"))
}

fn common<'a>(out: &'a str, scenario: &'a str) -> Vec<&'a str> {
    common_at(out, scenario, "250", "10")
}

fn common_at<'a>(out: &'a str, scenario: &'a str, rate: &'a str, secs: &'a str) -> Vec<&'a str> {
    vec![
        "--rate",
        rate,
        "--scenario",
        scenario,
        "--airframe",
        "rotorpy-hummingbird",
        "--duration",
        secs,
        "--json",
        "--out",
        out,
    ]
}

/// `rig run` over px4-mavlink to `addr`, with the flags of `parts` in order.
fn px4_run<'a>(addr: &'a str, parts: &[&[&'a str]]) -> Vec<&'a str> {
    let mut v = vec!["run", "--plant", "px4-mavlink", "--plant-addr", addr];
    for p in parts {
        v.extend_from_slice(p);
    }
    v
}

fn iae_sum(m: &serde_json::Value) -> f64 {
    ["x", "y", "z", "psi"]
        .iter()
        .map(|c| m["channels"][c]["iae"].as_f64().expect("iae"))
        .sum()
}

fn pos_error(m: &serde_json::Value, target: [f64; 3]) -> f64 {
    let p = &m["final_state"]["pos"];
    (0..3)
        .map(|i| (p[i].as_f64().expect("pos") - target[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn fly(
    mode: &str,
    what: &str,
    scenario: &str,
    aero: bool,
) -> Option<(serde_json::Value, serde_json::Value, serde_json::Value)> {
    let extra: &[&str] = if mode == "realtime" {
        // RotorPy's step alone is longer than the plant's slot at 250 Hz here: without
        // this the run is refused before it flies (see `a_far_end_too_slow_...`).
        &["--accept-stale-steps"]
    } else {
        &[]
    };
    fly_with(mode, what, scenario, aero, extra)
}

fn fly_with(
    mode: &str,
    what: &str,
    scenario: &str,
    aero: bool,
    extra: &[&str],
) -> Option<(serde_json::Value, serde_json::Value, serde_json::Value)> {
    let py = ci_python(what)?;
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let sim = rig_json(&[&["sim"][..], &common(out, scenario)].concat(), T);
    let port = free_tcp_port();
    let drv = driver(&py, port, 10.0, aero);
    let addr = format!("tcp:127.0.0.1:{port}");
    let run = rig_json(
        &px4_run(&addr, &[&["--mode", mode], extra, &common(out, scenario)]),
        T,
    );
    let d = driver_report(drv, Duration::from_secs(30));
    eprintln!("{what}: driver {d}");
    Some((run, sim, d))
}

/// The metrics object of a report (`rig run` nests it; `rig sim` may not).
fn metrics(v: &serde_json::Value) -> &serde_json::Value {
    if v.get("metrics").is_some() {
        &v["metrics"]
    } else {
        v
    }
}

#[test]
fn lockstep_fixed_point_against_rotorpy() {
    let Some((run, sim, _)) = fly("lockstep", "px4_lockstep", "fixed-point", true) else {
        return;
    };
    let (m, s) = (metrics(&run), metrics(&sim));
    let target = [10.0, 5.0, 3.0];
    let err = pos_error(m, target);
    let (iae, iae_sim) = (iae_sum(m), iae_sum(s));
    let link = &run["timing"]["plant"]["link"];
    eprintln!(
        "lockstep: final error {err:.3} m, IAE {iae:.2} vs rig sim {iae_sim:.2}, link {link}"
    );
    assert!(err < 0.1, "final position error {err} m");
    // Measured (this machine, 2 shared cores): IAE x 18.68, y 10.89, z 4.49, psi 0.23
    // (sum 34.3) against `rig sim` x 15.61, y 9.48, z 3.56, psi 0.20 (sum 28.9): +19 %.
    // RotorPy flies what the rig's model leaves out (frame drag, rotor drag, induced
    // inflow, translational lift) and a noisy gyro, and a few of its steps ran without a
    // command (it waits 10 ms for one). It is slower, never faster: IAE at most 40 % over
    // the simulator's, and not below it by more than 5 %.
    assert!(
        iae < 1.4 * iae_sim && iae > 0.95 * iae_sim,
        "IAE {iae} against rig sim {iae_sim}"
    );
    assert!(u(&link["fresh"]) > 2400, "{link}");
    assert_eq!(u(&link["bad"]), 0, "{link}");
    assert_eq!(u(&link["out_of_order"]) + u(&link["resets"]), 0, "{link}");
    assert_loops_clean(&run, "px4-mavlink, lockstep");
}

#[test]
fn realtime_fixed_point_against_rotorpy_counts_missing_states() {
    let Some((run, sim, driver)) = fly("realtime", "px4_realtime", "fixed-point", true) else {
        return;
    };
    let (m, s) = (metrics(&run), metrics(&sim));
    let err = pos_error(m, [10.0, 5.0, 3.0]);
    let (iae, iae_sim) = (iae_sum(m), iae_sum(s));
    let link = &run["timing"]["plant"]["link"];
    eprintln!(
        "realtime: final error {err:.3} m, IAE {iae:.2} vs rig sim {iae_sim:.2}, link {link}"
    );
    let (fresh, missing) = (u(&link["fresh"]), u(&link["missing"]));
    assert_eq!(fresh + missing, 2501, "every cycle counted once: {link}");
    assert_eq!(u(&link["bad"]), 0, "{link}");
    // The far end is judged in the same run, as the host probe judges the host: RotorPy's
    // own compute per step (its wait for commands left out). When that alone takes more
    // than half the period (the most a realtime step waits for a state), the far end
    // cannot keep 250 Hz on this host, its states come late by its own doing, and the
    // tracking says nothing about the rig: only the counting above is held then.
    let period_us = 4000.0;
    let peer_p50 = driver["step_us_p50"].as_f64().expect("driver step_us_p50");
    if peer_p50 > 0.5 * period_us {
        eprintln!(
            "realtime: RotorPy's own step p50 {peer_p50:.0} us > T/2 = {:.0} us here: \
             tracking not judged on this host",
            0.5 * period_us
        );
        return;
    }
    // The wait for the far end never runs past the plant's slot: the plant's misses stay
    // within what the host itself shows (judged only here: a far end that cannot keep
    // the rate keeps a CPU busy beside the rig, which the probe's FIFO loop never sees).
    judge_plant_misses(&run, "px4 realtime");
    // Realtime on a loaded machine: the far end paces itself on the rig's commands, a
    // late state is a STALE cycle. It must still track, looser than lockstep.
    assert!(err < 0.3, "final position error {err} m");
    assert!(iae < 2.0 * iae_sim, "IAE {iae} against rig sim {iae_sim}");
    assert!(fresh > 2000, "{link}");
}

/// The feasible spiral (the paper's spiral scaled to what a 0.5 kg vehicle can fly) in
/// lockstep against RotorPy, with and without its aerodynamics. Without them RotorPy's
/// vehicle is the rig's model, and the two flights must agree per channel within 20 % +
/// 0.1 (a mean error of 1 cm, or 0.01 rad, over the 10 s): what is left is RotorPy's
/// own (its integrator, and here its IMU noise, always on in its PX4 vehicle, in the rates
/// the bridge flies); over the ArduPilot bridge, with no noise, y differs by as much.
/// With them, the spiral's speed brings in the frame and rotor drag that the rig's model
/// leaves out, and the tracking error roughly doubles (measured: IAE sum 6.59 against
/// 3.45; the fixed point, flown mostly at rest, differs by 18 %): bounded at 2.5x.
#[test]
fn lockstep_feasible_spiral_against_rotorpy() {
    let Some((run, sim, _)) = fly("lockstep", "px4_spiral_no_aero", "spiral-feasible", false)
    else {
        return;
    };
    let (m, s) = (metrics(&run), metrics(&sim));
    for c in ["x", "y", "z", "psi"] {
        let (a, b) = (
            m["channels"][c]["iae"].as_f64().expect("iae"),
            s["channels"][c]["iae"].as_f64().expect("iae"),
        );
        eprintln!("spiral, no aero: IAE {c} {a:.4} vs rig sim {b:.4}");
        // Measured: x 2.63 / 2.57, y 0.99 / 0.84, z 0.057 / 0.007, psi 0.035 / 0.034.
        assert!(
            (a - b).abs() <= 0.2 * b + 0.1,
            "IAE {c}: {a} against rig sim {b}"
        );
    }
    let Some((run, sim, _)) = fly("lockstep", "px4_spiral", "spiral-feasible", true) else {
        return;
    };
    let (m, s) = (metrics(&run), metrics(&sim));
    let (iae, iae_sim) = (iae_sum(m), iae_sum(s));
    let link = &run["timing"]["plant"]["link"];
    eprintln!("spiral, aero: IAE {iae:.3} vs rig sim {iae_sim:.3}; link {link}");
    assert!(
        iae < 2.5 * iae_sim && iae > 0.95 * iae_sim,
        "IAE {iae} against rig sim {iae_sim}"
    );
    assert!(u(&link["fresh"]) > 2400, "{link}");
}

/// The simulator is killed mid-flight: its TCP connection closes, the bridge declares the
/// link lost at once, the mixer's failsafe engages (reason `link`) and the run fails,
/// naming the link, within a bounded time.
#[test]
fn killing_the_simulator_mid_flight_is_a_lost_link() {
    let Some(py) = ci_python("px4_kill") else {
        return;
    };
    let _g = serial();
    let dir = scratch("px4_kill");
    let out = dir.to_str().expect("utf-8 path");
    let port = free_tcp_port();
    let mut drv = driver(&py, port, 10.0, true);
    let addr = format!("tcp:127.0.0.1:{port}");
    let rig = spawn_rig(&px4_run(
        &addr,
        &[&["--accept-stale-steps"], &common(out, "fixed-point")],
    ));
    // Kill it once the flight is under way: RotorPy's import takes seconds, so wait for
    // the plant's first steps in its cycle log rather than for a fixed time.
    let cycles = |d: &Path| {
        std::fs::read_dir(d)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.path().join("plant.cycles").exists())
    };
    let start = Instant::now();
    while !cycles(&dir) {
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "the flight never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(2));
    drv.kill().expect("kill the simulator");
    let killed = Instant::now();
    let _ = drv.wait();
    let o = wait_output(rig, T);
    let took = killed.elapsed();
    let (r, t, _) = assert_link_lost(&o, "px4-mavlink tcp:127.0.0.1");
    let link = &r["timing"]["plant"]["link"];
    eprintln!("kill: failsafe at t = {t:.3} s, the run ended {took:?} after the kill; {link}");
    // The launcher ends the others after the plant; all of it well within seconds.
    assert!(took < Duration::from_secs(20), "took {took:?}");
}

/// The plant's deadline misses (a fraction of its cycles) are at most twice the host
/// probe's late fraction plus 0.2 %, the bound the e2e timing tests hold the rig to: the
/// probe measured in the same run, on the plant's CPU.
fn judge_plant_misses(run: &serde_json::Value, what: &str) {
    let host = &run["host"];
    let late = host["late_fraction"]
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: no host probe in the report"));
    let t = &run["timing"]["plant"];
    let misses = u(&t["deadline_misses"]) as f64 / u(&t["cycles_planned"]).max(1) as f64;
    let bound = 2.0 * late + 0.002;
    eprintln!(
        "{what}: plant misses {:.3} % against the host probe's late {:.3} % (bound {:.3} %)",
        100.0 * misses,
        100.0 * late,
        100.0 * bound
    );
    assert!(
        misses <= bound,
        "{what}: plant misses {misses} > bound {bound}"
    );
}

/// Lockstep at 1 kHz: one command per state. RotorPy takes one queued command per step;
/// it reports the steps that flew a command answering an older state (queued behind) and
/// the steps that got none within its 10 ms. No step flies a stale command while RotorPy
/// keeps its own schedule in the same run; when it misses its wait, the chain its queue
/// makes stays bounded.
#[test]
fn lockstep_at_1khz_flies_no_stale_command() {
    let what = "px4_lockstep_1khz";
    let Some(py) = ci_python(what) else {
        return;
    };
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let port = free_tcp_port();
    // Without its aerodynamics RotorPy's vehicle is the rig's model: the flight must end
    // where `rig sim`'s does.
    let drv = driver_with(&py, port, 4.0, false, &["--rate", "1000"]);
    let addr = format!("tcp:127.0.0.1:{port}");
    let run = rig_json(
        &px4_run(
            &addr,
            &[
                &["--mode", "lockstep", "--peer-wait-ms", "10"],
                &common_at(out, "fixed-point", "1000", "4"),
            ],
        ),
        T,
    );
    let d = driver_report(drv, Duration::from_secs(30));
    let link = &run["timing"]["plant"]["link"];
    eprintln!("{what}: driver {d}; link {link}");
    assert_eq!(u(&d["steps"]), 4001 + 8, "{d}");
    // Before: 2-24 % of the steps flew the command before (one late command queued put
    // every step after one behind). A command is now dropped once a newer state is here
    // or half RotorPy's 10 ms wait has passed. What is left starts where RotorPy's own
    // 10 ms wait ran out (`missed_commands`): the command it missed is queued, and it
    // reads it, and those after it, one step late, until its queue empties again (a
    // chain: beside two busy loops 6 misses made 50 stale steps, 8 made 56).
    // - RotorPy kept its schedule (its step under its wait at p99, no wait missed): no
    //   step may fly a stale command, and the link is whole.
    // - Otherwise the chains are RotorPy's queue, not the rig's answers: at most 5 % of
    //   the steps (the 2-24 % before would still fail it).
    let stale = u(&d["stale_commands"]);
    let missed = u(&d["missed_commands"]);
    let far_p99_us = d["step_us_p99"].as_f64().expect("step_us_p99");
    let judged = far_p99_us < 10_000.0 && missed == 0;
    if judged {
        assert_eq!(stale, 0, "stale steps with no wait missed: {d}; {link}");
        assert_eq!(u(&link["fresh"]), 4001, "{link}");
        assert_eq!(u(&link["missing"]), 0, "{link}");
    } else {
        eprintln!(
            "{what}: RotorPy missed its own 10 ms wait {missed} times (its step p99 {:.1} ms): {stale} stale steps",
            far_p99_us / 1000.0
        );
        assert!(
            stale * 20 <= 4009,
            "{stale} steps flew a stale command: {d}; {link}"
        );
    }
    // 4 s do not reach the target: the flight ends where `rig sim` ends, within 0.1 m.
    let sim = rig_json(
        &[&["sim"][..], &common_at(out, "fixed-point", "1000", "4")].concat(),
        T,
    );
    let (e, e_sim) = (
        pos_error(metrics(&run), [10.0, 5.0, 3.0]),
        pos_error(metrics(&sim), [10.0, 5.0, 3.0]),
    );
    // A starved far end flew some steps on stale commands: the flight stays sane.
    let bound = if judged { 0.1 } else { 0.5 };
    assert!(
        (e - e_sim).abs() < bound,
        "final position error {e} m against rig sim {e_sim} m"
    );
}

/// A simulator that holds its first state 3 s after the rig's HEARTBEAT (longer than the
/// launcher's hang bound, 1 s in lockstep): the plant's heartbeat goes on while it
/// waits, the flight runs to its end with no fault, and the report says how long the
/// first state took.
#[test]
fn a_simulator_slow_to_send_its_first_state_flies_to_the_end() {
    let what = "px4_first_state_3s";
    let Some(py) = ci_python(what) else {
        return;
    };
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let port = free_tcp_port();
    let drv = driver_with(
        &py,
        port,
        2.0,
        true,
        &["--rate", "250", "--first-state-delay", "3"],
    );
    let addr = format!("tcp:127.0.0.1:{port}");
    let run = rig_json(
        &px4_run(
            &addr,
            &[
                &["--mode", "lockstep"],
                &common_at(out, "fixed-point", "250", "2"),
            ],
        ),
        T,
    );
    let d = driver_report(drv, Duration::from_secs(30));
    let link = &run["timing"]["plant"]["link"];
    eprintln!("{what}: driver {d}; link {link}; faults {}", run["faults"]);
    assert!(
        run["faults"].as_array().is_none_or(|f| f.is_empty()),
        "{}",
        run["faults"]
    );
    assert_eq!(u(&link["fresh"]), 501, "{link}");
    let first = u(&link["first_state_us"]);
    assert!(
        (2_900_000..20_000_000).contains(&first),
        "first_state_us {first}"
    );
}

/// Realtime at 1 kHz against RotorPy, whose own step takes milliseconds: its round trip,
/// timed before cycle 0, does not fit the plant's slot (333 us), and the run is refused
/// before it flies, naming the round trip, the slot and the rate that would fit.
#[test]
fn a_far_end_too_slow_for_the_slot_is_refused_before_it_flies() {
    let what = "px4_refused";
    let Some(py) = ci_python(what) else {
        return;
    };
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let port = free_tcp_port();
    let drv = driver_with(
        &py,
        port,
        2.0,
        true,
        &["--rate", "1000", "--idle-exit", "1"],
    );
    let addr = format!("tcp:127.0.0.1:{port}");
    let o = rig(
        &px4_run(
            &addr,
            &[
                &["--mode", "realtime"],
                &common_at(out, "fixed-point", "1000", "2"),
            ],
        ),
        T,
    );
    let d = driver_report(drv, Duration::from_secs(30));
    eprintln!("{what}: exit {:?}; driver {d}; stderr {}", o.code, o.stderr);
    assert_ne!(o.code, Some(0), "the run flew: {}", o.stdout);
    let all = format!("{}{}", o.stdout, o.stderr);
    for s in [
        "round trip p90",
        "plant's slot 0.33 ms",
        "1000 Hz",
        "Fits at <=",
        "--accept-stale-steps",
    ] {
        assert!(all.contains(s), "`{s}` not in the output: {all}");
    }
}
