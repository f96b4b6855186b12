//! The per-cycle bookkeeping ([`quadrig_runtime::cycle`]) case by case: no clock, no port,
//! no process; every input is a plain number.

use quadrig_msg::flags::{LOST, MISSED, STALE};
use quadrig_runtime::cycle::{
    check_input, command_expired, missing_ranges, seq_gap, stage_wait, stand_in_at, stand_in_due,
    stand_in_grace_ns, timer_driven, wait_step, waits_for_upstream, woken_cycle, Arrivals, Expect,
    InputCheck, Lateness, RemoteClock, Schedule, SeqTracker, Tally, WaitStep, LOCKSTEP_GRACE_NS,
};
use quadrig_runtime::{Mode, Role};

const MAX: u64 = u64::MAX;

#[test]
fn seq_gap_table() {
    // (last, seq, messages missing in between)
    let cases: &[(u64, u64, u64)] = &[
        (0, 1, 0),
        (0, 2, 1),
        (5, 10, 4),
        (7, 7, 0),   // repeat
        (10, 3, 0),  // behind
        (MAX, 0, 0), // wrap, consecutive
        (MAX, 1, 1), // wrap, one lost
        (MAX - 1, 1, 2),
        (MAX, MAX, 0),
        (MAX - 3, MAX, 2),
        (0, 1 << 63, (1 << 63) - 1), // the largest step still read as ahead
        (0, (1 << 63) + 1, 0),       // read as behind
        (3, MAX, 0),                 // read as behind (MAX is 4 before 3, wrapping)
    ];
    for &(last, seq, want) in cases {
        assert_eq!(seq_gap(last, seq), want, "seq_gap({last}, {seq})");
    }
}

#[test]
fn seq_tracker_table() {
    // (sequence numbers received in order, the gap reported for each)
    let cases: &[(&[u64], &[u64])] = &[
        (&[0, 1, 2], &[0, 0, 0]),
        (&[0, 3], &[0, 2]),
        (&[7], &[0]), // the first message has no gap, whatever its number
        (&[MAX], &[0]),
        (&[MAX - 1, MAX, 0, 1], &[0, 0, 0, 0]),
        (&[MAX, 2], &[0, 2]),
        (&[5, 4, 5], &[0, 0, 0]), // behind, then one ahead of the (new) last
        (&[5, 5, 6], &[0, 0, 0]),
    ];
    for &(seqs, gaps) in cases {
        let mut t = SeqTracker::default();
        let got: Vec<u64> = seqs.iter().map(|&s| t.observe(s)).collect();
        assert_eq!(got, gaps, "{seqs:?}");
        assert_eq!(t.last(), seqs.last().copied());
    }
}

/// What a drain of `seqs` after `last` yields.
fn drain(last: Option<u64>, seqs: &[u64]) -> Arrivals {
    let mut t = SeqTracker::default();
    if let Some(l) = last {
        t.observe(l);
    }
    let mut a = Arrivals::default();
    for &s in seqs {
        a.add(t.observe(s));
    }
    a
}

#[test]
fn arrivals_table() {
    // (last seen before the drain, drained, fresh, lost)
    let cases: &[(Option<u64>, &[u64], bool, u64)] = &[
        (Some(9), &[], false, 0),
        (None, &[], false, 0),
        (None, &[0], true, 0),
        (Some(9), &[10], true, 0),
        (Some(9), &[10, 11, 12], true, 2), // two superseded
        (Some(9), &[12], true, 2),         // two gaps
        (Some(9), &[11, 14], true, 4),     // gaps 1 + 2, one superseded
        (Some(MAX), &[0], true, 0),
        (Some(MAX), &[0, 1], true, 1),
        (Some(MAX - 1), &[1], true, 2),
        (Some(MAX), &[3], true, 3),
    ];
    for &(last, seqs, fresh, lost) in cases {
        let a = drain(last, seqs);
        assert_eq!(a.count, seqs.len() as u64);
        assert_eq!(
            (a.fresh(), a.lost()),
            (fresh, lost),
            "{last:?} then {seqs:?}"
        );
    }
}

