//! Controllers (paper section 4): a position loop, attitude solving (the consistent
//! eq. 4), a command filter and an attitude loop, with one of the paper's channel laws
//! (BC, SMC, BSMC, FOBSMC) or a cascaded PID.

pub mod channel;
pub mod filter;
pub mod law;
pub mod pid;

use crate::fractional::{FoMethod, FractionalOperator};
use channel::{ChannelGains, ChannelLaw, LawKind};
use filter::CommandFilter;
use law::{ControlLaw, LawError, LawSetup};
use pid::{CascadeGains, Pid, PidGains};
use serde::{Deserialize, Serialize};

/// Controller families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// Backstepping.
    Bc,
    /// Sliding mode.
    Smc,
    /// Backstepping sliding mode.
    Bsmc,
    /// Fractional-order backstepping sliding mode (the paper's controller).
    Fobsmc,
    /// Cascaded PID.
    Pid,
    /// Constant motor speeds, no feedback (model validation).
    OpenLoop,
    /// A law registered by the program under the name in `[controller.plugin]`
    /// ([`law::register`]).
    Plugin,
}

impl ControllerKind {
    /// The five closed-loop controllers `rig compare` runs, in the paper's order then PID.
    pub const COMPARED: [ControllerKind; 5] = [
        ControllerKind::Bc,
        ControllerKind::Smc,
        ControllerKind::Bsmc,
        ControllerKind::Fobsmc,
        ControllerKind::Pid,
    ];

    /// Every built-in family, in the order `--help` lists them (not `Plugin`).
    pub const BUILTIN: [ControllerKind; 6] = [
        ControllerKind::Bc,
        ControllerKind::Smc,
        ControllerKind::Bsmc,
        ControllerKind::Fobsmc,
        ControllerKind::Pid,
        ControllerKind::OpenLoop,
    ];

    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Bc => "bc",
            ControllerKind::Smc => "smc",
            ControllerKind::Bsmc => "bsmc",
            ControllerKind::Fobsmc => "fobsmc",
            ControllerKind::Pid => "pid",
            ControllerKind::OpenLoop => "open-loop",
            ControllerKind::Plugin => "plugin",
        }
    }

    /// The built-in family of command-line name `s` (not `plugin`: a plug-in is flown by
    /// its own name).
    pub fn parse(s: &str) -> Option<ControllerKind> {
        Self::BUILTIN.into_iter().find(|k| k.as_str() == s)
    }
}

/// A plug-in law and its parameters (`[controller.plugin]`, used when `kind = "plugin"`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginConfig {
    /// The name it is registered under ([`law::register`]), or the label of an outside
    /// controller (`command`).
    pub name: String,
    /// Parameter values by name; a parameter not given takes the law's default.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub params: std::collections::BTreeMap<String, f64>,
    /// An outside controller: the program and its arguments, started by the controller
    /// process, which relays each state to it over iceoryx2 and its answer back
    /// (docs/abi.md, foreign controllers). Empty: a law registered in the process.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub command: Vec<String>,
}

/// Fractional-operator settings of FOBSMC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoConfig {
    /// Discretisation.
    pub method: FoMethod,
    /// Order alpha in (0, 1).
    pub alpha: f64,
    /// GL window L in samples (gl only; gl-full uses the whole flight).
    pub window: usize,
    /// Oustaloup band [wb, wh], rad/s.
    pub band: [f64; 2],
    /// Oustaloup N (2N+1 sections).
    pub n: usize,
}

impl Default for FoConfig {
    fn default() -> Self {
        FoConfig {
            method: FoMethod::Oustaloup,
            alpha: 0.01,
            window: 1000,
            band: [1e-3, 1e3],
            n: 5,
        }
    }
}

/// The one tuning rule every controller is derived from (see [`Tuning::gains`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tuning {
    /// Closed-loop bandwidth of the position channels x, y, z, rad/s.
    pub position_bandwidth: f64,
    /// Closed-loop bandwidth of the attitude channels phi, theta, psi, rad/s.
    pub attitude_bandwidth: f64,
    /// Switching gain of the position channels, m/s^2.
    pub position_eta: f64,
    /// Switching gain of the attitude channels, rad/s^2.
    pub attitude_eta: f64,
    /// FOBSMC's k2 (eq. 15).
    pub k2: f64,
    /// Natural frequency of the attitude command filter, rad/s.
    pub filter_bandwidth: f64,
    /// Tilt limit on phi_d and theta_d, degrees (0 = none).
    pub tilt_limit_deg: f64,
}

