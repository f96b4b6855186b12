//! Cascaded PID (position, attitude, rate): the baseline most engineers fly.

use serde::{Deserialize, Serialize};

/// Gains of one PID term set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain.
    pub ki: f64,
    /// Derivative gain (on the measured rate).
    pub kd: f64,
    /// Anti-windup: the integral term `ki int(e)` is clamped to `[-i_limit, i_limit]`.
    pub i_limit: f64,
}

/// Gains of the whole cascade.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CascadeGains {
    /// Position loop (x, y, z): acceleration from position error, velocity error, integral.
    pub position: PidGains,
    /// Attitude loop (P): rate set-point per radian of angle error.
    pub attitude_kp: f64,
    /// Rate loop (roll, pitch, yaw): angular acceleration from rate error.
    pub rate: PidGains,
}

/// One PID term with its integrator and previous error.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pid {
    integral: f64,
    prev: Option<f64>,
}

impl Pid {
    /// `kp e + ki int(e) + kd de/dt`, with `de/dt` given (`Some`) or differenced, `dt`
    /// seconds after the previous step: the integrator adds `e dt` (the rectangle over the
    /// whole interval, so a gap of `g` periods adds `e g h`; docs/equations.md, time-true
    /// memory) and the difference is taken over `dt`.
    #[inline]
    pub fn step(&mut self, g: &PidGains, e: f64, e_rate: Option<f64>, dt: f64) -> f64 {
        let h = dt;
        self.integral += e * h;
        if g.ki > 0.0 {
            // Anti-windup by clamping the integrator state (PX4's integrator limit).
            let lim = g.i_limit / g.ki;
            self.integral = self.integral.clamp(-lim, lim);
        }
        let de = match e_rate {
            Some(r) => r,
            None => self.prev.map_or(0.0, |p| (e - p) / h),
        };
        self.prev = Some(e);
        g.kp * e + g.ki * self.integral + g.kd * de
    }
}
