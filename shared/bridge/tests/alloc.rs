//! No allocation on the bridges' cycle path after warm-up: the decoders on real input
//! (the ArduPilot reply decoder on good replies and on each error class, the PX4 framer
//! and assembler on a stream of frames, the native receiver on frames), and each bridge's
//! `step` over loopback against a far end on another thread (ArduPilot and PX4 in
//! lockstep and realtime, native against its own server).
//!
//! The rig's counting global allocator (`quadrig_runtime::hygiene`) counts per thread:
//! the harness's threads and the far ends' threads cannot disturb a count.

mod common;

use common::{
    ardupilot_physics, command, config, frame_bytes, hil_sensor, hil_state, on_grid, options,
    px4_simulator, python_reply,
};
use quadrig::bridge::RatesFrom;
use quadrig::frames::Geodetic;
use quadrig::node::{PlantBackend, PlantNode};
use quadrig_bridge::ardupilot::{decode_state, to_plant_state, ArdupilotBridge};
use quadrig_bridge::native::wire::{self, Command, Frame, Header, Receiver, State, MAX_FRAME};
use quadrig_bridge::native::{serve, NativeBridge, ServeOptions, StateMerge};
use quadrig_bridge::px4::{self, Assembler, Framer, Px4Bridge};
use quadrig_bridge::BridgeOptions;
use std::net::UdpSocket;
use std::time::Duration;

// The rig's own counting allocator (per thread), as every rig process declares it.
quadrig_runtime::count_allocations!();

/// Allocations and frees made by `f` on this thread.
fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
    use quadrig_runtime::hygiene::Snapshot;
    let before = Snapshot::take();
    let r = f();
    let after = Snapshot::take();
    (
        r,
        (after.allocs - before.allocs) + (after.frees - before.frees),
    )
}

#[test]
fn the_counter_counts() {
    let (_, n) = count(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1, "counting allocator does not count");
}

#[test]
fn ardupilot_replies_decode_without_allocating() {
    let good = python_reply(2.504);
    let head =
        r#""imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,0],"velocity":[0,0,0]"#;
    let replies: Vec<(String, bool)> = vec![
        (good.clone(), true),
        (
            format!("{{{head},\"timestamp\":1,\"attitude\":[0.1,0.2,0.3],\"rng_1\":3.0,\"battery\":{{\"voltage\":12.4,\"name\":\"a\\u00e9\\n\"}}}}"),
            true,
        ),
        // Two lines, the last one whole: the fallback path.
        (format!("{}\n{}", &good[..40], good), true),
        // Each error class.
        ("{}".into(), false),
        (format!("{{{head},\"timestamp\":\"x\",\"attitude\":[0,0,0]}}"), false),
        (format!("{{{head},\"timestamp\":1}}"), false),
        (format!("{{{head},\"timestamp\":1e999,\"attitude\":[0,0,0]}}"), false),
        (format!("{{{head},\"timestamp\":1,\"quaternion\":[0,0,0,0]}}"), false),
        (good[..good.len() / 2].to_string(), false),
        ("not json at all\n{\"also\": not}".into(), false),
    ];
    let bytes: Vec<&[u8]> = replies.iter().map(|(r, _)| r.as_bytes()).collect();
    let invalid_utf8: &[u8] = b"{\"timestamp\": \xff}";
    let run = || {
        let mut ok = 0;
        for (b, (_, want)) in bytes.iter().zip(&replies) {
            let r = decode_state(b);
            assert_eq!(r.is_ok(), *want);
            if let Ok(js) = r {
                ok += usize::from(to_plant_state(&js, [0.0; 3], [0.0; 4]).is_some());
            }
        }
        assert!(decode_state(invalid_utf8).is_err());
        ok
    };
    run();
    let (ok, n) = count(|| (0..200).map(|_| run()).sum::<usize>());
    assert_eq!(ok, 200 * 3);
    assert_eq!(
        n,
        0,
        "{n} allocations decoding {} replies",
        200 * (replies.len() + 1)
    );
}

#[test]
fn px4_frames_assemble_without_allocating() {
    // 2000 periods of HIL_SENSOR + HIL_STATE_QUATERNION, a junk byte and a corrupted
    // frame now and then, cut into reads of odd sizes.
    let mut stream = Vec::new();
    for k in 0..2000u64 {
        let t = k * 4000;
        let mut b = frame_bytes(&[hil_sensor(t), hil_state(t)]);
        if k % 97 == 0 {
            b.insert(0, 0x55);
            let n = b.len();
            b[n - 3] ^= 0xff;
        }
        stream.extend(b);
    }
    let chunks: Vec<&[u8]> = stream.chunks(173).collect();
    let home = Geodetic {
        lat_deg: 40.0,
        lon_deg: -74.3,
        alt_m: 0.0,
    };
    let mut framer = Framer::new();
    let mut asm = Assembler::new(RatesFrom::HilSensor, 0.004);
    let mut states = 0u64;
    let mut feed = |c: &[u8]| {
        framer.push(c);
        while let Some(m) = framer.next_message() {
            asm.push(&m);
            if let Some(s) = asm.take(false) {
                states += u64::from(to_plant_px4(&s, &home));
            }
        }
    };
    let (warm, rest) = chunks.split_at(20);
    warm.iter().for_each(|c| feed(c));
    let ((), n) = count(|| rest.iter().for_each(|c| feed(c)));
    assert_eq!(n, 0, "{n} allocations framing {} bytes", stream.len());
    assert!(states > 1900, "{states} states");
    assert!(
        framer.bad >= 20,
        "the corrupted frames are counted: {}",
        framer.bad
    );
}

fn to_plant_px4(s: &px4::Sample, home: &Geodetic) -> bool {
    px4::to_plant_state(s, home, [0.0; 4]).is_some_and(|x| x.pos.iter().all(|v| v.is_finite()))
}

