//! Run configuration: presets, TOML layering, command-line overrides and validation.
//!
//! A run is resolved in layers ([`resolve`](RunConfig::resolve)): the airframe preset's
//! defaults, then a TOML file (`deny_unknown_fields`), then command-line flags. The result
//! is validated before anything starts ([`validate`](RunConfig::validate)): every error
//! names the field and its allowed range, and a flight whose preallocations exceed the
//! memory budget is refused ([`budget`]). [`units`] holds the checks behind the duration
//! and count flags.

mod budget;
mod resolve;
pub mod units;
mod validate;

pub use budget::{MemoryEstimate, DEFAULT_MEMORY_BUDGET_MB, MAX_MEMORY_BUDGET_MB};
pub use resolve::scenario_from_toml;
pub use units::{count_in, parse_seconds_in, seconds_in};

use crate::control::{ControllerConfig, ControllerKind, FoConfig, Tuning};
use crate::disturbance::DisturbanceConfig;
use crate::failsafe::FailsafeConfig;
use crate::fractional::FoMethod;
use crate::mixer::SaturationPriority;
use crate::model::Airframe;
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};

/// Current version of the metrics and timing JSON.
pub const SCHEMA_VERSION: u32 = 1;

/// Highest loop rate, Hz (`sim.rate_hz` in `(0, MAX_RATE_HZ]`).
pub const MAX_RATE_HZ: f64 = 100_000.0;
/// Longest flight, s (`sim.duration_s` in `(0, MAX_DURATION_S]`): seven days.
pub const MAX_DURATION_S: f64 = 604_800.0;
/// Default length of each process's cycle ring, s of flight (`sim.ring_s`).
pub const DEFAULT_RING_S: f64 = 10.0;
/// Longest cycle ring, s (`sim.ring_s` in `(0, MAX_RING_S]`).
pub const MAX_RING_S: f64 = 3600.0;
/// Timing of the simulation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Flight duration, s.
    pub duration_s: f64,
    /// RK4 substeps per cycle.
    pub substeps: u32,
    /// Budget for what a flight preallocates (cycle logs, telemetry, histograms,
    /// fractional-operator memory), MiB; [`RunConfig::memory`] must fit in it
    /// (default [`DEFAULT_MEMORY_BUDGET_MB`], left out of the TOML when default).
    #[serde(
        default = "default_memory_budget",
        skip_serializing_if = "is_default_memory_budget"
    )]
    pub memory_budget_mb: u64,
    /// Seconds of flight each process's cycle ring holds: the slack the launcher has to
    /// read the cycles out before the ring overwrites them (counted lost, never waited
    /// for). Default [`DEFAULT_RING_S`], left out of the TOML when default.
    #[serde(default = "default_ring_s", skip_serializing_if = "is_default_ring_s")]
    pub ring_s: f64,
}

pub(crate) fn default_ring_s() -> f64 {
    DEFAULT_RING_S
}

pub(crate) fn is_default_ring_s(v: &f64) -> bool {
    *v == DEFAULT_RING_S
}

pub(crate) fn default_memory_budget() -> u64 {
    DEFAULT_MEMORY_BUDGET_MB
}

pub(crate) fn is_default_memory_budget(v: &u64) -> bool {
    *v == DEFAULT_MEMORY_BUDGET_MB
}

impl SimConfig {
    /// Cycle period T, s.
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Number of cycles `N = round(duration * rate)`.
    pub fn cycles(&self) -> usize {
        (self.duration_s * self.rate_hz).round() as usize
    }

    /// Slots of each process's cycle ring: `ring_s` of cycles, at least one, at most the
    /// plant's `N + 1`.
    pub fn ring_slots(&self) -> u64 {
        ((self.ring_s * self.rate_hz).ceil() as u64).clamp(1, self.cycles() as u64 + 1)
    }
}

/// Mixer settings.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixerConfig {
    /// What to give up first when saturated.
    pub priority: SaturationPriority,
}

