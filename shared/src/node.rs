//! The three nodes of the rig, each a pure `step` over the [`quadrig_msg`] types, following
//! the recurrence of docs/design.md (timing model). The rig processes and the in-process
//! simulator call these same functions in the same order, which is what makes their
//! trajectories bit-identical.

use crate::config::RunConfig;
use crate::control::law::{ControlLaw, LawError};
use crate::control::{build_law, ControlModel, ControllerKind, Measured, Reference, MAX_GAP_S};
use crate::disturbance::{Gaussian, SignalGen, WindGen};
use crate::failsafe::SafetyLayer;
use crate::mixer::Mixer;
use crate::model::{idx, signed_sq, ExternalWrench, Plant, StateVec};
use crate::scenario::Scenario;
use quadrig_msg::{flags, ControlCmd, Header, MotorCmd, PlantState};

/// Why a plant backend could not produce a state.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// The link to the hardware or external simulator failed.
    #[error("plant backend link failed: {0}")]
    Link(String),
    /// No state arrived in time.
    #[error("plant backend timed out after {0} us")]
    Timeout(u64),
    /// The far end's round trip, measured before the flight, does not fit the plant's
    /// slot (the message names the round trip, the slot and what would fit).
    #[error("{0}")]
    TooSlow(String),
    /// The flight was stopped while the backend waited for its far end.
    #[error("stopped while waiting for the far end")]
    Stopped,
}

/// What a plant backend is told when the flight starts: the mode and the plant's slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Flight {
    /// Whether the rig's time advances only with the plant's (lockstep).
    pub lockstep: bool,
    /// Start epoch (cycle 0's plant slot), CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// The controller's phase, ns: the plant's deadline, so the plant's slot.
    pub phase_c_ns: u64,
    /// The mixer's phase, ns.
    pub phase_m_ns: u64,
}

impl Flight {
    /// A lockstep flight of period `period_ns` with the default phases (tests, tools).
    pub fn lockstep(period_ns: u64) -> Self {
        Flight {
            lockstep: true,
            t0_ns: 0,
            period_ns,
            phase_c_ns: period_ns / 3,
            phase_m_ns: period_ns * 2 / 3,
        }
    }

    /// A realtime flight from `t0_ns` of period `period_ns` with the default phases.
    pub fn realtime(t0_ns: u64, period_ns: u64) -> Self {
        Flight {
            lockstep: false,
            t0_ns,
            ..Flight::lockstep(period_ns)
        }
    }

    /// The end of the plant's slot (its deadline) in the period that holds `now_ns`; the
    /// first slot's end before the start epoch.
    pub fn slot_end(&self, now_ns: u64) -> u64 {
        let p = self.period_ns.max(1);
        let k = now_ns.saturating_sub(self.t0_ns) / p;
        self.t0_ns
            .saturating_add(k.saturating_mul(p))
            .saturating_add(self.phase_c_ns)
    }
}

