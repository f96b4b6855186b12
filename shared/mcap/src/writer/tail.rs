//! What the last chunk needs of a whole flight, gathered row by row as the flight goes:
//! the reference path (every `planned / 2000`-th row and the last), the flags where they
//! change (the merged rows' and each process's own, the mixer's failsafe flags) and the
//! last row. Its size does not grow with the flight's length, only with how often the
//! flags change, and that is capped ([`FlagChanges::KEPT`]).

use super::chunk::pose_due;
use crate::logs::ProcLogs;
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;

/// A flag word's changes, `(tick, flags)` where it differs from the one before (the first
/// against 0): the edges of each flag, and nothing else, are in it.
#[derive(Debug, Clone, Default)]
pub(crate) struct FlagChanges {
    changes: Vec<(u64, u32)>,
    prev: u32,
    /// Changes past [`FlagChanges::KEPT`], not kept.
    pub dropped: u64,
}

impl FlagChanges {
    /// The most changes kept per flag word (about 1 MiB).
    pub const KEPT: usize = 65_536;

    /// The word at `tick` is `f`.
    pub fn push(&mut self, tick: u64, f: u32) {
        if f != self.prev {
            self.prev = f;
            if self.changes.len() < Self::KEPT {
                self.changes.push((tick, f));
            } else {
                self.dropped += 1;
            }
        }
    }

    /// The changes kept, in order.
    pub fn changes(&self) -> impl Iterator<Item = (u64, u32)> + '_ {
        self.changes.iter().copied()
    }
}

/// The flight so far, as the last chunk needs it.
#[derive(Debug, Clone)]
pub(crate) struct Tail {
    pn: u64,
    path_every: u64,
    /// Rows seen.
    pub rows: usize,
    /// Poses due so far (the sequence number of the next one).
    pub poses: u32,
    /// The first row's tick.
    pub first_tick: Option<u64>,
    /// The reference path: `pos_ref` of every `path_every`-th row.
    pub path: Vec<[f64; 3]>,
    /// The last row, with the plant's publish stamp of its cycle.
    pub last: Option<(TelemetryRow, u64)>,
    /// The merged rows' flags.
    pub rig: FlagChanges,
    /// Each process's own flags (MISSED in a cycle it did not run), for a `rig run`.
    pub own: Option<[FlagChanges; 3]>,
    /// The flags of the motor commands the mixer published (its failsafe's).
    pub mixer_msg: FlagChanges,
}

impl Tail {
    /// Points of the reference path, about.
    const PATH_POINTS: u64 = 2000;

    /// Nothing seen yet, of a flight of `cfg` (with the processes' own logs if `procs`).
    pub fn new(cfg: &RunConfig, pn: u64, procs: bool) -> Self {
        Tail {
            pn,
            path_every: (cfg.sim.cycles() as u64 / Self::PATH_POINTS).max(1),
            rows: 0,
            poses: 0,
            first_tick: None,
            path: Vec::with_capacity(Self::PATH_POINTS as usize + 2),
            last: None,
            rig: FlagChanges::default(),
            own: procs.then(Default::default),
            mixer_msg: FlagChanges::default(),
        }
    }

    /// Row `r`, whose cycle is `procs`' entry `j` (when the flight has process logs).
    pub fn push(&mut self, r: &TelemetryRow, procs: Option<&ProcLogs>, j: usize) {
        let k = r.tick;
        self.first_tick.get_or_insert(k);
        if (self.rows as u64).is_multiple_of(self.path_every) {
            self.path.push(r.pos_ref);
        }
        self.rows += 1;
        self.poses += u32::from(pose_due(r, self.pn));
        self.rig.push(k, r.flags);
        let log = k * self.pn;
        let mut publ = log;
        if let (Some(p), Some(own)) = (procs, self.own.as_mut()) {
            publ = p.publish_times(j, log).0;
            let [pf, cf, mf] = p.own_flags_at(j);
            for (o, f) in own.iter_mut().zip([pf, cf, mf]) {
                if let Some(f) = f {
                    o.push(k, f);
                }
            }
            if let Some(m) = p.mixer.get(j).filter(|m| m.is_present()) {
                self.mixer_msg.push(k, m.msg.flags);
            }
        } else {
            self.mixer_msg.push(k, r.flags);
        }
        self.last = Some((*r, publ));
    }

    /// The path's points: those kept and the last row's.
    pub fn path_points(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        self.path
            .iter()
            .copied()
            .chain(self.last.as_ref().map(|l| l.0.pos_ref))
    }
}
