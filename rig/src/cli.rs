//! The command-line option groups of `rig`, each declared once and flattened where it is
//! used: the flight ([`FlightOptions`]), the controller ([`ControllerChoice`]), where the
//! results go and what is printed ([`OutputOptions`]), the recording
//! ([`RecordingOptions`]); and the value parsers that check a choice or a list at parse
//! time ([`choice`], [`named_choice`], [`per_process`]), so that `--help` lists the allowed
//! values and a wrong value is refused naming the flag, before anything starts.

use anyhow::{bail, Context};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::Args;
use quadrig::config::{scenario_from_toml, Overrides, RunConfig};
use quadrig::control::ControllerKind;
use quadrig::fractional::FoMethod;
use quadrig::model::Airframe;
use quadrig::scenario::Scenario;
use std::path::{Path, PathBuf};

/// Options that pick and shape a flight.
#[derive(Args, Debug, Clone, Default)]
pub struct FlightOptions {
    /// Scenario: fixed-point, spiral, spiral-feasible, or a TOML file (steps or waypoints).
    #[arg(long, value_name = "NAME|FILE.toml", value_parser = scenario_arg)]
    pub scenario: Option<String>,
    /// Airframe preset: paper (Table 1, ideal actuator), hummingbird (realistic, limits),
    /// rotorpy-hummingbird or rotorpy-crazyflie (RotorPy 3.0's vehicles, its rotor order).
    #[arg(long, value_name = "PRESET",
          value_parser = PossibleValuesParser::new(Airframe::PRESETS))]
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
    #[arg(long, value_name = "METHOD",
          value_parser = choice(&[FoMethod::Oustaloup, FoMethod::Gl, FoMethod::GlFull], FoMethod::as_str))]
    pub fo_method: Option<FoMethod>,
    /// GL window in samples [default: 1000, i.e. 1 s at 1 kHz].
    #[arg(long, value_name = "SAMPLES")]
    pub fo_window: Option<usize>,
    /// TOML configuration file (any field of the resolved config; see docs/running.md).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

/// A controller named on the command line: a built-in family, or a plug-in law by the
/// name it is registered under ([`quadrig::control::law::register`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LawChoice {
    /// bc, smc, bsmc, fobsmc, pid, open-loop.
    Builtin(ControllerKind),
    /// A plug-in law's name.
    Plugin(String),
}

impl LawChoice {
    /// Parses a controller name: a built-in family, else a well-formed plug-in name (whether
    /// such a law is registered is checked when it is built).
    pub fn parse(s: &str) -> Result<LawChoice, String> {
        if let Some(k) = ControllerKind::parse(s) {
            return Ok(LawChoice::Builtin(k));
        }
        if s != "plugin" && quadrig::control::law::valid_name(s) {
            return Ok(LawChoice::Plugin(s.to_string()));
        }
        Err(format!(
            "`{s}` is not a controller (built-in: {}; or the name of a registered plug-in law: 1 to 32 of a-z, 0-9, `-`, `_`)",
            ControllerKind::BUILTIN.map(ControllerKind::as_str).join(", ")
        ))
    }

    /// The name it was given by.
    pub fn as_str(&self) -> &str {
        match self {
            LawChoice::Builtin(k) => k.as_str(),
            LawChoice::Plugin(n) => n,
        }
    }
}

/// Which controller flies one flight (`rig sim`, `rig run`): a closed-loop law (built in
/// or a plug-in), or open loop at constant motor speeds.
#[derive(Args, Debug, Clone, Default, PartialEq)]
pub struct ControllerChoice {
    /// Controller: bc, smc, bsmc, fobsmc, pid, open-loop (with --motor-speeds), or the name
    /// of a plug-in law this program registered (docs/controllers.md) [default: fobsmc].
    #[arg(long = "controller", id = "controller", value_name = "CONTROLLER",
          value_parser = LawChoice::parse)]
    pub kind: Option<LawChoice>,
    /// Constant motor speeds W1,W2,W3,W4 in rad/s for --controller open-loop (implies it).
    #[arg(long, value_name = "W1,W2,W3,W4", value_parser = parse_motor_speeds)]
    pub motor_speeds: Option<[f64; 4]>,
}

impl ControllerChoice {
    /// A closed-loop controller, no motor speeds.
    pub fn closed_loop(kind: ControllerKind) -> Self {
        ControllerChoice {
            kind: Some(LawChoice::Builtin(kind)),
            motor_speeds: None,
        }
    }

    /// The controller the flags ask for (`None`: the configuration's): `--motor-speeds`
    /// alone means open loop; open loop needs motor speeds and nothing else takes them.
    pub fn checked(&self) -> anyhow::Result<Option<LawChoice>> {
        let open = LawChoice::Builtin(ControllerKind::OpenLoop);
        match (&self.kind, self.motor_speeds) {
            (None, Some(_)) => Ok(Some(open)),
            (Some(k), Some(_)) if *k != open => bail!(
                "--motor-speeds is only for --controller open-loop (got {})",
                k.as_str()
            ),
            (Some(k), None) if *k == open => {
                bail!("--controller open-loop needs --motor-speeds W1,W2,W3,W4 (rad/s)")
            }
            (k, _) => Ok(k.clone()),
        }
    }

