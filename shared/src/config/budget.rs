//! The memory budget: what a flight preallocates (the processes' cycle logs, the telemetry
//! rows, the timing histograms, the fractional operators' memory), counted from the
//! message crate's record sizes before anything is allocated.

use super::{ConfigError, RunConfig};
use crate::control::ControllerKind;
use crate::fractional::FoMethod;
use serde::{Deserialize, Serialize};

/// Default memory budget of a flight's preallocations, MiB (`sim.memory_budget_mb`).
pub const DEFAULT_MEMORY_BUDGET_MB: u64 = 2048;
/// Largest memory budget accepted, MiB (1 TiB).
pub const MAX_MEMORY_BUDGET_MB: u64 = 1 << 20;
/// What a flight preallocates, bytes ([`RunConfig::memory`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MemoryEstimate {
    /// The three processes' cycle logs: `(N + 1)` slots of the plant's and `N` each of the
    /// controller's and the mixer's (`quadrig_msg::record::slot_bytes`).
    pub cycle_logs: u64,
    /// The telemetry rows (`rig sim`, and `rig run`'s merge): `N |TelemetryRow|`.
    pub telemetry: u64,
    /// The timing histograms of the three processes.
    pub histograms: u64,
    /// FOBSMC's twelve Grunwald-Letnikov operators (weights and mirrored history,
    /// `3 (L - 1)` values each; `L = N + 1` for gl-full); 0 for Oustaloup.
    pub fo_memory: u64,
}

impl MemoryEstimate {
    /// The sum, bytes.
    pub fn total(&self) -> u64 {
        self.cycle_logs
            .saturating_add(self.telemetry)
            .saturating_add(self.histograms)
            .saturating_add(self.fo_memory)
    }
}

impl RunConfig {
    /// What one flight of this configuration preallocates (docs/design.md, outputs of a
    /// run): the three processes' cycle logs, the telemetry rows, the processes' timing
    /// histograms and FOBSMC's Grunwald-Letnikov memory. Counted before anything is
    /// allocated, so that a flight too large for the machine is refused, not aborted.
    pub fn memory(&self) -> MemoryEstimate {
        use core::mem::size_of;
        use quadrig_msg::record::{slot_bytes, HISTOGRAMS_PER_PROCESS, HISTOGRAM_BYTES};
        use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
        let n = self.sim.cycles() as u64;
        let cycle_logs = (n + 1)
            .saturating_mul(slot_bytes::<PlantState>() as u64)
            .saturating_add(
                n.saturating_mul((slot_bytes::<ControlCmd>() + slot_bytes::<MotorCmd>()) as u64),
            );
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
            cycle_logs,
            telemetry: n.saturating_mul(size_of::<crate::telemetry::TelemetryRow>() as u64),
            histograms: (3 * HISTOGRAMS_PER_PROCESS * HISTOGRAM_BYTES) as u64,
            fo_memory,
        }
    }

    /// Refuses a flight whose [`RunConfig::memory`] exceeds `sim.memory_budget_mb`.
    pub fn check_memory(&self) -> Result<(), ConfigError> {
        let m = self.memory();
        let budget = self.sim.memory_budget_mb;
        if m.total() <= budget.saturating_mul(1 << 20) {
            return Ok(());
        }
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        let s = &self.sim;
        let mut detail = format!(
            "{} cycles ({} Hz x {} s): cycle logs {:.1} MiB, telemetry {:.1} MiB, histograms {:.1} MiB",
            s.cycles(),
            s.rate_hz,
            s.duration_s,
            mib(m.cycle_logs),
            mib(m.telemetry),
            mib(m.histograms)
        );
        if m.fo_memory > 0 {
            detail += &format!(", fractional memory {:.1} MiB", mib(m.fo_memory));
        }
        Err(ConfigError::MemoryBudget {
            needed_mib: mib(m.total()),
            budget_mib: budget,
            detail,
        })
    }
}