/// Whatever produces the plant's state each cycle: the built-in simulator
/// ([`PlantNode`]) or a bridge to real hardware or an external simulator. The controller
/// and mixer never know which.
///
/// A bridge never fails a step for silence: with no fresh state it returns the newest one
/// it holds, flagged STALE, and once the far end has been silent for its link timeout,
/// flagged LINK_LOST as well (the shell then ends the run). Errors are for a link that
/// cannot go on at all (a socket error).
pub trait PlantBackend {
    /// Called once when the flight starts, after START and before cycle 0 (in realtime,
    /// in the lead before the start epoch): `flight` is the mode and the plant's slot. A
    /// bridge waits here for the far end's first state (up to its connect timeout),
    /// calling `keepalive` at least every few milliseconds meanwhile (it keeps the
    /// process's heartbeat going; `false` means stop waiting: the flight was stopped).
    fn begin(
        &mut self,
        flight: &Flight,
        keepalive: &mut dyn FnMut() -> bool,
    ) -> Result<(), BackendError> {
        let _ = (flight, keepalive);
        Ok(())
    }
    /// Cycle `k`: at `k = 0` (`cmd` is `None`) report the initial state; afterwards apply
    /// the motor command `m_{k-1}` for one period and report `x_k`.
    fn step(&mut self, cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError>;
    /// Called once when the flight is over, however it ended: a bridge sends its far end
    /// the protocol's disarm (or goodbye) frame.
    fn end(&mut self) {}
    /// The link's counters; `None` for the built-in simulator.
    fn link(&self) -> Option<LinkStats> {
        None
    }
    /// What the plant is, for messages: `sim`, or the bridge's protocol and address.
    fn describe(&self) -> String {
        "sim".into()
    }
}

/// What a bridge's link did over a flight (all counts).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LinkStats {
    /// Frames sent to the far end (commands, heartbeats, re-sends).
    pub sent: u64,
    /// Frames received and decoded.
    pub received: u64,
    /// Steps that got a fresh state from the far end.
    pub fresh: u64,
    /// Steps without a fresh state in time (the newest held state was used).
    pub missing: u64,
    /// Frames dropped as malformed: truncated, bad magic, version, checksum or fields.
    pub bad: u64,
    /// Frames dropped because their authentication (MAC or signature) did not verify:
    /// forged, or of another key.
    #[serde(default)]
    pub unauthenticated: u64,
    /// Frames dropped as repeats of one already used.
    pub duplicate: u64,
    /// Frames dropped as older than one already used.
    pub out_of_order: u64,
    /// Commands sent again after a reply timeout.
    pub resent: u64,
    /// Times the far end's time went backwards (a physics reset).
    pub resets: u64,
    /// Times the link was declared lost.
    pub lost: u64,
    /// Largest gap between fresh states, us.
    pub max_gap_us: u64,
    /// Round trips timed: a command sent to the state that answers it.
    pub rtt_count: u64,
    /// Median round trip, us.
    pub rtt_p50_us: u64,
    /// 99th percentile round trip, us.
    pub rtt_p99_us: u64,
    /// Longest round trip, us.
    pub rtt_max_us: u64,
    /// Steps the far end flew without the rig's command for them, where the protocol
    /// shows it (its step counter or time skipping, or its next state arriving before the
    /// command went out).
    #[serde(default)]
    pub unanswered: u64,
    /// Commands dropped as late: the far end had already sent a newer state (it flew the
    /// step without them), so sending would have queued them behind.
    #[serde(default)]
    pub late_dropped: u64,
    /// How long the far end took to send its first state after the flight began, us.
    #[serde(default)]
    pub first_state_us: u64,
    /// Round trips timed before cycle 0 (the start-up check against the plant's slot).
    #[serde(default)]
    pub setup_rtt_count: u64,
    /// Their median, us.
    #[serde(default)]
    pub setup_rtt_p50_us: u64,
    /// Their 90th percentile, us.
    #[serde(default)]
    pub setup_rtt_p90_us: u64,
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

/// What the controller node has seen of the plant's clock (see [`CtrlNode::step`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CtrlStats {
    /// States refused for a non-finite value (memories untouched).
    pub rejected_states: u64,
    /// Steps whose computed wrench was not finite (controller reset, last valid command).
    pub rejected_outputs: u64,
    /// Sequence numbers skipped between two accepted states.
    pub lost_samples: u64,
    /// Accepted states more than one tick after the previous one.
    pub tick_gaps: u64,
    /// States of the same tick as the previous one (command repeated).
    pub repeated_ticks: u64,
    /// Re-initialisations: time backwards, sequence restart, or a gap over the bound.
    pub resets: u64,
    /// States the law gave no answer for (an outside law that missed its time).
    pub unanswered: u64,
}

