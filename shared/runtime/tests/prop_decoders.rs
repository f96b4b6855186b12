//! No bytes from outside make the process side panic: the UDP bridge's frames (arbitrary
//! datagrams, truncated or padded frames, wrong magic, wrong kind or tick), the topic types
//! from raw bytes, the per-process cycle logs read back from disk, and the START command's
//! numbers (epoch, period, phases) in the cycle schedule.

use proptest::prelude::*;
use quadrig::msg::{ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::bridge::native::{
    decode_header, decode_reply, decode_request, encode_reply, encode_request, FrameHeader, INIT,
    MAGIC, REPLY_LEN, REQUEST_LEN, STATE, STEP,
};
use quadrig_runtime::cycle::Schedule;
use quadrig_runtime::log::{self, CycleRecord};
use quadrig_runtime::wire::Wire;
use quadrig_runtime::{Mode, Role};

fn bytes_of_len(lo: usize, hi: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), lo..hi)
}

fn state_from(b: &[u8]) -> PlantState {
    let mut buf = [0u8; core::mem::size_of::<PlantState>()];
    for (d, s) in buf.iter_mut().zip(b.iter().cycle()) {
        *d = *s;
    }
    PlantState::from_bytes(&buf).expect("exact length")
}

fn cmd_from(b: &[u8]) -> MotorCmd {
    let mut buf = [0u8; core::mem::size_of::<MotorCmd>()];
    for (d, s) in buf.iter_mut().zip(b.iter().cycle()) {
        *d = *s;
    }
    MotorCmd::from_bytes(&buf).expect("exact length")
}

