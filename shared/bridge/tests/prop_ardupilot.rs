//! ArduPilot JSON bridge, pure side: no bytes make the reply decoder panic (arbitrary
//! bytes, truncated and mutated replies), a decoded reply always converts to finite rig
//! values or is refused, and servo packets are exactly 40 bytes with the documented field
//! offsets and round-trip.

use proptest::prelude::*;
use quadrig_bridge::ardupilot::{
    decode_servo, decode_state, encode_servo, to_plant_state, ServoPacket, MAGIC, SERVO_LEN,
};

const GOOD: &str =
    "\n{\"timestamp\":2.5,\"imu\":{\"gyro\":[0.01,-0.02,0.03],\"accel_body\":[0.1,0.2,-9.8]},\
\"position\":[1.0,2.0,-3.0],\"velocity\":[0.5,-0.5,0.1],\"quaternion\":[0.9,0.1,0.2,0.3],\
\"rng_1\":3.0,\"airspeed\":1.2,\"windvane\":{\"direction\":0.1,\"speed\":2.0},\
\"battery\":{\"voltage\":12.4,\"current\":3.0}}\n";

fn packet() -> impl Strategy<Value = ServoPacket> {
    (
        any::<u16>(),
        any::<u32>(),
        prop::array::uniform16(any::<u16>()),
    )
        .prop_map(|(frame_rate, frame_count, pwm)| ServoPacket {
            frame_rate,
            frame_count,
            pwm,
        })
}

/// The decoder's verdict, and when it decodes, the conversion never yields a non-finite
/// number.
fn check(bytes: &[u8]) {
    if let Ok(js) = decode_state(bytes) {
        if let Some(s) = to_plant_state(&js, [0.0; 3], [0.0; 4]) {
            for v in s
                .pos
                .iter()
                .chain(&s.vel)
                .chain(&s.euler)
                .chain(&s.body_rates)
            {
                assert!(v.is_finite(), "non-finite output from {bytes:?}");
            }
        }
    }
}

#[test]
fn the_reference_reply_decodes() {
    let js = decode_state(GOOD.as_bytes()).expect("reference reply");
    assert_eq!(js.timestamp, 2.5);
    assert_eq!(js.position, [1.0, 2.0, -3.0]);
    let s = to_plant_state(&js, [0.0; 3], [0.0; 4]).expect("converts");
    assert_eq!(s.pos, [2.0, 1.0, 3.0]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn arbitrary_bytes_never_panic(b in prop::collection::vec(any::<u8>(), 0..600)) {
        check(&b);
    }

    #[test]
    fn truncated_replies_are_refused(cut in 0usize..GOOD.len()) {
        let t = &GOOD.as_bytes()[..cut];
        // Every strict prefix up to the closing brace lacks the end of the object.
        let closes = GOOD.rfind('}').unwrap_or(0);
        if cut <= closes {
            prop_assert!(decode_state(t).is_err(), "prefix of {cut} bytes accepted");
        }
        check(t);
    }

    #[test]
    fn mutated_replies_never_panic(
        edits in prop::collection::vec((0usize..GOOD.len(), any::<u8>()), 1..8)
    ) {
        let mut b = GOOD.as_bytes().to_vec();
        for (i, v) in edits {
            b[i] = v;
        }
        check(&b);
    }

    #[test]
    fn mutated_json_text_never_panics(
        at in 0usize..GOOD.len(),
        insert in prop_oneof![
            Just("null"), Just("1e999"), Just("-1e400"), Just("\"x\""), Just("[]"),
            Just("[1,2]"), Just("{}"), Just(","), Just("NaN"), Just("\n{"),
        ],
    ) {
        let mut s = GOOD.to_string();
        let at = (0..=at).rev().find(|i| s.is_char_boundary(*i)).unwrap_or(0);
        s.insert_str(at, insert);
        check(s.as_bytes());
    }

    #[test]
    fn servo_packets_round_trip_with_the_documented_offsets(p in packet()) {
        let b = encode_servo(&p);
        prop_assert_eq!(b.len(), 40);
        prop_assert_eq!(SERVO_LEN, 40);
        prop_assert_eq!(u16::from_le_bytes([b[0], b[1]]), MAGIC);
        prop_assert_eq!(u16::from_le_bytes([b[2], b[3]]), p.frame_rate);
        prop_assert_eq!(u32::from_le_bytes([b[4], b[5], b[6], b[7]]), p.frame_count);
        for i in 0..16 {
            prop_assert_eq!(u16::from_le_bytes([b[8 + 2 * i], b[9 + 2 * i]]), p.pwm[i]);
        }
        prop_assert_eq!(decode_servo(&b), Some(p));
    }

    #[test]
    fn servo_decoder_refuses_wrong_length_or_magic(b in prop::collection::vec(any::<u8>(), 0..80)) {
        let d = decode_servo(&b);
        if b.len() != 40 || u16::from_le_bytes([b[0], b[1]]) != MAGIC {
            prop_assert_eq!(d, None);
        } else {
            prop_assert!(d.is_some());
        }
    }
}
