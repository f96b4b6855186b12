//! The mixer's safety layer (docs/design.md, failsafe): what goes to the motors when the
//! controller's commands stop coming or cannot be trusted.
//!
//! [`SafetyLayer`] is a small state machine that [`crate::node::MixerNode`] runs once
//! every period:
//!
//! - **Normal**: fresh valid commands are mixed as they come. A period without a new
//!   command holds the last valid mix (every motor at its lower limit before the first).
//! - **Engaged** `{action, since_tick, reason}`: entered when no command with a new
//!   sequence number arrived for [`FailsafeConfig::stale_periods`] consecutive periods
//!   ([`Reason::Stale`]), or at once when a command is invalid: not finite, outside the
//!   [`Envelope`], mixing to non-finite speeds, or flagged REJECTED and RESET by its
//!   controller (whose law gave a non-finite output) ([`Reason::Invalid`]), or when the
//!   newest plant state says the plant's bridge lost its link ([`Reason::Link`]). Left
//!   only after [`FailsafeConfig::recover_periods`] consecutive periods with fresh valid
//!   commands and the link up.
//!
//! Time is counted in periods (ticks of the rig's clock, `tick x T` for the ease of
//! `hold`), never read from a clock: the core has none.
//!
//! The actions ([`Action`]): `cut` puts every motor at its lower limit; `hold` eases
//! linearly from the last valid wrench to a level-attitude hover ([`LevelLaw`], vertical
//! speed 0, yaw held at its value on entry); `land` flies the same law with a vertical
//! speed of `-land_speed_mps` until the plant reports ON_GROUND, then idles. Without a
//! plant state (none received yet, or one with a non-finite value) `hold` and `land` fall
//! back to `cut`.

use crate::mixer::{Mix, Mixer};
use crate::model::Airframe;
use quadrig_msg::{flags, ControlCmd, PlantState};

/// The flags of a command whose law's output its controller refused (not finite): the last
/// valid command, flagged REJECTED and RESET ([`crate::node::CtrlNode::step`]).
const OUTPUT_REFUSED: u32 = flags::REJECTED | flags::RESET;
use serde::{Deserialize, Serialize};

/// What the failsafe does once engaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Action {
    /// Ease to a level-attitude hover at zero vertical speed and stay there.
    Hold,
    /// Level the attitude and descend at `land_speed_mps` until on the ground, then idle.
    #[default]
    Land,
    /// Every motor at its lower limit at once.
    Cut,
}

impl Action {
    /// The name as in the configuration (`hold`, `land`, `cut`).
    pub fn as_str(self) -> &'static str {
        match self {
            Action::Hold => "hold",
            Action::Land => "land",
            Action::Cut => "cut",
        }
    }
}

/// Why the failsafe engaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reason {
    /// No command with a new sequence number for `stale_periods` consecutive periods.
    Stale,
    /// A command was not finite, outside the envelope, or mixed to non-finite speeds.
    Invalid,
    /// The plant's bridge lost its link: the newest plant state is flagged LINK_LOST.
    Link,
}

impl Reason {
    /// `stale` or `invalid`.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Stale => "stale",
            Reason::Invalid => "invalid",
            Reason::Link => "link",
        }
    }
}

