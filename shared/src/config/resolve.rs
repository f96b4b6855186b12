//! Resolution: the airframe preset's defaults, then a TOML file merged over them, then the
//! command-line overrides; then validation.

use super::{ConfigError, Overrides, RunConfig};
use crate::control::ControllerKind;
use crate::model::Airframe;
use crate::scenario::Scenario;

impl RunConfig {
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
        if let Some(name) = &ov.plugin {
            cfg.controller.kind = ControllerKind::Plugin;
            if cfg
                .controller
                .plugin
                .as_ref()
                .is_none_or(|p| &p.name != name)
            {
                cfg.controller.plugin = Some(crate::control::PluginConfig {
                    name: name.clone(),
                    ..Default::default()
                });
            }
        }
        if cfg.controller.kind != ControllerKind::Plugin {
            cfg.controller.plugin = None;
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
