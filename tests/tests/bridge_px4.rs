//! The PX4 MAVLink bridge flown against RotorPy's PX4 vehicle
//! (`rotorpy.vehicles.px4_multirotor.PX4Multirotor`, unchanged, driven by
//! `tests/python/rotorpy_px4.py`): lockstep and realtime at 250 Hz, fixed point.
//!
//! The airframe is the `rotorpy-hummingbird` preset: RotorPy's hummingbird parameters with
//! its own rotor order, positions and spins, so RotorPy's rotor i is the rig's motor i
//! (the default `[bridge] channels`) and RotorPy's vehicle is flown exactly as it ships.

use quadrig_e2e::{ci_python, rig_json, scratch, serial, u};
use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(180);

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn driver(py: &Path, port: u16, seconds: f64) -> Child {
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

fn common(out: &str) -> Vec<&str> {
    vec![
        "--rate",
        "250",
        "--scenario",
        "fixed-point",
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

fn fly(mode: &str, what: &str) -> Option<(serde_json::Value, serde_json::Value)> {
    let py = ci_python(what)?;
    let _g = serial();
    let dir = scratch(what);
    let out = dir.to_str().expect("utf-8 path");
    let sim = rig_json(&[&["sim"][..], &common(out)].concat(), T);
    let port = free_port();
    let drv = driver(&py, port, 10.0);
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
            &common(out),
        ]
        .concat(),
        T,
    );
    let d = driver_report(drv, Duration::from_secs(30));
    eprintln!("{what}: driver {d}");
    Some((run, sim))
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
    let Some((run, sim)) = fly("lockstep", "px4_lockstep") else {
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
    let Some((run, sim)) = fly("realtime", "px4_realtime") else {
        return;
    };
    let (m, s) = (metrics(&run), metrics(&sim));
    let err = pos_error(m, [10.0, 5.0, 3.0]);
    let (iae, iae_sim) = (iae_sum(m), iae_sum(s));
    let link = &run["timing"]["plant"]["link"];
    eprintln!(
        "realtime: final error {err:.3} m, IAE {iae:.2} vs rig sim {iae_sim:.2}, link {link}"
    );
    // Realtime on a loaded machine: the far end paces itself on the rig's commands, a
    // late state is a STALE cycle. It must still track, looser than lockstep.
    assert!(err < 0.3, "final position error {err} m");
    assert!(iae < 2.0 * iae_sim, "IAE {iae} against rig sim {iae_sim}");
    let (fresh, missing) = (u(&link["fresh"]), u(&link["missing"]));
    assert_eq!(fresh + missing, 2501, "every cycle counted once: {link}");
    assert!(fresh > 2000, "{link}");
}
