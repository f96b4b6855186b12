//! The host probe as `rig probe` and `rig doctor` run it: [`quadrig_runtime::probe`] with
//! the rig's scheduling on one CPU, with or without a keep-awake thread beside it.

use anyhow::Context;
use quadrig_runtime::probe::{self, ProbeConfig, ProbeResult};
use quadrig_runtime::sched::{KeepAwake, Policy};

/// Most wake-ups one probe may take (the limit of [`probe::run`]).
pub const MAX_CYCLES: u64 = 100_000_000;

/// A probe as `rig probe` and `rig doctor` run it.
#[derive(Debug, Clone, Copy)]
pub struct ProbeRun {
    /// Rate, Hz.
    pub rate_hz: f64,
    /// Duration, s.
    pub seconds: f64,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority.
    pub priority: u8,
    /// Policy asked for.
    pub policy: Policy,
    /// Start a keep-awake thread on `cpu` for the measurement.
    pub keep_awake: bool,
}

/// What a probe run gave: the result, and whether the CPU was really kept awake.
#[derive(Debug, Clone)]
pub struct ProbeOutcome {
    /// The probe's result.
    pub result: ProbeResult,
    /// Whether a keep-awake thread ran for the measurement.
    pub kept_awake: bool,
}

/// Refuses a probe of more than [`MAX_CYCLES`] wake-ups, naming both flags.
pub fn check_cycles(rate_hz: f64, seconds: f64) -> anyhow::Result<()> {
    let cycles = ProbeConfig::for_rig(rate_hz, seconds, None).cycles;
    if cycles > MAX_CYCLES {
        anyhow::bail!(
            "--seconds {seconds} at --rate {rate_hz} is {cycles} wake-ups; at most {MAX_CYCLES} (shorten --seconds)"
        );
    }
    Ok(())
}

/// Runs the probe, with the keep-awake thread where asked (a keep-awake failure is a
/// warning on stderr, the probe runs without it). The SCHED_FIFO fallback is reported by
/// the result's `policy`.
pub fn run_probe(p: &ProbeRun) -> anyhow::Result<ProbeOutcome> {
    check_cycles(p.rate_hz, p.seconds)?;
    let mut cfg = ProbeConfig::for_rig(p.rate_hz, p.seconds, p.cpu);
    cfg.sched.policy = p.policy;
    cfg.sched.priority = p.priority;
    let awake = match (p.keep_awake, p.cpu) {
        (true, Some(c)) => match KeepAwake::start(&[c]) {
            Ok(k) => Some(k),
            Err(e) => {
                eprintln!("warning: {e}; probing without keep-awake");
                None
            }
        },
        _ => None,
    };
    let kept_awake = awake.is_some();
    let result = probe::run(&cfg).context("host probe")?;
    drop(awake);
    Ok(ProbeOutcome { result, kept_awake })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_longer_than_the_limit_are_refused_naming_both_flags() {
        assert!(check_cycles(1000.0, 3600.0).is_ok());
        let e = check_cycles(100_000.0, 3600.0).unwrap_err().to_string();
        assert!(
            e.contains("--seconds 3600") && e.contains("--rate 100000") && e.contains("360000000"),
            "{e}"
        );
    }
}