#[test]
fn check_input_table() {
    let none = Arrivals::default();
    let one = drain(Some(4), &[5]);
    let gap = drain(Some(4), &[7]); // 2 lost
    let two = drain(Some(4), &[5, 6]); // 1 superseded
                                       // (arrivals, tick of the newest held, expectation, flags, lost)
    let cases: &[(Arrivals, Option<u64>, Expect, u32, u64)] = &[
        // the plant's cycle 0: nothing expected, nothing flagged
        (none, None, Expect::Nothing, 0, 0),
        (gap, Some(3), Expect::Nothing, 0, 0),
        // lockstep/event: any new message will do
        (one, Some(3), Expect::Any, 0, 0),
        (gap, Some(3), Expect::Any, LOST, 2),
        (two, Some(3), Expect::Any, LOST, 1),
        (none, Some(3), Expect::Any, STALE, 0),
        // realtime: a new message with the expected tick
        (one, Some(3), Expect::Tick(3), 0, 0),
        (one, Some(2), Expect::Tick(3), STALE, 0), // new, but an old tick
        (none, Some(3), Expect::Tick(3), STALE, 0), // right tick, but held from before
        (none, None, Expect::Tick(0), STALE, 0),   // nothing ever arrived
        (gap, Some(3), Expect::Tick(3), LOST, 2),
        (gap, Some(1), Expect::Tick(3), STALE | LOST, 2),
        (two, Some(MAX), Expect::Tick(MAX), LOST, 1),
    ];
    for (i, &(a, tick, expect, f, lost)) in cases.iter().enumerate() {
        assert_eq!(
            check_input(&a, tick, expect),
            InputCheck { flags: f, lost },
            "case {i}: {a:?} {tick:?} {expect:?}"
        );
    }
}

#[test]
fn who_waits_and_who_ticks() {
    use Mode::{Event, Lockstep, Realtime};
    use Role::{Ctrl, Mixer, Plant};
    // (mode, role, timer-driven, waits at cycle 0, waits at cycle 1)
    let cases = [
        (Realtime, Plant, true, false, false),
        (Realtime, Ctrl, true, false, false),
        (Realtime, Mixer, true, false, false),
        (Lockstep, Plant, false, false, true),
        (Lockstep, Ctrl, false, true, true),
        (Lockstep, Mixer, false, true, true),
        (Event, Plant, true, false, false),
        (Event, Ctrl, false, true, true),
        (Event, Mixer, false, true, true),
    ];
    for (mode, role, timed, w0, w1) in cases {
        assert_eq!(timer_driven(mode, role), timed, "{mode:?} {role:?}");
        assert_eq!(
            waits_for_upstream(mode, role, 0),
            w0,
            "{mode:?} {role:?} k=0"
        );
        assert_eq!(
            waits_for_upstream(mode, role, 1),
            w1,
            "{mode:?} {role:?} k=1"
        );
        assert_eq!(waits_for_upstream(mode, role, MAX), w1);
    }
}

#[test]
fn wait_step_table() {
    let t = 5_000_000_000;
    // (fresh, termination requested, waited ns, decision)
    let cases = [
        (true, false, 0, WaitStep::Proceed),
        (true, true, 0, WaitStep::Proceed), // a fresh input is used even when terminating
        (true, false, t + 1, WaitStep::Proceed), // and even after the timeout
        (false, false, 0, WaitStep::Idle),
        (false, false, t, WaitStep::Idle), // exactly the timeout: not yet
        (false, false, t + 1, WaitStep::TimedOut),
        (false, true, 0, WaitStep::Terminate),
        (false, true, t + 1, WaitStep::Terminate), // termination wins over the timeout
        (false, false, MAX, WaitStep::TimedOut),
    ];
    for (fresh, term, waited, want) in cases {
        assert_eq!(
            wait_step(fresh, term, waited, t),
            want,
            "fresh {fresh} term {term} waited {waited}"
        );
    }
    assert_eq!(wait_step(false, false, 1, 0), WaitStep::TimedOut);
    assert_eq!(wait_step(false, false, 0, 0), WaitStep::Idle);
}