    /// Resolves the run configuration of `flight` flown by this controller.
    pub fn resolve(&self, flight: &FlightOptions) -> anyhow::Result<RunConfig> {
        flight.resolve(self.checked()?.as_ref(), self.motor_speeds)
    }
}

/// A controller that runs as a process of its own: `--ctrl-bin` (a rig controller process
/// of the user's, built on quadrig-runtime) or `--ctrl-cmd` (a program in any language
/// behind ctrl-proc's relay). `rig run` and `rig montecarlo` take them.
#[derive(Args, Debug, Clone, Default, PartialEq)]
pub struct OutsideController {
    /// Fly this program as the controller process instead of ctrl-proc: a controller of
    /// your own, built on quadrig-runtime (it takes ctrl-proc's flags; docs/controllers.md).
    /// With it, --controller may name a plug-in law that program registers.
    #[arg(long, value_name = "PATH", conflicts_with = "ctrl_cmd")]
    pub ctrl_bin: Option<PathBuf>,
    /// Fly an outside controller in any language: ctrl-proc starts COMMAND (split on
    /// whitespace, no shell) and relays each plant state to it over iceoryx2 and its answer
    /// back, timing it and guarding it like any law (docs/abi.md). --controller NAME names
    /// it in the report [default name: foreign].
    #[arg(long, value_name = "COMMAND")]
    pub ctrl_cmd: Option<String>,
}

impl OutsideController {
    /// Whether a controller process of its own flies.
    pub fn any(&self) -> bool {
        self.ctrl_bin.is_some() || self.ctrl_cmd.is_some()
    }

    /// Applies the choice to a resolved configuration: `--ctrl-cmd` makes the controller
    /// that outside program (`named`: `--controller` was given, and names it); without
    /// either flag (and without `--external`, whose processes are the user's), a plug-in
    /// law is refused, since the stock ctrl-proc cannot fly it.
    pub fn apply(&self, cfg: &mut RunConfig, named: bool, external: bool) -> anyhow::Result<()> {
        if let Some(cmd) = &self.ctrl_cmd {
            let command: Vec<String> = cmd.split_whitespace().map(String::from).collect();
            if command.is_empty() {
                bail!("--ctrl-cmd: the command is empty (give the program and its arguments)");
            }
            let name = match &cfg.controller.plugin {
                Some(p) => p.name.clone(),
                None if !named => "foreign".into(),
                None => bail!(
                    "--ctrl-cmd flies an outside controller: --controller names it, so it \
                     cannot be the built-in {}",
                    cfg.controller.kind.as_str()
                ),
            };
            cfg.controller.kind = ControllerKind::Plugin;
            cfg.controller.plugin = Some(quadrig::control::PluginConfig {
                name,
                params: Default::default(),
                command,
            });
            cfg.validate()?;
        } else if self.ctrl_bin.is_none() && !external {
            if let Some(p) = cfg
                .controller
                .plugin
                .as_ref()
                .filter(|p| p.command.is_empty())
            {
                bail!(
                    "`{}` is a plug-in law: it flies as a process in a controller program \
                     that registers it; give that program with --ctrl-bin PATH \
                     (docs/controllers.md)",
                    p.name
                );
            }
        }
        Ok(())
    }
}

/// Refuses a configuration whose law this program cannot build in process (a plug-in not
/// registered here, or its parameters out of range), naming why, and a flight whose rows
/// the simulator would keep past the memory budget; before anything flies.
pub fn check_in_process(cfg: &RunConfig) -> anyhow::Result<()> {
    quadrig::control::check_law(&cfg.controller)
        .map_err(|e| anyhow::anyhow!("--controller {}: {e}", cfg.controller.label()))?;
    // The simulator keeps the flight's rows: the budget counts them too.
    cfg.check_memory_held()?;
    Ok(())
}

/// The root folder of fresh run directories when `--out` is not given.
pub const DEFAULT_OUT: &str = "runs";

/// Where a command's results go and what it prints: `--out`, `--json`, `--no-plots`.
///
/// `sim`, `compare`, `sweep-alpha`, `run` and `bench` make a fresh run directory under
/// `--out` (default `runs`); the campaigns (`tune`, `montecarlo`, `merge`, `sweep-alpha
/// --tuned`) write into `--out` itself and require it (their `Args` apply
/// [`campaign_out`] to it).
#[derive(Args, Debug, Clone, PartialEq, Eq)]
pub struct OutputOptions {
    /// Where the results go: a fresh run directory is made in DIR; a campaign (tune,
    /// montecarlo, merge, sweep-alpha --tuned) writes into DIR itself (created if missing,
    /// its files overwritten) and needs it.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_OUT)]
    pub out: PathBuf,
    /// Print only the result as JSON on stdout (progress, where shown, goes to stderr).
    #[arg(long)]
    pub json: bool,
    /// Skip the plots.
    #[arg(long)]
    pub no_plots: bool,
}

