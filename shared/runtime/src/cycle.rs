//! Per-cycle bookkeeping of the cycle loops, as pure functions: plain numbers in (sequence
//! numbers and ticks seen, clock readings already taken, the schedule), a decision out. No
//! clock, port or process here; the plant loop and the stage loop of [`crate::shell`] both
//! use this module, and `tests/cycle.rs` checks it case by case.
//!
//! What it decides:
//!
//! - per message received: the sequence gap before it ([`seq_gap`], [`SeqTracker`]), with
//!   wrapping arithmetic (`u64::MAX` then `0` is no gap);
//! - per drain of the input: fresh or not, and how many samples were lost, gaps plus
//!   superseded samples ([`Arrivals`]);
//! - per cycle: the input flags STALE and LOST ([`check_input`]), MISSED and overrun
//!   ([`Schedule::lateness`]), the slots a late realtime stage skips
//!   ([`Schedule::catch_up`]), the cycle an event-woken stage runs ([`woken_cycle`]),
//!   whether a lockstep/event wait proceeds, keeps waiting or gives up ([`wait_step`]), and
//!   when a stage that runs every period (the mixer) stops waiting for its input and runs
//!   the cycle without it ([`stand_in_grace_ns`], [`stand_in_due`], [`stage_wait`]);
//! - per run: the counters of the timing summary ([`Tally`]) and the cycle ranges that were
//!   not run ([`missing_ranges`]).
//!
//! The timing model these follow (slots, phases, deadlines) is the one of `docs/design.md`.

use crate::{Mode, Role};
use core::ops::Range;
use quadrig_msg::flags;

/// The flags a stage passes on from its input and its own cycle to its output: STALE and
/// LOST.
pub const FORWARDED: u32 = flags::STALE | flags::LOST;

/// Messages missing between the sequence numbers `last` and `seq` of two consecutive
/// receptions, in wrapping (serial-number) arithmetic: `seq - last - 1` when `seq` is ahead
/// of `last` by 1 to 2^63, else 0 (a repeat, or a sequence number behind `last`).
#[inline]
pub const fn seq_gap(last: u64, seq: u64) -> u64 {
    let ahead = seq.wrapping_sub(last);
    if ahead == 0 || ahead > 1 << 63 {
        0
    } else {
        ahead - 1
    }
}

/// Whether the plant's command age limit fires: the command for period `due` is needed, the
/// newest one received belongs to period `newest` (`None`: none yet), and `limit` periods
/// or more have passed without a fresh one. Counts periods of the rig's clock, never
/// wall time; a newest command ahead of `due` is not expired.
#[inline]
pub const fn command_expired(newest: Option<u64>, due: u64, limit: u64) -> bool {
    match newest {
        Some(t) => due.saturating_sub(t) >= limit,
        None => due >= limit,
    }
}

/// The clock of a plant backend's far end (a bridge's remote), kept apart from the plant's
/// own cycle count: only checked for going backwards.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RemoteClock {
    last: Option<u64>,
}

impl RemoteClock {
    /// Takes the far end's time of the newest state; true when it is behind the previous one.
    #[inline]
    pub fn observe(&mut self, t: u64) -> bool {
        let back = self.last.is_some_and(|l| t < l);
        self.last = Some(t);
        back
    }
}

/// The last sequence number received on one input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    last: Option<u64>,
}

impl SeqTracker {
    /// The last sequence number seen, if any.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// Takes the next received sequence number; returns the gap before it ([`seq_gap`]; 0
    /// for the first message). `seq` becomes the last one even when it is behind.
    #[inline]
    pub fn observe(&mut self, seq: u64) -> u64 {
        let gap = self.last.map_or(0, |last| seq_gap(last, seq));
        self.last = Some(seq);
        gap
    }
}

/// What one drain of an input received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Arrivals {
    /// Messages received.
    pub count: u64,
    /// Sum of the sequence gaps before them.
    pub gaps: u64,
}

impl Arrivals {
    /// Counts one message received after a sequence gap of `gap`.
    #[inline]
    pub fn add(&mut self, gap: u64) {
        self.count += 1;
        self.gaps = self.gaps.saturating_add(gap);
    }

    /// At least one message arrived.
    #[inline]
    pub fn fresh(&self) -> bool {
        self.count > 0
    }

    /// Samples never used: the gaps, plus all received but the newest (superseded).
    #[inline]
    pub fn lost(&self) -> u64 {
        self.gaps.saturating_add(self.count.saturating_sub(1))
    }
}

