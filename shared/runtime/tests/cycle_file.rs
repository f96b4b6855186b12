//! The memory-mapped cycle file: records survive the writer, torn and unwritten slots are
//! told apart from complete ones, a reopened file goes on, a file of another log is
//! refused, and the timing rebuilt from a file counts what the records say.

use quadrig_msg::{flags, ControlCmd, Header, MotorCmd, PlantState};
use quadrig_msg::{CycleRecord, Topic};
use quadrig_runtime::cycle_file::{
    run_id, CycleFile, CycleFileError, CycleFileSpec, CycleFileView, Opened, HEADER_BYTES,
    MAX_CAPACITY,
};
use quadrig_runtime::shell::rebuild_timing;
use quadrig_runtime::{Mode, Role};
use std::os::unix::fs::FileExt;
use std::path::PathBuf;

fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("cycle_file")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d.join(format!("{name}.cycles"))
}

fn spec(role: Role, capacity: u64) -> CycleFileSpec {
    CycleFileSpec {
        role,
        capacity,
        planned: capacity,
        config_hash: 0x1234_5678_9abc_def0,
        period_ns: 1_000_000,
        run_id: run_id("r1-test"),
    }
}

/// A record of cycle `k` whose every field is derived from `k` and `v`.
fn rec(k: u64, v: u64) -> CycleRecord<ControlCmd> {
    let mut r = CycleRecord::<ControlCmd> {
        deadline_ns: 1_000_000 * k + v,
        wake_ns: 1_000_000 * k + v + 3_000,
        end_ns: 1_000_000 * k + v + 10_000,
        input: Header {
            seq: k,
            tick: k,
            t_ns: 1_000_000 * k + v + 1_000,
        },
        input_fnv: k ^ v,
        flags: 0,
        publish_ns: 500,
        receive_ns: 200,
        lost: 0,
        present: 1,
        published: 1,
        ..CycleRecord::default()
    };
    r.msg.header = Header {
        seq: k,
        tick: k,
        t_ns: r.end_ns,
    };
    r.msg.wrench = [k as f64, v as f64, -(k as f64), 0.5];
    r
}

#[test]
fn records_survive_a_writer_that_never_closed() {
    let path = scratch("survive");
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 100)).unwrap();
    f.arm(42, Mode::Realtime);
    for k in 0..60 {
        f.write(k as usize, &rec(k, 7));
    }
    // As after a kill: no drop, no unmap, no flush.
    std::mem::forget(f);
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(r.end.completed, 60);
    assert_eq!(r.end.last_cycle, Some(59));
    assert_eq!((r.end.torn, r.end.unwritten), (0, 40));
    assert_eq!(r.end.unwritten_before_end, 0);
    assert_eq!(r.records.len(), 100);
    for k in 0..60 {
        assert_eq!(r.records[k as usize], rec(k, 7), "record {k}");
    }
    assert!(r.records[60..].iter().all(|r| !r.is_present()));
    assert_eq!(r.info.role, Role::Ctrl);
    assert_eq!(r.info.t0_ns, 42);
    assert_eq!(r.info.mode, Some(Mode::Realtime));
    assert_eq!(r.info.pid, std::process::id());
    assert_eq!(r.info.type_name, "quadrig::ControlCmd/v1");
    assert!(!r.end.is_full());
}

#[test]
fn a_dropped_writer_leaves_every_record_and_holes_count_before_the_end() {
    let path = scratch("dropped");
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 10)).unwrap();
    for k in [0, 1, 2, 5, 6] {
        f.write(k, &rec(k as u64, 1));
    }
    drop(f);
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(r.end.completed, 5);
    assert_eq!(r.end.last_cycle, Some(6));
    assert_eq!(r.end.unwritten, 5);
    assert_eq!(r.end.unwritten_before_end, 2);
    assert!(r
        .end
        .line()
        .contains("5 of 10 cycles complete, last cycle 6"));
}