/// The controller node: reference, sensor model, controller.
///
/// Time-true: the plant's header is its clock. `tick` is the cycle (time `tick * T`),
/// `seq` its sequence number; the node hands the controller the ticks elapsed since the
/// last accepted state, so a skipped, stale or lost cycle advances every memory by the
/// time that really passed (docs/equations.md, time-true memory).
pub struct CtrlNode {
    law: Box<dyn ControlLaw>,
    /// Whether the law has stepped since it was built or reset.
    law_started: bool,
    /// Gaps longer than this many periods reset the law ([`MAX_GAP_S`], at least one).
    max_gap: u64,
    scenario: Scenario,
    h: f64,
    seq: u64,
    noise: crate::disturbance::SensorNoise,
    rng: Gaussian,
    /// `(tick, seq)` of the last accepted state.
    last_in: Option<(u64, u64)>,
    /// The last valid command: wrench and filtered attitude reference.
    last_valid: Option<([f64; 4], [f64; 3])>,
    /// Hover thrust `m g`, zero torques: the fallback before any valid command.
    hover: [f64; 4],
    stats: CtrlStats,
}

/// Whether every measured value of a state is finite.
fn state_is_finite(s: &PlantState) -> bool {
    s.pos
        .iter()
        .chain(&s.vel)
        .chain(&s.euler)
        .chain(&s.euler_rates)
        .chain(&s.body_rates)
        .chain(&s.motor_speeds)
        .all(|v| v.is_finite())
}

