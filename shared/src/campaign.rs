//! Seeded campaigns (pure): the tuning cost of a flight, the Monte Carlo distributions a
//! flight is drawn from, the gain vectors an optimizer searches, and the statistics the
//! campaigns report (quantiles, bootstrap confidence intervals). Parallel evaluation, files
//! and the optimizer itself live in the `rig` binary; everything here is a pure function of
//! its inputs and a seed, so a campaign gives the same bytes on any number of threads.

use crate::config::RunConfig;
use crate::control::channel::ChannelGains;
use crate::control::law::{self, LawSpec, Param};
use crate::control::pid::{CascadeGains, PidGains};
use crate::control::{ControllerConfig, ControllerKind, TunedGains};
use crate::disturbance::Gaussian;
use crate::metrics::MetricsAccumulator;
use crate::node::{CtrlNode, MixerNode, PlantNode};
use crate::sim::{divergence, Status};
use crate::telemetry::TelemetryRow;
use quadrig_msg::{flags, ControlCmd, MotorCmd};
use serde::{Deserialize, Serialize};

/// SplitMix64 finaliser of `(seed, stream, index)`: the seed of item `index` of a stream.
/// Seeds depend only on the campaign seed and the item's index, never on a thread.
pub fn derive_seed(seed: u64, stream: u64, index: u64) -> u64 {
    let mut z = seed
        ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03)
        ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for _ in 0..2 {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// Seed streams: training flights of `rig tune`, its held-out flights, Monte Carlo flights,
/// the optimizer, the bootstrap.
pub mod stream {
    /// Flights a tuning cost is measured on.
    pub const TRAIN: u64 = 1;
    /// Held-out flights a tuned result is checked on.
    pub const HOLDOUT: u64 = 2;
    /// Monte Carlo flights.
    pub const MONTECARLO: u64 = 3;
    /// The optimizer's own random numbers.
    pub const OPTIMIZER: u64 = 4;
    /// Bootstrap resampling.
    pub const BOOTSTRAP: u64 = 5;
}

/// The one cost every controller is tuned on (docs/campaigns.md, "The cost, the draws and the optimizer"):
/// `J = IAE_x + IAE_y + IAE_z + IAE_psi + lambda E`, with the IAE of eq. 45
/// (docs/equations.md section 6) and the normalised effort
/// `E = rms(U1) / (m g) + sum_i rms(U_{i+1}) / (m g l)` (plant mass, gravity and arm).
/// A crashed or diverged flight costs `failure_penalty (2 - f)`, f the fraction flown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cost {
    /// Weight of the effort term.
    pub lambda: f64,
    /// Cost of a failed flight (per unit of `2 - fraction flown`).
    pub failure_penalty: f64,
}

impl Default for Cost {
    fn default() -> Self {
        Cost {
            lambda: 0.1,
            failure_penalty: 1000.0,
        }
    }
}

/// What a campaign keeps of one flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// How it ended.
    pub status: Status,
    /// Cycles flown.
    pub cycles: u64,
    /// IAE of x, y, z, psi.
    pub iae: [f64; 4],
    /// ISE of x, y, z, psi.
    pub ise: [f64; 4],
    /// The normalised effort E of [`Cost`].
    pub effort: f64,
    /// Chattering: total variation of U2..U4 summed, N m.
    pub chattering: f64,
    /// Fraction of cycles with a motor clamped.
    pub saturation: f64,
    /// The flight's cost J (the failure penalty when not `ok`).
    pub cost: f64,
}

/// Flies `cfg` in lockstep (the recurrence of [`crate::sim::simulate`], bit for bit) and
/// scores it online, without keeping telemetry.
pub fn fly(cfg: &RunConfig, cost: &Cost) -> Outcome {
    let n = cfg.sim.cycles();
    let h = cfg.sim.period();
    let mut plant = PlantNode::new(cfg);
    let mut ctrl = CtrlNode::new(cfg);
    let mut mixer = MixerNode::new(cfg);
    let mut last: Option<MotorCmd> = None;
    // The command in effect (a law that gave no answer leaves the previous one).
    let mut held = ControlCmd::default();
    let mut score = Scorer::new(cfg);
    for _ in 0..n {
        let s = plant.step(last.as_ref());
        if divergence(&s).is_some() {
            return score.finish(true, cost);
        }
        let c = ctrl.step(&s);
        let m = mixer.step(s.header.tick, c.as_ref(), Some(&s));
        held = c.unwrap_or(held);
        score.push(&TelemetryRow::from_msgs(&s, &held, &m, h));
        last = Some(m);
    }
    let f = plant.step(last.as_ref());
    score.crashed |= f.flags & flags::CRASHED != 0;
    score.finish(divergence(&f).is_some(), cost)
}

