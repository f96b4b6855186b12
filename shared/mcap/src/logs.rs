//! What a recording takes from the rig's processes: the three cycle logs of a `rig run`
//! ([`ProcLogs`]) and the topic messages in them. This is the one module that names the
//! rig's topic types and `CycleRecord`; the rest of the crate asks it for plain numbers
//! (flags, publish stamps, [`TimingMsg`]s).

use crate::cdr::{StateMsg, TimingMsg};
use quadrig::config::RunConfig;
use quadrig::failsafe::FailsafeEvent;
use quadrig_msg::CycleRecord;
use quadrig_msg::{ControlCmd, Header, MotorCmd, PlantState};

pub(crate) use quadrig_msg::flags;

/// The three processes' own cycle logs of a `rig run`, one record per cycle from cycle 0
/// (a log may end early: a process that stopped).
pub struct ProcLogs<'a> {
    /// plant-proc.
    pub plant: &'a [CycleRecord<PlantState>],
    /// ctrl-proc.
    pub ctrl: &'a [CycleRecord<ControlCmd>],
    /// mixer-proc.
    pub mixer: &'a [CycleRecord<MotorCmd>],
    /// The host verdict, when the host was probed.
    pub verdict: Option<String>,
}

impl ProcLogs<'_> {
    /// The publish stamps of cycle `i`: plant, ctrl, mixer (`log`, the log time, for a
    /// process whose log has ended).
    pub(crate) fn publish_times(&self, i: usize, log: u64) -> (u64, u64, u64) {
        let t = |h: Option<&Header>| h.map_or(log, |h| h.t_ns);
        (
            t(self.plant.get(i).map(|x| &x.msg.header)),
            t(self.ctrl.get(i).map(|x| &x.msg.header)),
            t(self.mixer.get(i).map(|x| &x.msg.header)),
        )
    }

    /// The `/timing/*` messages of cycle `i` (tick `k`): plant, ctrl, mixer, each if its
    /// log reaches the cycle.
    pub(crate) fn timing(&self, i: usize, k: u64) -> [Option<TimingMsg>; 3] {
        [
            self.plant.get(i).map(|x| timing_msg(k, x, &x.msg.header)),
            self.ctrl.get(i).map(|x| timing_msg(k, x, &x.msg.header)),
            self.mixer.get(i).map(|x| timing_msg(k, x, &x.msg.header)),
        ]
    }

    /// Entries `r0..r1` of each log (those it has).
    pub fn slice(&self, r0: usize, r1: usize) -> ProcLogs<'_> {
        fn cut<M>(log: &[CycleRecord<M>], r0: usize, r1: usize) -> &[CycleRecord<M>] {
            &log[r0.min(log.len())..r1.min(log.len())]
        }
        ProcLogs {
            plant: cut(self.plant, r0, r1),
            ctrl: cut(self.ctrl, r0, r1),
            mixer: cut(self.mixer, r0, r1),
            verdict: self.verdict.clone(),
        }
    }

    /// Each process's own flags at entry `i` (`MISSED` in a cycle it did not run; None
    /// past the end of its log): plant, ctrl, mixer.
    pub(crate) fn own_flags_at(&self, i: usize) -> [Option<u32>; 3] {
        fn own<M>(log: &[CycleRecord<M>], i: usize) -> Option<u32> {
            log.get(i).map(|r| {
                if r.is_present() {
                    r.flags
                } else {
                    flags::MISSED
                }
            })
        }
        [own(self.plant, i), own(self.ctrl, i), own(self.mixer, i)]
    }
}

/// The failsafe's entries and exits in the mixer's own log (the cycles it ran).
pub fn failsafe_events(cfg: &RunConfig, mixer: &[CycleRecord<MotorCmd>]) -> Vec<FailsafeEvent> {
    quadrig::failsafe::events(
        (0u64..)
            .zip(mixer)
            .filter(|(_, r)| r.is_present())
            .map(|(k, r)| (k, r.msg.flags)),
        cfg.failsafe.action,
        cfg.sim.period(),
    )
}

/// The `quadrig/msg/CycleTiming` message of a process's record `r` of cycle `k`, whose
/// message carries `header`.
pub fn timing_msg<M>(k: u64, r: &CycleRecord<M>, header: &Header) -> TimingMsg {
    TimingMsg {
        tick: k,
        present: r.is_present(),
        published: r.is_published(),
        flags: r.flags,
        overrun: r.is_overrun(),
        deadline_ns: r.deadline_ns,
        wake_ns: r.wake_ns,
        end_ns: r.end_ns,
        wake_latency_ns: r.wake_ns as i64 - r.deadline_ns as i64,
        publish_t_ns: header.t_ns,
        input_t_ns: r.input.t_ns,
        input_seq: r.input.seq,
        publish_cost_ns: r.publish_ns,
        receive_cost_ns: r.receive_ns,
    }
}

impl StateMsg {
    /// The message of a plant state as it comes off the bus (its own flags).
    pub fn of(s: &PlantState) -> Self {
        Self {
            tick: s.header.tick,
            pos: s.pos,
            vel: s.vel,
            euler: s.euler,
            rates: s.body_rates,
            motor_speeds: s.motor_speeds,
            flags: s.flags,
        }
    }
}

/// Cycle logs of a made-up `rig run`, for the tests: every record a function of its cycle.
#[cfg(test)]
pub(crate) mod fixture {
    use super::*;