/// Which input a cycle needs to count as fresh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Expect {
    /// No input this cycle (the plant's cycle 0): never STALE or LOST.
    Nothing,
    /// Any new message (lockstep and event: the upstream message that woke the process).
    Any,
    /// A new message whose newest has this tick (realtime: the plant wants `m_{k-1}`, a
    /// stage wants tick `k`).
    Tick(u64),
}

/// The verdict on a cycle's input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputCheck {
    /// STALE and/or LOST ([`quadrig_msg::flags`]), or 0.
    pub flags: u32,
    /// Samples lost ([`Arrivals::lost`]; 0 under [`Expect::Nothing`]).
    pub lost: u64,
}

/// Flags a cycle's input: STALE when it is not the fresh input `expect` wants (`newest_tick`
/// is the tick of the newest message held, if any), LOST when samples were lost.
#[inline]
pub fn check_input(arrivals: &Arrivals, newest_tick: Option<u64>, expect: Expect) -> InputCheck {
    let fresh = match expect {
        Expect::Nothing => return InputCheck::default(),
        Expect::Any => arrivals.fresh(),
        Expect::Tick(t) => arrivals.fresh() && newest_tick == Some(t),
    };
    let lost = arrivals.lost();
    let mut f = 0;
    if !fresh {
        f |= flags::STALE;
    }
    if lost > 0 {
        f |= flags::LOST;
    }
    InputCheck { flags: f, lost }
}

/// Whether `role` in `mode` wakes on its own timer (slots on the cycle grid): the plant
/// except in lockstep, the stages in realtime only.
#[inline]
pub fn timer_driven(mode: Mode, role: Role) -> bool {
    match role {
        Role::Plant => mode != Mode::Lockstep,
        Role::Ctrl | Role::Mixer => mode == Mode::Realtime,
    }
}

/// Whether cycle `k` of `role` in `mode` waits for its upstream message before it runs:
/// stages in lockstep and event mode, and the lockstep plant after cycle 0.
#[inline]
pub fn waits_for_upstream(mode: Mode, role: Role, k: u64) -> bool {
    match role {
        Role::Plant => mode == Mode::Lockstep && k > 0,
        Role::Ctrl | Role::Mixer => mode != Mode::Realtime,
    }
}

/// One step of waiting for the upstream message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStep {
    /// A new message arrived: run the cycle.
    Proceed,
    /// Nothing yet, no reason to give up: block on the input event and look again (the
    /// stage loop first checks for a STOP command).
    Idle,
    /// Termination was requested: end the run (terminated).
    Terminate,
    /// Nothing for longer than the input timeout: fail.
    TimedOut,
    /// No input, but the cycle is due without it ([`stage_wait`] only): run it with none.
    RunWithout,
}

/// Decides a wait step from a drain (`fresh`), the termination flag and `waited_ns`, the
/// time since the reference point (the plant: start of this wait; a stage: its last input).
/// A fresh input wins over termination, termination over the timeout; `waited_ns` equal to
/// `timeout_ns` is not yet a timeout.
#[inline]
pub fn wait_step(fresh: bool, terminate: bool, waited_ns: u64, timeout_ns: u64) -> WaitStep {
    if fresh {
        WaitStep::Proceed
    } else if terminate {
        WaitStep::Terminate
    } else if waited_ns > timeout_ns {
        WaitStep::TimedOut
    } else {
        WaitStep::Idle
    }
}

/// A lockstep or event stage that runs every period (the mixer): how long after the
/// plant state of a cycle it waits for that cycle's input before it runs the cycle
/// without it. Event mode: 2 periods. Lockstep: 100 ms or the input timeout, whichever is
/// shorter. Realtime: `None` (the stage runs on its slot anyway).
#[inline]
pub fn stand_in_grace_ns(mode: Mode, period_ns: u64, input_timeout_ns: u64) -> Option<u64> {
    match mode {
        Mode::Realtime => None,
        Mode::Event => Some(period_ns.saturating_mul(2)),
        Mode::Lockstep => Some(LOCKSTEP_GRACE_NS.min(input_timeout_ns)),
    }
}

/// The lockstep bound of [`stand_in_grace_ns`], ns.
pub const LOCKSTEP_GRACE_NS: u64 = 100_000_000;

/// When cycle `k` of such a stage falls due without its input: `aux` is the tick and
/// publish stamp of the newest plant state held. The state of tick `k` arrived (the newest
/// has tick `k` or later; a newer one stands `tick - k` periods after it) and `grace_ns`
/// has passed since its stamp. `None` while no state of tick `k` or later is held.
#[inline]
pub fn stand_in_at(aux: Option<(u64, u64)>, k: u64, grace_ns: u64, period_ns: u64) -> Option<u64> {
    let (tick, t_ns) = aux.filter(|a| a.0 >= k)?;
    let back = (tick - k).saturating_mul(period_ns);
    Some(t_ns.saturating_sub(back).saturating_add(grace_ns))
}