/// Scores a flight row by row: the [`Outcome`] of [`fly`], from the rows of any flight of
/// `cfg` (in process, or a recording of the rig's processes).
pub struct Scorer<'a> {
    cfg: &'a RunConfig,
    acc: Option<MetricsAccumulator>,
    /// Whether a row (or the final state) was flagged CRASHED.
    pub crashed: bool,
    flown: u64,
}

impl<'a> Scorer<'a> {
    /// Nothing scored yet.
    pub fn new(cfg: &'a RunConfig) -> Self {
        Scorer {
            cfg,
            acc: None,
            crashed: false,
            flown: 0,
        }
    }

    /// One cycle's row.
    pub fn push(&mut self, row: &TelemetryRow) {
        let (cfg, h) = (self.cfg, self.cfg.sim.period());
        self.crashed |= row.flags & flags::CRASHED != 0;
        self.acc
            .get_or_insert_with(|| {
                let start = [row.pos[0], row.pos[1], row.pos[2], row.euler[2]];
                MetricsAccumulator::new(h, cfg.scenario.bands(&start).map(|b| b.0))
            })
            .push(row);
        self.flown += 1;
    }

    /// The outcome: `diverged` if the flight ended on a diverged state; a flight of fewer
    /// rows than its cycles counts as diverged too.
    pub fn finish(self, diverged: bool, cost: &Cost) -> Outcome {
        let (cfg, h) = (self.cfg, self.cfg.sim.period());
        let n = cfg.sim.cycles();
        let acc = self
            .acc
            .unwrap_or_else(|| MetricsAccumulator::new(h, [0.0; 4]));
        let refs: [String; 4] = Default::default();
        let ch = acc.channels(&refs);
        let e = acc.effort();
        let af = &cfg.airframe;
        let w = af.mass * af.g.max(1e-9);
        let effort = e.u1_rms / w + e.torque_rms.iter().sum::<f64>() / (w * af.arm);
        let iae = std::array::from_fn(|i| ch[i].iae);
        let status = if diverged || (self.flown as usize) < n {
            Status::Diverged
        } else if self.crashed {
            Status::Crashed
        } else {
            Status::Ok
        };
        let j = iae.iter().sum::<f64>() + cost.lambda * effort;
        let cost_v = if status == Status::Ok && j.is_finite() {
            j
        } else {
            cost.failure_penalty * (2.0 - self.flown as f64 / n.max(1) as f64)
        };
        Outcome {
            status: if j.is_finite() {
                status
            } else {
                Status::Diverged
            },
            cycles: self.flown,
            iae,
            ise: std::array::from_fn(|i| ch[i].ise),
            effort,
            chattering: e.chattering_tv.iter().sum(),
            saturation: acc.saturation_fraction(),
            cost: cost_v,
        }
    }
}

/// A uniform range `[lo, hi]` (a point when `lo == hi`).
pub type Range = [f64; 2];