#[test]
fn stand_in_grace_per_mode() {
    let ms = 1_000_000;
    assert_eq!(stand_in_grace_ns(Mode::Realtime, ms, 5_000 * ms), None);
    assert_eq!(stand_in_grace_ns(Mode::Event, ms, 5_000 * ms), Some(2 * ms));
    assert_eq!(
        stand_in_grace_ns(Mode::Lockstep, ms, 5_000 * ms),
        Some(LOCKSTEP_GRACE_NS)
    );
    assert_eq!(LOCKSTEP_GRACE_NS, 100 * ms);
    assert_eq!(
        stand_in_grace_ns(Mode::Lockstep, ms, 30 * ms),
        Some(30 * ms)
    );
}

#[test]
fn stand_in_due_table() {
    let (t, g) = (1_000, 2_000); // period, grace
                                 // (newest plant state (tick, stamp), cycle k, now, due at)
    let cases = [
        (None, 0, MAX, None),                         // no state yet: never
        (Some((4, 10_000)), 5, MAX, None),            // only an older state: never
        (Some((5, 10_000)), 5, 11_999, Some(12_000)), // the state of k: stamp + grace
        (Some((5, 10_000)), 5, 12_000, Some(12_000)), // exactly then: due
        (Some((7, 10_000)), 5, 10_000, Some(10_000)), // a newer one, 2 periods on
        (Some((9, 1_000)), 0, 2_000, Some(2_000)),    // the stamp saturates at 0
    ];
    for (aux, k, now, at) in cases {
        assert_eq!(stand_in_at(aux, k, g, t), at, "{aux:?} k {k}");
        assert_eq!(
            stand_in_due(aux, k, now, g, t),
            at.is_some_and(|a| now >= a),
            "{aux:?} k {k} now {now}"
        );
    }
}

#[test]
fn stage_wait_table() {
    let t = 5_000_000_000;
    // (fresh, termination, waited, due, decision)
    let cases = [
        (true, false, 0, true, WaitStep::Proceed), // a fresh input beats the stand-in
        (false, true, 0, true, WaitStep::Terminate),
        (false, false, 0, true, WaitStep::RunWithout),
        (false, false, t + 1, true, WaitStep::RunWithout), // runs rather than failing
        (false, false, t + 1, false, WaitStep::TimedOut),
        (false, false, 0, false, WaitStep::Idle),
    ];
    for (fresh, term, waited, due, want) in cases {
        assert_eq!(
            stage_wait(fresh, term, waited, t, due),
            want,
            "fresh {fresh} term {term} waited {waited} due {due}"
        );
    }
    // Not due, it is wait_step.
    for (fresh, term, waited) in [(true, false, 0), (false, false, t + 1), (false, true, 0)] {
        assert_eq!(
            stage_wait(fresh, term, waited, t, false),
            wait_step(fresh, term, waited, t)
        );
    }
}

#[test]
fn woken_cycle_table() {
    // (newest tick, current k, cycles planned, cycle to run)
    let cases = [
        (Some(0), 0, 10, Some(0)),
        (Some(4), 2, 10, Some(4)), // jumps ahead: 2 and 3 stay missing
        (Some(1), 5, 10, Some(1)), // an older tick is run as that cycle
        (Some(9), 9, 10, Some(9)),
        (Some(10), 9, 10, None), // the plant's final x_N: no cycle to run
        (Some(MAX), 3, 10, None),
        (None, 3, 10, Some(3)),
        (None, 10, 10, None),
    ];
    for (tick, k, n, want) in cases {
        assert_eq!(woken_cycle(tick, k, n), want, "{tick:?} at {k} of {n}");
    }
}

const T0: u64 = 1_000_000;
const P: u64 = 1_000;
const PC: u64 = 333;
const PM: u64 = 667;

fn sched(mode: Mode, role: Role) -> Schedule {
    Schedule {
        mode,
        role,
        t0: T0,
        period: P,
        phase_c: PC,
        phase_m: PM,
    }
}