/// Explicit per-channel gains overriding the tuning rule.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainOverrides {
    /// x channel.
    pub x: Option<ChannelGains>,
    /// y channel.
    pub y: Option<ChannelGains>,
    /// z channel.
    pub z: Option<ChannelGains>,
    /// roll channel.
    pub phi: Option<ChannelGains>,
    /// pitch channel.
    pub theta: Option<ChannelGains>,
    /// yaw channel.
    pub psi: Option<ChannelGains>,
    /// The PID cascade.
    pub pid: Option<CascadeGains>,
}

/// Explicit gains for one controller family, as `rig tune` writes them
/// (`[controller.tuned.<kind>]`): they replace the tuning rule's gains when that family flies.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedGains {
    /// FOBSMC's order alpha (applied unless `--alpha` is given).
    pub alpha: Option<f64>,
    /// x channel.
    pub x: Option<ChannelGains>,
    /// y channel.
    pub y: Option<ChannelGains>,
    /// z channel.
    pub z: Option<ChannelGains>,
    /// roll channel.
    pub phi: Option<ChannelGains>,
    /// pitch channel.
    pub theta: Option<ChannelGains>,
    /// yaw channel.
    pub psi: Option<ChannelGains>,
    /// The PID cascade.
    pub pid: Option<CascadeGains>,
}

impl TunedGains {
    /// The channel gains as overrides.
    pub fn overrides(&self) -> GainOverrides {
        GainOverrides {
            x: self.x,
            y: self.y,
            z: self.z,
            phi: self.phi,
            theta: self.theta,
            psi: self.psi,
            pid: self.pid,
        }
    }
}

/// Controller configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Which controller.
    pub kind: ControllerKind,
    /// The tuning rule's inputs.
    pub tuning: Tuning,
    /// FOBSMC's fractional operators.
    pub fo: FoConfig,
    /// Explicit gains, where given (applied after `tuned`).
    #[serde(default)]
    pub gains: GainOverrides,
    /// Explicit gains per controller family (`rig tune` output); the entry of the flying
    /// family replaces the tuning rule's gains.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub tuned: std::collections::BTreeMap<ControllerKind, TunedGains>,
    /// Constant motor speeds for `open-loop`, rad/s.
    #[serde(default)]
    pub motor_speeds: [f64; 4],
    /// The plug-in law, for `kind = "plugin"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plugin: Option<PluginConfig>,
}

/// All resolved gains of a controller, as reported with every result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResolvedGains {
    /// x, y, z, phi, theta, psi.
    pub channels: [ChannelGains; 6],
    /// The PID cascade.
    pub pid: CascadeGains,
}

/// Names of the six channels, in order.
pub const CHANNELS: [&str; 6] = ["x", "y", "z", "phi", "theta", "psi"];