/// The distributions a Monte Carlo (and a tuning) flight is drawn from. Every draw is
/// independent and uniform in its range unless stated; see docs/campaigns.md for the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Distributions {
    /// Controller-model mass / plant mass.
    pub mass_scale: Range,
    /// Controller-model inertia / plant inertia (one factor for all three axes).
    pub inertia_scale: Range,
    /// Wind drag coefficient per kg of plant mass, 1/s (F = m c (w - v)).
    pub wind_drag_per_kg: f64,
    /// Constant wind speed, m/s, in a uniformly drawn horizontal direction.
    pub wind_speed: Range,
    /// 1-cos gust peak, m/s, in a uniformly drawn horizontal direction.
    pub gust_speed: Range,
    /// Gust start, s.
    pub gust_start_s: Range,
    /// Gust duration, s.
    pub gust_duration_s: Range,
    /// Turbulence standard deviation, m/s (correlation time `turbulence_tau_s`).
    pub turbulence_sigma: Range,
    /// Turbulence correlation time, s.
    pub turbulence_tau_s: f64,
    /// Sensor-noise scale: the standard deviations below are multiplied by a draw of this.
    pub noise_scale: Range,
    /// Position noise at scale 1, m.
    pub noise_pos: f64,
    /// Velocity noise at scale 1, m/s.
    pub noise_vel: f64,
    /// Angle noise at scale 1, rad.
    pub noise_angle: f64,
    /// Rate noise at scale 1, rad/s.
    pub noise_rate: f64,
    /// Motor time constant / nominal (limited airframes only).
    pub motor_tau_scale: Range,
    /// Motor maximum speed / nominal (limited airframes only).
    pub motor_max_scale: Range,
    /// Initial position offset per axis, m (z kept >= 0 over a ground plane).
    pub initial_pos: Range,
    /// Initial velocity per axis, m/s.
    pub initial_vel: Range,
    /// Initial roll and pitch, rad.
    pub initial_tilt: Range,
    /// Initial yaw, rad.
    pub initial_yaw: Range,
}

impl Default for Distributions {
    fn default() -> Self {
        Distributions {
            mass_scale: [0.8, 1.2],
            inertia_scale: [0.7, 1.3],
            wind_drag_per_kg: 0.3,
            wind_speed: [0.0, 3.0],
            gust_speed: [0.0, 3.0],
            gust_start_s: [1.0, 8.0],
            gust_duration_s: [0.5, 2.0],
            turbulence_sigma: [0.0, 0.5],
            turbulence_tau_s: 0.5,
            noise_scale: [0.0, 1.0],
            noise_pos: 0.01,
            noise_vel: 0.02,
            noise_angle: 0.002,
            noise_rate: 0.005,
            motor_tau_scale: [0.8, 1.5],
            motor_max_scale: [0.9, 1.0],
            initial_pos: [-0.5, 0.5],
            initial_vel: [-0.2, 0.2],
            initial_tilt: [-0.1, 0.1],
            initial_yaw: [-0.2, 0.2],
        }
    }
}

impl Distributions {
    /// No randomness: every draw at the nominal value (exact model, no wind, no noise,
    /// nominal motors, start at rest at the origin).
    pub fn nominal() -> Self {
        Distributions {
            mass_scale: [1.0, 1.0],
            inertia_scale: [1.0, 1.0],
            wind_drag_per_kg: 0.0,
            wind_speed: [0.0, 0.0],
            gust_speed: [0.0, 0.0],
            gust_start_s: [0.0, 0.0],
            gust_duration_s: [0.0, 0.0],
            turbulence_sigma: [0.0, 0.0],
            turbulence_tau_s: 0.5,
            noise_scale: [0.0, 0.0],
            noise_pos: 0.0,
            noise_vel: 0.0,
            noise_angle: 0.0,
            noise_rate: 0.0,
            motor_tau_scale: [1.0, 1.0],
            motor_max_scale: [1.0, 1.0],
            initial_pos: [0.0, 0.0],
            initial_vel: [0.0, 0.0],
            initial_tilt: [0.0, 0.0],
            initial_yaw: [0.0, 0.0],
        }
    }

