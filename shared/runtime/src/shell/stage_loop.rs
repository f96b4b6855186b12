//! The cycle loop of a [`Stage`] (controller or mixer): cycles `0..N`, on its timer in
//! realtime (skipping the slots it woke too late for), woken by its upstream message in
//! lockstep and event mode (running the cycle that message belongs to). A stage that runs
//! every period (the mixer, [`Stage::EVERY_PERIOD`]) publishes on every realtime slot, and
//! in lockstep and event mode runs cycle `k` without its input once the plant state of
//! cycle `k` has waited out the grace of [`cycle::stand_in_grace_ns`].

use super::error::ShellError;
use super::handshake::Handshake;
use super::ports::Io;
use super::run::{ns_as_u32, Run};
use super::{inject, Outcome, ShellOptions, Stage};
use crate::clock::{now_ns, sleep_until, Wake};
use crate::cycle::{self, check_input, stage_wait, woken_cycle, Expect, WaitStep};
use crate::signals::termination_requested;
use crate::Mode;
use quadrig_msg::flags;
use quadrig_msg::CycleRecord;
use quadrig_msg::Topic;
use std::time::Duration;

/// Longest single block on the input event in lockstep and event mode, ns: the heartbeat
/// interval, so that a waiting process never looks hung.
const WAIT_SLICE_NS: u64 = crate::handshake::HEARTBEAT_NS;
/// A stand-in due sooner than this is waited for on the clock in [`POLL_NS`] steps, not on
/// the input event: the event's timed wait is only as fine as the kernel's tick (several
/// ms), far coarser than the 2-period grace of event mode.
const POLL_BELOW_NS: u64 = 20_000_000;
/// Step of that wait, ns (the input is drained after each).
const POLL_NS: u64 = 50_000;