impl Tuning {
    /// The tuning rule. Every law's linear part gets a double pole at `-w` (w the channel's
    /// bandwidth) and the same switching gain in its alpha -> 0 limit:
    /// - SMC: `k1 = c = w` (error dynamics `s^2 + 2w s + w^2`);
    /// - BC and BSMC, whose `-e1` term adds one to the stiffness: `k1 = w - 1`, `c = w + 1`
    ///   (then `k1 + c = 2w`, `1 + k1 c = w^2`; needs `w > 1`);
    /// - FOBSMC: `k1 = w`, `h = w / k2`, `eta_fo = eta (1 + k2) / k2`, so that as alpha -> 0 it
    ///   is exactly that SMC (docs/equations.md, alpha to zero);
    /// - PID: position `kp = 1.5 w^2`, `kd = 2.25 w`, `ki = w^3 / 4` (error dynamics
    ///   `(s + w)^2 (s + w/4)`), its integral term limited to 3 m/s^2 (anti-windup);
    ///   attitude `kp = w / 2` and rate `kp = 2w` (the angle-rate cascade's double pole at
    ///   `-w`), no rate integrator.
    pub fn gains(&self, kind: ControllerKind) -> ResolvedGains {
        let law = |w: f64, eta: f64| match kind {
            ControllerKind::Bc | ControllerKind::Bsmc => ChannelGains {
                k1: w - 1.0,
                c: w + 1.0,
                eta,
                k2: 0.0,
                h: 0.0,
            },
            ControllerKind::Fobsmc => ChannelGains {
                k1: w,
                c: 0.0,
                eta: eta * (1.0 + self.k2) / self.k2,
                k2: self.k2,
                h: w / self.k2,
            },
            _ => ChannelGains {
                k1: w,
                c: w,
                eta,
                k2: 0.0,
                h: 0.0,
            },
        };
        let (wp, wa) = (self.position_bandwidth, self.attitude_bandwidth);
        let mut channels = [law(wp, self.position_eta); 6];
        for ch in &mut channels[3..] {
            *ch = law(wa, self.attitude_eta);
        }
        if kind == ControllerKind::Bc {
            for ch in &mut channels {
                ch.eta = 0.0;
            }
        }
        let pid = CascadeGains {
            position: PidGains {
                kp: 1.5 * wp * wp,
                ki: 0.25 * wp.powi(3),
                kd: 2.25 * wp,
                i_limit: 3.0,
            },
            attitude_kp: wa / 2.0,
            rate: PidGains {
                kp: 2.0 * wa,
                ki: 0.0,
                kd: 0.0,
                i_limit: 10.0,
            },
        };
        ResolvedGains { channels, pid }
    }
}

impl ControllerConfig {
    /// Gains after the tuning rule, the flying family's `tuned` entry and the explicit
    /// overrides, in that order.
    pub fn resolved_gains(&self) -> ResolvedGains {
        let mut g = self.tuning.gains(self.kind);
        let tuned = self.tuned.get(&self.kind).map(TunedGains::overrides);
        for o in tuned.iter().chain([&self.gains]) {
            for (slot, ov) in g
                .channels
                .iter_mut()
                .zip([o.x, o.y, o.z, o.phi, o.theta, o.psi])
            {
                if let Some(v) = ov {
                    *slot = v;
                }
            }
            if let Some(p) = o.pid {
                g.pid = p;
            }
        }
        g
    }

    /// This configuration with the flying family's resolved gains (and FOBSMC's alpha)
    /// written into its `tuned` entry: a file of it shows the gains the flight uses, and
    /// resolving it again gives the same gains ([`ControllerConfig::resolved_gains`] is
    /// unchanged). Only the flying family's entry is written, so the same file flown with
    /// another `--controller` gets that family's own rule. Open loop has no gains; a
    /// plug-in's parameters stay as given (its defaults are the program's, not the file's).
    pub fn with_gains_pinned(&self) -> ControllerConfig {
        let mut c = self.clone();
        let g = self.resolved_gains();
        let [x, y, z, phi, theta, psi] = g.channels.map(Some);
        let entry = match self.kind {
            ControllerKind::OpenLoop => return c,
            // A plug-in's parameters are written as given: whether its defaults are known
            // depends on the program (the launcher may not have the law), and the file's
            // hash must be the same in every process.
            ControllerKind::Plugin => return c,
            ControllerKind::Pid => TunedGains {
                pid: Some(g.pid),
                ..TunedGains::default()
            },
            kind => TunedGains {
                alpha: (kind == ControllerKind::Fobsmc).then_some(self.fo.alpha),
                x,
                y,
                z,
                phi,
                theta,
                psi,
                pid: None,
            },
        };
        c.tuned.insert(self.kind, entry);
        c
    }
}

/// What the controller knows of the vehicle: the paper's model with nominal parameters
/// (a parameter mismatch makes these differ from the plant's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlModel {
    /// Mass, kg.
    pub mass: f64,
    /// Inertia (Ix, Iy, Iz), kg m^2.
    pub inertia: [f64; 3],
    /// Rotor inertia, kg m^2.
    pub jr: f64,
    /// Gravity, m/s^2.
    pub g: f64,
}