    /// Draws one flight's conditions for `seed` on top of `base` (the controller is left as
    /// it is, so every controller flies the same draw for the same seed).
    pub fn sample(&self, base: &RunConfig, seed: u64) -> RunConfig {
        let mut rng = Gaussian::new(seed);
        let mut u = |r: Range| r[0] + (r[1] - r[0]) * rng.uniform();
        let mut cfg = base.clone();
        let d = &mut cfg.disturbance;
        d.mismatch.mass_scale = u(self.mass_scale);
        d.mismatch.inertia_scale = u(self.inertia_scale);
        let mass = cfg.airframe.mass;
        let dir = u([0.0, std::f64::consts::TAU]);
        let speed = u(self.wind_speed);
        let gdir = u([0.0, std::f64::consts::TAU]);
        let gust = u(self.gust_speed);
        d.wind.drag = mass * self.wind_drag_per_kg;
        d.wind.mean = [speed * dir.cos(), speed * dir.sin(), 0.0];
        d.wind.gust_amplitude = [gust * gdir.cos(), gust * gdir.sin(), 0.0];
        d.wind.gust_start_s = u(self.gust_start_s);
        d.wind.gust_duration_s = u(self.gust_duration_s);
        d.wind.turbulence_sigma = u(self.turbulence_sigma);
        d.wind.turbulence_tau_s = self.turbulence_tau_s;
        let ns = u(self.noise_scale);
        d.noise.pos = ns * self.noise_pos;
        d.noise.vel = ns * self.noise_vel;
        d.noise.angle = ns * self.noise_angle;
        d.noise.rate = ns * self.noise_rate;
        let tau_s = u(self.motor_tau_scale);
        let max_s = u(self.motor_max_scale);
        if !cfg.airframe.motor.ideal {
            cfg.airframe.motor.tau *= tau_s;
            cfg.airframe.motor.w_max *= max_s;
        }
        let mut pos = [
            u(self.initial_pos),
            u(self.initial_pos),
            u(self.initial_pos),
        ];
        if cfg.airframe.ground {
            pos[2] = pos[2].abs();
        }
        d.initial.pos = pos;
        d.initial.vel = [
            u(self.initial_vel),
            u(self.initial_vel),
            u(self.initial_vel),
        ];
        d.initial.euler = [
            u(self.initial_tilt),
            u(self.initial_tilt),
            u(self.initial_yaw),
        ];
        d.wind.seed = derive_seed(seed, 10, 0);
        d.noise.seed = derive_seed(seed, 11, 0);
        cfg
    }
}

/// Gain groups the optimizer searches: x and y share one set, z has its own, roll and pitch
/// share one, yaw has its own (the airframes are symmetric in x/y and roll/pitch).
pub const GROUPS: [&str; 4] = ["xy", "z", "rp", "yaw"];

/// What a search vector stands for: a built-in family's gains, or a plug-in law's
/// parameters by name.
// One per tuned controller (the search itself works on vectors): the size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Tuned {
    /// Gains of a built-in family (`[controller.tuned.<kind>]`).
    Gains(TunedGains),
    /// Parameters of a plug-in law (`[controller.plugin.params]`).
    Params(std::collections::BTreeMap<String, f64>),
}

/// The plug-in law `c` flies, if it is one this program registered.
fn plugin_spec(c: &ControllerConfig) -> Option<(LawSpec, Vec<f64>)> {
    let p = c
        .plugin
        .as_ref()
        .filter(|_| c.kind == ControllerKind::Plugin)?;
    let spec = law::lookup(&p.name).ok()?;
    let v = law::resolve_params(&spec, &p.params).ok()?;
    Some((spec, v))
}

/// A plug-in parameter as searched: its logarithm when its range is positive, else itself.
fn encode(p: &Param, v: f64) -> f64 {
    if p.min > 0.0 {
        v.ln()
    } else {
        v
    }
}

/// The inverse of [`encode`], kept inside the parameter's range.
fn decode(p: &Param, x: f64) -> f64 {
    let v = if p.min > 0.0 { x.exp() } else { x };
    if v.is_finite() {
        v.clamp(p.min, p.max)
    } else {
        p.default
    }
}

/// The names of the parameters searched for controller `c` (in [`to_params`] order). Every
/// gain is searched as its natural logarithm; alpha as its logit; a plug-in's parameters
/// as declared ([`Param`]: the logarithm when the range is positive).
pub fn param_names(c: &ControllerConfig, free_alpha: bool) -> Vec<String> {
    if let Some((spec, _)) = plugin_spec(c) {
        return spec.params.iter().map(|p| p.name.to_string()).collect();
    }
    let kind = c.kind;
    let per: &[&str] = match kind {
        ControllerKind::Bc => &["k1", "c"],
        ControllerKind::Smc | ControllerKind::Bsmc => &["k1", "c", "eta"],
        ControllerKind::Fobsmc => &["k1", "k2", "h", "eta"],
        ControllerKind::Pid => {
            return [
                "position.kp",
                "position.ki",
                "position.kd",
                "attitude_kp",
                "rate.kp",
                "rate.kd",
            ]
            .map(String::from)
            .to_vec()
        }
        ControllerKind::OpenLoop | ControllerKind::Plugin => &[],
    };
    let mut v: Vec<String> = GROUPS
        .iter()
        .flat_map(|g| per.iter().map(move |p| format!("{g}.{p}")))
        .collect();
    if kind == ControllerKind::Fobsmc && free_alpha {
        v.push("alpha".into());
    }
    v
}

