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
    /// A named motor order of the far end (`quad-x`, `quad-plus`); when set, it replaces
    /// `channels`, computed from the airframe's rotor positions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motor_order: Option<MotorOrder>,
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
            motor_order: None,
            law: ActuatorLaw::Speed,
            pwm: PwmConfig::default(),
            origin: Origin::FirstFix,
            home: Home::default(),
            rates_from: RatesFrom::HilSensor,
        }
    }
}

/// A named motor order of the far end: PX4's and ArduPilot's quad frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotorOrder {
    /// PX4's and ArduPilot's quad X: motor 1 front-right, 2 back-left, 3 front-left,
    /// 4 back-right.
    QuadX,
    /// ArduPilot's quad +: motor 1 right, 2 left, 3 front, 4 back.
    QuadPlus,
}

impl MotorOrder {
    /// `quad-x` or `quad-plus`.
    pub fn as_str(self) -> &'static str {
        match self {
            MotorOrder::QuadX => "quad-x",
            MotorOrder::QuadPlus => "quad-plus",
        }
    }

    /// The channels of the rig's motors at `rotor_positions` in this order.
    pub fn channels(self, rotor_positions: &[[f64; 2]; 4]) -> Result<[usize; 4], String> {
        channels_for(self.as_str(), rotor_positions)
    }
}

/// `[bridge] channels` for one of ArduPilot's motor orders (`quad-x` or `quad-plus`)
/// given the rig's rotor positions (FLU, x front, y left): channel `c` is ArduPilot's
/// motor `c + 1`. Each rig motor goes to the ArduPilot motor whose direction is nearest
/// its own; the error names the order or the motors that do not fit.
fn channels_for(order: &str, rotor_positions: &[[f64; 2]; 4]) -> Result<[usize; 4], String> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let ap: [[f64; 2]; 4] = match order {
        "quad-x" => [[h, -h], [-h, h], [h, h], [-h, -h]],
        "quad-plus" => [[0.0, -1.0], [0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]],
        _ => {
            return Err(format!(
                "motor order `{order}` is not known (allowed: quad-x, quad-plus)"
            ))
        }
    };
    let mut out = [0usize; 4];
    for (i, p) in rotor_positions.iter().enumerate() {
        let n = (p[0] * p[0] + p[1] * p[1]).sqrt();
        if !(n.is_finite() && n > 1e-9) {
            return Err(format!("rotor {} has no direction from the centre", i + 1));
        }
        let (best, cos) = ap
            .iter()
            .enumerate()
            .map(|(c, a)| (c, (a[0] * p[0] + a[1] * p[1]) / n))
            .fold((0, f64::NEG_INFINITY), |b, x| if x.1 > b.1 { x } else { b });
        if cos < (22.5f64).to_radians().cos() {
            return Err(format!(
                "rotor {} at ({:.3}, {:.3}) is not where any {order} motor is",
                i + 1,
                p[0],
                p[1]
            ));
        }
        if out[..i].contains(&best) {
            return Err(format!(
                "rotors {} and {} both sit at {order} motor {}",
                out[..i]
                    .iter()
                    .position(|c| *c == best)
                    .map_or(0, |j| j + 1),
                i + 1,
                best + 1
            ));
        }
        out[i] = best;
    }
    Ok(out)
}

/// Highest actuator channel a bridge drives (PX4 and ArduPilot both carry 16).
pub const CHANNELS: usize = 16;

impl BridgeConfig {
    /// The rig's motor speeds as actuator fractions 0..1 on the far end's channels
    /// (`law`, the airframe's motor limits; clamped; NaN gives 0).
    pub fn outputs(&self, af: &Airframe, omega: &[f64; 4]) -> [f64; CHANNELS] {
        let mut out = [0.0; CHANNELS];
        let channels = self.channels_of(af).unwrap_or(self.channels);
        let (lo, hi) = motor_range(af);
        for (i, w) in omega.iter().enumerate() {
            let w = if w.is_finite() { w.clamp(lo, hi) } else { lo };
            let u = match self.law {
                ActuatorLaw::Speed => (w - lo) / (hi - lo),
                ActuatorLaw::Thrust => (w * w - lo * lo) / (hi * hi - lo * lo),
            };
            if let Some(o) = out.get_mut(channels[i]) {
                *o = if u.is_finite() {
                    u.clamp(0.0, 1.0)
                } else {
                    0.0
                };
            }
        }
        out
    }

    /// The channels of the rig's motors: `motor_order`'s for this airframe, else
    /// `channels`.
    pub fn channels_of(&self, af: &Airframe) -> Result<[usize; 4], String> {
        match self.motor_order {
            Some(o) => o
                .channels(&af.rotor_positions())
                .map_err(|e| format!("bridge.motor_order = \"{}\": {e}", o.as_str())),
            None => Ok(self.channels),
        }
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
        self.channels_of(af)?;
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
    fn motor_orders_from_positions() {
        let mut af = Airframe::hummingbird();
        af.geometry = crate::model::Geometry::X;
        let x = af.rotor_positions();
        assert_eq!(channels_for("quad-x", &x), Ok([3, 0, 2, 1]));
        af.geometry = crate::model::Geometry::Plus;
        let plus = af.rotor_positions();
        assert_eq!(channels_for("quad-plus", &plus), Ok([3, 0, 2, 1]));
        // RotorPy's order: front-left, front-right, back-right, back-left.
        let rp = Airframe::rotorpy_hummingbird().rotor_positions();
        assert_eq!(channels_for("quad-x", &rp), Ok([2, 0, 3, 1]));
        assert!(channels_for("quad-x", &plus)
            .unwrap_err()
            .contains("rotor 1"));
        assert!(channels_for("hexa", &x).unwrap_err().contains("quad-x"));
    }

    #[test]
    fn a_motor_order_replaces_the_channels() {
        let af = Airframe::rotorpy_hummingbird();
        let b = BridgeConfig {
            motor_order: Some(MotorOrder::QuadX),
            ..Default::default()
        };
        assert_eq!(b.channels_of(&af), Ok([2, 0, 3, 1]));
        let out = b.outputs(&af, &[0.0, 1500.0, 0.0, 0.0]);
        assert_eq!(out[0], 1.0);
        let plus = BridgeConfig {
            motor_order: Some(MotorOrder::QuadPlus),
            ..Default::default()
        };
        assert!(plus
            .validate(&af)
            .unwrap_err()
            .contains("bridge.motor_order"));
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