/// The `[failsafe]` section of a run's configuration. Every field has a default, so a file
/// without the section (or with only some keys) still parses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    /// What to do once engaged: `hold`, `land` (default) or `cut`.
    pub action: Action,
    /// Periods without a new command after which the failsafe engages (default 3,
    /// allowed 1..=10000): engaged in the N-th consecutive period without one.
    pub stale_periods: u32,
    /// Consecutive periods with fresh valid commands before it lets go (default 10,
    /// allowed 1..=100000): normal again in the M-th.
    pub recover_periods: u32,
    /// Largest valid collective thrust U1, N; a valid command has `0 <= U1 <=` this.
    /// Unset: twice the motors' total maximum thrust (`8 b w_max^2`), or `100 m g` for
    /// an ideal actuator without limits ([`FailsafeConfig::envelope`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_thrust_n: Option<f64>,
    /// Largest valid |U2|, |U3|, |U4|, N m. Unset: `1e4 rad/s^2` times the largest
    /// principal inertia (the paper's controllers ask for up to about 2e3 rad/s^2 in their
    /// first transients, far beyond what the motors give: that is saturation, not invalid).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_torque_nm: Option<f64>,
    /// Descent speed of `land`, m/s (default 0.5, allowed (0, 2]).
    pub land_speed_mps: f64,
    /// Time `hold` takes to ease from the last valid wrench to the hover law, s (default
    /// 1.0, allowed [0, 60]; 0 switches at once).
    pub ease_s: f64,
    /// The plant's command age limit K: periods without a fresh motor command before the
    /// plant applies its own safe output, every motor at its lower limit (default 10,
    /// allowed 1..=100000). It acts when the mixer itself hangs or dies.
    pub plant_age_periods: u64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        FailsafeConfig {
            action: Action::Land,
            stale_periods: 3,
            recover_periods: 10,
            max_thrust_n: None,
            max_torque_nm: None,
            land_speed_mps: 0.5,
            ease_s: 1.0,
            plant_age_periods: 10,
        }
    }
}

/// Angular acceleration behind the default torque bound, rad/s^2.
pub const DEFAULT_MAX_ANGULAR_ACCEL: f64 = 1.0e4;

impl FailsafeConfig {
    /// The envelope of valid commands for `af`: the configured bounds, or the defaults
    /// derived from the airframe (see the field docs).
    pub fn envelope(&self, af: &Airframe) -> Envelope {
        let max_thrust = self.max_thrust_n.unwrap_or_else(|| {
            let w = af.motor.w_max;
            if af.motor.ideal || !w.is_finite() {
                100.0 * af.mass * af.g
            } else {
                2.0 * 4.0 * af.b * w * w
            }
        });
        let max_torque = self.max_torque_nm.unwrap_or_else(|| {
            let i = af.inertia[0].max(af.inertia[1]).max(af.inertia[2]);
            DEFAULT_MAX_ANGULAR_ACCEL * i
        });
        Envelope {
            max_thrust,
            max_torque,
        }
    }
}

/// The bounds a command's wrench must keep to be valid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Largest collective thrust U1, N (the smallest is 0).
    pub max_thrust: f64,
    /// Largest |U2|, |U3|, |U4|, N m.
    pub max_torque: f64,
}

impl Envelope {
    /// Whether `u` is finite and inside the envelope.
    pub fn admits(&self, u: &[f64; 4]) -> bool {
        u.iter().all(|v| v.is_finite())
            && (0.0..=self.max_thrust).contains(&u[0])
            && u[1..].iter().all(|t| t.abs() <= self.max_torque)
    }
}

/// Natural frequency of the level-attitude loop, Hz (critically damped).
pub const LEVEL_HZ: f64 = 2.0;
/// Gain of the vertical-speed loop, 1/s (time constant 0.5 s).
pub const VERTICAL_GAIN: f64 = 2.0;
/// Largest vertical acceleration the law asks for, as a fraction of g.
pub const MAX_VERTICAL_ACCEL_G: f64 = 0.5;
/// Smallest `cos(phi) cos(theta)` used for the tilt compensation (at most 2x the thrust).
pub const MIN_TILT_COS: f64 = 0.5;

/// The failsafe's own small control law: level attitude, held yaw, a vertical speed.
///
/// - thrust `U1 = m (g + a_z) / max(cos(phi) cos(theta), 0.5)` with
///   `a_z = k_v (v_ref - v_z)`, `k_v = 2 /s`, `|a_z| <= 0.5 g`;
/// - torques `U_{2,3,4} = -I_i (w_n^2 e_i + 2 w_n de_i/dt)` with `e = (phi, theta,
///   wrap(psi - psi_hold))` and their Euler-angle rates, `w_n = 2 pi x 2 Hz`: each axis a
///   critically damped second-order loop (settling in about 0.4 s), scaled by the
///   airframe's own inertia so it behaves alike on every airframe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelLaw {
    mass: f64,
    g: f64,
    inertia: [f64; 3],
    kp: f64,
    kd: f64,
    kv: f64,
}