const GAIN_FLOOR: f64 = 1e-4;
const GAIN_CEIL: f64 = 1e5;

fn ln(v: f64) -> f64 {
    v.max(GAIN_FLOOR).ln()
}

fn ex(v: f64) -> f64 {
    v.clamp(GAIN_FLOOR.ln(), GAIN_CEIL.ln()).exp()
}

/// The search vector of a controller's current gains (tuning rule, then tuned entry,
/// then overrides). Channel groups read x, z, phi and psi.
pub fn to_params(c: &ControllerConfig, free_alpha: bool) -> Vec<f64> {
    if let Some((spec, v)) = plugin_spec(c) {
        return spec
            .params
            .iter()
            .zip(v)
            .map(|(p, v)| encode(p, v))
            .collect();
    }
    let g = c.resolved_gains();
    let ch = |i: usize| g.channels[i];
    let reps = [ch(0), ch(2), ch(3), ch(5)];
    let mut v = Vec::new();
    match c.kind {
        ControllerKind::Bc => reps.iter().for_each(|r| v.extend([ln(r.k1), ln(r.c)])),
        ControllerKind::Smc | ControllerKind::Bsmc => reps
            .iter()
            .for_each(|r| v.extend([ln(r.k1), ln(r.c), ln(r.eta)])),
        ControllerKind::Fobsmc => {
            reps.iter()
                .for_each(|r| v.extend([ln(r.k1), ln(r.k2), ln(r.h), ln(r.eta)]));
            if free_alpha {
                let a = c.fo.alpha.clamp(1e-6, 1.0 - 1e-6);
                v.push((a / (1.0 - a)).ln());
            }
        }
        ControllerKind::Pid => {
            let p = g.pid;
            v.extend([
                ln(p.position.kp),
                ln(p.position.ki),
                ln(p.position.kd),
                ln(p.attitude_kp),
                ln(p.rate.kp),
                ln(p.rate.kd),
            ]);
        }
        ControllerKind::OpenLoop | ControllerKind::Plugin => {}
    }
    v
}

/// What a search vector stands for (inverse of [`to_params`]): a plug-in's parameters, or
/// a family's explicit gains (the PID's integral limits and rate integrator keep the
/// tuning rule's values).
pub fn from_params(c: &ControllerConfig, p: &[f64], free_alpha: bool) -> Tuned {
    if let Some((spec, _)) = plugin_spec(c) {
        return Tuned::Params(
            spec.params
                .iter()
                .zip(p)
                .map(|(q, x)| (q.name.to_string(), decode(q, *x)))
                .collect(),
        );
    }
    Tuned::Gains(gains_from_params(c, p, free_alpha))
}

