//! Disturbances for robustness tests: external force and torque (constant, sinusoidal,
//! random), wind (constant, a 1-cos gust, Gauss-Markov turbulence), controller-model
//! parameter mismatch, sensor noise and the initial state. All off by default; random ones
//! are seeded, so every run is reproducible.

use serde::{Deserialize, Serialize};

/// A seed in TOML, whose integers are signed 64-bit: written as an integer up to
/// `i64::MAX`, as a hex string (`"0x..."`) above it; read from either (a drawn seed uses
/// all 64 bits).
mod seed {
    use serde::{de, Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
        if i64::try_from(*v).is_ok() {
            s.serialize_u64(*v)
        } else {
            s.serialize_str(&format!("{v:#018x}"))
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Either {
        Int(u64),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        match Either::deserialize(d)? {
            Either::Int(v) => Ok(v),
            Either::Text(t) => {
                let hex = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X"));
                hex.map_or_else(|| t.parse(), |h| u64::from_str_radix(h, 16))
                    .map_err(|_| {
                        de::Error::custom(format!(
                            "`{t}` is not a seed (an integer, or 0x and 1 to 16 hex digits)"
                        ))
                    })
            }
        }
    }
}

/// The time shape of a disturbance signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignalKind {
    /// No disturbance.
    #[default]
    Off,
    /// `amplitude`.
    Constant,
    /// `amplitude sin(2 pi f t)`.
    Sine,
    /// Gaussian with standard deviation `amplitude`, drawn once per cycle, held.
    Random,
}

/// A three-axis disturbance signal.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Signal {
    /// Shape.
    pub kind: SignalKind,
    /// Per-axis amplitude (N for forces, N m for torques).
    pub amplitude: [f64; 3],
    /// Frequency for `sine`, Hz.
    pub frequency_hz: f64,
    /// Seed for `random`.
    #[serde(with = "seed")]
    pub seed: u64,
}

/// Scale factors between the controller's model and the plant (1 = exact model).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mismatch {
    /// Controller mass = plant mass x this.
    pub mass_scale: f64,
    /// Controller inertia = plant inertia x this.
    pub inertia_scale: f64,
}

impl Default for Mismatch {
    fn default() -> Self {
        Mismatch {
            mass_scale: 1.0,
            inertia_scale: 1.0,
        }
    }
}

/// White Gaussian sensor noise on what the controller reads (standard deviations).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// Position, m.
    pub pos: f64,
    /// Velocity, m/s.
    pub vel: f64,
    /// Euler angles, rad.
    pub angle: f64,
    /// Rates, rad/s.
    pub rate: f64,
    /// Seed.
    #[serde(with = "seed")]
    pub seed: u64,
}

/// Wind, world frame: `w(t) = mean + gust(t) + turbulence(t)`, acting on the vehicle as the
/// linear drag force `F = drag (w - v)` (v the vehicle's velocity at the start of the cycle,
/// held over it). The gust is the 1-cos shape `g/2 (1 - cos(2 pi (t - t0) / d))` on
/// `[t0, t0 + d]`; turbulence is a first-order Gauss-Markov process per axis with standard
/// deviation `turbulence_sigma` and correlation time `turbulence_tau_s`, discretised exactly.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Wind {
    /// Drag coefficient from air-relative velocity to force, N s/m (0 = no wind force).
    pub drag: f64,
    /// Constant wind, m/s.
    pub mean: [f64; 3],
    /// Gust peak per axis, m/s.
    pub gust_amplitude: [f64; 3],
    /// Gust start, s.
    pub gust_start_s: f64,
    /// Gust duration, s (0 = no gust).
    pub gust_duration_s: f64,
    /// Turbulence standard deviation per axis, m/s.
    pub turbulence_sigma: f64,
    /// Turbulence correlation time, s.
    pub turbulence_tau_s: f64,
    /// Seed of the turbulence.
    #[serde(with = "seed")]
    pub seed: u64,
}

/// The plant's state at cycle 0 (motor speeds start at zero).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialState {
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Euler angles (phi, theta, psi), rad.
    pub euler: [f64; 3],
}

/// All disturbances of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// Force on the vehicle, world frame.
    pub force: Signal,
    /// Torque on the vehicle, body frame.
    pub torque: Signal,
    /// Model mismatch.
    pub mismatch: Mismatch,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// Wind.
    #[serde(skip_serializing_if = "is_default")]
    pub wind: Wind,
    /// Initial state.
    #[serde(skip_serializing_if = "is_default")]
    pub initial: InitialState,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// SplitMix64 with Box-Muller: a small, seeded, allocation-free Gaussian source.
#[derive(Debug, Clone, Copy)]
pub struct Gaussian {
    state: u64,
}

impl Gaussian {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Gaussian {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
        }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A uniform sample in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal sample.
    pub fn sample(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A running disturbance signal.
#[derive(Debug, Clone, Copy)]
pub struct SignalGen {
    sig: Signal,
    rng: Gaussian,
}

impl SignalGen {
    /// Starts the signal.
    pub fn new(sig: Signal) -> Self {
        SignalGen {
            sig,
            rng: Gaussian::new(sig.seed),
        }
    }

    /// The value at time `t`; call once per cycle (random draws advance the generator).
    pub fn at(&mut self, t: f64) -> [f64; 3] {
        let a = self.sig.amplitude;
        match self.sig.kind {
            SignalKind::Off => [0.0; 3],
            SignalKind::Constant => a,
            SignalKind::Sine => {
                let s = (std::f64::consts::TAU * self.sig.frequency_hz * t).sin();
                a.map(|v| v * s)
            }
            SignalKind::Random => {
                let mut out = [0.0; 3];
                for (o, v) in out.iter_mut().zip(a) {
                    *o = v * self.rng.sample();
                }
                out
            }
        }
    }
}

/// A running wind model (see [`Wind`]).
#[derive(Debug, Clone, Copy)]
pub struct WindGen {
    w: Wind,
    rng: Gaussian,
    turb: [f64; 3],
    started: bool,
}

impl WindGen {
    /// Starts the wind.
    pub fn new(w: Wind) -> Self {
        WindGen {
            w,
            rng: Gaussian::new(w.seed),
            turb: [0.0; 3],
            started: false,
        }
    }

    /// The force at time `t` on a vehicle moving at `vel`, with cycle period `h`; call once
    /// per cycle (the turbulence advances by `h`). `None` when the wind is off (`drag = 0`).
    pub fn force(&mut self, t: f64, h: f64, vel: &[f64; 3]) -> Option<[f64; 3]> {
        let w = &self.w;
        if w.drag == 0.0 {
            return None;
        }
        if w.turbulence_sigma > 0.0 && w.turbulence_tau_s > 0.0 {
            if self.started {
                let a = (-h / w.turbulence_tau_s).exp();
                let b = w.turbulence_sigma * (1.0 - a * a).sqrt();
                for v in &mut self.turb {
                    *v = a * *v + b * self.rng.sample();
                }
            } else {
                for v in &mut self.turb {
                    *v = w.turbulence_sigma * self.rng.sample();
                }
            }
        }
        self.started = true;
        let gust = if w.gust_duration_s > 0.0
            && t >= w.gust_start_s
            && t <= w.gust_start_s + w.gust_duration_s
        {
            0.5 * (1.0 - (std::f64::consts::TAU * (t - w.gust_start_s) / w.gust_duration_s).cos())
        } else {
            0.0
        };
        Some(std::array::from_fn(|i| {
            let wind = w.mean[i] + w.gust_amplitude[i] * gust + self.turb[i];
            w.drag * (wind - vel[i])
        }))
    }
}