#[test]
fn schedule_grid_table() {
    use Mode::{Event, Lockstep, Realtime};
    use Role::{Ctrl, Mixer, Plant};
    let k = 3;
    let base = T0 + k * P;
    // (mode, role, slot start, deadline, period end) of cycle k
    let cases = [
        (Realtime, Plant, base, base + PC, base + P),
        (Realtime, Ctrl, base + PC, base + PM, base + PC + P),
        (Realtime, Mixer, base + PM, base + P, base + PM + P),
        (Event, Plant, base, base + PC, base + P),
        (Event, Ctrl, base + PC, base + P, base + 2 * P),
        (Event, Mixer, base + PM, base + P, base + 2 * P),
        (Lockstep, Plant, base, MAX, base + P),
        (Lockstep, Ctrl, base + PC, MAX, base + 2 * P),
        (Lockstep, Mixer, base + PM, MAX, base + 2 * P),
    ];
    for (mode, role, slot, deadline, end) in cases {
        let s = sched(mode, role);
        assert_eq!(s.slot_start(k), slot, "{mode:?} {role:?} slot");
        assert_eq!(s.deadline(k), deadline, "{mode:?} {role:?} deadline");
        assert_eq!(s.period_end(k), end, "{mode:?} {role:?} period end");
    }
    // Far out on the grid nothing overflows.
    let s = sched(Realtime, Mixer);
    assert_eq!(s.slot_start(MAX), MAX);
    assert_eq!(s.deadline(MAX), MAX);
    assert_eq!(s.period_end(MAX), MAX);
}

#[test]
fn lateness_table() {
    use Mode::{Event, Lockstep, Realtime};
    use Role::{Ctrl, Mixer, Plant};
    let k = 2;
    let base = T0 + k * P;
    let ok = Lateness {
        missed: false,
        overrun: false,
    };
    let missed = Lateness {
        missed: true,
        overrun: false,
    };
    let both = Lateness {
        missed: true,
        overrun: true,
    };
    // (mode, role, end of work, verdict)
    let cases = [
        (Realtime, Plant, base + 100, ok),
        (Realtime, Plant, base + PC, ok), // ending exactly at the deadline is in time
        (Realtime, Plant, base + PC + 1, missed),
        (Realtime, Plant, base + P, missed),
        (Realtime, Plant, base + P + 1, both),
        (Realtime, Ctrl, base + PM, ok),
        (Realtime, Ctrl, base + PM + 1, missed),
        (Realtime, Ctrl, base + PC + P + 1, both),
        (Realtime, Mixer, base + P, ok),
        (Realtime, Mixer, base + P + 1, missed),
        (Realtime, Mixer, base + PM + P + 1, both),
        (Event, Plant, base + PC + 1, missed),
        (Event, Ctrl, base + P + 1, missed),
        (Event, Ctrl, base + 2 * P, missed),
        (Event, Ctrl, base + 2 * P + 1, both),
        (Event, Mixer, base + 2 * P + 1, both),
        // lockstep has no deadlines: nothing is ever late
        (Lockstep, Plant, base + 100 * P, ok),
        (Lockstep, Ctrl, MAX, ok),
        (Lockstep, Mixer, MAX, ok),
    ];
    for (mode, role, end, want) in cases {
        assert_eq!(
            sched(mode, role).lateness(k, end),
            want,
            "{mode:?} {role:?} end {end}"
        );
    }
}

#[test]
fn catch_up_table() {
    let n = 10;
    // (role, cycle about to run, now, cycles to skip)
    let cases = [
        (Role::Ctrl, 0, T0, None), // early: sleep until the slot
        (Role::Ctrl, 0, T0 + PC, None),
        (Role::Ctrl, 0, T0 + PC + P - 1, None), // still inside the slot
        (Role::Ctrl, 0, T0 + PC + P, Some(0..1)), // slot over: run cycle 1
        (Role::Ctrl, 0, T0 + PC + 5 * P + 500, Some(0..5)),
        (Role::Ctrl, 2, T0 + PC + 3 * P - 1, None),
        (Role::Ctrl, 2, T0 + PC + 3 * P, Some(2..3)),
        (Role::Ctrl, 2, T0 + PC + 50 * P, Some(2..10)), // never past the last cycle
        (Role::Mixer, 4, T0 + PM + 5 * P - 1, None),
        (Role::Mixer, 4, T0 + PM + 7 * P, Some(4..7)),
        (Role::Mixer, 9, MAX, Some(9..10)),
    ];
    for (role, k, now, want) in cases {
        assert_eq!(
            sched(Mode::Realtime, role).catch_up(k, now, n),
            want,
            "{role:?} k={k} now={now}"
        );
    }
}

