//! No bytes from outside make the process side panic: the topic types from raw bytes, the
//! per-process cycle logs read back from disk, and the START command's numbers (epoch,
//! period, phases) in the cycle schedule. (The native bridge's frames: quadrig-bridge's
//! `prop_native`.)

use proptest::prelude::*;
use quadrig_msg::{ControlCmd, CycleRecord, MotorCmd, PlantState, Topic};
use quadrig_runtime::cycle::Schedule;
use quadrig_runtime::log;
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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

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
