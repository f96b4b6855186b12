//! The `[bridge]` section: how the rig's motors map onto an external plant's actuator
//! channels, and where its position's origin is (docs/bridges.md). Pure: the conversions a
//! bridge applies to every command and state, with no socket in sight.

use crate::model::Airframe;
use serde::{Deserialize, Serialize};

/// How a normalised or PWM actuator value relates to the motor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActuatorLaw {
    /// Linear in rotor speed: `u = (w - w_min) / (w_max - w_min)` (RotorPy's PX4 interface
    /// maps `controls[i] * rotor_speed_max`).
    Speed,
    /// Linear in thrust: `u = (w^2 - w_min^2) / (w_max^2 - w_min^2)`.
    Thrust,
}

/// PWM output, ArduPilot's servo packets (microseconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PwmConfig {
    /// PWM at zero output, us.
    pub min_us: f64,
    /// PWM at full output, us.
    pub max_us: f64,
    /// Output fraction below which a spinning motor is not commanded (spin-min), 0..1:
    /// while armed, a motor never gets less than this.
    pub spin_min: f64,
}

impl Default for PwmConfig {
    fn default() -> Self {
        PwmConfig {
            min_us: 1000.0,
            max_us: 2000.0,
            spin_min: 0.0,
        }
    }
}

/// Where the rig's position origin is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Origin {
    /// The first position the far end reports is the rig's origin.
    FirstFix,
    /// `[bridge.home]` is the origin (geodetic positions), or the far end's own origin
    /// (local positions).
    Home,
}

/// The geodetic home point (PX4's HIL messages report lat/lon/alt).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Home {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude, m.
    pub alt_m: f64,
}

impl Default for Home {
    fn default() -> Self {
        // PX4's default SITL home (Zurich).
        Home {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        }
    }
}

/// Which message gives a PX4 bridge the body rates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RatesFrom {
    /// HIL_SENSOR's gyro (FRD, as the interface specifies).
    HilSensor,
    /// HIL_STATE_QUATERNION's rates (FRD, as the interface specifies).
    HilState,
}

/// The `[bridge]` section; every field has a default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// `channels[i]`: the far end's actuator channel (0-based) that drives the rig's motor
    /// `i`. Default `[0, 1, 2, 3]`: the airframe's motor order is the far end's.
    pub channels: [usize; 4],
    /// How an actuator value relates to the motor.
    pub law: ActuatorLaw,
    /// PWM range (ArduPilot JSON).
    pub pwm: PwmConfig,
    /// The position origin.
    pub origin: Origin,
    /// The geodetic home point.
    pub home: Home,
    /// PX4: where the body rates come from.
    pub rates_from: RatesFrom,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            channels: [0, 1, 2, 3],
            law: ActuatorLaw::Speed,
            pwm: PwmConfig::default(),
            origin: Origin::FirstFix,
            home: Home::default(),
            rates_from: RatesFrom::HilSensor,
        }
    }
}

/// Highest actuator channel a bridge drives (PX4 and ArduPilot both carry 16).
pub const CHANNELS: usize = 16;

impl BridgeConfig {
    /// The rig's motor speeds as actuator fractions 0..1 on the far end's channels
    /// (`law`, the airframe's motor limits; clamped; NaN gives 0).
    pub fn outputs(&self, af: &Airframe, omega: &[f64; 4]) -> [f64; CHANNELS] {
        let mut out = [0.0; CHANNELS];
        let (lo, hi) = motor_range(af);
        for (i, w) in omega.iter().enumerate() {
            let w = if w.is_finite() { w.clamp(lo, hi) } else { lo };
            let u = match self.law {
                ActuatorLaw::Speed => (w - lo) / (hi - lo),
                ActuatorLaw::Thrust => (w * w - lo * lo) / (hi * hi - lo * lo),
            };
            if let Some(o) = out.get_mut(self.channels[i]) {
                *o = if u.is_finite() {
                    u.clamp(0.0, 1.0)
                } else {
                    0.0
                };
            }
        }
        out
    }

    /// The motor speed an actuator fraction `u` means (the inverse of one channel of
    /// [`BridgeConfig::outputs`]).
    pub fn speed_of(&self, af: &Airframe, u: f64) -> f64 {
        let (lo, hi) = motor_range(af);
        let u = u.clamp(0.0, 1.0);
        match self.law {
            ActuatorLaw::Speed => lo + u * (hi - lo),
            ActuatorLaw::Thrust => (lo * lo + u * (hi * hi - lo * lo)).sqrt(),
        }
    }

    /// PWM of an actuator fraction, us: spin-min applies while `armed`; disarmed is
    /// `pwm.min_us`.
    pub fn pwm_of(&self, u: f64, armed: bool) -> u16 {
        let p = &self.pwm;
        let u = if armed {
            p.spin_min + (1.0 - p.spin_min) * u.clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p.min_us + u * (p.max_us - p.min_us))
            .round()
            .clamp(0.0, 65_535.0) as u16
    }