/// Whether cycle `k` is due without its input at `now_ns` ([`stand_in_at`]).
#[inline]
pub fn stand_in_due(
    aux: Option<(u64, u64)>,
    k: u64,
    now_ns: u64,
    grace_ns: u64,
    period_ns: u64,
) -> bool {
    stand_in_at(aux, k, grace_ns, period_ns).is_some_and(|due| now_ns >= due)
}

/// [`wait_step`] for a stage that may run a cycle without its input: as there, except that
/// with no fresh input and no termination, a cycle that is `due` ([`stand_in_due`]) runs
/// ([`WaitStep::RunWithout`]) before the timeout is looked at.
#[inline]
pub fn stage_wait(
    fresh: bool,
    terminate: bool,
    waited_ns: u64,
    timeout_ns: u64,
    due: bool,
) -> WaitStep {
    match wait_step(fresh, terminate, waited_ns, timeout_ns) {
        WaitStep::Idle | WaitStep::TimedOut if due => WaitStep::RunWithout,
        w => w,
    }
}

/// The cycle an event-woken stage runs for its newest input (`newest_tick`; without one it
/// stays at `k`): that tick, or `None` (drop the input, run nothing) at or beyond the `n`
/// cycles planned.
#[inline]
pub fn woken_cycle(newest_tick: Option<u64>, k: u64, n: u64) -> Option<u64> {
    let tick = newest_tick.unwrap_or(k);
    (tick < n).then_some(tick)
}

/// Whether a cycle ran late.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Lateness {
    /// The work ended after the cycle's deadline (flag MISSED).
    pub missed: bool,
    /// The work ended after the end of the cycle's period.
    pub overrun: bool,
}

/// One role's cycle grid, from START: `t0`, the period and the phases, all ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// The scheduling mode.
    pub mode: Mode,
    /// Whose grid this is.
    pub role: Role,
    /// Start epoch (cycle 0's plant slot), CLOCK_MONOTONIC ns.
    pub t0: u64,
    /// Period, ns.
    pub period: u64,
    /// Controller phase within the period, ns.
    pub phase_c: u64,
    /// Mixer phase within the period, ns.
    pub phase_m: u64,
}

impl Schedule {
    /// The role's phase within the period: 0 for the plant, `phase_c`, `phase_m`.
    #[inline]
    pub fn phase(&self) -> u64 {
        match self.role {
            Role::Plant => 0,
            Role::Ctrl => self.phase_c,
            Role::Mixer => self.phase_m,
        }
    }

    /// Start of the period of cycle `k`: `t0 + k * period`.
    #[inline]
    fn base(&self, k: u64) -> u64 {
        self.t0.saturating_add(k.saturating_mul(self.period))
    }

    /// Start of cycle `k`'s slot for this role.
    #[inline]
    pub fn slot_start(&self, k: u64) -> u64 {
        self.base(k).saturating_add(self.phase())
    }

    /// Deadline of cycle `k`, the start of the next phase in the chain: the plant's is the
    /// controller's slot; the realtime controller's the mixer's slot; the mixer's and the
    /// event-woken controller's the next period; none (`u64::MAX`) in lockstep.
    #[inline]
    pub fn deadline(&self, k: u64) -> u64 {
        let base = self.base(k);
        match (self.mode, self.role) {
            (Mode::Lockstep, _) => u64::MAX,
            (_, Role::Plant) => base.saturating_add(self.phase_c),
            (Mode::Realtime, Role::Ctrl) => base.saturating_add(self.phase_m),
            _ => base.saturating_add(self.period),
        }
    }

    /// End of cycle `k`'s period: a period after the slot start for the plant and for
    /// realtime stages; for event-woken stages, the end of the period after cycle `k`'s
    /// (`t0 + (k + 2) * period`).
    #[inline]
    pub fn period_end(&self, k: u64) -> u64 {
        match (self.mode, self.role) {
            (Mode::Realtime, _) | (_, Role::Plant) => {
                self.slot_start(k).saturating_add(self.period)
            }
            _ => self.base(k.saturating_add(2)),
        }
    }

    /// Whether work of cycle `k` ending at `end_ns` missed its deadline and overran its
    /// period; never in lockstep.
    #[inline]
    pub fn lateness(&self, k: u64, end_ns: u64) -> Lateness {
        if self.mode == Mode::Lockstep {
            return Lateness::default();
        }
        Lateness {
            missed: end_ns > self.deadline(k),
            overrun: end_ns > self.period_end(k),
        }
    }

