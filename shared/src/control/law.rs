//! The controller interface: what a law does each period ([`ControlLaw`]), what it offers
//! to tune ([`Param`]), and the registry of laws a program can fly by name ([`register`],
//! [`build`]).
//!
//! Every law, built-in or a user's own, is a [`ControlLaw`]. The node around it
//! ([`crate::node::CtrlNode`]) owns what every law shares: the plant's clock (the ticks
//! elapsed, a gap over [`super::MAX_GAP_S`] resetting the law), the sensor model, and the
//! safety rules (a state with a non-finite value never reaches the law; a non-finite output
//! is refused and the last valid command goes out). A law only computes.
//!
//! The five built-in families ([`super::Controller`]) are chosen by
//! [`super::ControllerKind`]; any other law is a plug-in, registered under a name by the
//! program before it flies (`controller.kind = "plugin"`, `[controller.plugin] name = ...`).
//! The registry is process-wide: `rig`'s library and a controller process of the user's own
//! both look the name up in it.

use super::{Command, ControlModel, Measured, Reference};
use std::collections::BTreeMap;
use std::sync::RwLock;

/// A control law: the measured state and the reference in, the wrench and the attitude
/// reference out, once per control period.
///
/// A law is deterministic: the same calls give the same commands, bit for bit (what makes
/// an in-process flight and a process flight of the same law identical). It touches no
/// clock, socket or file, and should not allocate in [`ControlLaw::step`].
pub trait ControlLaw {
    /// One step, `steps >= 1` control periods after the previous one (the node passes 1
    /// for the first step after construction or [`ControlLaw::reset`]). A law with memory
    /// advances it by `steps` periods, inputs held over the missing ones.
    ///
    /// `None`: no command this period (an outside law that did not answer in time); the
    /// node then publishes nothing, and the mixer's stale-command failsafe takes over
    /// after its periods. The built-in laws always answer.
    fn step(&mut self, m: &Measured, r: &Reference, steps: u64) -> Option<Command>;
    /// Forgets every memory: the next step is a first step. It must not allocate.
    fn reset(&mut self);
}

/// One tunable parameter of a plug-in law: `rig tune` searches `[min, max]` (on a log
/// scale when `min > 0`), starting from `default`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Param {
    /// Name, as in `[controller.plugin.params]`.
    pub name: &'static str,
    /// What it is, with its unit (shown by `rig tune --help` and in errors).
    pub about: &'static str,
    /// Value when the configuration does not give one.
    pub default: f64,
    /// Smallest allowed value.
    pub min: f64,
    /// Largest allowed value.
    pub max: f64,
}

/// What a law is built from: the controller's model of the vehicle, the control period,
/// and its parameters resolved (one value per [`LawSpec::params`] entry, in that order).
#[derive(Debug, Clone, PartialEq)]
pub struct LawSetup {
    /// The parameters the law declared ([`LawSpec::params`]).
    pub declared: &'static [Param],
    /// Mass, inertia, rotor inertia and gravity the controller knows (with any mismatch).
    pub model: ControlModel,
    /// Control period, s.
    pub h: f64,
    /// Cycles of the flight (a law with growing memory may size it once from this).
    pub cycles: usize,
    /// Parameter values, in the order of [`LawSpec::params`].
    pub params: Vec<f64>,
}

impl LawSetup {
    /// The value of parameter `name` (`None` if the law declared no such parameter).
    pub fn param(&self, name: &str) -> Option<f64> {
        self.declared
            .iter()
            .position(|p| p.name == name)
            .map(|i| self.params[i])
    }
}

/// A plug-in law: its name, what it is, its parameters and how to build it.
#[derive(Debug, Clone, Copy)]
pub struct LawSpec {
    /// The name it is flown by (`--controller NAME`): lower-case letters, digits, `-`, `_`,
    /// and not the name of a built-in family.
    pub name: &'static str,
    /// One line on what it is.
    pub about: &'static str,
    /// Its tunable parameters, in vector order.
    pub params: &'static [Param],
    /// Builds the law for one flight.
    pub build: fn(&LawSetup) -> Box<dyn ControlLaw>,
}

/// Why a plug-in law could not be registered or built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LawError {
    /// No law of that name is registered in this program.
    #[error("{}", unknown(name, known))]
    Unknown {
        /// The name asked for.
        name: String,
        /// The names registered.
        known: Vec<String>,
    },
    /// The configuration gives a parameter the law does not declare.
    #[error("controller.plugin.params.{param}: `{law}` has no such parameter (it has: {})", known.join(", "))]
    UnknownParam {
        /// The law.
        law: String,
        /// The parameter given.
        param: String,
        /// The parameters it declares.
        known: Vec<String>,
    },
    /// A parameter value is outside its declared range or not finite.
    #[error("controller.plugin.params.{param} = {value} is out of range: allowed [{min}, {max}] ({about})")]
    OutOfRange {
        /// The parameter.
        param: String,
        /// The value given.
        value: f64,
        /// Smallest allowed.
        min: f64,
        /// Largest allowed.
        max: f64,
        /// What it is.
        about: String,
    },
    /// The name is taken, malformed, or a built-in's; or a parameter is declared badly.
    #[error("registering controller `{name}`: {why}")]
    Register {
        /// The name.
        name: String,
        /// What is wrong.
        why: String,
    },
}

