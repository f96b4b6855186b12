//! No bytes from outside make the native bridge panic: arbitrary datagrams, truncated,
//! padded or bit-flipped frames, wrong magic or version, other sessions, duplicated and
//! reordered frames, each counted as it should be; with a key, frames of another key,
//! challenge or session are refused as unauthenticated; states with any mask merge.

use proptest::prelude::*;
use quadrig_bridge::native::wire::{
    decode, encode, frame_len, Command, DecodeError, Frame, Header, Hello, HelloAck, Mac, Receiver,
    State, Verdict, MAGIC, MAX_FRAME, VERSION,
};
use quadrig_bridge::native::{enu_quaternion_to_euler, StateMerge};
use quadrig_bridge::LinkKey;

fn bytes_of_len(lo: usize, hi: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), lo..hi)
}

/// f64s from bytes (any bit pattern: NaN, infinities, subnormals).
fn f64s_from<const N: usize>(b: &[u8], at: usize) -> [f64; N] {
    std::array::from_fn(|i| {
        let mut x = [0u8; 8];
        for (j, d) in x.iter_mut().enumerate() {
            *d = b[(at + 8 * i + j) % b.len()];
        }
        f64::from_le_bytes(x)
    })
}

/// Every kind of frame, its fields from `b`.
fn frame_from(k: usize, b: &[u8]) -> Frame {
    let u = |i: usize| u64::from_le_bytes(f64s_from::<1>(b, i)[0].to_le_bytes());
    match k % 5 {
        0 => Frame::Hello(Hello {
            period_ns: u(0),
            motors: u(1) as u16,
            flags: u(2) as u16,
            w_min: f64s_from::<1>(b, 3)[0],
            w_max: f64s_from::<1>(b, 4)[0],
        }),
        1 => Frame::HelloAck(HelloAck {
            motors: u(0) as u16,
            provides: u(1) as u32,
            challenge: u(2),
        }),
        2 => Frame::Command(Command {
            flags: u(0) as u16,
            period_us: u(1) as u32,
            omega: f64s_from(b, 2),
            fractions: std::array::from_fn(|i| f32::from_bits(u(i + 3) as u32)),
        }),
        3 => Frame::State(State {
            ack: u(0),
            mask: u(1) as u32,
            flags: u(2) as u32,
            pos: f64s_from(b, 3),
            vel: f64s_from(b, 5),
            quat: f64s_from(b, 7),
            body_rates: f64s_from(b, 11),
            accel: f64s_from(b, 13),
            motors: f64s_from(b, 17),
            euler: f64s_from(b, 19),
            euler_rates: f64s_from(b, 23),
        }),
        _ => Frame::Bye,
    }
}

fn bytes_of(h: &Header, f: &Frame) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME];
    let n = encode(h, f, None, 0, &mut buf);
    buf[..n].to_vec()
}

/// Bit-exact equality (NaN payloads included).
fn same(a: &Frame, b: &Frame) -> bool {
    format!("{a:?}") == format!("{b:?}")
        && match (a, b) {
            (Frame::State(x), Frame::State(y)) => {
                let bits = |s: &State| {
                    [s.pos, s.vel, s.body_rates, s.accel, s.euler, s.euler_rates]
                        .concat()
                        .iter()
                        .chain(s.quat.iter())
                        .chain(s.motors.iter())
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>()
                };
                bits(x) == bits(y)
            }
            _ => true,
        }
}

