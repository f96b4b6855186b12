//! The per-process record of a run: the cycle log (in its memory-mapped cycle file), the
//! histograms and the [`Tally`], filled once per cycle without allocating or a system call. The decisions (flags, lateness,
//! counts) are [`crate::cycle`]'s.

use crate::cycle::{MissingCycles, Schedule, Tally};
use crate::cycle_file::CycleFile;
use crate::handshake::Command;
use crate::hygiene::{LoopHygiene, Snapshot};
use crate::timing::{Hist, HistCreateError};
use crate::{Mode, Role};
use quadrig_msg::flags;
use quadrig_msg::CycleRecord;
use quadrig_msg::Topic;

/// The histograms of a process.
pub(super) struct Hists {
    pub(super) wake: Hist,
    pub(super) exec: Hist,
    pub(super) age: Hist,
    pub(super) ipc: Hist,
    pub(super) publish: Hist,
    pub(super) receive: Hist,
    pub(super) notify: Hist,
    /// Lateness of the plant's catch-up cycles (CATCH_UP), apart from its wake-ups.
    pub(super) catch_up: Hist,
}

impl Hists {
    pub(super) fn new() -> Result<Self, HistCreateError> {
        Ok(Hists {
            wake: Hist::new()?,
            exec: Hist::new()?,
            age: Hist::new()?,
            ipc: Hist::new()?,
            publish: Hist::new()?,
            receive: Hist::new()?,
            notify: Hist::new()?,
            catch_up: Hist::new()?,
        })
    }
}

/// Common per-process state of a run.
pub(super) struct Run<O: Topic> {
    /// The role's cycle grid (set from START by [`Run::arm`]).
    pub(super) sched: Schedule,
    pub(super) log: CycleFile<O>,
    pub(super) hists: Hists,
    pub(super) tally: Tally,
    /// START came after the flight's epoch: this process is a restart joining a running
    /// flight.
    pub(super) rejoining: bool,
    /// The first cycle of a rejoining process (the ones before were another process's, or
    /// not run), 0 otherwise.
    pub(super) joined_at: u64,
    /// The plant's bridge, once the flight is over (None for the simulator and the stages).
    pub(super) link: Option<super::report::LinkReport>,
    /// `tally.lost` at the last record (each record holds its own cycle's losses).
    lost_logged: u64,
    /// The loop's counters after its first cycle, and that cycle.
    counted_from: Option<(Snapshot, u64)>,
    /// The last cycle recorded.
    last_cycle: u64,
    /// What the loop did from its first cycle to its last ([`Run::end_loop`]).
    pub(super) hygiene: Option<LoopHygiene>,
    /// The cycles planned for this role.
    pub(super) planned: u64,
    /// The cycles it did not run, counted as it runs.
    pub(super) missing: MissingCycles,
    /// The first cycle's wake-up and the last one's end, ns (0: none yet).
    pub(super) first_wake: u64,
    pub(super) last_end: u64,
}

impl<O: Topic> Run<O> {
    pub(super) fn new(role: Role, log: CycleFile<O>, hists: Hists, planned: u64) -> Self {
        Run {
            sched: Schedule {
                mode: Mode::Realtime,
                role,
                t0: 0,
                period: 0,
                phase_c: 0,
                phase_m: 0,
            },
            log,
            hists,
            tally: Tally::default(),
            rejoining: false,
            joined_at: 0,
            link: None,
            lost_logged: 0,
            counted_from: None,
            last_cycle: 0,
            hygiene: None,
            planned,
            missing: MissingCycles::new(0),
            first_wake: 0,
            last_end: 0,
        }
    }

    /// Takes the mode, epoch and phases from START.
    pub(super) fn arm(&mut self, c: &Command, period: u64) {
        let s = &mut self.sched;
        s.mode = Mode::from_u32(c.mode).unwrap_or(Mode::Realtime);
        s.t0 = c.t0_ns;
        s.period = period;
        s.phase_c = c.phase_c_ns;
        s.phase_m = c.phase_m_ns;
        self.rejoining = crate::clock::now_ns() > c.t0_ns;
        self.log.arm(s.t0, s.mode);
    }

    /// The role.
    #[inline]
    pub(super) fn role(&self) -> Role {
        self.sched.role
    }

    /// The mode.
    #[inline]
    pub(super) fn mode(&self) -> Mode {
        self.sched.mode
    }

    /// Records cycle `k` and its timing (no allocation).
    #[inline]
    pub(super) fn record(&mut self, k: usize, mut rec: CycleRecord<O>) {
        let end = rec.end_ns;
        let late = self.sched.lateness(k as u64, end);
        rec.flags = self.tally.cycle(rec.flags, late);
        rec.overrun = u8::from(late.overrun);
        let h = &mut self.hists;
        let late_ns = rec.wake_ns.saturating_sub(rec.deadline_ns);
        if rec.flags & flags::CATCH_UP != 0 {
            h.catch_up.record(late_ns);
        } else {
            h.wake.record(late_ns);
        }
        h.exec.record(end.saturating_sub(rec.wake_ns));
        if rec.input.t_ns != 0 && rec.flags & flags::STALE == 0 {
            h.age.record(rec.wake_ns.saturating_sub(rec.input.t_ns));
        }
        h.receive.record(u64::from(rec.receive_ns));
        if rec.is_published() {
            h.publish.record(u64::from(rec.publish_ns));
        }
        h.ipc
            .record(u64::from(rec.receive_ns) + u64::from(rec.publish_ns));
        rec.lost =
            u32::try_from(self.tally.lost.saturating_sub(self.lost_logged)).unwrap_or(u32::MAX);
        self.lost_logged = self.tally.lost;
        rec.present = 1;
        self.log.write(k, &rec);
        self.last_cycle = k as u64;
        if self.first_wake == 0 {
            self.first_wake = rec.wake_ns;
            if self.rejoining {
                // A restart: the cycles before its first are not its own.
                self.missing.restart_at(k as u64);
            }
        }
        self.last_end = end;
        self.missing.ran(k as u64);
        if self.counted_from.is_none() {
            // One getrusage, once: cycle 0 may set things up; no later one may.
            self.counted_from = Some((Snapshot::take(), k as u64));
            crate::hygiene::arm_trap();
        }
    }

    /// The loop has flown its last cycle: what it did since its first
    /// ([`Run::hygiene`]). Called once by each loop as it leaves, before anything else
    /// runs on its thread (a loop that failed has no counts).
    pub(super) fn end_loop(&mut self) {
        crate::hygiene::disarm_trap();
        if let Some((a, from)) = self.counted_from {
            self.hygiene = Some(LoopHygiene::between(
                &a,
                from,
                &Snapshot::take(),
                self.last_cycle,
            ));
        }
    }

    /// The cycles not run, the flight over.
    pub(super) fn missing_at_end(&self) -> MissingCycles {
        let mut m = self.missing.clone();
        m.end(self.planned);
        m
    }
}

/// A duration in ns as a log field (saturating at `u32::MAX`).
#[inline]
pub(super) fn ns_as_u32(ns: u64) -> u32 {
    ns.min(u64::from(u32::MAX)) as u32
}