fn gains_from_params(c: &ControllerConfig, p: &[f64], free_alpha: bool) -> TunedGains {
    let rule = c.tuning.gains(c.kind);
    let mut t = TunedGains::default();
    let groups = |n: usize| -> [ChannelGains; 4] {
        std::array::from_fn(|gi| {
            let q = &p[gi * n..(gi + 1) * n];
            match c.kind {
                ControllerKind::Bc => ChannelGains {
                    k1: ex(q[0]),
                    c: ex(q[1]),
                    eta: 0.0,
                    k2: 0.0,
                    h: 0.0,
                },
                ControllerKind::Fobsmc => ChannelGains {
                    k1: ex(q[0]),
                    c: 0.0,
                    k2: ex(q[1]),
                    h: ex(q[2]),
                    eta: ex(q[3]),
                },
                _ => ChannelGains {
                    k1: ex(q[0]),
                    c: ex(q[1]),
                    eta: ex(q[2]),
                    k2: 0.0,
                    h: 0.0,
                },
            }
        })
    };
    let set = |t: &mut TunedGains, g: [ChannelGains; 4]| {
        (t.x, t.y, t.z) = (Some(g[0]), Some(g[0]), Some(g[1]));
        (t.phi, t.theta, t.psi) = (Some(g[2]), Some(g[2]), Some(g[3]));
    };
    match c.kind {
        ControllerKind::Bc => set(&mut t, groups(2)),
        ControllerKind::Smc | ControllerKind::Bsmc => set(&mut t, groups(3)),
        ControllerKind::Fobsmc => {
            set(&mut t, groups(4));
            if free_alpha {
                let a = 1.0 / (1.0 + (-p[16]).exp());
                t.alpha = Some(a.clamp(1e-4, 0.999));
            }
        }
        ControllerKind::Pid => {
            t.pid = Some(CascadeGains {
                position: PidGains {
                    kp: ex(p[0]),
                    ki: ex(p[1]),
                    kd: ex(p[2]),
                    i_limit: rule.pid.position.i_limit,
                },
                attitude_kp: ex(p[3]),
                rate: PidGains {
                    kp: ex(p[4]),
                    ki: rule.pid.rate.ki,
                    kd: ex(p[5]),
                    i_limit: rule.pid.rate.i_limit,
                },
            })
        }
        ControllerKind::OpenLoop | ControllerKind::Plugin => {}
    }
    t
}

/// `cfg` with `tuned` as the flying controller's explicit gains (and its alpha, if any),
/// or as its plug-in's parameters.
pub fn with_tuned(cfg: &RunConfig, tuned: &Tuned) -> RunConfig {
    let mut c = cfg.clone();
    match tuned {
        Tuned::Gains(g) => {
            c.controller.tuned.insert(c.controller.kind, *g);
            if let Some(a) = g.alpha {
                c.controller.fo.alpha = a;
            }
        }
        Tuned::Params(p) => {
            if let Some(pl) = c.controller.plugin.as_mut() {
                pl.params = p.clone();
            }
        }
    }
    c
}

/// Mean of a sample (NaN when empty), summed in the given order.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Quantile `q` of a sorted sample, linear interpolation between order statistics
/// (Hyndman and Fan type 7); NaN when empty.
pub fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    if s.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (lo, frac) = (pos.floor() as usize, pos - pos.floor());
    if lo + 1 < s.len() {
        s[lo] + frac * (s[lo + 1] - s[lo])
    } else {
        s[lo]
    }
}

/// Summary statistics of one metric over the flights that flew.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Flights in the sample.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 5 % quantile.
    pub q05: f64,
    /// 25 % quantile.
    pub q25: f64,
    /// 75 % quantile.
    pub q75: f64,
    /// 95 % quantile.
    pub q95: f64,
    /// Percentile-bootstrap 95 % confidence interval of the mean, lower end.
    pub ci_lo: f64,
    /// Upper end.
    pub ci_hi: f64,
}

/// Bootstrap resamples behind every confidence interval.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Mean, median, 5/25/75/95 % quantiles and the percentile-bootstrap 95 % CI of the mean
/// ([`BOOTSTRAP_RESAMPLES`] resamples drawn from `seed`).
pub fn summarize(v: &[f64], seed: u64) -> Summary {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let (ci_lo, ci_hi) = bootstrap_ci(v, seed);
    Summary {
        n: v.len(),
        mean: mean(v),
        median: quantile_sorted(&s, 0.5),
        q05: quantile_sorted(&s, 0.05),
        q25: quantile_sorted(&s, 0.25),
        q75: quantile_sorted(&s, 0.75),
        q95: quantile_sorted(&s, 0.95),
        ci_lo,
        ci_hi,
    }
}

/// Percentile-bootstrap 95 % CI of the mean of `v`.
pub fn bootstrap_ci(v: &[f64], seed: u64) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = Gaussian::new(seed);
    let n = v.len();
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            let mut sum = 0.0;
            for _ in 0..n {
                let i = ((rng.uniform() * n as f64) as usize).min(n - 1);
                sum += v[i];
            }
            sum / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    (
        quantile_sorted(&means, 0.025),
        quantile_sorted(&means, 0.975),
    )
}
