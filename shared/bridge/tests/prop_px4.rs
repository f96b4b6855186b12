//! Property tests of the PX4 bridge's decode path: arbitrary bytes and mutated valid
//! frames never panic, every dropped frame is counted, and valid frames around garbage
//! still come through.

use mavlink::dialects::common::{MavMessage, HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA};
use proptest::prelude::*;
use quadrig::bridge::RatesFrom;
use quadrig::frames::Geodetic;
use quadrig_bridge::px4::{encode, to_plant_state, Assembler, Framer};

fn state_frame(t: u64) -> Vec<u8> {
    let mut v = Vec::new();
    encode(
        &mut v,
        1,
        &MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
            time_usec: t,
            attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
            lat: 400_000_000,
            lon: -743_000_000,
            ..Default::default()
        }),
    );
    v
}

fn sensor_frame(t: u64) -> Vec<u8> {
    let mut v = Vec::new();
    encode(
        &mut v,
        2,
        &MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
            time_usec: t,
            xgyro: 0.1,
            ..Default::default()
        }),
    );
    v
}

/// Everything the framer yields goes through the assembler and the conversion.
fn run(bytes: &[u8], chunk: usize) -> (Framer, Assembler, usize) {
    let mut f = Framer::new();
    let mut a = Assembler::new(RatesFrom::HilSensor, 0.004);
    let home = Geodetic {
        lat_deg: 40.0,
        lon_deg: -74.3,
        alt_m: 0.0,
    };
    let mut states = 0;
    for c in bytes.chunks(chunk.max(1)) {
        f.push(c);
        while let Some(m) = f.next_message() {
            a.push(&m);
            if let Some(s) = a.take(true) {
                if let Some(x) = to_plant_state(&s, &home, [0.0; 4]) {
                    assert!(x.pos.iter().chain(&x.euler).all(|v| v.is_finite()));
                    states += 1;
                }
            }
        }
    }
    (f, a, states)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic_and_are_counted(
        bytes in proptest::collection::vec(any::<u8>(), 1..2048),
        chunk in 1usize..300,
    ) {
        let (f, _, _) = run(&bytes, chunk);
        // Random bytes are never a frame with a valid checksum here; whatever was not
        // left waiting for more bytes was dropped and counted.
        prop_assert_eq!(f.good, 0);
        prop_assert!(f.bad > 0 || f.pending() > 0);
    }

    #[test]
    fn mutated_frames_are_dropped_and_counted_and_the_next_one_decodes(
        at in 0usize..200,
        xor in 1u8..=255,
        chunk in 1usize..64,
    ) {
        let good = state_frame(4000);
        let mut bad = good.clone();
        let i = at % bad.len();
        bad[i] ^= xor;
        let mut bytes = bad;
        bytes.extend(state_frame(8000));
        bytes.extend(sensor_frame(8000));
        // A corrupted length makes the framer wait for that many bytes: a stream goes on,
        // so give it the bytes (zeros, junk that is counted too).
        bytes.extend([0u8; 300]);
        let (f, a, states) = run(&bytes, chunk);
        // Every byte of a frame but the marker is under the checksum (a changed marker
        // makes the frame junk): the mutated frame is dropped and counted.
        prop_assert!(f.bad >= 1, "bad {} good {}", f.bad, f.good);
        prop_assert!(a.counts.hil_state >= 1 && a.counts.hil_sensor == 1);
        prop_assert!(states >= 1, "the valid frames after the mutated one still decode");
    }

    #[test]
    fn repeated_and_reordered_states_are_counted(order in proptest::collection::vec(0u64..20, 1..60)) {
        let mut bytes = Vec::new();
        for t in &order {
            bytes.extend(state_frame(t * 4000));
        }
        let (f, a, _) = run(&bytes, 97);
        prop_assert_eq!(f.bad, 0);
        prop_assert_eq!(f.good as usize, order.len());
        let mut newest = None::<u64>;
        let (mut dup, mut ooo) = (0, 0);
        for t in &order {
            match newest {
                Some(n) if *t == n => dup += 1,
                Some(n) if *t < n => ooo += 1,
                _ => newest = Some(*t),
            }
        }
        prop_assert_eq!((a.link.duplicate, a.link.out_of_order), (dup, ooo));
    }
}