/// A ring of 10 slots for a flight of 25 cycles: each cycle goes into slot `k % 10`; a
/// cycle no reader took before it was overwritten is counted lost by the writer, and a
/// reader that keeps up loses nothing.
#[test]
fn the_ring_wraps_counts_what_it_overwrites_unread_and_a_drainer_keeping_up_loses_nothing() {
    use quadrig_runtime::cycle_file::{Drained, RingReader};
    let s = CycleFileSpec {
        planned: 25,
        ..spec(Role::Ctrl, 10)
    };
    // Nobody drains: cycles 0..15 are overwritten.
    let path = scratch("ring-unread");
    let mut f = CycleFile::<ControlCmd>::create(&path, &s).unwrap();
    for k in 0..25 {
        f.write(k, &rec(k as u64, 7));
    }
    assert_eq!(f.lost(), 15);
    drop(f);
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(
        (r.first_cycle, r.end.completed, r.end.last_cycle),
        (15, 10, Some(24))
    );
    assert_eq!((r.end.lost, r.end.lost_ranges.clone()), (15, vec![[0, 14]]));
    assert_eq!(r.records[0], rec(15, 7));
    assert!(
        r.end.line().contains("15 lost from the record"),
        "{}",
        r.end.line()
    );
    // A drainer that reads every 4 cycles: all 25, in order, nothing lost.
    let path = scratch("ring-drained");
    let mut f = CycleFile::<ControlCmd>::create(&path, &s).unwrap();
    let mut reader = RingReader::<ControlCmd>::open(&path, 0).unwrap();
    let mut got = Vec::new();
    for k in 0..25 {
        f.write(k, &rec(k as u64, 7));
        if k % 4 == 3 {
            reader
                .drain(u64::MAX, &mut |c, d| got.push((c, d)))
                .unwrap();
        }
    }
    reader
        .drain(u64::MAX, &mut |c, d| got.push((c, d)))
        .unwrap();
    assert_eq!(f.lost(), 0);
    assert_eq!(got.len(), 25);
    for (i, (c, d)) in got.iter().enumerate() {
        assert_eq!(*c, i as u64);
        assert_eq!(*d, Drained::Record(rec(i as u64, 7)));
    }
    assert!(reader.end().is_full(), "{:?}", reader.end());
    // A drainer that reads once, at the end, is told what it lost.
    let path = scratch("ring-late");
    let mut f = CycleFile::<ControlCmd>::create(&path, &s).unwrap();
    let mut late = RingReader::<ControlCmd>::open(&path, 0).unwrap();
    for k in 0..25 {
        f.write(k, &rec(k as u64, 7));
    }
    let mut kinds = [0u32; 2];
    late.drain(u64::MAX, &mut |_, d| {
        kinds[usize::from(matches!(d, Drained::Record(_)))] += 1
    })
    .unwrap();
    assert_eq!(kinds, [15, 10]);
    assert_eq!(late.end().lost, f.lost());
}

#[test]
fn torn_and_half_written_records_are_not_recovered() {
    let path = scratch("torn");
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 20)).unwrap();
    for k in 0..10 {
        f.write(k, &rec(k as u64, 3));
    }
    std::mem::forget(f);
    let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    let rb = CycleFile::<ControlCmd>::RECORD_BYTES as u64;
    let off = CycleFile::<ControlCmd>::slot_offset;
    // Slot 10: the whole record but no marker (killed just before the marker store).
    let full = rec(10, 3);
    file.write_at(bytemuck::bytes_of(&full), off(10)).unwrap();
    // Slot 11: half the record (killed during the copy).
    let half = rec(11, 3);
    file.write_at(&bytemuck::bytes_of(&half)[..rb as usize / 2], off(11))
        .unwrap();
    // Slot 12: a whole record with the marker of another slot.
    file.write_at(bytemuck::bytes_of(&rec(12, 3)), off(12))
        .unwrap();
    let wrong = CycleFile::<ControlCmd>::marker(1, 13);
    file.write_at(&wrong.to_ne_bytes(), off(12) + rb).unwrap();
    // Slot 13: a marker of a writer the header never counted (generation 2).
    file.write_at(bytemuck::bytes_of(&rec(13, 3)), off(13))
        .unwrap();
    let future = CycleFile::<ControlCmd>::marker(2, 13);
    file.write_at(&future.to_ne_bytes(), off(13) + rb).unwrap();
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(r.end.completed, 10);
    assert_eq!(r.end.last_cycle, Some(9));
    assert_eq!(r.end.torn, 4, "{:?}", r.end);
    assert_eq!(r.end.torn_cycles, vec![10, 11, 12, 13]);
    assert_eq!(r.end.unwritten, 6);
    for k in 10..14 {
        assert!(!r.records[k].is_present(), "slot {k} must not be recovered");
    }
    assert!(r.end.line().contains("4 torn"));
}