/// A datagram that starts with the magic, the version and a kind, then anything.
fn framed() -> impl Strategy<Value = Vec<u8>> {
    (0u16..8, bytes_of_len(0, 300)).prop_map(|(k, rest)| {
        let mut v = MAGIC.to_le_bytes().to_vec();
        v.extend(VERSION.to_le_bytes());
        v.extend(k.to_le_bytes());
        v.extend(rest);
        v
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_datagrams_never_panic_and_are_counted_bad(d in prop_oneof![bytes_of_len(0, 400), framed()], session in any::<u32>()) {
        let mut rx = Receiver::new(session, None);
        match rx.offer(&d) {
            Verdict::Accepted(h, f) => {
                // Only a frame of the right length with a matching CRC (a 2^-32 accident).
                prop_assert_eq!(Some(d.len()), frame_len(f.kind()));
                prop_assert_eq!(h.session, session);
                prop_assert_eq!(rx.stats.received, 1);
            }
            _ => prop_assert_eq!((rx.stats.bad, rx.stats.received), (1, 0)),
        }
    }

    #[test]
    fn frames_round_trip_and_any_damage_is_refused(
        k in 0usize..5,
        body in bytes_of_len(1, 256),
        session in any::<u32>(),
        seq in any::<u64>(),
        ts in any::<u64>(),
        cut in any::<usize>(),
        extra in bytes_of_len(1, 16),
        bit in any::<usize>(),
    ) {
        let f = frame_from(k, &body);
        let h = Header { session, seq, timestamp_us: ts };
        let d = bytes_of(&h, &f);
        prop_assert_eq!(Some(d.len()), frame_len(f.kind()));
        let (h2, f2) = decode(&d).expect("a frame decodes");
        prop_assert_eq!(h2, h);
        prop_assert!(same(&f, &f2), "{:?} != {:?}", f, f2);
        // Truncated, padded.
        let n = cut % d.len();
        prop_assert!(decode(&d[..n]).is_err());
        let mut long = d.clone();
        long.extend(&extra);
        let padded = matches!(decode(&long), Err(DecodeError::Length { .. }));
        prop_assert!(padded, "a padded frame passed");
        // Any single bit flipped: the magic, version, kind or length check, or the CRC.
        let mut bad = d.clone();
        let b = bit % (8 * d.len());
        bad[b / 8] ^= 1 << (b % 8);
        prop_assert!(decode(&bad).is_err(), "bit {} flipped passed", b);
        let mut rx = Receiver::new(session, None);
        prop_assert!(!matches!(rx.offer(&bad), Verdict::Accepted(..)));
        prop_assert_eq!(rx.stats.bad, 1);
        // Another session is refused and counted.
        let other = bytes_of(&Header { session: session ^ 1, ..h }, &f);
        prop_assert_eq!(rx.offer(&other), Verdict::OtherSession(session ^ 1));
        prop_assert_eq!(rx.stats.bad, 2);
    }

    #[test]
    fn only_frames_of_the_key_and_challenge_verify(
        k in 0usize..5,
        body in bytes_of_len(1, 256),
        session in any::<u32>(),
        seq in any::<u64>(),
        key in any::<[u8; 32]>(),
        other in any::<[u8; 32]>(),
        challenge in 1u64..,
    ) {
        prop_assume!(key != other);
        let f = frame_from(k, &body);
        let h = Header { session, seq, timestamp_us: 1 };
        let (m, o) = (Mac::new(&LinkKey::from_bytes(key)), Mac::new(&LinkKey::from_bytes(other)));
        let tagged = |mac: Option<&Mac>, c: u64| {
            let mut buf = [0u8; MAX_FRAME];
            let n = encode(&h, &f, mac, c, &mut buf);
            buf[..n].to_vec()
        };
        let mut rx = Receiver::new(session, Some(m.clone()));
        rx.challenge = challenge;
        prop_assert!(matches!(rx.offer(&tagged(Some(&m), challenge)), Verdict::Accepted(..)));
        // Another key, no key (a zero tag with a correct CRC), another challenge: refused.
        let mut rx = Receiver::new(session, Some(m.clone()));
        rx.challenge = challenge;
        prop_assert_eq!(rx.offer(&tagged(Some(&o), challenge)), Verdict::Unauthenticated);
        prop_assert_eq!(rx.offer(&tagged(None, challenge)), Verdict::Unauthenticated);
        let other_challenge = rx.offer(&tagged(Some(&m), challenge ^ 1));
        // HELLO and HELLO_ACK are tagged under challenge 0 whatever the session's is.
        let before = matches!(f, Frame::Hello(_) | Frame::HelloAck(_));
        prop_assert_eq!(matches!(other_challenge, Verdict::Unauthenticated), !before);
        prop_assert_eq!(rx.stats.unauthenticated, 2 + u64::from(!before));
        prop_assert_eq!(rx.stats.bad, 0);
    }

    #[test]
    fn duplicated_and_reordered_frames_are_counted_and_only_newer_ones_pass(
        order in prop::collection::vec(0u64..40, 1..120),
        session in any::<u32>(),
    ) {
        let mut rx = Receiver::new(session, None);
        let (mut newest, mut dup, mut ooo, mut fresh) = (None::<u64>, 0, 0, 0);
        for &s in &order {
            let d = bytes_of(&Header { session, seq: s, timestamp_us: s }, &Frame::Bye);
            let v = rx.offer(&d);
            match newest {
                Some(n) if s == n => { dup += 1; prop_assert_eq!(v, Verdict::Duplicate); }
                Some(n) if s < n => { ooo += 1; prop_assert_eq!(v, Verdict::OutOfOrder); }
                _ => {
                    fresh += 1;
                    newest = Some(s);
                    prop_assert!(matches!(v, Verdict::Accepted(h, Frame::Bye) if h.seq == s));
                }
            }
        }
        prop_assert_eq!(
            (rx.stats.received, rx.stats.duplicate, rx.stats.out_of_order, rx.stats.bad),
            (fresh, dup, ooo, 0)
        );
        prop_assert_eq!(rx.last_seq(), newest);
    }

    #[test]
    fn states_with_any_mask_and_values_merge_without_panic(
        frames in prop::collection::vec((any::<u32>(), bytes_of_len(8, 64)), 1..20),
    ) {
        let mut m = StateMerge::default();
        let mut incomplete = 0;
        for (mask, b) in &frames {
            let Frame::State(mut s) = frame_from(3, b) else { unreachable!() };
            s.mask = *mask;
            let x = m.apply(&s, &[1.0, 2.0, 3.0, 4.0]);
            use quadrig_bridge::native::wire::mask as k;
            let att = mask & k::EULER != 0
                || (mask & k::QUAT != 0 && enu_quaternion_to_euler(s.quat).is_some());
            let needed = mask & k::POS != 0 && mask & k::VEL != 0 && att
                && mask & (k::BODY_RATES | k::EULER_RATES) != 0;
            incomplete += u64::from(!needed);
            if mask & k::POS != 0 {
                prop_assert_eq!(x.pos.map(f64::to_bits), s.pos.map(f64::to_bits));
            }
            if mask & k::MOTORS == 0 {
                prop_assert_eq!(x.motor_speeds, [1.0, 2.0, 3.0, 4.0]);
            }
        }
        prop_assert_eq!(m.incomplete, incomplete);
    }
}