/// A datagram that starts with the magic and a kind, then anything.
fn framed() -> impl Strategy<Value = Vec<u8>> {
    (
        prop_oneof![Just(INIT), Just(STEP), Just(STATE), any::<u32>()],
        any::<u64>(),
        bytes_of_len(0, 300),
    )
        .prop_map(|(kind, tick, rest)| {
            let mut v = MAGIC.to_ne_bytes().to_vec();
            v.extend(kind.to_ne_bytes());
            v.extend(tick.to_ne_bytes());
            v.extend(rest);
            v
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_datagrams_never_panic(d in prop_oneof![bytes_of_len(0, 400), framed()], want in any::<u64>()) {
        let h = decode_header(&d);
        if let Some(h) = h {
            prop_assert_eq!(h.magic, MAGIC);
        }
        if let Some((h, _)) = decode_request(&d) {
            prop_assert_eq!(d.len(), REQUEST_LEN);
            prop_assert!(h.kind == INIT || h.kind == STEP);
        }
        if decode_reply(&d, want).is_some() {
            prop_assert_eq!(d.len(), REPLY_LEN);
            prop_assert_eq!(h.map(|h| (h.kind, h.tick)), Some((STATE, want)));
        }
    }

    #[test]
    fn frames_round_trip_and_any_damage_is_refused(
        body in bytes_of_len(1, 200),
        tick in any::<u64>(),
        cut in any::<usize>(),
        extra in bytes_of_len(1, 16),
        flip in 0usize..4,
    ) {
        let state = state_from(&body);
        let mut rep = [0u8; REPLY_LEN];
        encode_reply(&mut rep, tick, &state);
        let got = decode_reply(&rep, tick).expect("a reply decodes");
        prop_assert_eq!(got.bytes(), state.bytes());
        prop_assert!(decode_reply(&rep, tick.wrapping_add(1)).is_none(), "another tick");
        prop_assert!(decode_request(&rep).is_none(), "a reply is not a request");
        // Truncated, padded, wrong magic.
        let n = cut % REPLY_LEN;
        prop_assert!(decode_reply(&rep[..n], tick).is_none());
        let mut long = rep.to_vec();
        long.extend(&extra);
        prop_assert!(decode_reply(&long, tick).is_none());
        let mut bad = rep;
        bad[flip] ^= 0x40;
        prop_assert!(decode_reply(&bad, tick).is_none());

        let cmd = cmd_from(&body);
        let mut req = [0u8; REQUEST_LEN];
        for kind in [INIT, STEP] {
            encode_request(&mut req, kind, tick, &cmd);
            let (h, c) = decode_request(&req).expect("a request decodes");
            prop_assert_eq!(h, FrameHeader { magic: MAGIC, kind, tick });
            prop_assert_eq!(c.bytes(), cmd.bytes());
            prop_assert!(decode_request(&req[..cut % REQUEST_LEN]).is_none());
            prop_assert!(decode_reply(&req, tick).is_none());
        }
        encode_request(&mut req, STATE, tick, &cmd);
        prop_assert!(decode_request(&req).is_none(), "wrong kind");
    }

    #[test]
    fn topic_types_from_any_bytes(b in bytes_of_len(0, 300)) {
        prop_assert_eq!(PlantState::from_bytes(&b).is_some(), b.len() == core::mem::size_of::<PlantState>());
        prop_assert_eq!(ControlCmd::from_bytes(&b).is_some(), b.len() == core::mem::size_of::<ControlCmd>());
        prop_assert_eq!(MotorCmd::from_bytes(&b).is_some(), b.len() == core::mem::size_of::<MotorCmd>());
    }

    #[test]
    fn cycle_logs_from_any_text_never_panic(text in any::<String>(), cols in prop::collection::vec("[-0-9.eE+naif]{0,24}", 0..40)) {
        let _ = log::parse::<PlantState>("x", text.as_bytes());
        let _ = log::parse::<MotorCmd>("x", text.as_bytes());
        // A right header, then a line of arbitrary columns.
        let doc = format!("{}\n{}\n", log::header::<ControlCmd>(), cols.join(","));
        let _ = log::parse::<ControlCmd>("x", doc.as_bytes());
    }

    /// A written log reads back as written, whatever the message's bit patterns.
    #[test]
    fn cycle_logs_round_trip(body in bytes_of_len(1, 200), stamps in prop::array::uniform4(any::<u64>())) {
        let rec = CycleRecord {
            present: 1,
            published: u8::from(stamps[0] % 2 == 0),
            flags: stamps[1] as u32,
            deadline_ns: stamps[2],
            wake_ns: stamps[3],
            msg: state_from(&body),
            ..CycleRecord::default()
        };
        let dir = std::env::temp_dir().join(format!("quadrig-prop-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("plant.csv");
        log::write(&path, &[rec]).expect("write");
        let back = log::read::<PlantState>(&path).expect("read");
        let _ = std::fs::remove_dir_all(&dir);
        prop_assert_eq!(back.len(), 1);
        // NaN payloads compare by their text form (NaN's sign and payload bits are not kept).
        let same = back[0].msg.floats().iter().zip(rec.msg.floats()).all(|(a, b)| {
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
        });
        prop_assert!(same, "{:?} vs {:?}", back[0].msg, rec.msg);
        prop_assert_eq!(back[0].deadline_ns, rec.deadline_ns);
        prop_assert_eq!(back[0].flags, rec.flags);
    }

    /// START's epoch, period and phases come from another process: no value makes the
    /// schedule's arithmetic panic.
    #[test]
    fn schedule_from_any_start_never_panics(
        t0 in any::<u64>(), period in any::<u64>(), c in any::<u64>(), m in any::<u64>(),
        k in any::<u64>(), end in any::<u64>(), n in any::<u64>(),
        mode in 0u32..4, role in 0u32..4,
    ) {
        let s = Schedule {
            mode: Mode::from_u32(mode).unwrap_or(Mode::Realtime),
            role: Role::from_u32(role).unwrap_or(Role::Ctrl),
            t0,
            period,
            phase_c: c,
            phase_m: m,
        };
        let _ = (s.slot_start(k), s.deadline(k), s.period_end(k), s.phase());
        let _ = s.lateness(k, end);
        let _ = s.catch_up(k, end, n);
    }
}
