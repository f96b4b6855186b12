//! The PX4 MAVLink bridge flown against RotorPy's PX4 vehicle
//! (`rotorpy.vehicles.px4_multirotor.PX4Multirotor`, unchanged, driven by
//! `tests/python/rotorpy_px4.py`): lockstep and realtime at 250 Hz, fixed point.
//!
//! The airframe is the `rotorpy-hummingbird` preset: RotorPy's hummingbird parameters with
//! its own rotor order, positions and spins, so RotorPy's rotor i is the rig's motor i
//! (the default `[bridge] channels`) and RotorPy's vehicle is flown exactly as it ships.

use quadrig_e2e::{
    assert_link_lost, ci_python, free_tcp_port, rig_json, scratch, serial, spawn_rig, u,
    wait_output,
};
use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

fn driver(py: &Path, port: u16, seconds: f64, aero: bool) -> Child {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/rotorpy_px4.py");
    Command::new(py)
        .arg(script)
        .args(["--port", &port.to_string(), "--rate", "250"])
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
    vec![
        "--rate",
        "250",
        "--scenario",
        scenario,
        "--airframe",
        "rotorpy-hummingbird",
        "--duration",
        "10",
        "--json",
        "--out",
        out,
    ]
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
    let py = ci_python(what)?;
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let sim = rig_json(&[&["sim"][..], &common(out, scenario)].concat(), T);
    let port = free_tcp_port();
    let drv = driver(&py, port, 10.0, aero);
    let addr = format!("tcp:127.0.0.1:{port}");
    let run = rig_json(
        &[
            &[
                "run",
                "--plant",
                "px4-mavlink",
                "--plant-addr",
                &addr,
                "--mode",
                mode,
            ][..],
            &common(out, scenario),
        ]
        .concat(),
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
    let rig = spawn_rig(
        &[
            &["run", "--plant", "px4-mavlink", "--plant-addr", &addr][..],
            &common(out, "fixed-point"),
        ]
        .concat(),
    );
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