pub(super) fn stage_loop<S: Stage>(
    opts: &ShellOptions,
    hs: &mut Handshake,
    io: &mut Io<S::In, S::Out, S::Aux>,
    run: &mut Run<S::Out>,
    stage: &mut S,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles() as u64;
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mode = run.mode();
    let period = run.sched.period;
    // Lockstep and event: how long a plant state waits for its command before the cycle
    // runs without one (stages that run every period only).
    let grace = if S::EVERY_PERIOD {
        cycle::stand_in_grace_ns(mode, period, input_timeout)
    } else {
        None
    };
    // Without a stand-in pending, how long to block before looking at the plant state
    // again: a period in event mode (the state comes on the plant's timer), else a slice.
    let idle_ns = match (grace, mode) {
        (Some(_), Mode::Event) => period.clamp(1, WAIT_SLICE_NS),
        _ => WAIT_SLICE_NS,
    };
    let mut held = S::Out::default();
    let mut outcome = Outcome::Done;
    let mut k: u64 = 0;
    let mut last_input = now_ns();
    if run.rejoining && cycle::timer_driven(mode, run.role()) {
        // A restart joining a running flight: it starts at the current slot. The slots
        // before were another process's (or not run): not this process's misses.
        if let Some(skip) = run.sched.catch_up(0, now_ns(), n) {
            run.joined_at = skip.end;
            k = skip.end;
        }
    }
    // Inputs dropped because they came for a cycle already run: LOST on the next cycle.
    let mut dropped: u64 = 0;
    'cycles: while k < n {
        if hs.stop_requested() {
            outcome = Outcome::Terminated;
            break;
        }
        let mut rec = CycleRecord::<S::Out>::default();
        let dr;
        let mut check;
        let fresh;
        let aux_ns;
        if cycle::timer_driven(mode, run.role()) {
            let d = run.sched.slot_start(k);
            if let Some(skip) = run.sched.catch_up(k, now_ns(), n) {
                // Woken too late for this slot (stopped, preempted): skip to the current
                // one. The skipped cycles stay absent from the log and count as misses.
                run.tally.skipped(&skip);
                k = skip.end;
                continue;
            }
            if sleep_until(d) == Wake::Interrupted {
                continue;
            }
            rec.wake_ns = now_ns();
            rec.deadline_ns = d;
            dr = io.drain()?;
            aux_ns = io.drain_aux()?;
            check = check_input(&dr.arrivals, io.newest_tick(), Expect::Tick(k));
            fresh = dr.arrivals.fresh();
        } else {
            // Lockstep and event: woken by the upstream event (or, for a stage that runs
            // every period, by the end of the plant state's grace).
            let mut cost = 0;
            let (d, without) = loop {
                let mut d = io.drain()?;
                cost += io.drain_aux()?;
                if grace.is_some() && d.arrivals.fresh() && io.newest_tick().is_some_and(|t| t < k)
                {
                    // A command for a cycle already run without it: too late, unused.
                    dropped += d.arrivals.count + d.arrivals.gaps;
                    last_input = now_ns();
                    d.arrivals = Default::default();
                }
                let now = now_ns();
                let due_at = grace.and_then(|g| cycle::stand_in_at(io.aux_stamp(), k, g, period));
                let waited = now.saturating_sub(last_input);
                match stage_wait(
                    d.arrivals.fresh(),
                    termination_requested(),
                    waited,
                    input_timeout,
                    due_at.is_some_and(|t| now >= t),
                ) {
                    WaitStep::Proceed => break (d, false),
                    WaitStep::RunWithout => {
                        rec.deadline_ns = due_at.unwrap_or(now);
                        break (d, true);
                    }
                    WaitStep::Idle => {
                        if hs.stop_requested() {
                            outcome = Outcome::Terminated;
                            break 'cycles;
                        }
                        hs.heartbeat(now, run.tally.cycles, run.tally.misses);
                        match due_at {
                            Some(t) if t.saturating_sub(now) < POLL_BELOW_NS => {
                                // EINTR is a wake-up: the loop looks at the flag again.
                                let _ = sleep_until(t.min(now + POLL_NS));
                            }
                            _ => {
                                let slice = due_at.map_or(idle_ns, |t| {
                                    t.saturating_sub(now).clamp(1_000, idle_ns)
                                });
                                io.wait(Duration::from_nanos(slice))?;
                            }
                        }
                    }
                    WaitStep::Terminate => {
                        outcome = Outcome::Terminated;
                        break 'cycles;
                    }
                    WaitStep::TimedOut => {
                        return Err(ShellError::InputTimeout {
                            topic: S::In::TOPIC,
                            cycle: k,
                            secs: opts.input_timeout.as_secs(),
                        })
                    }
                }
            };
            dr = d;
            aux_ns = cost;
            rec.wake_ns = now_ns();
            last_input = rec.wake_ns;
            if !without {
                let Some(tick) = woken_cycle(io.newest_tick(), k, n) else {
                    continue;
                };
                k = tick;
                rec.deadline_ns = io.newest.map_or(rec.wake_ns, |m| m.header().t_ns);
            }
            check = check_input(&dr.arrivals, io.newest_tick(), Expect::Any);
            fresh = !without;
        }
        if dropped > 0 {
            check.flags |= flags::LOST;
            check.lost += dropped;
            dropped = 0;
        }
        rec.receive_ns = ns_as_u32(dr.cost_ns + aux_ns);
        rec.flags |= check.flags;
        run.tally.input(&check);
        let input = if fresh { io.newest } else { None };
        if let Some(i) = &input {
            rec.input = *i.header();
            rec.input_fnv = io.newest_fnv;
        }
        if let Some(mut out) = stage.step(k, input.as_ref(), io.aux_newest.as_ref()) {
            *out.flags_mut() |= (input.map_or(0, |i| i.flags()) | rec.flags) & cycle::FORWARDED;
            inject(opts, k);
            rec.publish_ns = ns_as_u32(io.publish(&mut out)?);
            rec.published = 1;
            if mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
            held = out;
        }
        stage.check()?;
        rec.msg = held;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        hs.heartbeat(rec.end_ns, run.tally.cycles, run.tally.misses);
        k += 1;
        if opts.exit_after.is_some_and(|e| run.tally.cycles >= e) && k < n {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    run.end_loop();
    Ok(outcome)
}
