//! The three nodes of the rig, each a pure `step` over the [`crate::msg`] types, following
//! the recurrence of docs/design.md (timing model). The rig processes and the in-process
//! simulator call these same functions in the same order, which is what makes their
//! trajectories bit-identical.

use crate::config::RunConfig;
use crate::control::{ControlModel, Controller, ControllerKind, Measured};
use crate::disturbance::{Gaussian, SignalGen, WindGen};
use crate::failsafe::SafetyLayer;
use crate::mixer::Mixer;
use crate::model::{idx, signed_sq, ExternalWrench, Plant, StateVec};
use crate::msg::{flags, ControlCmd, Header, MotorCmd, PlantState};
use crate::scenario::Scenario;

/// Why a plant backend could not produce a state.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The link to the hardware or external simulator failed.
    #[error("plant backend link failed: {0}")]
    Link(String),
    /// No state arrived in time.
    #[error("plant backend timed out after {0} us")]
    Timeout(u64),
}

/// Whatever produces the plant's state each cycle: the built-in simulator
/// ([`PlantNode`]) or a bridge to real hardware. The controller and mixer never know which.
pub trait PlantBackend {
    /// Cycle `k`: at `k = 0` (`cmd` is `None`) report the initial state; afterwards apply
    /// the motor command `m_{k-1}` for one period and report `x_k`.
    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError>;
}

/// The simulated plant: RK4 over the airframe's dynamics with disturbances.
pub struct PlantNode {
    plant: Plant,
    x: StateVec,
    h: f64,
    substeps: u32,
    tick: u64,
    seq: u64,
    force: SignalGen,
    torque: SignalGen,
    wind: WindGen,
    crashed: bool,
    started: bool,
}

impl PlantNode {
    /// The plant of a run, at rest at the origin unless `disturbance.initial` says otherwise.
    pub fn new(cfg: &RunConfig) -> Self {
        let init = cfg.disturbance.initial;
        let mut x = [0.0; 16];
        x[idx::POS..idx::POS + 3].copy_from_slice(&init.pos);
        x[idx::VEL..idx::VEL + 3].copy_from_slice(&init.vel);
        x[idx::EUL..idx::EUL + 3].copy_from_slice(&init.euler);
        PlantNode {
            plant: Plant::new(cfg.airframe.clone()),
            x,
            h: cfg.sim.period(),
            substeps: cfg.sim.substeps.max(1),
            tick: 0,
            seq: 0,
            force: SignalGen::new(cfg.disturbance.force),
            torque: SignalGen::new(cfg.disturbance.torque),
            wind: WindGen::new(cfg.disturbance.wind),
            crashed: false,
            started: false,
        }
    }

    /// Cycle `k` of the recurrence (see [`PlantBackend::step`]).
    pub fn step(&mut self, cmd: Option<&MotorCmd>) -> PlantState {
        if let (true, Some(cmd)) = (self.started, cmd) {
            let t = self.tick as f64 * self.h;
            let mut force = self.force.at(t);
            let vel = [self.x[idx::VEL], self.x[idx::VEL + 1], self.x[idx::VEL + 2]];
            if let Some(wind) = self.wind.force(t, self.h, &vel) {
                for (f, w) in force.iter_mut().zip(wind) {
                    *f += w;
                }
            }
            let ext = ExternalWrench {
                force,
                torque: self.torque.at(t),
            };
            let dt = self.h / self.substeps as f64;
            for _ in 0..self.substeps {
                self.crashed |= self.plant.rk4(&mut self.x, &cmd.omega, &ext, dt);
            }
            self.tick += 1;
        }
        self.started = true;
        let msg = self.state_msg();
        self.seq += 1;
        msg
    }

    /// The current state as a message (header `t_ns` left 0 for the shell to stamp).
    pub fn state_msg(&self) -> PlantState {
        let x = &self.x;
        let mut f = 0;
        if self.plant.on_ground(x) {
            f |= flags::ON_GROUND;
        }
        if self.crashed {
            f |= flags::CRASHED;
        }
        PlantState {
            header: Header {
                seq: self.seq,
                tick: self.tick,
                t_ns: 0,
            },
            pos: [x[idx::POS], x[idx::POS + 1], x[idx::POS + 2]],
            vel: [x[idx::VEL], x[idx::VEL + 1], x[idx::VEL + 2]],
            euler: [x[idx::EUL], x[idx::EUL + 1], x[idx::EUL + 2]],
            euler_rates: self.plant.euler_rates(x),
            body_rates: self.plant.body_rates(x),
            motor_speeds: [
                x[idx::MOT],
                x[idx::MOT + 1],
                x[idx::MOT + 2],
                x[idx::MOT + 3],
            ],
            flags: f,
            _pad: 0,
        }
    }
}

