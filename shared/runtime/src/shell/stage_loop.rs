//! The cycle loop of a [`Stage`] (controller or mixer): cycles `0..N`, on its timer in
//! realtime (skipping the slots it woke too late for), woken by its upstream message in
//! lockstep and event mode (running the cycle that message belongs to).

use super::error::ShellError;
use super::handshake::Handshake;
use super::ports::Io;
use super::run::{ns_as_u32, Run};
use super::{inject, Outcome, ShellOptions, Stage, WAIT_SLICE};
use crate::clock::{now_ns, sleep_until, Wake};
use crate::cycle::{self, check_input, wait_step, woken_cycle, Expect, WaitStep};
use crate::log::CycleRecord;
use crate::signals::termination_requested;
use crate::wire::Wire;
use crate::Mode;

pub(super) fn stage_loop<S: Stage>(
    opts: &ShellOptions,
    hs: &mut Handshake,
    io: &mut Io<S::In, S::Out>,
    run: &mut Run<S::Out>,
    stage: &mut S,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles() as u64;
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mode = run.mode();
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
    'cycles: while k < n {
        if hs.stop_requested() {
            outcome = Outcome::Terminated;
            break;
        }
        let mut rec = CycleRecord::<S::Out>::default();
        let dr;
        let check;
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
            check = check_input(&dr.arrivals, io.newest_tick(), Expect::Tick(k));
        } else {
            // Lockstep and event: woken by the upstream event.
            dr = loop {
                let d = io.drain()?;
                let waited = now_ns().saturating_sub(last_input);
                match wait_step(
                    d.arrivals.fresh(),
                    termination_requested(),
                    waited,
                    input_timeout,
                ) {
                    WaitStep::Proceed => break d,
                    WaitStep::Idle => {
                        if hs.stop_requested() {
                            outcome = Outcome::Terminated;
                            break 'cycles;
                        }
                        hs.heartbeat(now_ns(), run.tally.cycles);
                        io.wait(WAIT_SLICE)?;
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
            rec.wake_ns = now_ns();
            last_input = rec.wake_ns;
            let Some(tick) = woken_cycle(io.newest_tick(), k, n) else {
                continue;
            };
            k = tick;
            rec.deadline_ns = io.newest.map_or(rec.wake_ns, |m| m.header().t_ns);
            check = check_input(&dr.arrivals, io.newest_tick(), Expect::Any);
        }
        rec.receive_ns = ns_as_u32(dr.cost_ns);
        rec.flags |= check.flags;
        run.tally.input(&check);
        if let (true, Some(input)) = (dr.arrivals.fresh(), io.newest) {
            rec.input = *input.header();
            rec.input_fnv = io.newest_fnv;
            let mut out = stage.step(&input);
            *out.flags_mut() |= (input.flags() | rec.flags) & cycle::FORWARDED;
            inject(opts, k);
            rec.publish_ns = ns_as_u32(io.publish(&mut out)?);
            rec.published = 1;
            if mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
            held = out;
        }
        rec.msg = held;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        hs.heartbeat(rec.end_ns, run.tally.cycles);
        k += 1;
        if opts.exit_after.is_some_and(|e| run.tally.cycles >= e) && k < n {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    Ok(outcome)
}