#[test]
fn a_reopened_file_goes_on_and_keeps_what_the_first_writer_wrote() {
    let path = scratch("reopen");
    let s = spec(Role::Ctrl, 100);
    let (mut f, how) = CycleFile::<ControlCmd>::open_or_create(&path, &s).unwrap();
    assert!(matches!(how, Opened::Created), "{how:?}");
    assert_eq!(f.generation(), 1);
    for k in 0..30 {
        f.write(k, &rec(k as u64, 1));
    }
    // Killed: the file is left as it is.
    std::mem::forget(f);
    let (mut f, how) = CycleFile::<ControlCmd>::open_or_create(&path, &s).unwrap();
    assert!(matches!(how, Opened::Reopened { generation: 2 }), "{how:?}");
    assert_eq!(f.capacity(), 100);
    // Its view before it writes: the first writer's records.
    assert_eq!(f.records().end.completed, 30);
    for k in 35..50 {
        f.write(k, &rec(k as u64, 2));
    }
    // A slot written again by the new writer holds the new record.
    f.write(10, &rec(10, 2));
    drop(f);
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(r.end.generations, 2);
    assert_eq!(r.end.completed, 45);
    assert_eq!(r.end.last_cycle, Some(49));
    assert_eq!(r.end.unwritten_before_end, 5);
    assert_eq!(r.end.torn, 0);
    assert_eq!(r.records[10], rec(10, 2));
    assert_eq!(r.records[29], rec(29, 1));
    assert_eq!(r.records[35], rec(35, 2));
    assert!(r.end.line().contains("2 writers"));
}

#[test]
fn a_header_of_another_log_is_refused_with_a_clear_error() {
    let path = scratch("mismatch");
    let f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 50)).unwrap();
    drop(f);
    // Another role.
    let e = CycleFile::<ControlCmd>::open(&path, &spec(Role::Mixer, 50)).unwrap_err();
    assert!(
        matches!(&e, CycleFileError::Mismatch { field: "role", .. }),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("role is ctrl, expected mixer"),
        "clear error: {msg}"
    );
    // Another message type (and so record size): refused by the writer and the reader.
    let e = CycleFile::<MotorCmd>::open(&path, &spec(Role::Ctrl, 50)).unwrap_err();
    assert!(
        matches!(
            &e,
            CycleFileError::Mismatch {
                field: "message type",
                ..
            }
        ),
        "{e}"
    );
    let e = CycleFile::<MotorCmd>::recover(&path).unwrap_err();
    assert!(e.to_string().contains("quadrig::ControlCmd/v1"), "{e}");
    // Another capacity, configuration, period or flight.
    for (field, s) in [
        ("capacity", spec(Role::Ctrl, 51)),
        (
            "config hash",
            CycleFileSpec {
                config_hash: 1,
                ..spec(Role::Ctrl, 50)
            },
        ),
        (
            "period",
            CycleFileSpec {
                period_ns: 250_000,
                ..spec(Role::Ctrl, 50)
            },
        ),
        (
            "run id",
            CycleFileSpec {
                run_id: run_id("r2-other"),
                ..spec(Role::Ctrl, 50)
            },
        ),
    ] {
        let e = CycleFile::<ControlCmd>::open(&path, &s).unwrap_err();
        assert!(
            matches!(&e, CycleFileError::Mismatch { field: f, .. } if *f == field),
            "{field}: {e}"
        );
    }
    // A record size the header does not agree with (same type name, other layout).
    let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    file.write_at(&999u32.to_ne_bytes(), 20).unwrap();
    let e = CycleFile::<ControlCmd>::recover(&path).unwrap_err();
    assert!(
        matches!(
            &e,
            CycleFileError::Mismatch {
                field: "record size",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("record size is 999"), "{e}");
}

#[test]
fn open_or_create_replaces_the_file_of_another_flight() {
    let path = scratch("replace");
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 20)).unwrap();
    f.write(0, &rec(0, 1));
    drop(f);
    let other = CycleFileSpec {
        run_id: run_id("r3-next-flight"),
        ..spec(Role::Ctrl, 20)
    };
    let (f, how) = CycleFile::<ControlCmd>::open_or_create(&path, &other).unwrap();
    assert!(
        matches!(
            &how,
            Opened::Replaced {
                reason: CycleFileError::Mismatch {
                    field: "run id",
                    ..
                }
            }
        ),
        "{how:?}"
    );
    assert_eq!(f.generation(), 1);
    drop(f);
    let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
    assert_eq!(
        (r.end.completed, r.end.unwritten, r.info.run_id),
        (0, 20, other.run_id)
    );
    // No temporary file is left beside it.
    let left: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(left.len(), 1, "{left:?}");
}

