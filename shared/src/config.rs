//! Run configuration: presets, TOML layering, command-line overrides and validation.
//!
//! A run is resolved in layers: the airframe preset's defaults, then a TOML file
//! (`deny_unknown_fields`), then command-line flags. The result is validated before
//! anything starts: every error names the field and its allowed range.

use crate::control::{ControllerConfig, ControllerKind, FoConfig, GainOverrides, Tuning};
use crate::disturbance::DisturbanceConfig;
use crate::failsafe::FailsafeConfig;
use crate::fractional::FoMethod;
use crate::mixer::SaturationPriority;
use crate::model::{Airframe, Geometry};
use crate::scenario::{Scenario, ScenarioKind};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// Current version of the metrics and timing JSON.
pub const SCHEMA_VERSION: u32 = 1;

/// Highest loop rate, Hz (`sim.rate_hz` in `(0, MAX_RATE_HZ]`).
pub const MAX_RATE_HZ: f64 = 100_000.0;
/// Longest flight, s (`sim.duration_s` in `(0, MAX_DURATION_S]`).
pub const MAX_DURATION_S: f64 = 3600.0;
/// Default memory budget of a flight's preallocations, MiB (`sim.memory_budget_mb`).
pub const DEFAULT_MEMORY_BUDGET_MB: u64 = 2048;
/// Largest memory budget accepted, MiB (1 TiB).
pub const MAX_MEMORY_BUDGET_MB: u64 = 1 << 20;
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
}

fn default_memory_budget() -> u64 {
    DEFAULT_MEMORY_BUDGET_MB
}

fn is_default_memory_budget(v: &u64) -> bool {
    *v == DEFAULT_MEMORY_BUDGET_MB
}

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

