//! The ArduPilot JSON bridge flown against RotorPy's physics (`tests/python/rotorpy_json.py`
//! around RotorPy 3.0's `Multirotor`, hummingbird parameters): lockstep and realtime
//! flights that track, re-sends when the physics drops packets, a physics reset survived,
//! and the servo packet's bytes as both ends read them.
//!
//! The rig flies the `rotorpy-hummingbird` preset (RotorPy's mass, inertia, thrust and
//! yaw coefficients, rotor positions and spins in RotorPy's order, motor limit and lag),
//! so rig motor i is RotorPy rotor i (identity `[bridge] channels`). RotorPy's
//! aerodynamics (parasitic drag, rotor drag, translational lift), which the preset does
//! not model, are off (`--no-aero`) where a flight is compared with `rig sim`.

use quadrig_bridge::ardupilot::{decode_state, encode_servo, ServoPacket};
use quadrig_e2e::{assert_loops_clean, ci_python, free_udp_port, rig, scratch, serial, Output};
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/rotorpy_json.py")
}

/// A free UDP port on loopback (bound and released).
/// The physics, started and waited for (its "listening" line, at most 90 s: importing
/// RotorPy is slow on a loaded machine). Killed on drop.
struct Physics {
    child: Child,
    stderr: std::sync::mpsc::Receiver<String>,
}