#[test]
fn native_frames_decode_without_allocating() {
    let session = 77;
    let mac = wire::Mac::new(&common::test_key());
    let mut stream: Vec<Vec<u8>> = Vec::new();
    let mut buf = [0u8; MAX_FRAME];
    for seq in 1..=3000u64 {
        let f = Frame::State(State {
            ack: seq,
            mask: wire::mask::ALL & !wire::mask::ACCEL,
            pos: [seq as f64 * 1e-3, 2.0, 3.0],
            quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        });
        let h = Header {
            session,
            seq,
            timestamp_us: seq * 4000,
        };
        let n = wire::encode(&h, &f, Some(&mac), CHALLENGE, &mut buf);
        stream.push(buf[..n].to_vec());
        if seq % 50 == 0 {
            stream.push(buf[..n].to_vec()); // a duplicate
            let mut bad = buf[..n].to_vec();
            bad[40] ^= 1; // a CRC failure
            stream.push(bad);
        }
    }
    let mut rx = Receiver::new(session, Some(wire::Mac::new(&common::test_key())));
    rx.challenge = CHALLENGE;
    let mut merge = StateMerge::default();
    let mut out = [0u8; MAX_FRAME];
    let mut fresh = 0u64;
    let mut feed = |d: &[u8]| {
        if let wire::Verdict::Accepted(h, Frame::State(s)) = rx.offer(d) {
            let x = merge.apply(&s, &[1.0; 4]);
            fresh += u64::from(x.pos[1] == 2.0);
            // The rig's answer: one COMMAND encoded per state.
            let c = Frame::Command(Command {
                flags: wire::cmd_flags::ARMED,
                period_us: 4000,
                omega: [400.0; 4],
                fractions: [0.5; 16],
            });
            std::hint::black_box(wire::encode(&h, &c, Some(&mac), CHALLENGE, &mut out));
        }
    };
    let (warm, rest) = stream.split_at(20);
    warm.iter().for_each(|d| feed(d));
    let ((), n) = count(|| rest.iter().for_each(|d| feed(d)));
    assert_eq!(n, 0, "{n} allocations in {} datagrams", stream.len());
    assert!(fresh > 2900);
    assert_eq!(rx.stats.duplicate, 60);
    assert_eq!(rx.stats.bad, 60);
}

/// The session challenge the receiver's frames are tagged under.
const CHALLENGE: u64 = 0xc0ffee;

// ---- the bridges' steps over loopback ----

/// The step timeout of the loopback flights.
const STEP: Duration = Duration::from_millis(20);

/// Steps `bridge` `warm` times, then counts the allocations of `steps` more; cycle 0
/// (no command) first, as the plant loop does.
fn steps_allocate(bridge: &mut dyn PlantBackend, lockstep: bool, warm: u64, steps: u64) -> u64 {
    let f = common::begin(bridge, lockstep);
    on_grid(&f, 0);
    bridge.step(None).expect("cycle 0");
    for k in 0..warm {
        on_grid(&f, k + 1);
        bridge.step(Some(&command(k))).expect("warm-up step");
    }
    let (fresh, n) = count(|| {
        let mut fresh = 0u64;
        for k in 0..steps {
            on_grid(&f, warm + 1 + k);
            let s = bridge.step(Some(&command(k))).expect("step");
            fresh += u64::from(s.flags & quadrig_msg::flags::STALE == 0);
        }
        fresh
    });
    let link = bridge.link().expect("link stats");
    assert!(
        fresh * 10 >= steps,
        "only {fresh} of {steps} steps fresh: {link:?}"
    );
    n
}

#[test]
fn ardupilot_steps_do_not_allocate() {
    let cfg = config();
    for (lockstep, extra) in [(true, false), (false, false), (false, true)] {
        let (_peer, port) = ardupilot_physics(if extra { 2 } else { 1 });
        let mut b = ArdupilotBridge::connect(&format!("127.0.0.1:{port}"), &cfg, &options(STEP))
            .expect("the physics answers");
        let n = steps_allocate(&mut b, lockstep, 20, 500);
        assert_eq!(n, 0, "lockstep {lockstep}, extra {extra}: {n} allocations");
    }
}

#[test]
fn px4_steps_do_not_allocate() {
    let cfg = config();
    for lockstep in [true, false] {
        let (_peer, port) = px4_simulator(0);
        let mut b = Px4Bridge::connect(&format!("udp:127.0.0.1:{port}"), &cfg, &options(STEP))
            .expect("connect");
        let n = steps_allocate(&mut b, lockstep, 20, 500);
        assert_eq!(n, 0, "lockstep {lockstep}: {n} allocations");
    }
}

#[test]
fn native_steps_do_not_allocate() {
    let cfg = config();
    for lockstep in [true, false] {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let port = sock.local_addr().expect("addr").port();
        let sim_cfg = cfg.clone();
        let server = std::thread::spawn(move || {
            let opts = ServeOptions {
                idle: Duration::from_secs(2),
                session_timeout: Duration::from_secs(10),
                key: Some(common::test_key()),
            };
            serve(&sock, || PlantNode::new(&sim_cfg), &opts)
        });
        {
            let opts = BridgeOptions {
                key: Some(common::test_key()),
                ..options(STEP)
            };
            let mut b = NativeBridge::connect(&format!("127.0.0.1:{port}"), &cfg, &opts)
                .expect("the vehicle answers");
            let n = steps_allocate(&mut b, lockstep, 20, 500);
            assert_eq!(n, 0, "lockstep {lockstep}: {n} allocations");
        }
        let served = server.join().expect("server").expect("served");
        assert!(served.commands >= 500, "{served:?}");
    }
}