#[test]
fn tally_counts() {
    let mut t = Tally::default();
    let late = Lateness {
        missed: true,
        overrun: false,
    };
    let over = Lateness {
        missed: true,
        overrun: true,
    };
    // (flags in, lateness, flags out)
    let cycles = [
        (0, Lateness::default(), 0),
        (STALE, Lateness::default(), STALE),
        (LOST, late, LOST | MISSED),
        (STALE | LOST, over, STALE | LOST | MISSED),
        (0, over, MISSED),
    ];
    for (f, l, want) in cycles {
        assert_eq!(t.cycle(f, l), want);
    }
    t.input(&InputCheck {
        flags: LOST,
        lost: 3,
    });
    t.input(&InputCheck::default());
    t.skipped(&(4..7));
    t.skipped(&(7..7));
    assert_eq!(
        t,
        Tally {
            cycles: 5,
            misses: 3 + 3,
            overruns: 2,
            stale: 2,
            lost: 3,
            ..Tally::default()
        }
    );
}

#[test]
fn command_age_limit_table() {
    // (newest command's period, period due, limit, expired)
    let cases: &[(Option<u64>, u64, u64, bool)] = &[
        (Some(9), 9, 3, false),  // fresh
        (Some(9), 11, 3, false), // two periods old
        (Some(9), 12, 3, true),  // three: the limit
        (Some(9), 40, 3, true),
        (Some(12), 9, 3, false), // ahead of the one due (a lockstep pre-send): not expired
        (None, 0, 3, false),     // none yet, at the start
        (None, 2, 3, false),
        (None, 3, 3, true),
        (Some(u64::MAX - 1), u64::MAX, 1, true),
        (Some(0), 0, 1, false),
    ];
    for &(newest, due, limit, want) in cases {
        assert_eq!(
            command_expired(newest, due, limit),
            want,
            "newest {newest:?} due {due} limit {limit}"
        );
    }
}

#[test]
fn remote_clock_flags_only_going_backwards() {
    let mut c = RemoteClock::default();
    let seen: Vec<bool> = [0u64, 1, 1, 5, 4, 4, 9, 0]
        .iter()
        .map(|&t| c.observe(t))
        .collect();
    assert_eq!(seen, [false, false, false, false, true, false, false, true]);
}

#[test]
fn missing_ranges_table() {
    let (y, n) = (true, false);
    let cases: &[(&[bool], &[[u64; 2]])] = &[
        (&[], &[]),
        (&[y, y, y], &[]),
        (&[n], &[[0, 0]]),
        (&[n, n, n], &[[0, 2]]),
        (&[y, n, n, y, n], &[[1, 2], [4, 4]]),
        (&[n, y, n, y, n, n], &[[0, 0], [2, 2], [4, 5]]),
    ];
    for &(present, want) in cases {
        assert_eq!(missing_ranges(present.iter().copied()), want, "{present:?}");
    }
}

/// A realtime controller that sleeps through cycles 2..5, then runs on: the skipped cycles
/// become one missing range and count as misses, as in `ctrl.timing.json`.
#[test]
fn a_late_realtime_stage_end_to_end() {
    let s = sched(Mode::Realtime, Role::Ctrl);
    let n = 8;
    let mut present = vec![false; n as usize];
    let mut tally = Tally::default();
    let mut k = 0;
    while k < n {
        // It wakes on time, except before cycle 2, when it wakes inside cycle 5's slot.
        let now = if k == 2 {
            s.slot_start(5) + 10
        } else {
            s.slot_start(k)
        };
        if let Some(skip) = s.catch_up(k, now, n) {
            tally.skipped(&skip);
            k = skip.end;
            continue;
        }
        let end = s.slot_start(k) + 100;
        tally.cycle(0, s.lateness(k, end));
        present[k as usize] = true;
        k += 1;
    }
    assert_eq!(missing_ranges(present), [[2, 4]]);
    assert_eq!((tally.cycles, tally.misses, tally.overruns), (5, 3, 0));
}