impl Default for OutputOptions {
    /// What the flags give when none is passed.
    fn default() -> Self {
        OutputOptions {
            out: PathBuf::from(DEFAULT_OUT),
            json: false,
            no_plots: false,
        }
    }
}

impl OutputOptions {
    /// Whether to draw plots.
    pub fn plots(&self) -> bool {
        !self.no_plots
    }

    /// Prints a finished result: only `json` with `--json`, else the `text` table and one
    /// line naming `what` at `path`.
    pub fn print(&self, json: &str, text: &str, what: &str, path: &Path) {
        if self.json {
            println!("{json}");
        } else {
            print!("{text}");
            println!("{what}: {}", path.display());
        }
    }
}

/// `--out` of a campaign (`#[command(mut_arg("out", campaign_out))]`): required, no
/// default, since the campaign writes into the directory itself.
pub fn campaign_out(a: clap::Arg) -> clap::Arg {
    a.required(true).default_value(None::<&'static str>)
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

/// A value parser for a choice among `values`, each named by `name`: clap checks the
/// name at parse time (so `--help` lists the values, and a wrong one is refused naming
/// the flag and the allowed values) and hands over the value.
pub fn choice<T>(
    values: &'static [T],
    name: fn(T) -> &'static str,
) -> impl TypedValueParser<Value = T>
where
    T: Copy + Send + Sync + 'static,
{
    PossibleValuesParser::new(values.iter().map(move |v| name(*v))).try_map(move |s: String| {
        values
            .iter()
            .copied()
            .find(|v| name(*v) == s)
            .ok_or_else(|| format!("`{s}` names no value"))
    })
}

/// A value parser for a choice among `names`, each mapped to its value by `parse` (for a
/// domain type that has a parser and a list of names, not a list of values).
pub fn named_choice<T>(
    names: &'static [&'static str],
    parse: fn(&str) -> Option<T>,
) -> impl TypedValueParser<Value = T>
where
    T: Clone + Send + Sync + 'static,
{
    PossibleValuesParser::new(names.iter().copied())
        .try_map(move |s: String| parse(&s).ok_or_else(|| format!("`{s}` names no value")))
}

/// Parses a list of one value per process, `P,C,M` (plant, controller, mixer), each
/// either `-` (none: that process keeps its default) or a value `one` accepts (its error
/// says why not); `what` says what each value is, for the error.
pub fn per_process<T>(
    s: &str,
    what: &str,
    one: impl Fn(&str) -> Result<T, String>,
) -> Result<[Option<T>; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected P,C,M: three comma-separated values, each {what} or -"
        ));
    }
    let mut out = [None, None, None];
    for (slot, p) in out.iter_mut().zip(parts) {
        if p != "-" {
            *slot = Some(one(p).map_err(|e| format!("{e} (P,C,M: each {what} or -)"))?);
        }
    }
    Ok(out)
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

/// Whether a scenario argument names a TOML file (rather than a built-in scenario).
fn is_toml(s: &str) -> bool {
    Path::new(s).extension().is_some_and(|e| e == "toml")
}

/// The error for a scenario that is neither built in nor a TOML file.
fn unknown_scenario(s: &str) -> String {
    format!(
        "unknown scenario `{s}` (allowed: {}, or a FILE.toml)",
        Scenario::BUILTIN.join(", ")
    )
}

/// Checks `--scenario` at parse time: a built-in name or a `.toml` file (read later).
fn scenario_arg(s: &str) -> Result<String, String> {
    if Scenario::BUILTIN.contains(&s) || is_toml(s) {
        Ok(s.to_string())
    } else {
        Err(unknown_scenario(s))
    }
}

/// Loads a scenario by built-in name or from a TOML file.
pub fn load_scenario(s: &str) -> anyhow::Result<Scenario> {
    if let Some(sc) = Scenario::builtin(s) {
        return Ok(sc);
    }
    if is_toml(s) {
        let text =
            std::fs::read_to_string(s).with_context(|| format!("reading scenario file {s}"))?;
        return Ok(scenario_from_toml(s, &text)?);
    }
    bail!("{}", unknown_scenario(s))
}

impl FlightOptions {
    /// Resolves the run configuration with these options (and an optional controller and
    /// motor speeds) on top of the config file and the airframe preset.
    pub fn resolve(
        &self,
        controller: Option<&LawChoice>,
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
            controller: controller.map(|c| match c {
                LawChoice::Builtin(k) => *k,
                LawChoice::Plugin(_) => ControllerKind::Plugin,
            }),
            plugin: match controller {
                Some(LawChoice::Plugin(n)) => Some(n.clone()),
                _ => None,
            },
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