#[test]
fn not_a_cycle_file_truncated_and_too_large_are_errors() {
    let path = scratch("junk");
    std::fs::write(&path, b"plant.csv is not a cycle file").unwrap();
    let e = CycleFile::<PlantState>::recover(&path).unwrap_err();
    assert!(matches!(e, CycleFileError::NotACycleFile { .. }), "{e}");
    std::fs::write(&path, vec![7u8; HEADER_BYTES + 10]).unwrap();
    let e = CycleFile::<PlantState>::recover(&path).unwrap_err();
    assert!(matches!(e, CycleFileError::NotACycleFile { .. }), "{e}");
    let f = CycleFile::<PlantState>::create(&path, &spec(Role::Plant, 1000)).unwrap();
    drop(f);
    let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    file.set_len(CycleFile::<PlantState>::slot_offset(500))
        .unwrap();
    let e = CycleFile::<PlantState>::recover(&path).unwrap_err();
    assert!(matches!(e, CycleFileError::Truncated { .. }), "{e}");
    let e = CycleFile::<PlantState>::recover(&path.with_extension("none")).unwrap_err();
    assert!(e.is_not_found(), "{e}");
    let e =
        CycleFile::<PlantState>::create(&path, &spec(Role::Plant, MAX_CAPACITY + 1)).unwrap_err();
    assert!(matches!(e, CycleFileError::TooLarge(_)), "{e}");
}

#[test]
fn a_reader_beside_a_live_writer_sees_only_whole_records() {
    let path = scratch("live");
    let n = 20_000u64;
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, n)).unwrap();
    let writer = std::thread::spawn(move || {
        for k in 0..n {
            f.write(k as usize, &rec(k, k * 3));
            if k % 256 == 0 {
                std::thread::yield_now();
            }
        }
    });
    let mut reads = 0;
    loop {
        let r = CycleFile::<ControlCmd>::recover(&path).unwrap();
        for (k, c) in r.records.iter().enumerate() {
            if c.is_present() {
                assert_eq!(*c, rec(k as u64, k as u64 * 3), "record {k} torn");
            }
        }
        reads += 1;
        if r.end.completed == n {
            break;
        }
    }
    writer.join().unwrap();
    assert!(reads >= 1);
}