    /// The actuator fraction of a PWM value (the inverse of [`BridgeConfig::pwm_of`]
    /// while armed).
    pub fn fraction_of_pwm(&self, pwm: u16) -> f64 {
        let p = &self.pwm;
        let u = (f64::from(pwm) - p.min_us) / (p.max_us - p.min_us);
        ((u - p.spin_min) / (1.0 - p.spin_min)).clamp(0.0, 1.0)
    }

    /// Checks the section: channels distinct and below [`CHANNELS`], PWM range ordered,
    /// spin-min in [0, 1), home finite. The error names the field and its range.
    pub fn validate(&self, af: &Airframe) -> Result<(), String> {
        for (i, c) in self.channels.iter().enumerate() {
            if *c >= CHANNELS {
                return Err(format!(
                    "bridge.channels[{i}] = {c} is outside the allowed range 0..={}",
                    CHANNELS - 1
                ));
            }
            if self.channels[..i].contains(c) {
                return Err(format!(
                    "bridge.channels[{i}] = {c} repeats an earlier channel (each motor needs its own)"
                ));
            }
        }
        let p = &self.pwm;
        if !(p.min_us.is_finite() && p.min_us >= 0.0 && p.max_us > p.min_us && p.max_us <= 65_535.0)
        {
            return Err(format!(
                "bridge.pwm: min_us = {}, max_us = {} (allowed: 0 <= min_us < max_us <= 65535)",
                p.min_us, p.max_us
            ));
        }
        if !(0.0..1.0).contains(&p.spin_min) {
            return Err(format!(
                "bridge.pwm.spin_min = {} is outside the allowed range [0, 1)",
                p.spin_min
            ));
        }
        let h = &self.home;
        if !((-90.0..=90.0).contains(&h.lat_deg)
            && (-180.0..=180.0).contains(&h.lon_deg)
            && h.alt_m.is_finite())
        {
            return Err(format!(
                "bridge.home: lat_deg {} in [-90, 90], lon_deg {} in [-180, 180], alt_m {} finite",
                h.lat_deg, h.lon_deg, h.alt_m
            ));
        }
        let (lo, hi) = motor_range(af);
        if !(hi.is_finite() && hi > lo) {
            return Err(format!(
                "airframe.motor.w_max = {hi}: a bridge needs a finite motor range above w_min = {lo}"
            ));
        }
        Ok(())
    }
}

/// The airframe's motor speed range, rad/s.
fn motor_range(af: &Airframe) -> (f64, f64) {
    (af.motor.w_min.max(0.0), af.motor.w_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_map_speed_and_thrust_and_invert() {
        let af = Airframe::hummingbird();
        for law in [ActuatorLaw::Speed, ActuatorLaw::Thrust] {
            let b = BridgeConfig {
                law,
                channels: [3, 2, 1, 0],
                ..Default::default()
            };
            let w = [0.0, 200.0, 500.0, 838.0];
            let out = b.outputs(&af, &w);
            assert_eq!(out[3], 0.0);
            assert_eq!(out[0], 1.0);
            for (i, c) in b.channels.iter().enumerate() {
                assert!((b.speed_of(&af, out[*c]) - w[i]).abs() < 1e-9);
            }
            assert!(out[4..].iter().all(|u| *u == 0.0));
        }
        let b = BridgeConfig::default();
        assert_eq!(
            b.outputs(&af, &[f64::NAN, 1e9, -5.0, 419.0])[..3],
            [0.0, 1.0, 0.0]
        );
    }

    #[test]
    fn pwm_has_spin_min_when_armed_and_inverts() {
        let mut b = BridgeConfig::default();
        b.pwm.spin_min = 0.1;
        assert_eq!(b.pwm_of(0.0, false), 1000);
        assert_eq!(b.pwm_of(0.0, true), 1100);
        assert_eq!(b.pwm_of(1.0, true), 2000);
        assert!((b.fraction_of_pwm(b.pwm_of(0.5, true)) - 0.5).abs() < 2e-3);
    }

    #[test]
    fn bad_sections_name_the_field() {
        let af = Airframe::hummingbird();
        let mut b = BridgeConfig {
            channels: [0, 1, 1, 3],
            ..Default::default()
        };
        assert!(b.validate(&af).unwrap_err().contains("bridge.channels[2]"));
        b.channels = [0, 1, 2, 16];
        assert!(b.validate(&af).unwrap_err().contains("0..=15"));
        let mut b = BridgeConfig::default();
        b.pwm.max_us = 900.0;
        assert!(b.validate(&af).unwrap_err().contains("bridge.pwm"));
        let mut b = BridgeConfig::default();
        b.pwm.spin_min = 1.0;
        assert!(b.validate(&af).unwrap_err().contains("spin_min"));
        assert!(BridgeConfig::default()
            .validate(&Airframe::paper())
            .unwrap_err()
            .contains("w_max"));
        assert!(BridgeConfig::default().validate(&af).is_ok());
    }
}
