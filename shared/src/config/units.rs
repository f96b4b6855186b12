//! The checks behind the rig's duration and count flags: a value outside its range is
//! refused naming the flag and the range, before it can reach a `Duration`.

use super::ConfigError;
use std::time::Duration;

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
