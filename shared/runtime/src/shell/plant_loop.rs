//! The plant's cycle loop: cycles `0..=N` (the last one only steps to `x_N`), on its timer
//! in realtime and event mode, woken by `m_{k-1}` in lockstep.

use super::error::ShellError;
use super::handshake::Handshake;
use super::ports::Io;
use super::run::{ns_as_u32, Run};
use super::{inject, Outcome, ShellOptions, WAIT_SLICE};
use crate::clock::{now_ns, sleep_until, Wake};
use crate::cycle::{self, check_input, wait_step, Expect, InputCheck, WaitStep};
use crate::signals::termination_requested;
use crate::Mode;
use quadrig::config::RunConfig;
use quadrig::mixer::Mixer;
use quadrig::node::PlantBackend;
use quadrig_msg::CycleRecord;
use quadrig_msg::Topic;
use quadrig_msg::{flags, Header, MotorCmd, PlantState};

pub(super) fn plant_loop(
    opts: &ShellOptions,
    hs: &mut Handshake,
    io: &mut Io<MotorCmd, PlantState>,
    run: &mut Run<PlantState>,
    backend: &mut dyn PlantBackend,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles() as u64;
    let zero = MotorCmd::default();
    let age_limit = opts.config.failsafe.plant_age_periods;
    let safe = safe_output(&opts.config);
    let mut clock = cycle::RemoteClock::default();
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mode = run.mode();
    let mut outcome = Outcome::Done;
    // A lost link is flown under the mixer's failsafe for this many periods (it engages
    // on the first LINK_LOST state it reads), then the run ends naming the link.
    let linger = u64::from(opts.config.failsafe.stale_periods) + 2;
    let mut lost_since: Option<u64> = None;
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
                    WaitStep::Idle | WaitStep::RunWithout => {
                        hs.heartbeat(now_ns(), run.tally.cycles, run.tally.misses);
                        io.wait(WAIT_SLICE)?
                    }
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
            // Its slot began already: this cycle is a catch-up, not a wake-up.
            let behind = mode == Mode::Realtime && k > 0 && now_ns() > d;
            if sleep_until(d) == Wake::Interrupted {
                continue;
            }
            rec.wake_ns = now_ns();
            if behind {
                rec.flags |= flags::CATCH_UP;
            }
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
        // The command age limit: m_{k-1} is due; after `age_limit` periods without a fresh
        // one (the mixer hung or died) the safe output goes out instead, flagged.
        let expired = k > 0 && cycle::command_expired(io.newest_tick(), k - 1, age_limit);
        let input = if k == 0 {
            None
        } else if expired {
            Some(&safe)
        } else {
            Some(io.newest.as_ref().unwrap_or(&zero))
        };
        if expired {
            rec.flags |= flags::CMD_EXPIRED;
            run.tally.expired += 1;
        }
        rec.input = input.map_or_else(Default::default, |m| m.header);
        rec.input_fnv = match (input.is_some(), expired) {
            (true, false) => io.newest_fnv,
            _ => 0,
        };
        let mut x = backend.step(input)?;
        // The plant is the time authority: its own sequence number and cycle, whatever a
        // bridge's far end sent. The far end's clock is only checked for going backwards.
        if clock.observe(x.header.tick) {
            run.tally.remote_time_backwards += 1;
        }
        x.header.seq = k;
        x.header.tick = k;
        if x.flags & flags::LINK_LOST == 0 {
            lost_since = None;
        } else {
            let since = *lost_since.get_or_insert(k);
            if k - since >= linger {
                return Err(ShellError::LinkLost {
                    link: backend.describe(),
                    since,
                    cycle: k,
                });
            }
        }
        x.flags |= rec.flags & (cycle::FORWARDED | flags::CMD_EXPIRED);
        if k < n {
            inject(opts, k);
            rec.publish_ns = ns_as_u32(io.publish(&mut x)?);
            rec.published = 1;
            if mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
        }
        rec.msg = x;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        hs.heartbeat(rec.end_ns, run.tally.cycles, run.tally.misses);
        k += 1;
        if opts.exit_after.is_some_and(|e| k >= e) && k <= n {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    run.end_loop();
    Ok(outcome)
}

/// The plant's safe output when the command age limit fires: every motor at its lower
/// limit (the mixer's idle), flagged CMD_EXPIRED so that a bridge can send its disarm
/// frame instead.
fn safe_output(cfg: &RunConfig) -> MotorCmd {
    let idle = Mixer::new(&cfg.airframe, cfg.mixer.priority).idle();
    MotorCmd {
        header: Header::default(),
        omega: idle.omega,
        wrench_applied: idle.wrench,
        clamp_depth: 0.0,
        flags: flags::CMD_EXPIRED,
        _pad: 0,
    }
}