impl PlantBackend for PlantNode {
    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        Ok(PlantNode::step(self, cmd))
    }
}

/// The controller node: reference, sensor model, controller.
pub struct CtrlNode {
    ctrl: Controller,
    scenario: Scenario,
    h: f64,
    seq: u64,
    noise: crate::disturbance::SensorNoise,
    rng: Gaussian,
}

impl CtrlNode {
    /// The controller of a run.
    pub fn new(cfg: &RunConfig) -> Self {
        let af = &cfg.airframe;
        let mm = cfg.disturbance.mismatch;
        let model = ControlModel {
            mass: af.mass * mm.mass_scale,
            inertia: af.inertia.map(|i| i * mm.inertia_scale),
            jr: af.jr,
            g: af.g,
        };
        let open_loop = if cfg.controller.kind == ControllerKind::OpenLoop {
            let w = cfg.controller.motor_speeds;
            let u = af.allocation() * nalgebra::Vector4::from(w.map(signed_sq));
            [u[0], u[1], u[2], u[3]]
        } else {
            [0.0; 4]
        };
        let h = cfg.sim.period();
        CtrlNode {
            ctrl: Controller::new(&cfg.controller, model, h, cfg.sim.cycles(), open_loop),
            scenario: cfg.scenario.clone(),
            h,
            seq: 0,
            noise: cfg.disturbance.noise,
            rng: Gaussian::new(cfg.disturbance.noise.seed),
        }
    }

    /// `u_k = ctrl(x_k, r(k T))`.
    pub fn step(&mut self, s: &PlantState) -> ControlCmd {
        let r = self.scenario.reference(s.header.tick as f64 * self.h);
        let mut m = Measured {
            pos: s.pos,
            vel: s.vel,
            euler: s.euler,
            euler_rates: s.euler_rates,
            body_rates: s.body_rates,
            motor_speeds: s.motor_speeds,
        };
        let n = self.noise;
        if n.pos > 0.0 || n.vel > 0.0 || n.angle > 0.0 || n.rate > 0.0 {
            for i in 0..3 {
                m.pos[i] += n.pos * self.rng.sample();
                m.vel[i] += n.vel * self.rng.sample();
                m.euler[i] += n.angle * self.rng.sample();
                let dr = n.rate * self.rng.sample();
                m.euler_rates[i] += dr;
                m.body_rates[i] += dr;
            }
        }
        let out = self.ctrl.step(&m, &r);
        let msg = ControlCmd {
            header: Header {
                seq: self.seq,
                tick: s.header.tick,
                t_ns: 0,
            },
            wrench: out.wrench,
            euler_ref: out.euler_ref,
            pos_ref: r.pos,
            flags: 0,
            _pad: 0,
        };
        self.seq += 1;
        msg
    }
}

/// The mixer/limiter node with its safety layer ([`crate::failsafe`]). It runs once every
/// period, whether or not a command came. No non-finite or out-of-limits value ever
/// reaches a motor: an invalid command (not finite, outside the envelope, or mixing to
/// non-finite speeds) is refused, flagged REJECTED, and engages the failsafe; so do
/// `stale_periods` periods without a new command. While engaged every output is flagged
/// FAILSAFE.
pub struct MixerNode {
    mixer: Mixer,
    safety: SafetyLayer,
    seq: u64,
}

impl MixerNode {
    /// The mixer of a run.
    pub fn new(cfg: &RunConfig) -> Self {
        MixerNode {
            mixer: Mixer::new(&cfg.airframe, cfg.mixer.priority),
            safety: SafetyLayer::new(&cfg.failsafe, &cfg.airframe, cfg.sim.period()),
            seq: 0,
        }
    }

    /// `m_k = mixer(u_k)`, once every period `tick`: `cmd` is `Some` only when a command
    /// with a new sequence number arrived this period; `state` is the newest plant state
    /// (what the failsafe's level-attitude law flies on). With a fresh valid command every
    /// period the output is the plain mix of its wrench. `header.tick` is `tick`.
    pub fn step(
        &mut self,
        tick: u64,
        cmd: Option<&ControlCmd>,
        state: Option<&PlantState>,
    ) -> MotorCmd {
        let (mix, f) = self.safety.step(&self.mixer, tick, cmd, state);
        let msg = MotorCmd {
            header: Header {
                seq: self.seq,
                tick,
                t_ns: 0,
            },
            omega: mix.omega,
            wrench_applied: mix.wrench,
            clamp_depth: mix.clamp_depth,
            flags: f,
            _pad: 0,
        };
        self.seq += 1;
        msg
    }

    /// The safety layer (its state and counters).
    pub fn safety(&self) -> &SafetyLayer {
        &self.safety
    }
}
