//! `rig run --live`: a WebSocket client speaking the Foxglove WebSocket protocol receives
//! the vehicle's pose while the flight runs, and the extra readers leave the processes'
//! timing alone (judged against the host probe of the same two runs).

use quadrig_e2e::*;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::log as cyclelog;
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

const T: Duration = Duration::from_secs(120);
const ROLES: [&str; 3] = ["plant", "ctrl", "mixer"];

fn keep_off_last_cpu() {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    if n < 2 {
        return;
    }
    // SAFETY: cpu_set_t is plain data; sched_setaffinity only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in 0..n - 1 {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The worst wake-up p99 of the three processes, ns.
fn worst_wake_p99(r: &serde_json::Value) -> u64 {
    ROLES
        .iter()
        .map(|p| u(&r["timing"][p]["wake_ns"]["p99"]))
        .max()
        .unwrap_or(0)
}

#[test]
fn live_view_streams_poses_during_the_flight_and_leaves_the_timing_alone() {
    let _g = serial();
    let dir = scratch("live");
    let d = dir.display().to_string();
    let flight = [
        "run",
        "--duration",
        "6",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ];
    let plain = rig_json(&flight, T);

    // The client runs off the rig's CPU (the last one), as a user's Foxglove should: its
    // socket reads would otherwise run the loopback's softirq work on the rig's CPU.
    keep_off_last_cpu();
    let port = free_tcp_port();
    let addr = format!("127.0.0.1:{port}");
    let mut args = flight.to_vec();
    args.extend(["--live", &addr]);
    let child = spawn_rig(&args);
    // Connect as Foxglove does, with its subprotocol.
    let start = Instant::now();
    let stream = loop {
        if let Ok(s) = TcpStream::connect(&addr) {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no live server on {addr}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut req = format!("ws://{addr}/")
        .into_client_request()
        .expect("request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().expect("header"),
    );
    let (mut ws, resp) = tungstenite::client(req, stream).expect("websocket handshake");
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.websocket.v1")
    );
    let text = |ws: &mut tungstenite::WebSocket<TcpStream>| loop {
        match ws.read().expect("read") {
            Message::Text(t) => break serde_json::from_str::<serde_json::Value>(&t).expect("json"),
            _ => continue,
        }
    };
    let info = text(&mut ws);
    assert_eq!(info["op"], "serverInfo", "{info}");
    let adv = text(&mut ws);
    assert_eq!(adv["op"], "advertise", "{adv}");
    let pose = adv["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .find(|c| c["topic"] == "/pose")
        .expect("a /pose channel");
    assert_eq!(pose["schemaName"], "foxglove.PoseInFrame");
    assert_eq!(pose["encoding"], "json");
    // Stream for 150 ms, pause for 150 ms, in turn, for the rest of the flight: the rig's
    // cycles in the two kinds of window share the host's noise, so their wake-up tails
    // compare the live view's cost and nothing else.
    ws.get_ref()
        .set_read_timeout(Some(Duration::from_millis(20)))
        .expect("timeout");
    let mut poses = 0u64;
    let mut last_ts = 0u64;
    let mut windows: Vec<(u64, u64, bool)> = Vec::new();
    let mut on = false;
    loop {
        let t = now_ns();
        let msg = if on {
            serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": pose["id"]}]})
        } else {
            serde_json::json!({"op": "unsubscribe", "subscriptionIds": [7]})
        };
        if ws.send(Message::text(msg.to_string())).is_err() {
            break;
        }
        let until = t + 150_000_000;
        let mut gone = false;
        while now_ns() < until {
            match ws.read() {
                Ok(Message::Binary(b)) => {
                    assert_eq!(b[0], 0x01, "Message Data opcode");
                    assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                    let ts = u64::from_le_bytes(b[5..13].try_into().unwrap());
                    assert!(ts >= last_ts, "timestamps go forward: {ts} after {last_ts}");
                    last_ts = ts;
                    let m: serde_json::Value = serde_json::from_slice(&b[13..]).expect("pose JSON");
                    let p = &m["pose"]["position"];
                    for k in ["x", "y", "z"] {
                        assert!(p[k].as_f64().is_some_and(f64::is_finite), "{m}");
                    }
                    assert_eq!(m["frame_id"], "world");
                    poses += 1;
                }
                Ok(Message::Close(_)) => gone = true,
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => gone = true,
            }
            if gone {
                break;
            }
        }
        // 30 ms guard at each edge for the (un)subscribe to take effect.
        windows.push((t + 30_000_000, now_ns(), on));
        if gone {
            break;
        }
        on = !on;
    }
    drop(ws);
    let live = wait_output(child, T).ok_json("the flight with --live");
    eprintln!("live: {poses} poses received, report {}", live["live"]);
    assert!(poses >= 50, "{poses} poses received during the flight");
    assert!(u(&live["live"]["clients"]) >= 1, "{}", live["live"]);
    assert!(u(&live["live"]["messages"]) >= poses, "{}", live["live"]);

    // Wake-up lateness of every cycle of the three processes, by window. Each window's
    // p99, then the median over the windows of each kind: a host stall that hits a few
    // windows moves neither median.
    let run = std::path::Path::new(live["run_dir"].as_str().expect("run_dir"));
    let mut by_window: Vec<Vec<u64>> = vec![Vec::new(); windows.len()];
    let mut add = |wake: u64, deadline: u64| {
        if let Some(i) = windows.iter().position(|w| w.0 <= wake && wake < w.1) {
            by_window[i].push(wake.saturating_sub(deadline));
        }
    };
    for c in cyclelog::read::<PlantState>(&run.join("plant.csv")).expect("plant log") {
        if c.is_present() {
            add(c.wake_ns, c.deadline_ns)
        }
    }
    for c in cyclelog::read::<ControlCmd>(&run.join("ctrl.csv")).expect("ctrl log") {
        if c.is_present() {
            add(c.wake_ns, c.deadline_ns)
        }
    }
    for c in cyclelog::read::<MotorCmd>(&run.join("mixer.csv")).expect("mixer log") {
        if c.is_present() {
            add(c.wake_ns, c.deadline_ns)
        }
    }
    let p99 = |v: &mut Vec<u64>| {
        v.sort_unstable();
        v[(v.len() * 99 / 100).min(v.len() - 1)]
    };
    let median = |mut v: Vec<u64>| {
        v.sort_unstable();
        v[v.len() / 2]
    };
    let (mut on99, mut off99) = (Vec::new(), Vec::new());
    for (w, mut v) in windows.iter().zip(by_window) {
        if v.len() >= 200 {
            if w.2 {
                on99.push(p99(&mut v))
            } else {
                off99.push(p99(&mut v))
            }
        }
    }
    assert!(
        on99.len() >= 5 && off99.len() >= 5,
        "windows: {} streaming, {} not",
        on99.len(),
        off99.len()
    );
    eprintln!("live: per-window wake p99 (ns), streaming {on99:?}, not {off99:?}");
    let (s99, q99) = (median(on99), median(off99));
    // 10 %, plus 10 us or a quarter of the host probe's p99 beside the flight, whichever
    // is larger: on a noisy host the windows' tails scatter by that much either way.
    let host99 = u(&live["host"]["p99_ns"]);
    let allowed = q99 + q99 / 10 + (host99 / 4).max(10_000);
    eprintln!(
        "live: median window wake p99 {s99} ns while streaming, {q99} ns while not, allowed {allowed} ns; \
         whole runs: worst process p99 {} ns with --live, {} ns without (host probe p99 {} / {} ns)",
        worst_wake_p99(&live), worst_wake_p99(&plain),
        u(&live["host"]["p99_ns"]), u(&plain["host"]["p99_ns"])
    );
    assert!(
        s99 <= allowed,
        "median window wake p99 {s99} ns while streaming, {q99} ns while not"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Foxglove's own WebSocket client (`@foxglove/ws-protocol`, in `tests/node`) connects to
/// `rig run --live` during the flight with the app's subprotocol, subscribes to every
/// channel, and every path the shipped layout plots gets numbers (the wake-up latency from
/// the processes' cycle files too); /tf carries world -> body.
#[test]
fn foxglove_client_feeds_the_shipped_layout_live() {
    let Some(node) = ci_node("foxglove_client_live") else {
        return;
    };
    let _g = serial();
    let dir = scratch("live-foxglove");
    let addr = format!("127.0.0.1:{}", free_tcp_port());
    let d = dir.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--duration",
        "5",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
        "--live",
        &addr,
    ]);
    let layout =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/foxglove/quadrig-layout.json");
    let url = format!("ws://{addr}");
    let stdout = node_check(
        &node,
        "check_live.mjs",
        &[layout.to_str().unwrap(), &url, "2"],
        T,
    );
    let r = wait_output(child, T).ok_json("rig run --live");
    assert_eq!(r["complete"], true, "{r}");
    for topic in [
        "/tf",
        "/pose",
        "/plant/state",
        "/reference",
        "/control/command",
        "/motor/command",
        "/timing/plant",
        "/timing/ctrl",
        "/timing/mixer",
    ] {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{topic} (")))
            .unwrap_or_else(|| panic!("{topic} not advertised:\n{stdout}"));
        let n: usize = line
            .rsplit(": ")
            .next()
            .and_then(|x| x.split(' ').next())
            .and_then(|x| x.parse().ok())
            .unwrap_or(0);
        assert!(n >= 20, "{line}: fewer than 20 messages in 2 s at 50 Hz");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
