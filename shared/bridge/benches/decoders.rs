//! What each bridge's decoder costs per message received (divan): ArduPilot's JSON reply,
//! PX4's MAVLink frames (framer, then assembler), and the native protocol's STATE frame.
//! `cargo bench -p quadrig-bridge --bench decoders`; the figures are in docs/bridges.md,
//! "Decoder cost".

use divan::counter::BytesCount;
use divan::{black_box, Bencher};
use mavlink::dialects::common::{MavMessage, HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA};
use quadrig::bridge::RatesFrom;
use quadrig_bridge::ardupilot::decode_state;
use quadrig_bridge::native::wire::{self, Frame, Header, Mac, Receiver, State, MAX_FRAME};
use quadrig_bridge::px4::{self, Assembler, Framer};
use quadrig_bridge::LinkKey;

fn main() {
    divan::main();
}

/// A reply as the tests' physics writes it (Python's `json.dumps`, 17-digit floats),
/// 452 bytes.
const REPLY: &str = "\n{\"timestamp\": 2.504, \"imu\": {\"gyro\": [0.0012345678901234567, \
-0.00023456789012345678, 1.2345678901234567e-05], \"accel_body\": [0.012345678901234567, \
-0.023456789012345678, -9.806650000000001]}, \"position\": [1.5012345678901234, \
-2.2512345678901234, -3.0012345678901234], \"velocity\": [0.10123456789012345, \
0.20123456789012345, -0.30000000000000004], \"quaternion\": [0.9998765432109876, \
0.010123456789012345, -0.0020123456789012345, 0.014112345678901234]}\n";

/// ArduPilot: one JSON reply decoded (`decode_state`).
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn ardupilot_json_reply(b: Bencher) {
    b.counter(BytesCount::of_str(REPLY))
        .bench(|| decode_state(black_box(REPLY.as_bytes())));
}

/// For reference: the same reply parsed into a `serde_json::Value` only (what the decoder
/// did before its scanner, allocating per reply), without judging a field.
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn ardupilot_json_reply_as_serde_value(b: Bencher) {
    b.counter(BytesCount::of_str(REPLY))
        .bench(|| serde_json::from_slice::<serde_json::Value>(black_box(REPLY.as_bytes())).ok());
}

fn frames(msgs: &[MavMessage]) -> Vec<u8> {
    let mut v = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        px4::encode(&mut v, i as u8, m);
    }
    v
}

fn hil_state(t: u64) -> MavMessage {
    MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec: t,
        attitude_quaternion: [0.9998, 0.01, -0.002, 0.0141],
        lat: 400_000_123,
        lon: -743_000_456,
        alt: 3_000,
        vx: 10,
        vy: -20,
        vz: 5,
        ..Default::default()
    })
}

fn hil_sensor(t: u64) -> MavMessage {
    MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
        time_usec: t,
        xgyro: 0.1,
        ygyro: -0.02,
        zgyro: 0.003,
        zacc: -9.81,
        ..Default::default()
    })
}

/// PX4: one HIL_STATE_QUATERNION frame pushed into the framer and decoded.
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn px4_hil_state_frame(b: Bencher) {
    let bytes = frames(&[hil_state(4000)]);
    let mut framer = Framer::new();
    b.counter(BytesCount::of_slice(&bytes))
        .bench_local(move || {
            framer.push(black_box(&bytes));
            framer.next_message()
        });
}

/// PX4: one period's HIL_SENSOR and HIL_STATE_QUATERNION (two MAVLink 2 frames):
/// framed, assembled into a sample and converted to the rig's state.
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn px4_period_to_state(b: Bencher) {
    let periods: Vec<Vec<u8>> = (0..64u64)
        .map(|k| frames(&[hil_sensor(k * 4000), hil_state(k * 4000)]))
        .collect();
    let home = quadrig::frames::Geodetic {
        lat_deg: 40.0,
        lon_deg: -74.3,
        alt_m: 0.0,
    };
    let mut framer = Framer::new();
    let mut asm = Assembler::new(RatesFrom::HilSensor, 0.004);
    let mut k = 0usize;
    b.counter(BytesCount::of_slice(&periods[0]))
        .bench_local(move || {
            // Time runs on (a new assembler each lap of the 64 periods).
            if k.is_multiple_of(periods.len()) {
                asm = Assembler::new(RatesFrom::HilSensor, 0.004);
            }
            framer.push(black_box(&periods[k % periods.len()]));
            k += 1;
            while let Some(m) = framer.next_message() {
                asm.push(&m);
            }
            asm.take(false)
                .and_then(|s| px4::to_plant_state(&s, &home, [0.0; 4]))
        });
}

fn state_frame(seq: u64) -> Vec<u8> {
    let f = Frame::State(State {
        ack: seq,
        mask: wire::mask::ALL & !wire::mask::ACCEL,
        pos: [1.5, -2.25, 3.0],
        vel: [0.1, 0.2, -0.3],
        quat: [0.9998, 0.01, -0.002, 0.0141],
        body_rates: [0.1, -0.02, 0.003],
        motors: [400.0, 401.0, 402.0, 403.0],
        euler: [0.02, -0.004, 0.028],
        euler_rates: [0.1, -0.02, 0.003],
        ..Default::default()
    });
    let h = Header {
        session: 77,
        seq,
        timestamp_us: seq * 4000,
    };
    let mut buf = [0u8; MAX_FRAME];
    let n = wire::encode(&h, &f, Some(&mac()), CHALLENGE, &mut buf);
    buf[..n].to_vec()
}

/// The session's challenge the frames are tagged under.
const CHALLENGE: u64 = 0x5eed;

/// The link key's MAC (a fixed key: the cost does not depend on it).
fn mac() -> Mac {
    Mac::new(&LinkKey::from_bytes([7; 32]))
}

/// A session filter that verifies the frames' tags, as the rig's bridge does by default.
fn receiver() -> Receiver {
    let mut rx = Receiver::new(77, Some(mac()));
    rx.challenge = CHALLENGE;
    rx
}

/// Native: one STATE frame (256 bytes) decoded (`wire::decode`: magic, version, length,
/// CRC-32, fields).
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn native_state_frame(b: Bencher) {
    let bytes = state_frame(1);
    b.counter(BytesCount::of_slice(&bytes))
        .bench(|| wire::decode(black_box(&bytes)));
}

/// Native: one STATE frame through the session filter (`Receiver::offer`: decode, its
/// HMAC-SHA256 tag, session, newest seq only), each a new seq.
#[divan::bench(sample_count = 200, sample_size = 1000)]
fn native_state_through_receiver(b: Bencher) {
    let stream: Vec<Vec<u8>> = (1..=1024u64).map(state_frame).collect();
    let mut rx = receiver();
    let mut k = 0usize;
    b.counter(BytesCount::of_slice(&stream[0]))
        .bench_local(move || {
            if k.is_multiple_of(stream.len()) {
                rx = receiver();
            }
            let v = rx.offer(black_box(&stream[k % stream.len()]));
            k += 1;
            v
        });
}
