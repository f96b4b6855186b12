//! Disturbances for robustness tests: external force and torque (constant, sinusoidal,
//! random), controller-model parameter mismatch, and sensor noise. All off by default;
//! random ones are seeded, so every run is reproducible.

use serde::{Deserialize, Serialize};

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
    pub seed: u64,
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

    fn uniform(&mut self) -> f64 {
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
