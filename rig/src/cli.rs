//! Command-line options shared by `rig sim`, `rig compare`, `rig sweep-alpha` and `rig run`.

use anyhow::{bail, Context};
use clap::Args;
use quadrig::config::{scenario_from_toml, Overrides, RunConfig};
use quadrig::control::ControllerKind;
use quadrig::fractional::FoMethod;
use quadrig::scenario::Scenario;
use std::path::PathBuf;

/// Options that pick and shape a flight.
#[derive(Args, Debug, Clone, Default)]
pub struct FlightOptions {
    /// Scenario: fixed-point, spiral, spiral-feasible, or a TOML file (steps or waypoints).
    #[arg(long, value_name = "NAME|FILE.toml")]
    pub scenario: Option<String>,
    /// Airframe preset: paper (Table 1, ideal actuator), hummingbird (realistic, limits),
    /// rotorpy-hummingbird or rotorpy-crazyflie (RotorPy 3.0's vehicles, its rotor order).
    #[arg(long, value_name = "PRESET")]
    pub airframe: Option<String>,
    /// Loop rate in Hz [default: 1000].
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Flight duration in seconds [default: 10].
    #[arg(long, value_name = "SEC")]
    pub duration: Option<f64>,
    /// Fractional order alpha of FOBSMC, in (0, 1) [default: 0.01, the paper's].
    #[arg(long, value_name = "A")]
    pub alpha: Option<f64>,
    /// Fractional operator: oustaloup (default; band [1e-3, 1e3] rad/s, N = 5, Tustin),
    /// gl (short-memory Grunwald-Letnikov) or gl-full (full memory).
    #[arg(long, value_name = "METHOD", value_parser = parse_fo_method)]
    pub fo_method: Option<FoMethod>,
    /// GL window in samples [default: 1000, i.e. 1 s at 1 kHz].
    #[arg(long, value_name = "SAMPLES")]
    pub fo_window: Option<usize>,
    /// TOML configuration file (any field of the resolved config; see README).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// What a flight's run directory keeps besides its metrics and config.
#[derive(Args, Debug, Clone, Default)]
pub struct RecordingOptions {
    /// Also write telemetry.csv (the recording, flight.mcap, is always written).
    #[arg(long)]
    pub csv: bool,
    /// How flight.mcap's chunks are compressed: lz4 (fast; the 100 s spiral at 1 kHz is
    /// 0.43 of its CSV), zstd (level 16: under a third of the CSV, about 65 ms of CPU per
    /// second of flight at 1 kHz) or zstd-N, N in 1..=22. Every MCAP reader decodes both.
    #[arg(long, value_name = "CODEC", default_value = "lz4",
          value_parser = quadrig_mcap::Compression::parse)]
    pub compression: quadrig_mcap::Compression,
}

/// A clap value parser for a flag in seconds, `lo < S <= hi`: the one check
/// ([`quadrig::config::parse_seconds_in`]) behind every duration flag of `rig`.
pub fn seconds_arg(flag: &str, s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    quadrig::config::parse_seconds_in(flag, s, lo, hi).map_err(|e| e.to_string())
}

/// Refuses a number flag that is not finite or is below `lo`, naming the flag.
pub fn finite_arg(flag: &str, v: f64, lo: f64) -> anyhow::Result<f64> {
    if v.is_finite() && v >= lo {
        Ok(v)
    } else {
        bail!("invalid value for `{flag}`: {v} (allowed: [{lo}, inf), finite)")
    }
}

/// Parses a controller name.
pub fn parse_controller(s: &str) -> Result<ControllerKind, String> {
    [
        ControllerKind::Bc,
        ControllerKind::Smc,
        ControllerKind::Bsmc,
        ControllerKind::Fobsmc,
        ControllerKind::Pid,
        ControllerKind::OpenLoop,
    ]
    .into_iter()
    .find(|k| k.as_str() == s)
    .ok_or_else(|| {
        format!("unknown controller `{s}` (allowed: bc, smc, bsmc, fobsmc, pid, open-loop)")
    })
}

fn parse_fo_method(s: &str) -> Result<FoMethod, String> {
    [FoMethod::Gl, FoMethod::GlFull, FoMethod::Oustaloup]
        .into_iter()
        .find(|m| m.as_str() == s)
        .ok_or_else(|| format!("unknown fo-method `{s}` (allowed: gl, gl-full, oustaloup)"))
}

/// Parses `--motor-speeds W1,W2,W3,W4`.
pub fn parse_motor_speeds(s: &str) -> Result<[f64; 4], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(format!(
            "motor-speeds: expected 4 comma-separated numbers W1,W2,W3,W4 (rad/s), got {}",
            parts.len()
        ));
    }
    let mut w = [0.0; 4];
    for (i, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .map_err(|_| format!("motor-speeds[{i}]: `{p}` is not a number (rad/s)"))?;
        if !v.is_finite() {
            return Err(format!(
                "motor-speeds[{i}]: {v} is not finite (allowed: finite rad/s)"
            ));
        }
        w[i] = v;
    }
    Ok(w)
}

/// Loads a scenario by built-in name or from a TOML file.
pub fn load_scenario(s: &str) -> anyhow::Result<Scenario> {
    if let Some(sc) = Scenario::builtin(s) {
        return Ok(sc);
    }
    let path = PathBuf::from(s);
    if path.extension().is_some_and(|e| e == "toml") {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading scenario file {}", path.display()))?;
        return Ok(scenario_from_toml(s, &text)?);
    }
    bail!(
        "unknown scenario `{s}` (allowed: {}, or a FILE.toml)",
        Scenario::BUILTIN.join(", ")
    )
}

impl FlightOptions {
    /// Resolves the run configuration with these options (and an optional controller and
    /// motor speeds) on top of the config file and the airframe preset.
    pub fn resolve(
        &self,
        controller: Option<ControllerKind>,
        motor_speeds: Option<[f64; 4]>,
    ) -> anyhow::Result<RunConfig> {
        let text = match &self.config {
            Some(p) => Some((
                p.display().to_string(),
                std::fs::read_to_string(p)
                    .with_context(|| format!("reading config {}", p.display()))?,
            )),
            None => None,
        };
        let ov = Overrides {
            airframe: self.airframe.clone(),
            controller,
            scenario: self.scenario.as_deref().map(load_scenario).transpose()?,
            rate_hz: self.rate,
            duration_s: self.duration,
            alpha: self.alpha,
            fo_method: self.fo_method,
            fo_window: self.fo_window,
            motor_speeds,
        };
        let cfg = RunConfig::resolve(text.as_ref().map(|(n, t)| (n.as_str(), t.as_str())), &ov)?;
        Ok(cfg)
    }
}