impl LevelLaw {
    /// The law for `af`, with the gains above.
    pub fn new(af: &Airframe) -> Self {
        let wn = 2.0 * std::f64::consts::PI * LEVEL_HZ;
        LevelLaw {
            mass: af.mass,
            g: af.g,
            inertia: af.inertia,
            kp: wn * wn,
            kd: 2.0 * wn,
            kv: VERTICAL_GAIN,
        }
    }

    /// The wrench that levels the vehicle, turns it to `yaw` and flies vertical speed
    /// `vz_ref`; `None` if a value of the state it uses is not finite.
    pub fn wrench(&self, s: &PlantState, yaw: f64, vz_ref: f64) -> Option<[f64; 4]> {
        let used = s.euler.iter().chain(&s.euler_rates).chain([&s.vel[2]]);
        if !used.clone().all(|v| v.is_finite()) || !yaw.is_finite() {
            return None;
        }
        let amax = MAX_VERTICAL_ACCEL_G * self.g;
        let az = (self.kv * (vz_ref - s.vel[2])).clamp(-amax, amax);
        let tilt = (s.euler[0].cos() * s.euler[1].cos()).max(MIN_TILT_COS);
        let thrust = self.mass * (self.g + az) / tilt;
        let e = [s.euler[0], s.euler[1], wrap(s.euler[2] - yaw)];
        let mut u = [thrust, 0.0, 0.0, 0.0];
        for i in 0..3 {
            u[i + 1] = -self.inertia[i] * (self.kp * e[i] + self.kd * s.euler_rates[i]);
        }
        Some(u)
    }
}

/// `a` wrapped to (-pi, pi].
fn wrap(a: f64) -> f64 {
    crate::control::wrap_angle(a)
}

/// The state of the safety layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Commands are mixed as they come.
    Normal,
    /// The failsafe flies.
    Engaged {
        /// What it does.
        action: Action,
        /// The tick of the first period it was engaged.
        since_tick: u64,
        /// Why.
        reason: Reason,
    },
}

/// Counters of the safety layer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Commands refused as invalid (flagged REJECTED).
    pub rejected: u64,
    /// Periods without a new command.
    pub stale: u64,
    /// Times the failsafe engaged.
    pub engaged: u64,
    /// Outputs that were not finite or outside the motor limits and went out as idle
    /// instead (the failsafe law on an absurd but finite state).
    pub fallbacks: u64,
}

/// The mixer's safety layer (see the module docs).
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    cfg: FailsafeConfig,
    env: Envelope,
    law: LevelLaw,
    h: f64,
    limits: Option<(f64, f64)>,
    state: State,
    start: Option<u64>,
    last_tick: Option<u64>,
    last_seq: Option<u64>,
    last_fresh: Option<u64>,
    valid_run: u64,
    last_valid: Option<Mix>,
    entry_wrench: [f64; 4],
    yaw: Option<f64>,
    landed: bool,
    counters: Counters,
}