/// Measured vehicle state as the controller sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measured {
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Euler angles, rad.
    pub euler: [f64; 3],
    /// Euler-angle rates, rad/s.
    pub euler_rates: [f64; 3],
    /// Body rates, rad/s.
    pub body_rates: [f64; 3],
    /// Motor speeds, rad/s.
    pub motor_speeds: [f64; 4],
}

impl Measured {
    /// The state as measured, before any sensor noise.
    pub fn of(s: &quadrig_msg::PlantState) -> Self {
        Measured {
            pos: s.pos,
            vel: s.vel,
            euler: s.euler,
            euler_rates: s.euler_rates,
            body_rates: s.body_rates,
            motor_speeds: s.motor_speeds,
        }
    }
}

/// The reference at one instant: position and its derivatives, yaw and its derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Acceleration, m/s^2.
    pub acc: [f64; 3],
    /// Yaw, rad.
    pub psi: f64,
    /// Yaw rate, rad/s.
    pub psi_d: f64,
    /// Yaw acceleration, rad/s^2.
    pub psi_dd: f64,
}

/// Controller output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// U1..U4.
    pub wrench: [f64; 4],
    /// Filtered attitude reference (phi_d, theta_d) and psi_d, rad.
    pub euler_ref: [f64; 3],
}

enum Loops {
    Laws(Box<[ChannelLaw; 6]>),
    Pid {
        gains: CascadeGains,
        pos: [Pid; 3],
        rate: [Pid; 3],
    },
    OpenLoop([f64; 4]),
}

/// The longest gap between two control steps that the memories are advanced over, s;
/// a longer one re-initialises the controller instead (docs/equations.md, time-true
/// memory).
pub const MAX_GAP_S: f64 = 1.0;

/// A complete controller: position loop, attitude solving, command filter, attitude loop.
///
/// It is time-true: [`Controller::step`] is told how many periods passed since its
/// previous step, and every memory (fractional operators, command filters, PID
/// integrators) advances by that time (docs/equations.md, time-true memory).
pub struct Controller {
    loops: Loops,
    model: ControlModel,
    h: f64,
    tilt_limit: f64,
    filters: [CommandFilter; 2],
    started: bool,
}

/// Wraps an angle error to (-pi, pi].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let w = a - tau * ((a + std::f64::consts::PI) / tau).floor();
    if w <= -std::f64::consts::PI {
        w + tau
    } else {
        w
    }
}

impl Controller {
    /// Builds a controller at step `h` (s) for a flight of `cycles` steps. `open_loop_wrench`
    /// is the wrench of the constant motor speeds (used by `open-loop` only).
    pub fn new(
        cfg: &ControllerConfig,
        model: ControlModel,
        h: f64,
        cycles: usize,
        open_loop_wrench: [f64; 4],
    ) -> Self {
        let g = cfg.resolved_gains();
        let loops = match cfg.kind {
            ControllerKind::Pid => Loops::Pid {
                gains: g.pid,
                pos: [Pid::default(); 3],
                rate: [Pid::default(); 3],
            },
            ControllerKind::OpenLoop => Loops::OpenLoop(open_loop_wrench),
            ControllerKind::Plugin => {
                panic!(
                    "Controller::new builds the built-in families; a plug-in comes from build_law"
                )
            }
            kind => {
                let fo = &cfg.fo;
                let window = if fo.method == FoMethod::GlFull {
                    cycles + 1
                } else {
                    fo.window
                };
                let make = |gains: ChannelGains| match kind {
                    ControllerKind::Bc => ChannelLaw::integer(LawKind::Bc, gains),
                    ControllerKind::Smc => ChannelLaw::integer(LawKind::Smc, gains),
                    ControllerKind::Bsmc => ChannelLaw::integer(LawKind::Bsmc, gains),
                    _ => ChannelLaw::fobsmc(
                        gains,
                        FractionalOperator::new(fo.method, -fo.alpha, h, window, fo.band, fo.n),
                        FractionalOperator::new(fo.method, fo.alpha, h, window, fo.band, fo.n),
                    ),
                };
                Loops::Laws(Box::new(g.channels.map(make)))
            }
        };
        let tilt = cfg.tuning.tilt_limit_deg.to_radians();
        let wf = cfg.tuning.filter_bandwidth;
        Controller {
            loops,
            model,
            h,
            tilt_limit: if tilt > 0.0 { tilt } else { f64::INFINITY },
            filters: [
                CommandFilter::new(wf, h, 0.0),
                CommandFilter::new(wf, h, 0.0),
            ],
            started: false,
        }
    }

