//! What the bridge tests share: a run's configuration, far ends on their own threads over
//! loopback (a SIM_JSON physics, a PX4 simulator), and the messages they send.

// Each test file uses a part of it.
#![allow(dead_code)]

use mavlink::dialects::common::{
    MavMessage, HEARTBEAT_DATA, HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA,
};
use quadrig::config::{Overrides, RunConfig};
use quadrig::node::{Flight, PlantBackend};
use quadrig_bridge::ardupilot::decode_servo;
use quadrig_bridge::px4::{self, Framer};
use quadrig_bridge::{BridgeOptions, SETUP_EXCHANGES};
use quadrig_msg::MotorCmd;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The run: the hummingbird preset, defaults otherwise.
pub fn config() -> RunConfig {
    let ov = Overrides {
        airframe: Some("hummingbird".into()),
        ..Default::default()
    };
    RunConfig::resolve(None, &ov).expect("valid configuration")
}

/// The link options, with `step_timeout`.
pub fn options(step_timeout: Duration) -> BridgeOptions {
    BridgeOptions {
        step_timeout,
        link_timeout: Duration::from_millis(500),
        connect_timeout: Duration::from_secs(10),
        key: None,
        accept_stale: false,
        peer_wait: None,
    }
}

/// The link key of the loopback flights that authenticate (a fixed one).
pub fn test_key() -> quadrig_bridge::LinkKey {
    quadrig_bridge::LinkKey::from_bytes([0x5a; 32])
}

/// The period of the loopback flights, ns (250 Hz).
pub const PERIOD_NS: u64 = 4_000_000;

/// A flight at 250 Hz with the default phases (realtime from 50 ms on), for `begin`.
pub fn flight(lockstep: bool) -> Flight {
    if lockstep {
        Flight::lockstep(PERIOD_NS)
    } else {
        Flight::realtime(quadrig_runtime::clock::now_ns() + 50_000_000, PERIOD_NS)
    }
}

/// Begins `b`'s flight (never stopped); the flight, for [`on_grid`].
pub fn begin(b: &mut dyn PlantBackend, lockstep: bool) -> Flight {
    let f = flight(lockstep);
    b.begin(&f, &mut || true).expect("begin");
    f
}

/// In realtime, sleeps to cycle `k`'s plant slot as the plant loop does (lockstep: at once).
pub fn on_grid(f: &Flight, k: u64) {
    if !f.lockstep {
        quadrig_runtime::clock::sleep_until(f.t0_ns + k * f.period_ns);
    }
}

/// The motor command of step `k`.
pub fn command(k: u64) -> MotorCmd {
    MotorCmd {
        omega: [400.0 + (k % 10) as f64; 4],
        ..Default::default()
    }
}

/// A reply as `tests/python/rotorpy_json.py` writes it (Python's `json.dumps`).
pub fn python_reply(t: f64) -> String {
    format!(
        "\n{{\"timestamp\": {t:?}, \"imu\": {{\"gyro\": [0.0012345678901234567, -0.0, 1.2e-05], \
         \"accel_body\": [0.01, -0.02, -9.80665]}}, \"position\": [1.5, -2.25, -3.0], \
         \"velocity\": [0.1, 0.2, -0.30000000000000004], \
         \"quaternion\": [0.9999, 0.01, -0.002, 0.0141]}}\n"
    )
}

/// MAVLink 2 frames of `msgs`, back to back.
pub fn frame_bytes(msgs: &[MavMessage]) -> Vec<u8> {
    let mut v = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        px4::encode(&mut v, i as u8, m);
    }
    v
}

/// A HIL_STATE_QUATERNION at `t` us, level, near the home of the tests.
pub fn hil_state(t: u64) -> MavMessage {
    MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec: t,
        attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
        lat: 400_000_000,
        lon: -743_000_000,
        vx: 10,
        ..Default::default()
    })
}

/// A HIL_SENSOR at `t` us.
pub fn hil_sensor(t: u64) -> MavMessage {
    MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
        time_usec: t,
        xgyro: 0.1,
        ..Default::default()
    })
}

/// A far end on its own thread, stopped and joined on drop.
pub struct Peer {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Peer {
    /// Runs `serve` on `sock` (a 50 ms read timeout) until dropped.
    pub fn spawn(sock: UdpSocket, mut serve: impl FnMut(&UdpSocket) + Send + 'static) -> Peer {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .expect("peer timeout");
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                serve(&sock);
            }
        });
        Peer {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A SIM_JSON physics on a free port: each new frame count steps its time by 4 ms and is
/// answered (a re-sent one with the same reply); every reply after the handshake's
/// (frame 1) and the start-up exchanges' is sent `copies` times (the copies are
/// duplicates, queued for the realtime drain to read).
pub fn ardupilot_physics(copies: usize) -> (Peer, u16) {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = sock.local_addr().expect("addr").port();
    let mut buf = [0u8; 256];
    let mut last: Option<u32> = None;
    let mut t = 0.0f64;
    let peer = Peer::spawn(sock, move |s| {
        let Ok((n, from)) = s.recv_from(&mut buf) else {
            return;
        };
        let Some(p) = decode_servo(&buf[..n]) else {
            return;
        };
        if last.is_some_and(|l| l != p.frame_count) {
            t += 0.004;
        }
        last = Some(p.frame_count);
        let r = python_reply(t);
        let setup = 1 + SETUP_EXCHANGES as u32;
        let n = if p.frame_count > setup { copies } else { 1 };
        for _ in 0..n {
            let _ = s.send_to(r.as_bytes(), from);
        }
    });
    (peer, port)
}

/// A PX4 simulator over UDP on a free port: the first state once it has seen the rig's
/// HEARTBEAT, then HIL_SENSOR + HIL_STATE_QUATERNION 4 ms on for each
/// HIL_ACTUATOR_CONTROLS; before its answer to the flight's first (the one after the
/// start-up exchanges), `flood` HEARTBEAT datagrams.
pub fn px4_simulator(flood: usize) -> (Peer, u16) {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let port = sock.local_addr().expect("addr").port();
    let mut buf = [0u8; 4096];
    let mut framer = Framer::new();
    let mut started = false;
    let mut controls = 0usize;
    let mut t = 0u64;
    let heartbeat = frame_bytes(&[MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())]);
    let peer = Peer::spawn(sock, move |s| {
        let Ok((n, from)) = s.recv_from(&mut buf) else {
            return;
        };
        framer.push(&buf[..n]);
        while let Some(m) = framer.next_message() {
            let answer = match m {
                MavMessage::HEARTBEAT(_) if !started => {
                    started = true;
                    true
                }
                MavMessage::HIL_ACTUATOR_CONTROLS(_) => {
                    t += 4000;
                    controls += 1;
                    if controls == SETUP_EXCHANGES + 1 {
                        for _ in 0..flood {
                            let _ = s.send_to(&heartbeat, from);
                        }
                    }
                    true
                }
                _ => false,
            };
            if answer {
                let _ = s.send_to(&frame_bytes(&[hil_sensor(t), hil_state(t)]), from);
            }
        }
    });
    (peer, port)
}