/// A fully resolved run configuration: everything the three nodes need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The reference trajectory.
    pub scenario: Scenario,
    /// The vehicle.
    pub airframe: Airframe,
    /// The controller.
    pub controller: ControllerConfig,
    /// Rate, duration, substeps.
    pub sim: SimConfig,
    /// Mixer.
    pub mixer: MixerConfig,
    /// Disturbances (all off by default).
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// The mixer's failsafe on stale or invalid commands and the plant's command age limit
    /// (`[failsafe]`; defaults when absent).
    #[serde(default)]
    pub failsafe: FailsafeConfig,
    /// How a bridge maps the motors onto an external plant's channels (`[bridge]`;
    /// defaults when absent; read only by the plant process over a bridge).
    #[serde(default)]
    pub bridge: crate::bridge::BridgeConfig,
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A value is outside its allowed range.
    #[error("invalid value for `{field}`: {value} (allowed: {allowed})")]
    OutOfRange {
        /// Dotted field path, e.g. `airframe.mass`.
        field: String,
        /// The offending value, as text.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// A name that is not one of the known presets.
    #[error("unknown {what} `{name}` (allowed: {allowed})")]
    UnknownName {
        /// What kind of name (airframe, scenario, ...).
        what: &'static str,
        /// The name given.
        name: String,
        /// The allowed names.
        allowed: String,
    },
    /// The flight's preallocations exceed `sim.memory_budget_mb`.
    #[error(
        "the flight needs {needed_mib:.1} MiB preallocated ({detail}), more than the memory \
         budget of {budget_mib} MiB (`sim.memory_budget_mb`, allowed [1, {max}]); shorten \
         `sim.duration_s`, lower `sim.rate_hz` or raise the budget",
        max = MAX_MEMORY_BUDGET_MB
    )]
    MemoryBudget {
        /// What the flight needs, MiB.
        needed_mib: f64,
        /// The budget, MiB.
        budget_mib: u64,
        /// The parts, in words.
        detail: String,
    },
    /// A field is missing or malformed in a way no range describes.
    #[error("invalid `{field}`: {reason}")]
    Invalid {
        /// Dotted field path.
        field: String,
        /// What is wrong, and what is allowed.
        reason: String,
    },
    /// The TOML text did not parse or did not match the schema (unknown field, wrong type).
    #[error("{source_name}: {message}")]
    Parse {
        /// The file or layer that failed.
        source_name: String,
        /// The parser's message, which names the field.
        message: String,
    },
}

/// Command-line overrides, applied after the file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--airframe`.
    pub airframe: Option<String>,
    /// `--controller`: a built-in family.
    pub controller: Option<ControllerKind>,
    /// `--controller NAME` of a plug-in law (`controller` is then `Plugin`): the
    /// configuration's `[controller.plugin]` keeps its parameters if it names the same law.
    pub plugin: Option<String>,
    /// `--scenario` resolved to a scenario (built-in or loaded from a file by the caller).
    pub scenario: Option<Scenario>,
    /// `--rate`.
    pub rate_hz: Option<f64>,
    /// `--duration`.
    pub duration_s: Option<f64>,
    /// `--alpha`.
    pub alpha: Option<f64>,
    /// `--fo-method`.
    pub fo_method: Option<FoMethod>,
    /// `--fo-window`.
    pub fo_window: Option<usize>,
    /// `--motor-speeds`.
    pub motor_speeds: Option<[f64; 4]>,
}

impl RunConfig {
    /// The defaults for an airframe preset: the paper's flight with FOBSMC.
    pub fn defaults(airframe: Airframe) -> Self {
        let realistic = !airframe.motor.ideal;
        let tuning = if realistic {
            Tuning {
                position_bandwidth: 1.5,
                attitude_bandwidth: 12.0,
                position_eta: 0.1,
                attitude_eta: 0.5,
                k2: 1.0,
                filter_bandwidth: 40.0,
                tilt_limit_deg: 35.0,
            }
        } else {
            Tuning {
                position_bandwidth: 2.0,
                attitude_bandwidth: 10.0,
                position_eta: 0.1,
                attitude_eta: 0.5,
                k2: 1.0,
                filter_bandwidth: 40.0,
                tilt_limit_deg: 0.0,
            }
        };
        RunConfig {
            scenario: Scenario::fixed_point(),
            airframe,
            controller: ControllerConfig {
                kind: ControllerKind::Fobsmc,
                tuning,
                fo: FoConfig::default(),
                gains: Default::default(),
                tuned: Default::default(),
                motor_speeds: [0.0; 4],
                plugin: None,
            },
            sim: SimConfig {
                rate_hz: 1000.0,
                duration_s: 10.0,
                substeps: 1,
                memory_budget_mb: DEFAULT_MEMORY_BUDGET_MB,
                ring_s: DEFAULT_RING_S,
            },
            mixer: MixerConfig::default(),
            disturbance: DisturbanceConfig::default(),
            failsafe: FailsafeConfig::default(),
            bridge: Default::default(),
        }
    }

    /// Parses a resolved configuration (as written by [`RunConfig::to_toml`]) and validates it.
    pub fn from_toml(name: &str, text: &str) -> Result<Self, ConfigError> {
        let cfg: RunConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            source_name: name.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The resolved configuration as TOML: the form the rig hands to its processes and
    /// writes as a run's `config.toml`. The gains the flight uses are written out in the
    /// flying family's `[controller.tuned.<kind>]` entry
    /// ([`ControllerConfig::with_gains_pinned`]), so the file shows them and flies them
    /// again; parsing it and writing it again gives the same text (and [`RunConfig::hash`]).
    pub fn to_toml(&self) -> String {
        let pinned = RunConfig {
            controller: self.controller.with_gains_pinned(),
            ..self.clone()
        };
        toml::to_string(&pinned).unwrap_or_default()
    }

    /// FNV-1a hash of the resolved configuration, exchanged at the rig's handshake.
    pub fn hash(&self) -> u64 {
        fnv1a(self.to_toml().as_bytes())
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}
