//! The plant's cycle loop: cycles `0..=N` (the last one only steps to `x_N`), on its timer
//! in realtime and event mode, woken by `m_{k-1}` in lockstep.

use super::error::ShellError;
use super::handshake::Handshake;
use super::ports::Io;
use super::run::{ns_as_u32, Run};
use super::{inject, Outcome, ShellOptions};
use crate::clock::{now_ns, sleep_until, Wake};
use crate::cycle::{self, check_input, wait_step, Expect, InputCheck, WaitStep};
use crate::log::CycleRecord;
use crate::signals::termination_requested;
use crate::wire::Wire;
use crate::Mode;
use quadrig::msg::{MotorCmd, PlantState};
use quadrig::node::PlantBackend;
use std::time::Duration;

pub(super) fn plant_loop(
    opts: &ShellOptions,
    hs: &Handshake,
    io: &mut Io<MotorCmd, PlantState>,
    run: &mut Run<PlantState>,
    backend: &mut dyn PlantBackend,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles() as u64;
    let zero = MotorCmd::default();
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mode = run.mode();
    let mut outcome = Outcome::Done;
    let mut k: u64 = 0;
    'cycles: while k <= n {
        if hs.stop_requested() {
            outcome = Outcome::Terminated;
            break;
        }
        let mut rec = CycleRecord::<PlantState>::default();
        let d;
        let check: InputCheck;
        if cycle::waits_for_upstream(mode, run.role(), k) {
            // Wait for m_{k-1}.
            let since = now_ns();
            let dr = loop {
                let dr = io.drain()?;
                let waited = now_ns().saturating_sub(since);
                match wait_step(
                    dr.arrivals.fresh(),
                    termination_requested(),
                    waited,
                    input_timeout,
                ) {
                    WaitStep::Proceed => break dr,
                    // The plant has no stand-in: wait_step never runs without input.
                    WaitStep::Idle | WaitStep::RunWithout => io.wait(Duration::from_millis(50))?,
                    WaitStep::Terminate => {
                        outcome = Outcome::Terminated;
                        break 'cycles;
                    }
                    WaitStep::TimedOut => {
                        return Err(ShellError::InputTimeout {
                            topic: MotorCmd::TOPIC,
                            cycle: k,
                            secs: opts.input_timeout.as_secs(),
                        })
                    }
                }
            };
            rec.wake_ns = now_ns();
            rec.receive_ns = ns_as_u32(dr.cost_ns);
            check = check_input(&dr.arrivals, io.newest_tick(), Expect::Any);
            d = io.newest.map_or(rec.wake_ns, |m| m.header.t_ns);
        } else {
            d = if mode == Mode::Lockstep {
                now_ns()
            } else {
                run.sched.slot_start(k)
            };
            if sleep_until(d) == Wake::Interrupted {
                continue;
            }
            rec.wake_ns = now_ns();
            check = if k > 0 {
                let dr = io.drain()?;
                rec.receive_ns = ns_as_u32(dr.cost_ns);
                check_input(&dr.arrivals, io.newest_tick(), Expect::Tick(k - 1))
            } else {
                check_input(&Default::default(), None, Expect::Nothing)
            };
        }
        rec.flags |= check.flags;
        run.tally.input(&check);
        rec.deadline_ns = d;
        let input = if k == 0 {
            None
        } else {
            Some(io.newest.as_ref().unwrap_or(&zero))
        };
        rec.input = input.map_or_else(Default::default, |m| m.header);
        rec.input_fnv = if input.is_some() { io.newest_fnv } else { 0 };
        let mut x = backend.step(input)?;
        x.flags |= rec.flags & cycle::FORWARDED;
        if k < n {
            inject(opts, k);
            rec.publish_ns = ns_as_u32(io.publish(&mut x)?);
            rec.published = true;
            if mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
        }
        rec.msg = x;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        k += 1;
        if opts.exit_after.is_some_and(|e| k >= e) && k <= n {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    Ok(outcome)
}