    /// The default flight, `duration_s` long.
    pub(crate) fn config(duration_s: f64) -> RunConfig {
        let ov = quadrig::config::Overrides {
            duration_s: Some(duration_s),
            ..Default::default()
        };
        RunConfig::resolve(None, &ov).expect("the default flight resolves")
    }

    /// The record of cycle `i` holding `msg`: the process skips cycle 5 (and every 997th
    /// after), is STALE for 3 cycles in 700, MISSED and LOST in one in 1300, and overruns
    /// now and then.
    pub(crate) fn record<M>(i: usize, msg: M) -> CycleRecord<M> {
        let k = i as u64;
        CycleRecord {
            deadline_ns: 1_000_000 * k + 17,
            wake_ns: 1_000_000 * k + 17 + (k * 7919) % 5000,
            end_ns: 1_000_000 * k + 40_000 + (k * 31) % 900,
            input: Header {
                seq: k.saturating_sub(1),
                tick: k,
                t_ns: 1_000_000 * k + 3,
            },
            input_fnv: 0,
            flags: if i % 700 < 3 {
                flags::STALE
            } else if i % 1300 == 9 {
                flags::MISSED | flags::LOST
            } else {
                0
            },
            publish_ns: (i as u32 * 13) % 4000,
            receive_ns: (i as u32 * 17) % 3000,
            lost: 0,
            present: (i % 997 != 5) as u8,
            published: (i % 501 != 2) as u8,
            overrun: (i % 1999 == 11) as u8,
            _pad: [0; 5],
            msg,
        }
    }

    /// The header of the message of cycle `i`: published 50 to 51 us into the cycle.
    pub(crate) fn header(i: usize) -> Header {
        let k = i as u64;
        Header {
            seq: k,
            tick: k,
            t_ns: 1_000_000 * k + 50_000 + (k * 37) % 1000,
        }
    }

    /// The three logs of a flight of `n` cycles: the controller's ends 10 cycles early, the
    /// mixer's failsafe is engaged (stale) from cycle 4000 to 4299 when `n` reaches them.
    #[allow(clippy::type_complexity)]
    pub(crate) fn logs(
        n: usize,
    ) -> (
        Vec<CycleRecord<PlantState>>,
        Vec<CycleRecord<ControlCmd>>,
        Vec<CycleRecord<MotorCmd>>,
    ) {
        let plant = (0..n)
            .map(|i| {
                let flags = if i % 3000 < 4 { flags::ON_GROUND } else { 0 };
                let msg = PlantState {
                    header: header(i),
                    flags,
                    ..PlantState::default()
                };
                record(i, msg)
            })
            .collect();
        let ctrl = (0..n.saturating_sub(10))
            .map(|i| {
                let msg = ControlCmd {
                    header: header(i),
                    ..ControlCmd::default()
                };
                record(i, msg)
            })
            .collect();
        let mixer = (0..n)
            .map(|i| {
                let engaged = (4000..4300).contains(&i);
                let msg = MotorCmd {
                    header: header(i),
                    flags: if engaged {
                        flags::FAILSAFE | flags::FAILSAFE_STALE
                    } else {
                        0
                    },
                    ..MotorCmd::default()
                };
                record(i, msg)
            })
            .collect();
        (plant, ctrl, mixer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_logs_give_each_cycle_its_stamps_timing_and_own_flags() {
        let (plant, ctrl, mixer) = fixture::logs(20);
        let p = ProcLogs {
            plant: &plant,
            ctrl: &ctrl,
            mixer: &mixer,
            verdict: None,
        };
        let h = |i| fixture::header(i).t_ns;
        assert_eq!(p.publish_times(3, 99), (h(3), h(3), h(3)));
        // The controller's log ends at cycle 10: its stamp is the log time from there.
        assert_eq!(p.publish_times(12, 99), (h(12), 99, h(12)));
        let [pt, ct, mt] = p.timing(12, 12);
        assert!(ct.is_none());
        let pt = pt.unwrap();
        assert_eq!(pt, timing_msg(12, &plant[12], &plant[12].msg.header));
        assert_eq!(pt.wake_latency_ns, (12 * 7919) % 5000);
        assert_eq!(
            (pt.publish_t_ns, pt.input_t_ns, pt.input_seq),
            (h(12), 12_000_003, 11)
        );
        assert_eq!(mt.unwrap().tick, 12);
        let at = |i| p.own_flags_at(i);
        assert_eq!(at(12)[1], None, "the controller's log ends at cycle 10");
        assert!(at(14)[0].is_some() && at(14)[2].is_some());
        assert_eq!((0..7).map(|i| at(i)[0].unwrap()).collect::<Vec<_>>(), {
            let s = flags::STALE;
            // ON_GROUND from the plant's message is not its own flag; cycle 5 was missed.
            [s, s, s, 0, 0, flags::MISSED, 0]
        });
    }

    #[test]
    fn the_failsafe_events_come_from_the_cycles_the_mixer_ran() {
        let cfg = RunConfig::resolve(None, &quadrig::config::Overrides::default()).unwrap();
        let (_, _, mixer) = fixture::logs(5000);
        let ev = failsafe_events(&cfg, &mixer);
        let brief: Vec<_> = ev
            .iter()
            .map(|e| (e.kind.as_str(), e.tick, e.reason.as_str()))
            .collect();
        assert_eq!(brief, [("enter", 4000, "stale"), ("leave", 4300, "stale")]);
        // A cycle the mixer did not run does not end it.
        let mut mixer = mixer;
        mixer[4300].present = 0;
        assert_eq!(failsafe_events(&cfg, &mixer)[1].tick, 4301);
    }
}