impl Physics {
    fn start(py: &Path, port: u16, extra: &[&str]) -> Physics {
        let mut child = Command::new(py)
            .arg(script())
            .args(["--port", &port.to_string(), "--idle", "5"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start the physics script");
        let err = child.stderr.take().expect("piped stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let end = Instant::now() + Duration::from_secs(90);
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(l) if l.contains("listening") => break,
                Ok(_) => continue,
                Err(e) => {
                    let _ = child.kill();
                    panic!("the physics did not start within 90 s: {e}");
                }
            }
        }
        Physics { child, stderr: rx }
    }

    /// Its stderr so far (and until it exits, at most `wait`).
    fn finish(mut self, wait: Duration) -> String {
        let end = Instant::now() + wait;
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.stderr.try_iter().collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Physics {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The bridge's counters: the `link` object (with its `backend`) in the run's report.
fn link_stats(report: &serde_json::Value) -> serde_json::Value {
    fn find(v: &serde_json::Value) -> Option<&serde_json::Value> {
        match v {
            serde_json::Value::Object(m) => m
                .get("link")
                .filter(|l| l.get("backend").is_some())
                .or_else(|| m.values().find_map(find)),
            serde_json::Value::Array(a) => a.iter().find_map(find),
            _ => None,
        }
    }
    let link = find(report).unwrap_or_else(|| panic!("no link counters in {report}"));
    assert!(
        link["backend"]
            .as_str()
            .is_some_and(|b| b.starts_with("ardupilot-json udp:127.0.0.1:")),
        "{link}"
    );
    link.clone()
}

fn fly(port: u16, out: &Path, mode: &str, extra: &[&str]) -> Output {
    fly_scenario(port, out, mode, "fixed-point", extra)
}

fn fly_scenario(port: u16, out: &Path, mode: &str, scenario: &str, extra: &[&str]) -> Output {
    let addr = format!("127.0.0.1:{port}");
    let out = out.to_string_lossy();
    let mut args = vec![
        "run",
        "--plant",
        "ardupilot-json",
        "--plant-addr",
        &addr,
        "--mode",
        mode,
        "--rate",
        "250",
        "--scenario",
        scenario,
        "--duration",
        "6",
        "--airframe",
        "rotorpy-hummingbird",
        "--json",
        "--no-plots",
        "--out",
        &out,
    ];
    args.extend_from_slice(extra);
    rig(&args, Duration::from_secs(240))
}

fn pos_error(report: &serde_json::Value) -> f64 {
    let pos = &report["final_state"]["pos"];
    let target = [10.0, 5.0, 3.0];
    (0..3)
        .map(|i| (pos[i].as_f64().expect("final position") - target[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn iae(report: &serde_json::Value, ch: &str) -> f64 {
    report["channels"][ch]["iae"].as_f64().expect("iae")
}

fn sim_reference(out: &Path) -> serde_json::Value {
    sim_scenario(out, "fixed-point")
}

fn sim_scenario(out: &Path, scenario: &str) -> serde_json::Value {
    let out = out.to_string_lossy();
    rig(
        &[
            "sim",
            "--scenario",
            scenario,
            "--rate",
            "250",
            "--duration",
            "6",
            "--airframe",
            "rotorpy-hummingbird",
            "--json",
            "--no-plots",
            "--out",
            &out,
        ],
        Duration::from_secs(120),
    )
    .ok_json("rig sim on the RotorPy hummingbird")
}

/// The bytes each end reads: a packet encoded here is logged by the physics with the
/// documented fields (magic at 0, frame_rate at 2, frame_count at 4, pwm[16] from 8),
/// its reply decodes here, a re-sent frame gets the same reply without a step, and the
/// next frame steps the physics by 1 / frame_rate.
#[test]
fn servo_bytes_and_replies_as_both_ends_read_them() {
    let _g = serial();
    let Some(py) = ci_python("servo_bytes_and_replies_as_both_ends_read_them") else {
        return;
    };
    let dir = scratch("ardupilot-bytes");
    let log = dir.join("packets.jsonl");
    let port = free_udp_port();
    let physics = Physics::start(&py, port, &["--log", &log.to_string_lossy()]);
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.connect(("127.0.0.1", port)).expect("connect");
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut pwm = [1000u16; 16];
    pwm[0] = 1500;
    pwm[1] = 1501;
    pwm[2] = 1502;
    pwm[3] = 1503;
    pwm[15] = 1999;
    let mut buf = [0u8; 4096];
    let mut exchange = |frame_count: u32| {
        let pkt = ServoPacket {
            frame_rate: 250,
            frame_count,
            pwm,
        };
        let bytes = encode_servo(&pkt);
        sock.send(&bytes).expect("send");
        let n = sock.recv(&mut buf).expect("a reply within 10 s");
        (bytes, decode_state(&buf[..n]).expect("the reply decodes"))
    };
    let (bytes, first) = exchange(7);
    let (_, again) = exchange(7);
    let (_, next) = exchange(8);
    assert_eq!(
        first.timestamp, 0.0,
        "the first packet gets the initial state"
    );
    assert_eq!(again, first, "a re-sent frame gets the same reply");
    assert!((next.timestamp - 0.004).abs() < 1e-12, "{}", next.timestamp);
    assert_eq!(first.position, [0.0; 3]);
    drop(physics);
    let text = std::fs::read_to_string(&log).expect("packet log");
    let rec: serde_json::Value =
        serde_json::from_str(text.lines().next().expect("one packet logged")).expect("json");
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(rec["raw"], hex.as_str());
    assert_eq!(bytes.len(), 40);
    assert_eq!(rec["magic"], 18458);
    assert_eq!(rec["frame_rate"], 250);
    assert_eq!(rec["frame_count"], 7);
    let logged: Vec<u64> = rec["pwm"]
        .as_array()
        .expect("pwm")
        .iter()
        .map(|v| v.as_u64().expect("u16"))
        .collect();
    assert_eq!(
        logged,
        pwm.iter().map(|p| u64::from(*p)).collect::<Vec<_>>()
    );
    // The offsets themselves, read from the bytes: little-endian magic, rate, count, pwm.
    assert_eq!(&bytes[0..2], &[0x1a, 0x48]);
    assert_eq!(&bytes[2..4], &[250, 0]);
    assert_eq!(&bytes[4..8], &[7, 0, 0, 0]);
    assert_eq!(&bytes[8..10], &1500u16.to_le_bytes());
    assert_eq!(&bytes[38..40], &1999u16.to_le_bytes());
}

/// Lockstep at 250 Hz against RotorPy without its aerodynamics: the physics the rig's own
/// simulator models, so the flight matches `rig sim` on the same airframe.
///
/// Measured (fixed-point, 6 s, 250 Hz, `rotorpy-hummingbird`): `rig sim` IAE x 15.783,
/// y 9.824, z 3.541, psi 0.242, final error 0.003 m; over the bridge x 16.403, y 9.940,
/// z 3.380, psi 0.248 (+4 %, +1 %, -5 %, +3 %), final error 0.004 m, 1501 fresh replies,
/// no re-sends, round trip p50 0.9 ms, p99 6.3 ms (a loaded 2-core machine). With
/// RotorPy's aerodynamics on (drag the controller does not model): x 18.724, y 11.115,
/// z 4.448, psi 0.253, final error 0.083 m.
/// Tolerance: each channel within 10 % of `rig sim`.
#[test]
fn lockstep_flight_matches_rig_sim() {
    let _g = serial();
    let Some(py) = ci_python("lockstep_flight_matches_rig_sim") else {
        return;
    };
    let dir = scratch("ardupilot-lockstep");
    let sim = sim_reference(&dir);
    let port = free_udp_port();
    let physics = Physics::start(&py, port, &["--no-aero"]);
    let out = fly(port, &dir, "lockstep", &[]);
    let report = out.ok_json("rig run over ardupilot-json, lockstep");
    let m = &report["metrics"];
    let err = pos_error(m);
    assert!(err < 0.1, "final position error {err} m");
    for ch in ["x", "y", "z", "psi"] {
        let (a, b) = (iae(m, ch), iae(&sim, ch));
        assert!(
            (a - b).abs() <= 0.10 * b,
            "IAE {ch}: bridge {a:.3} vs rig sim {b:.3} (more than 10 % apart)"
        );
    }
    let link = link_stats(&report);
    assert_eq!(link["fresh"], 1501, "{link}");
    assert_eq!(link["bad"], 0, "{link}");
    assert_eq!(link["lost"], 0, "{link}");
    assert_loops_clean(&report, "ardupilot-json, lockstep");
    let log = physics.finish(Duration::from_secs(10));
    // 1500 steps of the flight, the 8 disarmed start-up exchanges and the disarmed one at
    // its end.
    assert!(log.contains("1509 steps"), "physics log: {log}");
}

/// The feasible spiral in lockstep against RotorPy without its aerodynamics: each
/// channel's IAE within 20 % + 0.1 of `rig sim`'s on the same airframe (as over the PX4
/// bridge; the small z and psi errors are at the level of the integrator's differences).
/// Measured (6 s): x 2.619 / 2.565, y 0.980 / 0.840, z 0.054 / 0.007, psi 0.036 / 0.032.
#[test]
fn lockstep_feasible_spiral_matches_rig_sim() {
    let _g = serial();
    let Some(py) = ci_python("lockstep_feasible_spiral_matches_rig_sim") else {
        return;
    };
    let dir = scratch("ardupilot-spiral");
    let sim = sim_scenario(&dir, "spiral-feasible");
    let port = free_udp_port();
    let physics = Physics::start(&py, port, &["--no-aero"]);
    let out = fly_scenario(port, &dir, "lockstep", "spiral-feasible", &[]);
    let report = out.ok_json("rig run over ardupilot-json, lockstep spiral");
    let m = &report["metrics"];
    for ch in ["x", "y", "z", "psi"] {
        let (a, b) = (iae(m, ch), iae(&sim, ch));
        eprintln!("ardupilot spiral, no aero: IAE {ch} {a:.4} vs rig sim {b:.4}");
        assert!(
            (a - b).abs() <= 0.2 * b + 0.1,
            "IAE {ch}: bridge {a:.3} vs rig sim {b:.3}"
        );
    }
    let link = link_stats(&report);
    assert_eq!(link["fresh"], 1501, "{link}");
    assert_eq!(link["bad"], 0, "{link}");
    drop(physics);
}

/// Realtime at 250 Hz (step timeout 3 ms) with RotorPy's aerodynamics on: the flight
/// tracks. Measured: final error 0.084 m, IAE x 18.702, y 11.146, z 4.431, psi 0.254,
/// 1500 of 1501 steps fresh (one reply later than 3 ms; an earlier run under heavier load:
/// 1492), no re-sends, no lost link, round trip p50 1.1 ms, p99 4.1 ms.
#[test]
fn realtime_flight_tracks() {
    let _g = serial();
    let Some(py) = ci_python("realtime_flight_tracks") else {
        return;
    };
    let dir = scratch("ardupilot-realtime");
    let port = free_udp_port();
    let physics = Physics::start(&py, port, &[]);
    let out = fly(
        port,
        &dir,
        "realtime",
        &["--step-timeout-ms", "3", "--accept-stale-steps"],
    );
    let report = out.ok_json("rig run over ardupilot-json, realtime");
    let log = physics.finish(Duration::from_secs(10));
    let err = pos_error(&report["metrics"]);
    let link = link_stats(&report);
    eprintln!("ardupilot realtime: final error {err:.3} m, link {link}; physics: {log}");
    assert_eq!(link["lost"], 0, "{link}");
    assert_eq!(link["resent"], 0, "realtime never re-sends: {link}");
    // The far end is judged in the same run, as over the PX4 bridge: RotorPy's own compute
    // per step. When that alone takes more than half the period, it cannot keep 250 Hz on
    // this host, its replies come late by its own doing, and the tracking says nothing
    // about the rig: only the counting above is held then.
    let period_us = 4000.0;
    let peer_p50 = count_in(&log, "step_us_p50") as f64;
    if peer_p50 > 0.5 * period_us {
        eprintln!(
            "ardupilot realtime: RotorPy's own step p50 {peer_p50:.0} us > T/2 = {:.0} us \
             here: tracking not judged on this host",
            0.5 * period_us
        );
        return;
    }
    assert!(err < 0.2, "final position error {err} m");
    let fresh = link["fresh"].as_u64().expect("fresh");
    assert!(
        fresh >= 1400,
        "only {fresh} of 1501 steps got a fresh state: {link}"
    );
}

/// The count the physics log gives before ` WORD` (`... 30 dropped, 31 garbage ...`).
fn count_in(log: &str, word: &str) -> u64 {
    log.split(&format!(" {word}"))
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no `{word}` count in the physics log: {log}"))
}

/// The physics ignores every 50th packet and sends every 40th reply truncated first: each
/// drop is re-sent after the step timeout, each truncated reply counted bad, and the
/// flight goes on as if nothing happened (lockstep: the same physics steps). Measured: 30
/// drops, 30 re-sends, IAE and final state identical to the flight without drops.
#[test]
fn dropped_packets_are_resent() {
    let _g = serial();
    let Some(py) = ci_python("dropped_packets_are_resent") else {
        return;
    };
    let dir = scratch("ardupilot-drops");
    let port = free_udp_port();
    let physics = Physics::start(
        &py,
        port,
        &["--no-aero", "--drop-every", "50", "--garbage-every", "40"],
    );
    let out = fly(port, &dir, "lockstep", &["--step-timeout-ms", "10"]);
    let report = out.ok_json("rig run over ardupilot-json with drops");
    let err = pos_error(&report["metrics"]);
    assert!(err < 0.1, "final position error {err} m");
    let link = link_stats(&report);
    let log = physics.finish(Duration::from_secs(10));
    let dropped: u64 = count_in(&log, "dropped");
    assert!(dropped >= 25, "physics dropped only {dropped}: {log}");
    // Every drop costs one re-send (a handshake packet dropped is re-sent uncounted); a
    // reply merely later than the step timeout is re-sent as well, and its second reply
    // is then a duplicate.
    let resent = link["resent"].as_u64().expect("resent");
    let duplicate = link["duplicate"].as_u64().expect("duplicate");
    assert!(
        resent + 1 >= dropped && resent <= dropped + duplicate,
        "resent {resent} for {dropped} drops: {link}"
    );
    assert_eq!(link["fresh"], 1501, "{link}");
    assert_eq!(link["lost"], 0, "{link}");
    // Every truncated datagram is counted bad and dropped; the whole reply after it is used.
    let garbage: u64 = count_in(&log, "garbage");
    assert!(
        garbage >= 30,
        "physics sent only {garbage} truncated replies: {log}"
    );
    // (The reply to the disarmed packet at the end is not read: one may go uncounted.)
    let bad = link["bad"].as_u64().expect("bad");
    assert!(
        bad <= garbage && bad + 1 >= garbage,
        "bad {bad} for {garbage} truncated: {link}"
    );
}

/// The physics restarts its time (and the vehicle, on the ground at the origin) at 2 s:
/// the bridge counts one reset, takes the new state, and the rig flies on to the end.
#[test]
fn physics_reset_is_counted_and_survived() {
    let _g = serial();
    let Some(py) = ci_python("physics_reset_is_counted_and_survived") else {
        return;
    };
    let dir = scratch("ardupilot-reset");
    let port = free_udp_port();
    let _physics = Physics::start(&py, port, &["--no-aero", "--reset-at", "2.0"]);
    let out = fly(port, &dir, "lockstep", &[]);
    let report = out.ok_json("rig run over ardupilot-json with a physics reset");
    let link = link_stats(&report);
    assert_eq!(link["resets"], 1, "{link}");
    assert_eq!(link["fresh"], 1501, "{link}");
    assert_eq!(link["lost"], 0, "{link}");
    // Measured: the vehicle is back on the ground at 2 s and reaches the target again
    // (final error 0.302 m at 6 s; IAE x 30.217, y 18.186, z 6.422, psi 0.505).
    let err = pos_error(&report["metrics"]);
    assert!(err < 0.6, "final position error {err} m after the reset");
}