impl SafetyLayer {
    /// The layer for airframe `af` at period `h` (s), configured by `cfg`.
    pub fn new(cfg: &FailsafeConfig, af: &Airframe, h: f64) -> Self {
        SafetyLayer {
            cfg: *cfg,
            env: cfg.envelope(af),
            law: LevelLaw::new(af),
            h,
            limits: (!af.motor.ideal).then_some((af.motor.w_min, af.motor.w_max)),
            state: State::Normal,
            start: None,
            last_tick: None,
            last_seq: None,
            last_fresh: None,
            valid_run: 0,
            last_valid: None,
            entry_wrench: [0.0; 4],
            yaw: None,
            landed: false,
            counters: Counters::default(),
        }
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Whether the failsafe is engaged.
    pub fn engaged(&self) -> bool {
        self.state != State::Normal
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The envelope of valid commands.
    pub fn envelope(&self) -> Envelope {
        self.env
    }

    /// The mix of `u` if the command is valid: inside the envelope and mixing to finite
    /// values.
    fn admit(&self, mixer: &Mixer, u: &[f64; 4]) -> Option<Mix> {
        if !self.env.admits(u) {
            return None;
        }
        Some(mixer.mix(u)).filter(|m| self.sendable(m))
    }

    /// Whether a mix may go to the motors: finite, and within the motor limits.
    fn sendable(&self, m: &Mix) -> bool {
        let finite =
            m.clamp_depth.is_finite() && m.omega.iter().chain(&m.wrench).all(|v| v.is_finite());
        finite
            && self
                .limits
                .is_none_or(|(lo, hi)| m.omega.iter().all(|w| (lo..=hi).contains(w)))
    }

    /// One period: `cmd` is the command that arrived this period, if one with a new
    /// sequence number did (a repeated sequence number counts as none); `state` the
    /// newest plant state. Returns the mix to send and its flags (SATURATED, STALE when no
    /// new command came, REJECTED when it was invalid, FAILSAFE and FAILSAFE_STALE while
    /// engaged).
    pub fn step(
        &mut self,
        mixer: &Mixer,
        tick: u64,
        cmd: Option<&ControlCmd>,
        state: Option<&PlantState>,
    ) -> (Mix, u32) {
        let start = *self.start.get_or_insert(tick);
        let follows = self
            .last_tick
            .is_none_or(|t| t.checked_add(1) == Some(tick));
        self.last_tick = Some(tick);
        let cmd = cmd.filter(|c| self.last_seq != Some(c.header.seq));
        let mut f = 0;
        // Some(Some(mix)): a fresh valid command; Some(None): a fresh invalid one.
        let fresh = cmd.map(|c| {
            self.last_seq = Some(c.header.seq);
            self.last_fresh = Some(tick);
            // A command its controller flagged as a refused output (REJECTED and RESET:
            // its law's output was not finite) is as invalid as one refused here. A
            // state the controller refused (REJECTED alone: one bad sample) keeps the last
            // valid command, as before: cutting the motors for one glitch would be worse.
            if c.flags & OUTPUT_REFUSED == OUTPUT_REFUSED {
                None
            } else {
                self.admit(mixer, &c.wrench)
            }
        });
        match fresh {
            None => {
                f |= flags::STALE;
                self.counters.stale += 1;
                self.valid_run = 0;
            }
            Some(None) => {
                f |= flags::REJECTED;
                self.counters.rejected += 1;
                self.valid_run = 0;
            }
            Some(Some(m)) => {
                self.valid_run = if follows { self.valid_run + 1 } else { 1 };
                self.last_valid = Some(m);
            }
        }
        let stale_for = match self.last_fresh {
            Some(t) => tick.saturating_sub(t),
            None => tick.saturating_sub(start).saturating_add(1),
        };
        let link_lost = state.is_some_and(|s| s.flags & flags::LINK_LOST != 0);
        if link_lost {
            // Recovery counts periods with the link up.
            self.valid_run = 0;
        }
        match self.state {
            State::Normal => {
                let reason = if fresh == Some(None) {
                    Some(Reason::Invalid)
                } else if link_lost {
                    Some(Reason::Link)
                } else if stale_for >= u64::from(self.cfg.stale_periods) {
                    Some(Reason::Stale)
                } else {
                    None
                };
                if let Some(reason) = reason {
                    self.engage(mixer, tick, reason, state);
                }
            }
            State::Engaged { .. } => {
                if self.valid_run >= u64::from(self.cfg.recover_periods) {
                    self.state = State::Normal;
                }
            }
        }
        let mix = match self.state {
            State::Normal => match fresh {
                Some(Some(m)) => m,
                _ => self.last_valid.unwrap_or_else(|| mixer.idle()),
            },
            State::Engaged {
                action,
                since_tick,
                reason,
            } => {
                f |= flags::FAILSAFE;
                f |= match reason {
                    Reason::Stale => flags::FAILSAFE_STALE,
                    Reason::Link => flags::LINK_LOST,
                    Reason::Invalid => 0,
                };
                self.failsafe_mix(mixer, action, tick.saturating_sub(since_tick), state)
            }
        };
        let mix = if self.sendable(&mix) {
            mix
        } else {
            self.counters.fallbacks += 1;
            mixer.idle()
        };
        if mix.saturated {
            f |= flags::SATURATED;
        }
        (mix, f)
    }

    fn engage(&mut self, mixer: &Mixer, tick: u64, reason: Reason, state: Option<&PlantState>) {
        self.state = State::Engaged {
            action: self.cfg.action,
            since_tick: tick,
            reason,
        };
        self.counters.engaged += 1;
        self.entry_wrench = self.last_valid.unwrap_or_else(|| mixer.idle()).wrench;
        self.yaw = state.map(|s| s.euler[2]).filter(|y| y.is_finite());
        self.landed = false;
    }

    /// The engaged output, `periods` after the first engaged period.
    fn failsafe_mix(
        &mut self,
        mixer: &Mixer,
        action: Action,
        periods: u64,
        state: Option<&PlantState>,
    ) -> Mix {
        let Some(s) = state else {
            return mixer.idle();
        };
        if self.yaw.is_none() {
            self.yaw = Some(s.euler[2]).filter(|y| y.is_finite());
        }
        let yaw = self.yaw.unwrap_or(f64::NAN);
        match action {
            Action::Cut => mixer.idle(),
            Action::Hold => {
                let Some(u) = self.law.wrench(s, yaw, 0.0) else {
                    return mixer.idle();
                };
                let a = if self.cfg.ease_s > 0.0 {
                    (periods as f64 * self.h / self.cfg.ease_s).min(1.0)
                } else {
                    1.0
                };
                let e = &self.entry_wrench;
                let w = if a < 1.0 {
                    [0, 1, 2, 3].map(|i| e[i] + a * (u[i] - e[i]))
                } else {
                    u
                };
                mixer.mix(&w)
            }
            Action::Land => {
                self.landed |= s.flags & flags::ON_GROUND != 0;
                if self.landed {
                    return mixer.idle();
                }
                match self.law.wrench(s, yaw, -self.cfg.land_speed_mps) {
                    Some(u) => mixer.mix(&u),
                    None => mixer.idle(),
                }
            }
        }
    }
}

/// Entering or leaving the failsafe, as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailsafeEvent {
    /// `enter` or `leave`.
    pub kind: String,
    /// The first tick engaged (`enter`) or the first tick normal again (`leave`).
    pub tick: u64,
    /// `tick x T`, s.
    pub t_s: f64,
    /// The action configured (`hold`, `land`, `cut`).
    pub action: String,
    /// Why it engaged (`stale`, `invalid`); a `leave` repeats its `enter`'s reason.
    pub reason: String,
}

/// The failsafe entries and exits of a flight, from the mixer's output flags per tick (in
/// tick order): an `enter` where FAILSAFE rises, a `leave` where it falls.
pub fn events(
    seq: impl IntoIterator<Item = (u64, u32)>,
    action: Action,
    period: f64,
) -> Vec<FailsafeEvent> {
    let mut out = Vec::new();
    let mut engaged: Option<&'static str> = None;
    for (tick, f) in seq {
        let on = f & flags::FAILSAFE != 0;
        let ev = match (engaged, on) {
            (None, true) => {
                let why = if f & flags::FAILSAFE_STALE != 0 {
                    Reason::Stale
                } else if f & flags::LINK_LOST != 0 {
                    Reason::Link
                } else {
                    Reason::Invalid
                };
                engaged = Some(why.as_str());
                Some(("enter", why.as_str()))
            }
            (Some(why), false) => {
                engaged = None;
                Some(("leave", why))
            }
            _ => None,
        };
        if let Some((kind, reason)) = ev {
            out.push(FailsafeEvent {
                kind: kind.into(),
                tick,
                t_s: tick as f64 * period,
                action: action.as_str().into(),
                reason: reason.into(),
            });
        }
    }
    out
}