fn unknown(name: &str, known: &[String]) -> String {
    let builtin = super::ControllerKind::BUILTIN
        .map(super::ControllerKind::as_str)
        .join(", ");
    if known.is_empty() {
        format!(
            "no controller `{name}` in this program (built-in: {builtin}; no plug-in is \
             registered: a law of your own flies in a program that registers it, or as a \
             process with `rig run --ctrl-bin`; see docs/controllers.md)"
        )
    } else {
        format!(
            "no controller `{name}` in this program (built-in: {builtin}; registered: {})",
            known.join(", ")
        )
    }
}

static REGISTRY: RwLock<Vec<LawSpec>> = RwLock::new(Vec::new());

/// Whether `name` is a valid plug-in name: 1 to 32 of `a-z`, `0-9`, `-`, `_`, starting with
/// a letter.
pub fn valid_name(name: &str) -> bool {
    let b = name.as_bytes();
    (1..=32).contains(&b.len())
        && b[0].is_ascii_lowercase()
        && b.iter()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || *c == b'-' || *c == b'_')
}

/// Registers a plug-in law for this process: from then on `--controller <name>` (and
/// `controller.kind = "plugin"` with that name) flies it. Call it at the start of `main`,
/// before anything flies.
pub fn register(spec: LawSpec) -> Result<(), LawError> {
    let err = |why: String| LawError::Register {
        name: spec.name.into(),
        why,
    };
    if !valid_name(spec.name) {
        return Err(err(
            "a name is 1 to 32 of a-z, 0-9, `-` and `_`, starting with a letter".into(),
        ));
    }
    if super::ControllerKind::parse(spec.name).is_some() || spec.name == "plugin" {
        return Err(err("that is the name of a built-in controller".into()));
    }
    for (i, p) in spec.params.iter().enumerate() {
        let ok = p.min.is_finite()
            && p.max.is_finite()
            && p.min <= p.default
            && p.default <= p.max
            && p.min < p.max;
        if !ok {
            return Err(err(format!(
                "parameter `{}`: needs finite min < max with min <= default <= max",
                p.name
            )));
        }
        if spec.params[..i].iter().any(|q| q.name == p.name) {
            return Err(err(format!("parameter `{}` declared twice", p.name)));
        }
    }
    let mut reg = REGISTRY.write().unwrap_or_else(|e| e.into_inner());
    if reg.iter().any(|s| s.name == spec.name) {
        return Err(err("a law of that name is already registered".into()));
    }
    reg.push(spec);
    Ok(())
}

/// The plug-in law registered as `name`.
pub fn lookup(name: &str) -> Result<LawSpec, LawError> {
    let reg = REGISTRY.read().unwrap_or_else(|e| e.into_inner());
    reg.iter()
        .find(|s| s.name == name)
        .copied()
        .ok_or_else(|| LawError::Unknown {
            name: name.into(),
            known: reg.iter().map(|s| s.name.to_string()).collect(),
        })
}

/// The names of every registered plug-in law, in registration order.
pub fn registered() -> Vec<LawSpec> {
    REGISTRY.read().unwrap_or_else(|e| e.into_inner()).clone()
}

/// The parameter vector of `spec` for the values `given` (by name; the defaults for the
/// others), each checked against its range.
pub fn resolve_params(spec: &LawSpec, given: &BTreeMap<String, f64>) -> Result<Vec<f64>, LawError> {
    if let Some(bad) = given
        .keys()
        .find(|k| !spec.params.iter().any(|p| p.name == k.as_str()))
    {
        return Err(LawError::UnknownParam {
            law: spec.name.into(),
            param: bad.clone(),
            known: spec.params.iter().map(|p| p.name.to_string()).collect(),
        });
    }
    spec.params
        .iter()
        .map(|p| {
            let v = given.get(p.name).copied().unwrap_or(p.default);
            if v.is_finite() && (p.min..=p.max).contains(&v) {
                Ok(v)
            } else {
                Err(LawError::OutOfRange {
                    param: p.name.into(),
                    value: v,
                    min: p.min,
                    max: p.max,
                    about: p.about.into(),
                })
            }
        })
        .collect()
}
