//! ArduPilot JSON bridge, pure side: no bytes make the reply decoder panic (arbitrary
//! bytes, truncated and mutated replies), a decoded reply always converts to finite rig
//! values or is refused, the decoder agrees with a general JSON parser (serde_json's
//! `Value`, what the bridge used before its scanner) on every reply it is given, numbers
//! to the bit, and servo packets are exactly 40 bytes with the documented field offsets
//! and round-trip.

use proptest::prelude::*;
use quadrig_bridge::ardupilot::{
    decode_servo, decode_state, encode_servo, to_plant_state, Attitude, DecodeError, JsonState,
    ServoPacket, MAGIC, SERVO_LEN,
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

/// The reference decoder: the reply through serde_json's `Value`, judged field by field
/// in the bridge's order (`DecodeError::Json` carries no position here).
fn oracle(buf: &[u8]) -> Result<JsonState, DecodeError> {
    use serde_json::Value;
    let json = DecodeError::Json { what: "", at: 0 };
    let number = |v: Option<&Value>, name: &'static str| -> Result<f64, DecodeError> {
        let x = v
            .ok_or(DecodeError::Missing(name))?
            .as_f64()
            .ok_or(DecodeError::Type(name))?;
        if x.is_finite() {
            Ok(x)
        } else {
            Err(DecodeError::NonFinite(name))
        }
    };
    fn array<const N: usize>(
        v: Option<&Value>,
        name: &'static str,
        number: impl Fn(Option<&Value>, &'static str) -> Result<f64, DecodeError>,
    ) -> Result<[f64; N], DecodeError> {
        let a = v
            .ok_or(DecodeError::Missing(name))?
            .as_array()
            .ok_or(DecodeError::Type(name))?;
        if a.len() != N {
            return Err(DecodeError::Type(name));
        }
        let mut out = [0.0; N];
        for (o, x) in out.iter_mut().zip(a) {
            *o = number(Some(x), name)?;
        }
        Ok(out)
    }
    let text = std::str::from_utf8(buf).map_err(|_| json)?;
    let value: Value = match serde_json::from_str(text.trim()) {
        Ok(v) => v,
        Err(_) => text
            .lines()
            .rev()
            .map(str::trim)
            .filter(|l| l.starts_with('{'))
            .find_map(|l| serde_json::from_str(l).ok())
            .ok_or(json)?,
    };
    let obj = value.as_object().ok_or(json)?;
    let imu = obj
        .get("imu")
        .ok_or(DecodeError::Missing("imu"))?
        .as_object()
        .ok_or(DecodeError::Type("imu"))?;
    let attitude = match (obj.get("quaternion"), obj.get("attitude")) {
        (Some(q), _) => {
            let q = array::<4>(Some(q), "quaternion", number)?;
            if q.iter().map(|x| x * x).sum::<f64>().sqrt() < 1e-9 {
                return Err(DecodeError::Quaternion);
            }
            Attitude::Quaternion(q)
        }
        (None, Some(a)) => Attitude::Euler(array::<3>(Some(a), "attitude", number)?),
        (None, None) => return Err(DecodeError::Missing("attitude")),
    };
    Ok(JsonState {
        timestamp: number(obj.get("timestamp"), "timestamp")?,
        gyro: array(imu.get("gyro"), "imu.gyro", number)?,
        accel_body: array(imu.get("accel_body"), "imu.accel_body", number)?,
        position: array(obj.get("position"), "position", number)?,
        velocity: array(obj.get("velocity"), "velocity", number)?,
        attitude,
    })
}

/// Every number of a decoded reply, as bits (so `-0.0` differs from `0.0`).
fn bits(js: &JsonState) -> Vec<u64> {
    let att: &[f64] = match &js.attitude {
        Attitude::Euler(e) => e,
        Attitude::Quaternion(q) => q,
    };
    std::iter::once(&js.timestamp)
        .chain(&js.gyro)
        .chain(&js.accel_body)
        .chain(&js.position)
        .chain(&js.velocity)
        .chain(att)
        .map(|x| x.to_bits())
        .collect()
}

/// The scanner and the reference agree: the same reply to the bit, or the same error
/// class. The one difference allowed: a number out of f64's range in a field the bridge
/// reads is that field's `NonFinite` here, where serde_json refuses the whole text.
fn agrees(b: &[u8]) -> Result<(), TestCaseError> {
    let (got, want) = (decode_state(b), oracle(b));
    match (&got, &want) {
        (Ok(g), Ok(w)) => {
            prop_assert_eq!(bits(g), bits(w), "{:?}", String::from_utf8_lossy(b));
            prop_assert_eq!(
                matches!(g.attitude, Attitude::Quaternion(_)),
                matches!(w.attitude, Attitude::Quaternion(_))
            );
        }
        (Err(DecodeError::Json { .. }), Err(DecodeError::Json { .. })) => {}
        (Err(DecodeError::NonFinite(_)), _) => {}
        (g, w) => prop_assert_eq!(g, w, "{:?}", String::from_utf8_lossy(b)),
    }
    Ok(())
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
        agrees(&b)?;
    }

    #[test]
    fn truncated_replies_are_refused(cut in 0usize..GOOD.len()) {
        let t = &GOOD.as_bytes()[..cut];
        agrees(t)?;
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
        agrees(&b)?;
    }

    #[test]
    fn mutated_text_agrees_with_a_json_parser(
        edits in prop::collection::vec(
            (0usize..GOOD.len(), prop::sample::select(&b" \n\t\"\\/{}[],:.-+eE0123456789tfnu\x01\x7f"[..])),
            1..6,
        )
    ) {
        let mut b = GOOD.as_bytes().to_vec();
        for (i, v) in edits {
            b[i] = v;
        }
        agrees(&b)?;
    }

    #[test]
    fn numbers_read_to_the_bit(
        x in any::<f64>(),
        digits in "-?(0|[1-9][0-9]{0,30})(\\.[0-9]{1,30})?([eE][+-]?[0-9]{1,4})?",
        form in 0usize..4,
    ) {
        let t = match form {
            0 => format!("{x}"),
            1 => format!("{x:e}"),
            2 => format!("{x:.17e}"),
            _ => digits,
        };
        let reply = GOOD.replacen("2.5", &t, 1);
        agrees(reply.as_bytes())?;
        if let Ok(js) = decode_state(reply.as_bytes()) {
            prop_assert_eq!(js.timestamp.to_bits(), t.parse::<f64>().unwrap_or(f64::NAN).to_bits());
        }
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
        agrees(s.as_bytes())?;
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