    /// A timer-driven stage about to run cycle `k` at `now_ns`: if cycle `k`'s slot is over
    /// (`now_ns >= slot_start(k) + period`), the cycles to skip, `k..j` with `j` the cycle
    /// whose slot contains `now_ns` (at most `n`, the cycles planned); else `None`.
    #[inline]
    pub fn catch_up(&self, k: u64, now_ns: u64, n: u64) -> Option<Range<u64>> {
        let slot_end = self.slot_start(k).saturating_add(self.period);
        if now_ns < slot_end {
            return None;
        }
        let since = now_ns - self.t0.saturating_add(self.phase());
        let j = (since / self.period.max(1)).min(n);
        Some(k..j.max(k))
    }
}

/// The counters of a process's timing summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that missed their deadline, plus cycles skipped.
    pub misses: u64,
    /// Cycles that overran their period.
    pub overruns: u64,
    /// Cycles with a STALE input.
    pub stale: u64,
    /// Input samples lost (gaps and superseded samples).
    pub lost: u64,
    /// Plant: cycles in which the command age limit fired and the safe output went out.
    pub expired: u64,
    /// Plant: states whose far-end clock went backwards (a bridge's remote reset).
    pub remote_time_backwards: u64,
}

impl Tally {
    /// Counts the samples an input check found lost.
    #[inline]
    pub fn input(&mut self, check: &InputCheck) {
        self.lost = self.lost.saturating_add(check.lost);
    }

    /// Counts skipped cycles as misses.
    #[inline]
    pub fn skipped(&mut self, cycles: &Range<u64>) {
        self.misses += cycles.end.saturating_sub(cycles.start);
    }

    /// Counts one cycle run with `flags` and `late`; returns `flags` with MISSED added if
    /// the cycle missed its deadline.
    #[inline]
    pub fn cycle(&mut self, cycle_flags: u32, late: Lateness) -> u32 {
        let mut f = cycle_flags;
        if late.missed {
            f |= flags::MISSED;
            self.misses += 1;
        }
        if late.overrun {
            self.overruns += 1;
        }
        if f & flags::STALE != 0 {
            self.stale += 1;
        }
        self.cycles += 1;
        f
    }
}

/// The cycles a process did not run, counted as it runs: every gap counted, the first
/// [`MissingCycles::KEPT`] of them kept as `[first, last]` ranges (their room is reserved
/// up front: counting never allocates).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MissingCycles {
    /// Cycles not run.
    pub count: u64,
    /// Gaps (runs of cycles not run).
    pub gaps: u64,
    /// The longest gap, cycles.
    pub longest: u64,
    /// The first gaps, `[first, last]`, in order.
    pub ranges: Vec<[u64; 2]>,
    /// The cycle expected next.
    next: u64,
}

impl MissingCycles {
    /// Gaps kept as ranges.
    pub const KEPT: usize = 1024;

    /// Counting from cycle `from` (a restart joining a running flight: its first cycle).
    pub fn new(from: u64) -> Self {
        MissingCycles {
            ranges: Vec::with_capacity(Self::KEPT),
            next: from,
            ..Self::default()
        }
    }

    /// Counts afresh from cycle `from` (keeps the reserved room).
    pub fn restart_at(&mut self, from: u64) {
        self.ranges.clear();
        (self.count, self.gaps, self.longest, self.next) = (0, 0, 0, from);
    }

    /// Cycle `k` ran (cycles come in increasing order; an earlier one is ignored).
    #[inline]
    pub fn ran(&mut self, k: u64) {
        if k > self.next {
            self.gap(self.next, k - 1);
        }
        self.next = self.next.max(k + 1);
    }

    /// The flight's `planned` cycles are over: the ones after the last run are missing.
    pub fn end(&mut self, planned: u64) {
        if planned > self.next {
            self.gap(self.next, planned - 1);
            self.next = planned;
        }
    }

    #[cold]
    fn gap(&mut self, a: u64, b: u64) {
        let n = b - a + 1;
        self.count += n;
        self.gaps += 1;
        self.longest = self.longest.max(n);
        if self.ranges.len() < Self::KEPT {
            self.ranges.push([a, b]);
        }
    }
}

/// The runs of `false` in `present` (cycle `i` ran or not), as inclusive cycle ranges
/// `[first, last]` in order.
pub fn missing_ranges(present: impl IntoIterator<Item = bool>) -> Vec<[u64; 2]> {
    let mut out: Vec<[u64; 2]> = Vec::new();
    for (k, p) in (0u64..).zip(present) {
        if !p {
            match out.last_mut() {
                Some(last) if last[1] + 1 == k => last[1] = k,
                _ => out.push([k, k]),
            }
        }
    }
    out
}
