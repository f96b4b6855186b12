//! The native protocol end to end: `rig run --plant native` against the Python reference
//! vehicle (`tests/python/native_client.py`, RotorPy's hummingbird) in lockstep and, with
//! lost answers, in realtime; and the round trip on loopback against the Rust simulator
//! server (`bridge::native::serve`), with its bytes per frame. The bit-identical flight
//! through `plant-native-sim` is in `e2e.rs` (`udp_bridge_backend_flies_bit_identical_to_sim`).

use quadrig::config::RunConfig;
use quadrig::node::{PlantBackend, PlantNode};
use quadrig::telemetry::TelemetryRow;
use quadrig_bridge::native::{serve, wire, NativeBridge, ServeOptions};
use quadrig_bridge::{BridgeOptions, LinkKey};
use quadrig_e2e::{
    assert_link_lost, ci_python, link_key_file, listening_address, rig, rig_json, scratch, serial,
    telemetry_of, u,
};
use quadrig_msg::{flags, MotorCmd};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(120);

/// The Python vehicle with the link key of `dir` ([`link_key_file`]), started and its
/// address read (bounded).
fn start_client(py: &Path, dir: &Path, extra: &[&str]) -> (Child, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/native_client.py");
    let mut c = Command::new(py)
        .arg(script)
        .args(["--listen", "127.0.0.1:0", "--idle-timeout", "30"])
        .arg("--link-key-file")
        .arg(dir.join("link.key"))
        .args(extra)
        .stdout(Stdio::piped())
        .spawn()
        .expect("start native_client.py");
    let addr = listening_address(&mut c, "native_client.py");
    (c, addr)
}

fn stop(mut c: Child) {
    let _ = c.kill();
    let start = Instant::now();
    while c.try_wait().expect("wait").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "client did not exit"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A flight of `rotorpy-hummingbird` (RotorPy's hummingbird in the rig's terms) against
/// the vehicle at `addr`, with the link key of `dir`: the rig's output, exit status not
/// judged.
fn flight_output(dir: &Path, addr: &str, mode: &str, extra: &[&str]) -> quadrig_e2e::Output {
    let o = dir.display().to_string();
    let key = dir.join("link.key").display().to_string();
    let mut args = vec![
        "run",
        "--link-key-file",
        &key,
        "--plant",
        "native",
        "--plant-addr",
        addr,
        "--mode",
        mode,
        "--rate",
        "250",
        "--duration",
        "4",
        "--scenario",
        "fixed-point",
        "--airframe",
        "rotorpy-hummingbird",
        "--json",
        "--out",
        &o,
    ];
    args.extend_from_slice(extra);
    rig(&args, T)
}

/// [`flight_output`] that must succeed: the report and the plant's link counters.
fn flight(
    dir: &Path,
    addr: &str,
    mode: &str,
    extra: &[&str],
) -> (serde_json::Value, serde_json::Value) {
    let r = flight_output(dir, addr, mode, extra).ok_json("rig run --plant native");
    let link = r["timing"]["plant"]["link"].clone();
    assert!(link.is_object(), "no link counters in the report: {r}");
    (r, link)
}

/// The same flight in the rig's own simulator.
fn sim(dir: &Path) -> Vec<TelemetryRow> {
    let o = dir.display().to_string();
    let r = rig_json(
        &[
            "sim",
            "--rate",
            "250",
            "--duration",
            "4",
            "--scenario",
            "fixed-point",
            "--airframe",
            "rotorpy-hummingbird",
            "--json",
            "--out",
            &o,
        ],
        T,
    );
    telemetry_of(&r)
}

/// Largest distance between the two flights' positions, m, and the final distance to the
/// target of each.
fn compare(a: &[TelemetryRow], b: &[TelemetryRow]) -> (f64, f64, f64) {
    let d = |p: [f64; 3], q: [f64; 3]| {
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
    };
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| d(x.pos, y.pos))
        .fold(0.0, f64::max);
    let (la, lb) = (a.last().expect("rows"), b.last().expect("rows"));
    (worst, d(la.pos, la.pos_ref), d(lb.pos, lb.pos_ref))
}

fn stale(rows: &[TelemetryRow]) -> usize {
    rows.iter().filter(|r| r.flags & flags::STALE != 0).count()
}