    /// Forgets every memory: the controller is then exactly as freshly built (its next
    /// step is a first step, the command filters restart at the measured attitude). No
    /// allocation.
    pub fn reset(&mut self) {
        match &mut self.loops {
            Loops::Laws(laws) => laws.iter_mut().for_each(ChannelLaw::reset),
            Loops::Pid { pos, rate, .. } => {
                *pos = [Pid::default(); 3];
                *rate = [Pid::default(); 3];
            }
            Loops::OpenLoop(_) => {}
        }
        self.started = false;
    }

    /// One control step (eqs. 3-4 consistent form, 19, 37, 43, 44), `steps` periods after
    /// the previous one (docs/equations.md, time-true memory):
    /// - `steps = 1`, the normal case: every memory advances one period;
    /// - `steps = g > 1`: the `g - 1` missing periods are first bridged with the inputs
    ///   held (zero-order hold): each fractional operator repeats its newest input, each
    ///   command filter advances `Phi((g - 1) h)` with its previous raw reference, and the
    ///   PID integrators add `e g h`;
    ///
    /// The first step after construction or [`Controller::reset`] counts as one period
    /// whatever `steps` says (the memories start at zero). The node never passes 0, nor a
    /// gap over [`MAX_GAP_S`] ([`crate::node::CtrlNode::step`] resets the law instead).
    pub fn step(&mut self, m: &Measured, r: &Reference, steps: u64) -> Command {
        let steps = if self.started { steps.max(1) } else { 1 };
        if !self.started {
            self.filters[0].reset(m.euler[0]);
            self.filters[1].reset(m.euler[1]);
            self.started = true;
        }
        let held = steps - 1;
        let h = steps as f64 * self.h;
        let model = self.model;
        // Position loop: desired accelerations (gravity excluded).
        let mut acc = [0.0; 3];
        match &mut self.loops {
            Loops::OpenLoop(wrench) => {
                return Command {
                    wrench: *wrench,
                    euler_ref: [0.0; 3],
                }
            }
            Loops::Laws(laws) => {
                for i in 0..3 {
                    laws[i].hold(held);
                    acc[i] = laws[i].step(m.pos[i] - r.pos[i], m.vel[i] - r.vel[i], r.acc[i]);
                }
            }
            Loops::Pid { gains, pos, .. } => {
                for i in 0..3 {
                    let e = r.pos[i] - m.pos[i];
                    acc[i] =
                        r.acc[i] + pos[i].step(&gains.position, e, Some(r.vel[i] - m.vel[i]), h);
                }
            }
        }
        // Attitude solving (docs/equations.md, eq. 4).
        let ux = model.mass * acc[0];
        let uy = model.mass * acc[1];
        let uz = (model.mass * (acc[2] + model.g)).max(0.1 * model.mass * model.g);
        let mut u1 = (ux * ux + uy * uy + uz * uz).sqrt();
        let (sps, cps) = r.psi.sin_cos();
        let phi_raw = ((ux * sps - uy * cps) / u1)
            .clamp(-1.0, 1.0)
            .asin()
            .clamp(-self.tilt_limit, self.tilt_limit);
        let theta_raw = ((ux * cps + uy * sps) / uz)
            .atan()
            .clamp(-self.tilt_limit, self.tilt_limit);
        if self.tilt_limit.is_finite() {
            u1 = u1.min(uz / (phi_raw.cos() * theta_raw.cos()));
        }
        let fphi = self.filters[0].step_after(phi_raw, steps);
        let fth = self.filters[1].step_after(theta_raw, steps);
        let refs = [
            (fphi.x, fphi.xd, fphi.xdd),
            (fth.x, fth.xd, fth.xdd),
            (r.psi, r.psi_d, r.psi_dd),
        ];
        // Attitude loop.
        let [ix, iy, iz] = model.inertia;
        let w = &m.motor_speeds;
        let wr = -w[0] + w[1] - w[2] + w[3];
        let [pd, td, yd] = m.euler_rates;
        let f = [
            td * yd * (iy - iz) + model.jr * td * wr,
            pd * yd * (iz - ix) - model.jr * pd * wr,
            pd * td * (ix - iy),
        ];
        let mut alpha = [0.0; 3];
        match &mut self.loops {
            Loops::Laws(laws) => {
                for i in 0..3 {
                    let (q_d, qd_d, qdd_d) = refs[i];
                    let e1 = wrap_angle(m.euler[i] - q_d);
                    laws[3 + i].hold(held);
                    alpha[i] = laws[3 + i].step(e1, m.euler_rates[i] - qd_d, qdd_d);
                }
            }
            Loops::Pid { gains, rate, .. } => {
                for i in 0..3 {
                    let (q_d, qd_d, _) = refs[i];
                    let sp = qd_d + gains.attitude_kp * wrap_angle(q_d - m.euler[i]);
                    alpha[i] = rate[i].step(&gains.rate, sp - m.body_rates[i], None, h);
                }
            }
            Loops::OpenLoop(_) => unreachable!(),
        }
        let torque = match self.loops {
            // The model-based laws cancel the paper's coupling terms f (eq. 37).
            Loops::Laws(_) => [
                ix * alpha[0] - f[0],
                iy * alpha[1] - f[1],
                iz * alpha[2] - f[2],
            ],
            _ => [ix * alpha[0], iy * alpha[1], iz * alpha[2]],
        };
        Command {
            wrench: [u1, torque[0], torque[1], torque[2]],
            euler_ref: [fphi.x, fth.x, r.psi],
        }
    }
}