impl CtrlNode {
    /// The controller of a run.
    ///
    /// # Panics
    ///
    /// If the configuration names a plug-in law this program has not registered, or gives
    /// it bad parameters: check with [`CtrlNode::try_new`] where that can happen.
    pub fn new(cfg: &RunConfig) -> Self {
        Self::try_new(cfg).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The controller of a run, or why its law cannot be built ([`build_law`]).
    pub fn try_new(cfg: &RunConfig) -> Result<Self, LawError> {
        let law = build_law(
            &cfg.controller,
            Self::model(cfg),
            cfg.sim.period(),
            cfg.sim.cycles(),
            Self::open_loop_wrench(cfg),
        )?;
        Ok(Self::with_law(cfg, law))
    }

    /// The controller's model of the vehicle: the airframe's, with the configured mismatch.
    pub fn model(cfg: &RunConfig) -> ControlModel {
        let af = &cfg.airframe;
        let mm = cfg.disturbance.mismatch;
        ControlModel {
            mass: af.mass * mm.mass_scale,
            inertia: af.inertia.map(|i| i * mm.inertia_scale),
            jr: af.jr,
            g: af.g,
        }
    }

    fn open_loop_wrench(cfg: &RunConfig) -> [f64; 4] {
        if cfg.controller.kind == ControllerKind::OpenLoop {
            let w = cfg.controller.motor_speeds;
            let u = cfg.airframe.allocation() * nalgebra::Vector4::from(w.map(signed_sq));
            [u[0], u[1], u[2], u[3]]
        } else {
            [0.0; 4]
        }
    }

    /// The controller of a run flying `law` (built by the caller; the configuration's
    /// controller section is not read).
    pub fn with_law(cfg: &RunConfig, law: Box<dyn ControlLaw>) -> Self {
        let model = Self::model(cfg);
        let h = cfg.sim.period();
        CtrlNode {
            law,
            law_started: false,
            max_gap: ((MAX_GAP_S / h).round() as u64).max(1),
            scenario: cfg.scenario.clone(),
            h,
            seq: 0,
            noise: cfg.disturbance.noise,
            rng: Gaussian::new(cfg.disturbance.noise.seed),
            last_in: None,
            last_valid: None,
            hover: [model.mass * model.g, 0.0, 0.0, 0.0],
            stats: CtrlStats::default(),
        }
    }

    /// What the node has counted so far.
    pub fn stats(&self) -> CtrlStats {
        self.stats
    }

    /// `u_k = ctrl(x_k, r(k T))`, with `k` the state's tick. Against the previous accepted
    /// state `(tick', seq')`:
    /// - a state with a non-finite value is rejected: no memory changes (controller,
    ///   clock, noise generator), the last valid command goes out flagged REJECTED;
    /// - the first state (also one at `tick >> 0`, a controller joining a running flight):
    ///   fresh memories, reference at `tick * T`;
    /// - `tick < tick'` (time backwards) or `seq < seq'` (a plant restart): the controller
    ///   re-initialises and steps as new, flagged RESET;
    /// - `tick = tick'`: the same instant again; the memories stay where they are and the
    ///   previous command is repeated (`steps = 0`);
    /// - `tick = tick' + g`: the law's memories advance `g` periods ([`ControlLaw::step`]);
    ///   beyond [`MAX_GAP_S`] the law resets instead, flagged RESET. A sequence gap is
    ///   counted ([`CtrlStats::lost_samples`]); the time is taken from the tick.
    ///
    /// The output is never non-finite: a wrench that is not finite resets the law and the
    /// last valid command (hover thrust `m g`, zero torques, if none) goes out flagged
    /// REJECTED and RESET. `None`: the law gave no answer (an outside law that missed its
    /// time, [`CtrlStats::unanswered`]); nothing goes out, so the mixer's stale-command
    /// failsafe takes over. The built-in laws always answer.
    pub fn step(&mut self, s: &PlantState) -> Option<ControlCmd> {
        let tick = s.header.tick;
        let r = self.scenario.reference(tick as f64 * self.h);
        if !state_is_finite(s) {
            self.stats.rejected_states += 1;
            return Some(self.held(tick, &r, flags::REJECTED));
        }
        let mut f = 0;
        let steps = match self.last_in {
            None => 1,
            Some((lt, ls)) if tick < lt || s.header.seq < ls => {
                self.reset_law();
                self.stats.resets += 1;
                f |= flags::RESET;
                1
            }
            Some((lt, ls)) => {
                self.stats.lost_samples += s.header.seq.saturating_sub(ls).saturating_sub(1);
                let g = tick - lt;
                if g == 0 {
                    self.stats.repeated_ticks += 1;
                } else if g > 1 {
                    self.stats.tick_gaps += 1;
                }
                if g > self.max_gap && self.law_started {
                    self.reset_law();
                    self.stats.resets += 1;
                    f |= flags::RESET;
                }
                g
            }
        };
        self.last_in = Some((tick, s.header.seq));
        if steps == 0 && self.law_started {
            // The same instant again: the previous command, every memory untouched.
            return Some(self.held(tick, &r, f));
        }
        let steps = if self.law_started { steps } else { 1 };
        let mut m = Measured::of(s);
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
        self.law_started = true;
        let Some(out) = self.law.step(&m, &r, steps) else {
            self.stats.unanswered += 1;
            return None;
        };
        if !out
            .wrench
            .iter()
            .chain(&out.euler_ref)
            .all(|v| v.is_finite())
        {
            self.reset_law();
            self.stats.rejected_outputs += 1;
            self.stats.resets += 1;
            return Some(self.held(tick, &r, f | flags::REJECTED | flags::RESET));
        }
        self.last_valid = Some((out.wrench, out.euler_ref));
        Some(self.msg(tick, out.wrench, out.euler_ref, &r, f))
    }

    fn reset_law(&mut self) {
        self.law.reset();
        self.law_started = false;
    }

    /// The last valid command (hover if none) for `tick`, flagged `f`.
    fn held(&mut self, tick: u64, r: &Reference, f: u32) -> ControlCmd {
        let (wrench, euler_ref) = self.last_valid.unwrap_or((self.hover, [0.0; 3]));
        self.msg(tick, wrench, euler_ref, r, f)
    }

    fn msg(
        &mut self,
        tick: u64,
        wrench: [f64; 4],
        euler_ref: [f64; 3],
        r: &Reference,
        f: u32,
    ) -> ControlCmd {
        let msg = ControlCmd {
            header: Header {
                seq: self.seq,
                tick,
                t_ns: 0,
            },
            wrench,
            euler_ref,
            pos_ref: r.pos,
            flags: f,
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