#[test]
fn rotorpy_vehicle_flies_fixed_point_in_lockstep() {
    let _g = serial();
    let Some(py) = ci_python("native bridge against RotorPy") else {
        return;
    };
    let dir = scratch("native-rotorpy-lockstep");
    link_key_file(&dir);
    let (client, addr) = start_client(&py, &dir, &[]);
    let (r, link) = flight(&dir, &addr, "lockstep", &[]);
    stop(client);
    eprintln!("link: {link}");
    assert_eq!(
        (u(&link["fresh"]), u(&link["missing"]), u(&link["bad"])),
        (1001, 0, 0),
        "{link}"
    );
    assert_eq!(r["complete"], true, "{r}");
    let rows = telemetry_of(&r);
    assert_eq!(rows.len(), 1000);
    assert_eq!(stale(&rows), 0, "lockstep on loopback lost states");
    let s = sim(&dir);
    let (worst, end, end_sim) = compare(&rows, &s);
    let start = {
        let f = &rows[0];
        (0..3)
            .map(|i| (f.pos[i] - f.pos_ref[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    eprintln!(
        "RotorPy lockstep: max |p - p_sim| {worst:.3} m; distance to the reference {start:.2} m at \
         start, {end:.3} m at 4 s (rig sim {end_sim:.3} m)"
    );
    assert!(rows.iter().all(|r| r.pos.iter().all(|v| v.is_finite())));
    assert!(worst < 0.5, "RotorPy and the rig's model part by {worst} m");
    assert!(
        end < 0.6 * start,
        "did not close on the target: {end} of {start} m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lost_answers_in_realtime_are_counted_and_the_flight_still_tracks() {
    let _g = serial();
    let Some(py) = ci_python("native bridge against RotorPy, lossy") else {
        return;
    };
    let dir = scratch("native-rotorpy-drop");
    link_key_file(&dir);
    let (client, addr) = start_client(&py, &dir, &["--drop-every", "10"]);
    // The Python vehicle answers within a few ms, its HMAC included: the plant gets most
    // of the 4 ms period as its slot (the controller and mixer run in the last quarter),
    // so that an answer is missing because it was dropped, not because the slot was short.
    let (r, link) = flight(
        &dir,
        &addr,
        "realtime",
        &[
            "--step-timeout-ms",
            "2",
            "--phases",
            "0.75,0.875",
            "--accept-stale-steps",
        ],
    );
    stop(client);
    assert_eq!(r["complete"], true, "{r}");
    let rows = telemetry_of(&r);
    let n = u(&link["missing"]);
    assert_eq!(u(&link["fresh"]) + n, 1001, "{link}");
    assert!(
        // The link also counts the step to x_N, which has no telemetry row.
        stale(&rows) as u64 + 1 >= n,
        "every missing state is flagged STALE: {} rows STALE, {n} missing; {link}",
        stale(&rows)
    );
    let s = sim(&dir);
    let (worst, end, end_sim) = compare(&rows, &s);
    eprintln!(
        "RotorPy realtime, every 10th answer lost: {n} of 1001 states missing ({} rows \
         STALE); max |p - p_sim| {worst:.3} m; {end:.3} m from target at 4 s (rig sim \
         {end_sim:.3} m); link {link}",
        stale(&rows)
    );
    // 1 in 10 answers lost: 100 of 1000 (answers later than 2 ms on a busy host add theirs).
    assert!((100..=300).contains(&n), "{n} missing states");
    assert!(
        worst < 0.5,
        "lossy flight parts from the model by {worst} m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn loopback_round_trip_against_the_rust_server() {
    let _g = serial();
    let cfg = RunConfig::defaults(quadrig::model::Airframe::hummingbird());
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = sock.local_addr().expect("addr").to_string();
    let c2 = cfg.clone();
    let key = LinkKey::generate().expect("key");
    let server = std::thread::spawn(move || {
        let o = ServeOptions {
            idle: Duration::from_millis(500),
            session_timeout: Duration::from_secs(5),
            key: Some(key),
        };
        serve(&sock, || PlantNode::new(&c2), &o).expect("serve")
    });
    let opts = BridgeOptions {
        connect_timeout: Duration::from_secs(5),
        key: Some(key),
        ..Default::default()
    };
    let mut b = NativeBridge::connect(&addr, &cfg, &opts).expect("connect");
    b.begin(&quadrig::node::Flight::lockstep(4_000_000), &mut || true)
        .expect("begin");
    let mut sim = PlantNode::new(&cfg);
    let cmd = MotorCmd {
        omega: [400.0, 410.0, 420.0, 430.0],
        ..Default::default()
    };
    let mut rtt = Vec::new();
    for k in 0..2000 {
        let c = (k > 0).then_some(&cmd);
        let t = Instant::now();
        let got = b.step(c).expect("step");
        rtt.push(t.elapsed().as_secs_f64() * 1e6);
        let want = sim.step(c);
        assert_eq!(
            got.pos.map(f64::to_bits),
            want.pos.map(f64::to_bits),
            "cycle {k}"
        );
        assert_eq!(got.euler.map(f64::to_bits), want.euler.map(f64::to_bits));
        assert_eq!(got.flags & flags::STALE, 0);
    }
    let link = b.link().expect("link stats");
    assert_eq!((link.fresh, link.missing, link.bad), (2000, 0, 0));
    drop(b);
    let served = server.join().expect("server thread");
    // The flight's 2000 and the 8 start-up exchanges (INITIAL: answered, not stepped).
    assert_eq!(
        (served.commands, served.sessions, served.unauthenticated),
        (2000 + quadrig_bridge::SETUP_EXCHANGES as u64, 1, 0)
    );
    rtt.sort_by(f64::total_cmp);
    let p = |q: f64| rtt[((rtt.len() - 1) as f64 * q) as usize];
    eprintln!(
        "loopback round trip (COMMAND {} B out, STATE {} B back): p50 {:.1} us, p99 {:.1} us, \
         max {:.1} us; HELLO {} B, HELLO_ACK {} B, BYE {} B",
        wire::COMMAND_LEN,
        wire::STATE_LEN,
        p(0.5),
        p(0.99),
        p(1.0),
        wire::HELLO_LEN,
        wire::HELLO_ACK_LEN,
        wire::BYE_LEN
    );
    assert!(p(0.5) < 5_000.0, "median round trip {} us", p(0.5));
}

/// The vehicle goes silent 2 s into a realtime flight (its process lives on: a radio
/// link lost, not a crash). The bridge holds the newest state, flags the link lost after
/// `--link-timeout-ms`, the mixer's failsafe engages with reason `link`, and the plant ends
/// the run a few periods later: exit non-zero, and the error names the link.
#[test]
fn a_silent_vehicle_is_a_lost_link_the_failsafe_engages_and_the_run_fails_naming_it() {
    let _g = serial();
    let Some(py) = ci_python("native bridge link loss") else {
        return;
    };
    let dir = scratch("native-link-loss");
    link_key_file(&dir);
    let (client, addr) = start_client(&py, &dir, &["--stop-after", "2"]);
    let o = flight_output(
        &dir,
        &addr,
        "realtime",
        &["--link-timeout-ms", "200", "--accept-stale-steps"],
    );
    stop(client);
    let (r, t, reason) = assert_link_lost(&o, "native udp:");
    let link = &r["timing"]["plant"]["link"];
    // Bounded: the vehicle goes silent 2 s into the flight (500 periods at 250 Hz); 200 ms
    // of silence is 50 periods before LINK_LOST, then stale_periods + 2 = 5 more under
    // the failsafe; a few more for host stalls. Before the silence, a step whose answer
    // comes later than its wait (half a period) is missing too, so the bound is on the
    // steps flown (each one fresh or missing), not on the missing ones.
    let missing = u(&link["missing"]);
    let steps = u(&link["fresh"]) + missing;
    assert!(missing >= 1, "no missing step: {link}");
    assert!(
        steps <= 500 + 50 + 5 + 10,
        "{steps} steps flown, {missing} missing: {link}"
    );
    eprintln!("link loss: failsafe entered at t = {t:.3} s, {missing} missing steps; {link}");
    // Silent from 2.0 s, lost 0.2 s later: the failsafe entered then for the link, or
    // before it for another reason (commands gone stale on a starved host).
    if reason == "link" {
        assert!(t > 1.5 && t < 4.0, "failsafe entered at t = {t} s");
    } else {
        assert!(
            t < 2.2 + 0.1,
            "failsafe entered for {reason} at t = {t} s, after the link loss"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
