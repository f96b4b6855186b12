//! The memory budget: what a flight preallocates (the processes' cycle rings, the timing
//! histograms, the launcher's recording buffers, the fractional operators' memory),
//! counted from the message crate's record sizes before anything is allocated. None of it
//! grows with the flight's length, except a gl-full operator's memory (its window is the
//! flight) and, in the in-process simulator, the telemetry rows it keeps
//! ([`RunConfig::check_memory_held`]).

use super::{ConfigError, RunConfig};
use crate::control::ControllerKind;
use crate::fractional::FoMethod;
use serde::{Deserialize, Serialize};

/// Default memory budget of a flight's preallocations, MiB (`sim.memory_budget_mb`).
pub const DEFAULT_MEMORY_BUDGET_MB: u64 = 2048;
/// Largest memory budget accepted, MiB (1 TiB).
pub const MAX_MEMORY_BUDGET_MB: u64 = 1 << 20;
/// Cycles the launcher holds per process while it merges and records a `rig run`, beside
/// the rings: the recording's blocks of 4096 cycles (one filling, six queued, two being
/// compressed, one back for reuse).
pub const LAUNCHER_CYCLES_HELD: u64 = 10 * 4096;
/// What a flight preallocates, bytes ([`RunConfig::memory`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MemoryEstimate {
    /// The three processes' cycle rings: `sim.ring_slots()` slots each
    /// (`quadrig_msg::record::slot_bytes`).
    pub cycle_rings: u64,
    /// What the launcher holds while it drains, merges and records: the rows and records
    /// of [`LAUNCHER_CYCLES_HELD`] cycles.
    pub launcher: u64,
    /// The timing histograms of the three processes.
    pub histograms: u64,
    /// FOBSMC's twelve Grunwald-Letnikov operators (weights and mirrored history,
    /// `3 (L - 1)` values each; `L = N + 1` for gl-full); 0 for Oustaloup.
    pub fo_memory: u64,
    /// The telemetry rows the in-process simulator keeps (`rig sim`, `compare`, ...):
    /// `N |TelemetryRow|`. Not part of [`MemoryEstimate::total`].
    pub telemetry_held: u64,
}

impl MemoryEstimate {
    /// What a `rig run` needs, bytes: rings, launcher, histograms, fractional memory.
    pub fn total(&self) -> u64 {
        self.cycle_rings
            .saturating_add(self.launcher)
            .saturating_add(self.histograms)
            .saturating_add(self.fo_memory)
    }
}

impl RunConfig {
    /// What one flight of this configuration preallocates (docs/design.md, outputs of a
    /// run). Counted before anything is allocated, so that a flight too large for the
    /// machine is refused, not aborted.
    pub fn memory(&self) -> MemoryEstimate {
        use core::mem::size_of;
        use quadrig_msg::record::{slot_bytes, HISTOGRAMS_PER_PROCESS, HISTOGRAM_BYTES};
        use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
        let n = self.sim.cycles() as u64;
        let per_cycle = (slot_bytes::<PlantState>()
            + slot_bytes::<ControlCmd>()
            + slot_bytes::<MotorCmd>()) as u64;
        let row = size_of::<crate::telemetry::TelemetryRow>() as u64;
        let fo = &self.controller.fo;
        let fo_memory = match (self.controller.kind, fo.method) {
            (ControllerKind::Fobsmc, FoMethod::Gl | FoMethod::GlFull) => {
                let window = if fo.method == FoMethod::GlFull {
                    n + 1
                } else {
                    fo.window as u64
                };
                12 * 3 * 8 * window.saturating_sub(1)
            }
            _ => 0,
        };
        MemoryEstimate {
            cycle_rings: self.sim.ring_slots().saturating_mul(per_cycle),
            launcher: LAUNCHER_CYCLES_HELD.min(n + 1) * (per_cycle + row),
            histograms: (3 * HISTOGRAMS_PER_PROCESS * HISTOGRAM_BYTES) as u64,
            fo_memory,
            telemetry_held: n.saturating_mul(row),
        }
    }

    /// Refuses a flight whose [`RunConfig::memory`] exceeds `sim.memory_budget_mb`.
    pub fn check_memory(&self) -> Result<(), ConfigError> {
        self.check_budget(false)
    }

    /// [`RunConfig::check_memory`] for the in-process simulator, which also keeps every
    /// telemetry row of the flight.
    pub fn check_memory_held(&self) -> Result<(), ConfigError> {
        self.check_budget(true)
    }

    fn check_budget(&self, held: bool) -> Result<(), ConfigError> {
        let m = self.memory();
        let total = m
            .total()
            .saturating_add(if held { m.telemetry_held } else { 0 });
        let budget = self.sim.memory_budget_mb;
        if total <= budget.saturating_mul(1 << 20) {
            return Ok(());
        }
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        let s = &self.sim;
        let mut detail = format!(
            "{} cycles ({} Hz x {} s): cycle rings {:.1} MiB ({} s each, `sim.ring_s`), launcher {:.1} MiB, histograms {:.1} MiB",
            s.cycles(),
            s.rate_hz,
            s.duration_s,
            mib(m.cycle_rings),
            s.ring_s,
            mib(m.launcher),
            mib(m.histograms)
        );
        if m.fo_memory > 0 {
            detail += &format!(", fractional memory {:.1} MiB", mib(m.fo_memory));
        }
        if held {
            detail += &format!(
                ", telemetry kept by the simulator {:.1} MiB",
                mib(m.telemetry_held)
            );
        }
        Err(ConfigError::MemoryBudget {
            needed_mib: mib(total),
            budget_mib: budget,
            detail,
        })
    }
}