/// The live view's reader: one slot at a time, while the writer goes on. A slot gives its
/// record once complete and never a torn one; slots not yet written, and past the file's
/// capacity, give none; a reopened file's records (a later writer generation) are seen.
#[test]
fn a_view_beside_a_live_writer_gets_each_complete_slot_and_nothing_else() {
    let path = scratch("view");
    let n = 20_000u64;
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, n)).unwrap();
    let view = CycleFileView::<ControlCmd>::open(&path).unwrap();
    assert_eq!(view.get(0), None, "an unwritten slot");
    assert_eq!(view.get(n), None, "past the capacity");
    assert_eq!(view.get(u64::MAX), None);
    let writer = std::thread::spawn(move || {
        for k in 0..n {
            f.write(k as usize, &rec(k, k * 3));
            if k % 256 == 0 {
                std::thread::yield_now();
            }
        }
        f
    });
    // Chase the writer: the newest complete slot, as the live view reads it.
    let (mut k, mut got) = (0u64, 0u64);
    while k < n {
        match view.get(k) {
            Some(c) => {
                assert_eq!(c, rec(k, k * 3), "record {k} torn");
                got += 1;
                k += 1 + k % 7;
            }
            None => std::thread::yield_now(),
        }
    }
    let f = writer.join().unwrap();
    assert!(got > 1000, "{got} records read");
    drop(f);
    let mut g = CycleFile::<ControlCmd>::open(&path, &spec(Role::Ctrl, n)).unwrap();
    assert_eq!(g.generation(), 2);
    g.write(5, &rec(5, 99));
    assert_eq!(view.get(5), Some(rec(5, 99)), "a second writer's record");
}

#[test]
fn type_names_are_the_iceoryx2_type_names() {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: reading the type names the derive declared; the types are not sent here.
    unsafe {
        assert_eq!(
            <PlantState as ZeroCopySend>::type_name(),
            <PlantState as Topic>::TYPE_NAME
        );
        assert_eq!(
            <ControlCmd as ZeroCopySend>::type_name(),
            <ControlCmd as Topic>::TYPE_NAME
        );
        assert_eq!(
            <MotorCmd as ZeroCopySend>::type_name(),
            <MotorCmd as Topic>::TYPE_NAME
        );
    }
}

#[test]
fn rebuilt_timing_counts_what_the_records_say() {
    let path = scratch("rebuild");
    let mut f = CycleFile::<ControlCmd>::create(&path, &spec(Role::Ctrl, 10)).unwrap();
    f.arm(5_000, Mode::Realtime);
    for k in [0u64, 1, 2, 3, 6, 7] {
        let mut r = rec(k, 0);
        if k == 1 {
            r.flags |= flags::MISSED;
            r.overrun = 1;
        }
        if k == 2 {
            r.flags |= flags::STALE;
            r.published = 0;
            r.lost = 3;
        }
        f.write(k as usize, &r);
    }
    std::mem::forget(f);
    let log = CycleFile::<ControlCmd>::recover(&path).unwrap();
    let b = rebuild_timing(&log).unwrap();
    let t = &b.timing;
    assert_eq!(t.role, "ctrl");
    assert_eq!(t.mode, "realtime");
    assert_eq!(t.t0_ns, 5_000);
    assert_eq!(t.period_ns, 1_000_000);
    assert_eq!(t.config_hash, "123456789abcdef0");
    assert_eq!(t.cycles, 6);
    assert_eq!(t.cycles_planned, 10);
    // One MISSED record plus the two slots skipped before the last record.
    assert_eq!(t.deadline_misses, 3);
    assert_eq!(t.overruns, 1);
    assert_eq!(t.stale_inputs, 1);
    assert_eq!(t.lost_samples, 3);
    assert_eq!(t.missing_cycles, vec![[4, 5], [8, 9]]);
    assert_eq!(t.wake_ns.count, 6);
    // HDR histograms at 3 significant digits.
    assert!((3_000..=3_003).contains(&t.wake_ns.max), "{:?}", t.wake_ns);
    assert!((7_000..=7_007).contains(&t.exec_ns.p50), "{:?}", t.exec_ns);
    assert_eq!(t.input_age_ns.count, 5, "no age for the stale cycle");
    assert_eq!(t.ipc_publish_ns.count, 5);
    assert_eq!(t.sent.count, 5);
    assert_eq!(t.first_wake_ns, 3_000);
    assert_eq!(t.last_end_ns, 7_000_000 + 10_000);
    assert_eq!(t.outcome, quadrig_runtime::shell::Outcome::Failed);
    let names: Vec<&str> = b.hgrm.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "ctrl.wake.hgrm",
            "ctrl.exec.hgrm",
            "ctrl.input_age.hgrm",
            "ctrl.ipc.hgrm"
        ]
    );
    assert!(b.hgrm[0].1.starts_with("# ctrl wake latency"));
}