impl ControlLaw for Controller {
    fn step(&mut self, m: &Measured, r: &Reference, steps: u64) -> Option<Command> {
        Some(Controller::step(self, m, r, steps))
    }
    fn reset(&mut self) {
        Controller::reset(self);
    }
}

/// The law `cfg` asks for: a built-in family ([`Controller`]) or the plug-in registered
/// under `[controller.plugin] name` ([`law::register`]), with its parameters checked.
/// `open_loop_wrench` is the wrench of the constant motor speeds (open loop only).
pub fn build_law(
    cfg: &ControllerConfig,
    model: ControlModel,
    h: f64,
    cycles: usize,
    open_loop_wrench: [f64; 4],
) -> Result<Box<dyn ControlLaw>, LawError> {
    if cfg.kind != ControllerKind::Plugin {
        return Ok(Box::new(Controller::new(
            cfg,
            model,
            h,
            cycles,
            open_loop_wrench,
        )));
    }
    let p = cfg.plugin.clone().unwrap_or_default();
    let spec = law::lookup(&p.name)?;
    let params = law::resolve_params(&spec, &p.params)?;
    Ok((spec.build)(&LawSetup {
        declared: spec.params,
        model,
        h,
        cycles,
        params,
    }))
}

impl ControllerConfig {
    /// The name this controller is shown by: the family, or the plug-in's own name.
    pub fn label(&self) -> &str {
        match (&self.kind, &self.plugin) {
            (ControllerKind::Plugin, Some(p)) => &p.name,
            (k, _) => k.as_str(),
        }
    }
}

/// Checks that [`build_law`] can build `cfg`'s law in this process: a built-in always; a
/// plug-in if it is registered and its parameters are in range. An outside controller
/// (`[controller.plugin] command`) is built by the controller process, not here.
pub fn check_law(cfg: &ControllerConfig) -> Result<(), LawError> {
    match (&cfg.kind, &cfg.plugin) {
        (ControllerKind::Plugin, Some(p)) if p.command.is_empty() => {
            law::resolve_params(&law::lookup(&p.name)?, &p.params).map(|_| ())
        }
        _ => Ok(()),
    }
}
