//! The command-line flags every rig process takes (plant-proc, ctrl-proc, mixer-proc, and
//! a controller process of a user's own): a `clap` argument group to flatten into the
//! process's own arguments, and the [`ShellOptions`] it resolves to.

use crate::nonce::{NonceError, RunNonce};
use crate::sched::{Policy, SchedRequest};
use crate::shell::{Outcome, ShellOptions};
use quadrig::config::{ConfigError, RunConfig};
use std::path::PathBuf;
use std::time::Duration;

/// Flags every rig process takes.
#[derive(clap::Args, Debug, Clone)]
pub struct ShellArgs {
    /// Service-name prefix of the run: the process talks on `quadrig/<PREFIX>/...`. All
    /// three processes and the starter (`rig run`, or `rig run --external --prefix
    /// PREFIX` for hand-started processes) must use the same one. The run's nonce comes
    /// from the environment, never from a flag: QUADRIG_RUN_NONCE (hex) or
    /// QUADRIG_RUN_NONCE_FILE (a file of mode 0600 holding it); commands that carry another
    /// nonce are ignored. Neither set: no nonce (trusts every same-user process on the
    /// prefix).
    #[arg(long, value_name = "PREFIX")]
    pub prefix: String,
    /// The resolved run configuration (TOML as written by `rig run --print-config` or found
    /// as `config.toml` in a run directory). Its hash is checked at the handshake.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Directory for this process's log (`<role>.csv`), `<role>.timing.json` and
    /// `<role>.*.hgrm`.
    #[arg(long, value_name = "DIR", default_value = ".")]
    pub out_dir: PathBuf,
    /// Scheduling policy: fifo (SCHED_FIFO; falls back to other with a warning if not
    /// permitted) or other (SCHED_OTHER, 1 ns timer slack).
    #[arg(long, value_name = "POLICY", default_value = "other", value_parser = parse_policy)]
    pub sched: Policy,
    /// SCHED_FIFO priority, 1..=99.
    #[arg(long, value_name = "N", default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub prio: u8,
    /// Pin the process to this CPU.
    #[arg(long, value_name = "CPU")]
    pub cpu: Option<usize>,
    /// Do not lock memory (mlockall is on by default).
    #[arg(long)]
    pub no_mlock: bool,
    /// Seconds to wait for the starter's START.
    #[arg(long, value_name = "SEC", default_value_t = 30.0)]
    pub start_timeout: f64,
    /// Lockstep and event mode: seconds an input may be missing before the process gives up.
    #[arg(long, value_name = "SEC", default_value_t = 5.0)]
    pub input_timeout: f64,
    /// Seconds to wait for STOP after the flight.
    #[arg(long, value_name = "SEC", default_value_t = 10.0)]
    pub linger_timeout: f64,
    /// Diagnostic: sleep N us (at most 1 s) inside the work of every K-th cycle (see
    /// --inject-every).
    #[arg(long, value_name = "N", default_value_t = 0, hide = true,
          value_parser = clap::value_parser!(u64).range(0..=MAX_INJECT_DELAY_US))]
    pub inject_delay_us: u64,
    /// Diagnostic: period K of --inject-delay-us, in cycles.
    #[arg(long, value_name = "K", default_value_t = 0, hide = true)]
    pub inject_every: u64,
    /// Diagnostic: write the logs and exit with status 3 after N cycles.
    #[arg(long, value_name = "N", hide = true)]
    pub exit_after: Option<u64>,
}

fn parse_policy(s: &str) -> Result<Policy, String> {
    Policy::parse(s).ok_or_else(|| format!("unknown policy `{s}` (allowed: fifo, other)"))
}

/// The longest timeout any process accepts, s (one day).
const MAX_TIMEOUT_S: f64 = 86_400.0;

/// The longest diagnostic delay, us (ten seconds: long enough to reset a law, past its 1 s gap).
const MAX_INJECT_DELAY_US: u64 = 10_000_000;

/// A timeout flag in seconds, refused outside (0, [`MAX_TIMEOUT_S`]] (it would otherwise
/// overflow `Duration`).
fn secs(name: &str, v: f64) -> Result<Duration, ArgsError> {
    quadrig::config::seconds_in(&format!("--{name}"), v, 0.0, MAX_TIMEOUT_S)
        .map_err(ArgsError::Flag)
}

/// [`ShellArgs::options`] failed; nothing was started.
#[derive(Debug, thiserror::Error)]
pub enum ArgsError {
    /// A flag is out of its range (the error names the flag and the range).
    #[error(transparent)]
    Flag(ConfigError),
    /// The `--config` file could not be read.
    #[error("reading config {path}: {source}")]
    ReadConfig {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The `--config` file is not a valid run configuration.
    #[error(transparent)]
    Config(ConfigError),
    /// The `--out-dir` could not be created.
    #[error("creating {path}: {source}")]
    OutDir {
        /// The directory.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The run's nonce in the environment is malformed or unreadable.
    #[error(transparent)]
    Nonce(#[from] NonceError),
}

impl ShellArgs {
    /// Checks every flag, loads the configuration, creates the output directory and builds
    /// the shell options; nothing is read or created before every flag has passed.
    pub fn options(&self) -> Result<ShellOptions, ArgsError> {
        // Every flag is checked before anything is read or created.
        let start_timeout = secs("start-timeout", self.start_timeout)?;
        let input_timeout = secs("input-timeout", self.input_timeout)?;
        let linger_timeout = secs("linger-timeout", self.linger_timeout)?;
        let path = self.config.display().to_string();
        let text =
            std::fs::read_to_string(&self.config).map_err(|source| ArgsError::ReadConfig {
                path: path.clone(),
                source,
            })?;
        let cfg = RunConfig::from_toml(&path, &text).map_err(ArgsError::Config)?;
        std::fs::create_dir_all(&self.out_dir).map_err(|source| ArgsError::OutDir {
            path: self.out_dir.display().to_string(),
            source,
        })?;
        let sched = SchedRequest {
            policy: self.sched,
            priority: self.prio,
            cpu: self.cpu,
            lock_memory: !self.no_mlock,
        };
        let mut o = ShellOptions::new(self.prefix.clone(), cfg, self.out_dir.clone(), sched);
        o.start_timeout = start_timeout;
        o.input_timeout = input_timeout;
        o.linger_timeout = linger_timeout;
        o.inject_delay_us = self.inject_delay_us;
        o.inject_every = self.inject_every;
        o.exit_after = self.exit_after;
        o.nonce = RunNonce::from_env()?;
        Ok(o)
    }
}

/// Ends a rig process: the outcome's exit code, or the error on stderr (naming the
/// process; `{:#}`, so an `anyhow::Error` prints its whole chain) and exit code 2.
pub fn exit<E: std::fmt::Display>(name: &str, result: Result<Outcome, E>) -> ! {
    let code = match result {
        Ok(outcome) => outcome.exit_code(),
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            2
        }
    };
    std::process::exit(code)
}