impl SimConfig {
    /// Cycle period T, s.
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Number of cycles `N = round(duration * rate)`.
    pub fn cycles(&self) -> usize {
        (self.duration_s * self.rate_hz).round() as usize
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
    /// `--controller`.
    pub controller: Option<ControllerKind>,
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
            },
            sim: SimConfig {
                rate_hz: 1000.0,
                duration_s: 10.0,
                substeps: 1,
                memory_budget_mb: DEFAULT_MEMORY_BUDGET_MB,
            },
            mixer: MixerConfig::default(),
            disturbance: DisturbanceConfig::default(),
            failsafe: FailsafeConfig::default(),
            bridge: Default::default(),
        }
    }

    /// Resolves a run: preset defaults, then the TOML text `file` (if any), then `ov`;
    /// then validates.
    pub fn resolve(file: Option<(&str, &str)>, ov: &Overrides) -> Result<Self, ConfigError> {
        let parse_err = |name: &str, e: &dyn std::fmt::Display| ConfigError::Parse {
            source_name: name.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        };
        let table: toml::Table = match file {
            Some((name, text)) => text.parse().map_err(|e| parse_err(name, &e))?,
            None => toml::Table::new(),
        };
        let preset = ov
            .airframe
            .clone()
            .or_else(|| {
                table
                    .get("airframe")?
                    .get("preset")?
                    .as_str()
                    .map(String::from)
            })
            .unwrap_or_else(|| "paper".into());
        let af = Airframe::preset(&preset).ok_or_else(|| ConfigError::UnknownName {
            what: "airframe",
            name: preset.clone(),
            allowed: Airframe::PRESETS.join(", "),
        })?;
        let base =
            toml::Value::try_from(Self::defaults(af)).map_err(|e| parse_err("defaults", &e))?;
        let mut merged = base;
        if let Some(sc) = table.get("scenario") {
            // A scenario in a file replaces the default one as a whole.
            if let (toml::Value::Table(m), Some(name)) =
                (&mut merged, sc.get("name").and_then(|n| n.as_str()))
            {
                if sc.get("kind").is_none() {
                    let builtin =
                        Scenario::builtin(name).ok_or_else(|| ConfigError::UnknownName {
                            what: "scenario",
                            name: name.into(),
                            allowed: Scenario::BUILTIN.join(", "),
                        })?;
                    m.insert(
                        "scenario".into(),
                        toml::Value::try_from(builtin).map_err(|e| parse_err("scenario", &e))?,
                    );
                } else {
                    m.insert("scenario".into(), sc.clone());
                }
            } else {
                // A scenario without a name used to be dropped silently.
                return Err(ConfigError::Parse {
                    source_name: file.map_or("config", |f| f.0).into(),
                    message: format!(
                        "`scenario` needs `name = \"...\"`: a built-in name ({}) alone, or a \
                         name with `kind` and its fields",
                        Scenario::BUILTIN.join(", ")
                    ),
                });
            }
        }
        let mut rest = table.clone();
        rest.remove("scenario");
        merge(&mut merged, &toml::Value::Table(rest));
        if let Some(file_af) = table.get("airframe") {
            // A file that turns a custom preset into `plus` or `x` without rotors of its own
            // drops the preset's rotors (those two layouts take none).
            let fixed = file_af
                .get("geometry")
                .and_then(|g| g.as_str())
                .is_some_and(|g| g != "custom");
            if fixed && file_af.get("rotors").is_none() {
                if let Some(toml::Value::Table(m)) = merged.get_mut("airframe") {
                    m.remove("rotors");
                }
            }
        }
        let name = file.map_or("config", |f| f.0);
        let mut cfg: RunConfig = merged
            .try_into()
            .map_err(|e: toml::de::Error| parse_err(name, &e))?;
        cfg.airframe.preset = preset;
        if let Some(k) = ov.controller {
            cfg.controller.kind = k;
        }
        if let Some(s) = &ov.scenario {
            cfg.scenario = s.clone();
        }
        if let Some(v) = ov.rate_hz {
            cfg.sim.rate_hz = v;
        }
        if let Some(v) = ov.duration_s {
            cfg.sim.duration_s = v;
        }
        if let Some(a) = cfg
            .controller
            .tuned
            .get(&cfg.controller.kind)
            .and_then(|t| t.alpha)
        {
            cfg.controller.fo.alpha = a;
        }
        if let Some(v) = ov.alpha {
            cfg.controller.fo.alpha = v;
        }
        if let Some(v) = ov.fo_method {
            cfg.controller.fo.method = v;
        }
        if let Some(v) = ov.fo_window {
            cfg.controller.fo.window = v;
        }
        if let Some(v) = ov.motor_speeds {
            cfg.controller.motor_speeds = v;
        }
        cfg.validate()?;
        Ok(cfg)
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

    /// The resolved configuration as TOML (the form the rig hands to its processes).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// FNV-1a hash of the resolved configuration, exchanged at the rig's handshake.
    pub fn hash(&self) -> u64 {
        fnv1a(self.to_toml().as_bytes())
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.sim;
        range(
            "sim.rate_hz",
            s.rate_hz,
            Lo::Open(0.0),
            Hi::Closed(MAX_RATE_HZ),
        )?;
        range(
            "sim.duration_s",
            s.duration_s,
            Lo::Open(0.0),
            Hi::Closed(MAX_DURATION_S),
        )?;
        range(
            "sim.memory_budget_mb",
            s.memory_budget_mb as f64,
            Lo::Closed(1.0),
            Hi::Closed(MAX_MEMORY_BUDGET_MB as f64),
        )?;
        range(
            "sim.substeps",
            s.substeps as f64,
            Lo::Closed(1.0),
            Hi::Closed(1000.0),
        )?;
        range(
            "failsafe.plant_age_periods",
            self.failsafe.plant_age_periods as f64,
            Lo::Closed(1.0),
            Hi::Closed(100_000.0),
        )?;
        if s.cycles() < 1 {
            return Err(out(
                "sim.duration_s",
                s.duration_s,
                "at least one cycle: duration * rate >= 0.5",
            ));
        }
        let a = &self.airframe;
        range("airframe.mass", a.mass, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.arm", a.arm, Lo::Open(0.0), Hi::Finite)?;
        for (i, v) in a.inertia.iter().enumerate() {
            range(
                &format!("airframe.inertia[{i}]"),
                *v,
                Lo::Open(0.0),
                Hi::Finite,
            )?;
        }
        range("airframe.b", a.b, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.d", a.d, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.g", a.g, Lo::Closed(0.0), Hi::Finite)?;
        range("airframe.jr", a.jr, Lo::Closed(0.0), Hi::Finite)?;
        range(
            "airframe.crash_speed",
            a.crash_speed,
            Lo::Open(0.0),
            Hi::Infinite,
        )?;
        for i in 0..3 {
            range(
                &format!("airframe.drag_lin[{i}]"),
                a.drag_lin[i],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
            range(
                &format!("airframe.drag_rot[{i}]"),
                a.drag_rot[i],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        validate_rotors(a)?;
        if !a.motor.ideal {
            range(
                "airframe.motor.w_min",
                a.motor.w_min,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
            range(
                "airframe.motor.w_max",
                a.motor.w_max,
                Lo::Open(a.motor.w_min),
                Hi::Finite,
            )?;
            range(
                "airframe.motor.tau",
                a.motor.tau,
                Lo::Closed(0.0),
                Hi::Closed(10.0),
            )?;
        }
        let c = &self.controller;
        let fo = &c.fo;
        range(
            "controller.fo.alpha",
            fo.alpha,
            Lo::Open(0.0),
            Hi::Open(1.0),
        )?;
        range(
            "controller.fo.window",
            fo.window as f64,
            Lo::Closed(1.0),
            Hi::Closed(1_000_000.0),
        )?;
        range(
            "controller.fo.band[0]",
            fo.band[0],
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.fo.band[1]",
            fo.band[1],
            Lo::Open(fo.band[0]),
            Hi::Finite,
        )?;
        range(
            "controller.fo.n",
            fo.n as f64,
            Lo::Closed(1.0),
            Hi::Closed(50.0),
        )?;
        let t = &c.tuning;
        let needs = if matches!(c.kind, ControllerKind::Bc | ControllerKind::Bsmc) {
            1.0
        } else {
            0.0
        };
        range(
            "controller.tuning.position_bandwidth",
            t.position_bandwidth,
            Lo::Open(needs),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.attitude_bandwidth",
            t.attitude_bandwidth,
            Lo::Open(needs),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.position_eta",
            t.position_eta,
            Lo::Closed(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.attitude_eta",
            t.attitude_eta,
            Lo::Closed(0.0),
            Hi::Finite,
        )?;
        range("controller.tuning.k2", t.k2, Lo::Open(0.0), Hi::Finite)?;
        range(
            "controller.tuning.filter_bandwidth",
            t.filter_bandwidth,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.tilt_limit_deg",
            t.tilt_limit_deg,
            Lo::Closed(0.0),
            Hi::Open(90.0),
        )?;
        validate_gains(
            "controller.gains",
            &c.gains,
            c.kind == ControllerKind::Fobsmc,
        )?;
        for (kind, t) in &c.tuned {
            let prefix = format!("controller.tuned.{}", kind.as_str());
            validate_gains(&prefix, &t.overrides(), *kind == ControllerKind::Fobsmc)?;
            if let Some(a) = t.alpha {
                range(&format!("{prefix}.alpha"), a, Lo::Open(0.0), Hi::Open(1.0))?;
            }
        }
        for (i, w) in c.motor_speeds.iter().enumerate() {
            let lo = if a.motor.ideal {
                Lo::Finite
            } else {
                Lo::Closed(a.motor.w_min)
            };
            let hi = if a.motor.ideal {
                Hi::Finite
            } else {
                Hi::Closed(a.motor.w_max)
            };
            range(&format!("controller.motor_speeds[{i}]"), *w, lo, hi)?;
        }
        self.validate_scenario()?;
        let d = &self.disturbance;
        for (name, sig) in [("force", d.force), ("torque", d.torque)] {
            for i in 0..3 {
                range(
                    &format!("disturbance.{name}.amplitude[{i}]"),
                    sig.amplitude[i],
                    Lo::Finite,
                    Hi::Finite,
                )?;
            }
            range(
                &format!("disturbance.{name}.frequency_hz"),
                sig.frequency_hz,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        range(
            "disturbance.mismatch.mass_scale",
            d.mismatch.mass_scale,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "disturbance.mismatch.inertia_scale",
            d.mismatch.inertia_scale,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        let n = &d.noise;
        for (k, v) in [
            ("pos", n.pos),
            ("vel", n.vel),
            ("angle", n.angle),
            ("rate", n.rate),
        ] {
            range(
                &format!("disturbance.noise.{k}"),
                v,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        let w = &d.wind;
        range("disturbance.wind.drag", w.drag, Lo::Closed(0.0), Hi::Finite)?;
        for i in 0..3 {
            range(
                &format!("disturbance.wind.mean[{i}]"),
                w.mean[i],
                Lo::Finite,
                Hi::Finite,
            )?;
            range(
                &format!("disturbance.wind.gust_amplitude[{i}]"),
                w.gust_amplitude[i],
                Lo::Finite,
                Hi::Finite,
            )?;
        }
        for (k, v) in [
            ("gust_start_s", w.gust_start_s),
            ("gust_duration_s", w.gust_duration_s),
            ("turbulence_sigma", w.turbulence_sigma),
            ("turbulence_tau_s", w.turbulence_tau_s),
        ] {
            range(
                &format!("disturbance.wind.{k}"),
                v,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        let init = &d.initial;
        for (k, v) in [("pos", init.pos), ("vel", init.vel), ("euler", init.euler)] {
            for (i, x) in v.iter().enumerate() {
                range(
                    &format!("disturbance.initial.{k}[{i}]"),
                    *x,
                    Lo::Finite,
                    Hi::Finite,
                )?;
            }
        }
        if a.ground {
            range(
                "disturbance.initial.pos[2]",
                init.pos[2],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        self.validate_failsafe()?;
        self.check_memory()
    }

    fn validate_failsafe(&self) -> Result<(), ConfigError> {
        let f = &self.failsafe;
        range(
            "failsafe.stale_periods",
            f64::from(f.stale_periods),
            Lo::Closed(1.0),
            Hi::Closed(10_000.0),
        )?;
        range(
            "failsafe.recover_periods",
            f64::from(f.recover_periods),
            Lo::Closed(1.0),
            Hi::Closed(100_000.0),
        )?;
        if let Some(v) = f.max_thrust_n {
            range("failsafe.max_thrust_n", v, Lo::Open(0.0), Hi::Finite)?;
        }
        if let Some(v) = f.max_torque_nm {
            range("failsafe.max_torque_nm", v, Lo::Open(0.0), Hi::Finite)?;
        }
        range(
            "failsafe.land_speed_mps",
            f.land_speed_mps,
            Lo::Open(0.0),
            Hi::Closed(2.0),
        )?;
        range(
            "failsafe.ease_s",
            f.ease_s,
            Lo::Closed(0.0),
            Hi::Closed(60.0),
        )
    }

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

    fn validate_scenario(&self) -> Result<(), ConfigError> {
        match &self.scenario.kind {
            ScenarioKind::FixedPoint { target, psi } => {
                for (i, v) in target.iter().enumerate() {
                    range(&format!("scenario.target[{i}]"), *v, Lo::Finite, Hi::Finite)?;
                }
                range("scenario.psi", *psi, Lo::Finite, Hi::Finite)
            }
            ScenarioKind::Spiral {
                radius,
                omega,
                climb,
                psi,
            } => {
                range("scenario.radius", *radius, Lo::Closed(0.0), Hi::Finite)?;
                range("scenario.omega", *omega, Lo::Finite, Hi::Finite)?;
                range("scenario.climb", *climb, Lo::Finite, Hi::Finite)?;
                range("scenario.psi", *psi, Lo::Finite, Hi::Finite)
            }
            ScenarioKind::Steps { waypoints } | ScenarioKind::Waypoints { waypoints } => {
                if waypoints.is_empty() {
                    return Err(out("scenario.waypoints", 0.0, "at least one waypoint"));
                }
                let mut prev = f64::NEG_INFINITY;
                for (i, w) in waypoints.iter().enumerate() {
                    range(
                        &format!("scenario.waypoints[{i}].t"),
                        w.t,
                        Lo::Closed(0.0),
                        Hi::Finite,
                    )?;
                    if w.t <= prev {
                        return Err(out(
                            &format!("scenario.waypoints[{i}].t"),
                            w.t,
                            "strictly increasing times",
                        ));
                    }
                    prev = w.t;
                    for k in 0..3 {
                        range(
                            &format!("scenario.waypoints[{i}].pos[{k}]"),
                            w.pos[k],
                            Lo::Finite,
                            Hi::Finite,
                        )?;
                    }
                    range(
                        &format!("scenario.waypoints[{i}].psi"),
                        w.psi,
                        Lo::Finite,
                        Hi::Finite,
                    )?;
                }
                Ok(())
            }
        }
    }
}

/// Checks the rotor layout: `custom` needs exactly four rotors at finite positions whose
/// allocation matrix has full rank; `plus` and `x` take no `rotors`.
fn validate_rotors(a: &Airframe) -> Result<(), ConfigError> {
    let n = a.rotors.len();
    if a.geometry != Geometry::Custom {
        if n > 0 {
            return Err(ConfigError::OutOfRange {
                field: "airframe.rotors".into(),
                value: format!("{n} rotors with geometry {:?}", a.geometry).to_lowercase(),
                allowed: "none: rotors are given only with geometry = \"custom\" (plus and x \
                          have a fixed layout)"
                    .into(),
            });
        }
        return Ok(());
    }
    if n != 4 {
        return Err(out(
            "airframe.rotors",
            n as f64,
            "exactly 4 rotors ([[airframe.rotors]] x, y, spin) for geometry = \"custom\"",
        ));
    }
    let mut reach: f64 = 0.0;
    for (i, r) in a.rotors.iter().enumerate() {
        range(
            &format!("airframe.rotors[{i}].x"),
            r.x,
            Lo::Finite,
            Hi::Finite,
        )?;
        range(
            &format!("airframe.rotors[{i}].y"),
            r.y,
            Lo::Finite,
            Hi::Finite,
        )?;
        reach = reach.max(r.x.abs()).max(r.y.abs());
    }
    // Rank of the allocation with its rows scaled to unit size (b, b reach, b reach, d):
    // independent of units, so that a tiny vehicle is not refused for its small numbers.
    let p = a.rotor_positions();
    let s = a.spins();
    let scaled = nalgebra::Matrix4::from_fn(|row, i| match row {
        0 => 1.0,
        1 if reach > 0.0 => p[i][1] / reach,
        2 if reach > 0.0 => -p[i][0] / reach,
        3 => s[i],
        _ => 0.0,
    });
    let sv = scaled.singular_values();
    let (lo, hi) = (sv.min(), sv.max());
    if !(hi > 0.0 && lo / hi > 1e-6) {
        return Err(ConfigError::OutOfRange {
            field: "airframe.rotors".into(),
            value: format!(
                "the layout cannot produce roll, pitch and yaw independently (smallest / \
                 largest singular value of the normalised allocation {:.1e})",
                lo / hi
            ),
            allowed: "4 rotors whose allocation matrix has full rank, e.g. spins alternating \
                      around the centre"
                .into(),
        });
    }
    Ok(())
}

/// Checks explicit gains under `prefix` (`controller.gains` or `controller.tuned.<kind>`).
fn validate_gains(prefix: &str, g: &GainOverrides, fobsmc: bool) -> Result<(), ConfigError> {
    for (name, ch) in crate::control::CHANNELS
        .iter()
        .zip([g.x, g.y, g.z, g.phi, g.theta, g.psi])
    {
        if let Some(ch) = ch {
            for (k, v) in [("k1", ch.k1), ("c", ch.c), ("eta", ch.eta), ("h", ch.h)] {
                range(
                    &format!("{prefix}.{name}.{k}"),
                    v,
                    Lo::Closed(0.0),
                    Hi::Finite,
                )?;
            }
            if fobsmc {
                range(
                    &format!("{prefix}.{name}.k2"),
                    ch.k2,
                    Lo::Open(0.0),
                    Hi::Finite,
                )?;
            }
        }
    }
    if let Some(p) = g.pid {
        for (k, v) in [
            ("position.kp", p.position.kp),
            ("position.ki", p.position.ki),
            ("position.kd", p.position.kd),
            ("attitude_kp", p.attitude_kp),
            ("rate.kp", p.rate.kp),
            ("rate.ki", p.rate.ki),
            ("rate.kd", p.rate.kd),
        ] {
            range(&format!("{prefix}.pid.{k}"), v, Lo::Closed(0.0), Hi::Finite)?;
        }
    }
    Ok(())
}

/// Parses a scenario file (TOML: `name`, `kind`, and the kind's fields).
pub fn scenario_from_toml(name: &str, text: &str) -> Result<Scenario, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| ConfigError::Parse {
        source_name: name.into(),
        message: e.to_string().trim().replace('\n', " "),
    })
}

fn merge(base: &mut toml::Value, over: &toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) if slot.is_table() && v.is_table() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

enum Lo {
    Open(f64),
    Closed(f64),
    Finite,
}

enum Hi {
    Open(f64),
    Closed(f64),
    Finite,
    Infinite,
}

fn out(field: &str, v: f64, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        field: field.into(),
        value: v.to_string(),
        allowed: allowed.into(),
    }
}

fn range(field: &str, v: f64, lo: Lo, hi: Hi) -> Result<(), ConfigError> {
    let ok_lo = match lo {
        Lo::Open(l) => v > l,
        Lo::Closed(l) => v >= l,
        Lo::Finite => v.is_finite(),
    };
    let ok_hi = match hi {
        Hi::Open(h) => v < h,
        Hi::Closed(h) => v <= h,
        Hi::Finite => v.is_finite(),
        Hi::Infinite => !v.is_nan(),
    };
    if ok_lo && ok_hi && !v.is_nan() {
        return Ok(());
    }
    let l = match lo {
        Lo::Open(l) => format!("({l}"),
        Lo::Closed(l) => format!("[{l}"),
        Lo::Finite => "(-inf".into(),
    };
    let h = match hi {
        Hi::Open(h) => format!("{h})"),
        Hi::Closed(h) => format!("{h}]"),
        Hi::Finite => "inf), finite".into(),
        Hi::Infinite => "inf]".into(),
    };
    Err(out(field, v, &format!("{l}, {h}")))
}

/// A duration given in seconds, checked against `lo < v <= hi` (`hi` finite), as a
/// [`Duration`]. The one check behind every timeout and window flag of the rig: a value
/// outside (NaN, infinite, negative, or past `hi`) is refused naming `name` and the range,
/// so that `Duration::from_secs_f64` can never panic.
pub fn seconds_in(name: &str, v: f64, lo: f64, hi: f64) -> Result<Duration, ConfigError> {
    let refused = || ConfigError::OutOfRange {
        field: name.into(),
        value: v.to_string(),
        allowed: format!("({lo}, {hi}] seconds"),
    };
    if !(v > lo && v <= hi) {
        return Err(refused());
    }
    Duration::try_from_secs_f64(v).map_err(|_| refused())
}

/// [`seconds_in`] for a command-line text: the number of seconds, checked (so that it
/// converts to a [`Duration`]); a clap value parser wraps it.
pub fn parse_seconds_in(name: &str, text: &str, lo: f64, hi: f64) -> Result<f64, ConfigError> {
    match text.trim().parse::<f64>() {
        Ok(v) => seconds_in(name, v, lo, hi).map(|_| v),
        Err(_) => Err(ConfigError::OutOfRange {
            field: name.into(),
            value: format!("`{text}`"),
            allowed: format!("a number of seconds in ({lo}, {hi}]"),
        }),
    }
}

/// A count or size given on the command line, checked against `lo..=hi`.
pub fn count_in(name: &str, v: u64, lo: u64, hi: u64) -> Result<u64, ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(ConfigError::OutOfRange {
            field: name.into(),
            value: v.to_string(),
            allowed: format!("[{lo}, {hi}]"),
        })
    }
}
