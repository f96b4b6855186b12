//! The topic types the three rig processes exchange.
//!
//! Every type is `#[repr(C)]`, `Copy`, made of fixed arrays and scalars only, and carries a
//! [`Header`]. Each derives [`bytemuck::Pod`], which checks at compile time that the type
//! has no padding and that every bit pattern is a valid value, so its byte view is safe.
//! With the `zero-copy` feature each also derives iceoryx2's `ZeroCopySend`; the core
//! itself needs no transport. The same values flow through the in-process simulator, so a lockstep rig run
//! and `rig sim` see bit-identical messages. A const assert pins each size: a layout change
//! must bump the version in the `type_name`.

use bytemuck::{Pod, Zeroable};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

/// Common message header.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[repr(C)]
pub struct Header {
    /// Sequence number of the sender, starting at 0 and incremented by one per message.
    pub seq: u64,
    /// Cycle index `k` of the recurrence this message belongs to.
    pub tick: u64,
    /// Publish time, CLOCK_MONOTONIC nanoseconds (0 in the in-process simulator).
    pub t_ns: u64,
}

/// Plant output for cycle `k`: the state `x_k` (docs/design.md, timing model).
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::PlantState/v1")
)]
#[repr(C)]
pub struct PlantState {
    /// Header; `tick` is `k`.
    pub header: Header,
    /// Position in the world frame (z up), m.
    pub pos: [f64; 3],
    /// Velocity in the world frame, m/s.
    pub vel: [f64; 3],
    /// Euler angles (roll phi, pitch theta, yaw psi), ZYX, rad.
    pub euler: [f64; 3],
    /// Euler-angle rates, rad/s (what the paper's controllers use).
    pub euler_rates: [f64; 3],
    /// Body rates p, q, r, rad/s (equal to `euler_rates` on the `paper` airframe).
    pub body_rates: [f64; 3],
    /// Motor speeds, rad/s (signed on an ideal actuator).
    pub motor_speeds: [f64; 4],
    /// Flags ([`flags`]): ON_GROUND, CRASHED; the shell ORs in STALE, LOST and MISSED.
    pub flags: u32,
    /// Padding, always zero.
    pub _pad: u32,
}

/// Controller output for cycle `k`: the wrench `u_k = (U1, U2, U3, U4)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::ControlCmd/v1")
)]
#[repr(C)]
pub struct ControlCmd {
    /// Header; `tick` is the tick of the state this command answers.
    pub header: Header,
    /// Collective thrust U1 (N) and body torques U2..U4 (N m).
    pub wrench: [f64; 4],
    /// Attitude reference after the command filter (phi_d, theta_d, psi_d), rad.
    pub euler_ref: [f64; 3],
    /// Position reference r(kT), m.
    pub pos_ref: [f64; 3],
    /// Flags ([`flags`]): REJECTED when the state was not finite or the computed wrench
    /// was not, and the last valid command went out instead; RESET when the controller
    /// re-initialised; the shell ORs in STALE, LOST and MISSED of the cycle.
    pub flags: u32,
    /// Padding, always zero.
    pub _pad: u32,
}

/// Mixer output for cycle `k`: the motor command `m_k`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::MotorCmd/v1")
)]
#[repr(C)]
pub struct MotorCmd {
    /// Header; `tick` is the cycle the mixer ran (the tick of the command it answers when
    /// one came in time).
    pub header: Header,
    /// Commanded motor speeds, rad/s (signed where the actuator allows).
    pub omega: [f64; 4],
    /// The wrench these speeds really produce after limiting (U1..U4).
    pub wrench_applied: [f64; 4],
    /// Largest clamp this cycle, as a fraction of the motor's w^2 range (0 when unclamped).
    pub clamp_depth: f64,
    /// Flags ([`flags`]): SATURATED when any motor was clamped, STALE when no new command
    /// came this period, REJECTED when it was invalid, FAILSAFE (and FAILSAFE_STALE) while
    /// the failsafe flies; the shell ORs in STALE, LOST and MISSED of the cycle.
    pub flags: u32,
    /// Padding, always zero.
    pub _pad: u32,
}

/// Flag bits shared by the telemetry.
pub mod flags {
    /// Plant: the vehicle rests on the ground plane.
    pub const ON_GROUND: u32 = 1 << 0;
    /// Plant: the vehicle hit the ground too hard.
    pub const CRASHED: u32 = 1 << 1;
    /// Any message: the input used this cycle had no new sequence number.
    pub const STALE: u32 = 1 << 2;
    /// Any message: a sequence gap was seen on the input this cycle.
    pub const LOST: u32 = 1 << 3;
    /// Any process: this cycle's work ended after its deadline.
    pub const MISSED: u32 = 1 << 4;
    /// Mixer: at least one motor was clamped.
    pub const SATURATED: u32 = 1 << 5;
    /// Mixer: this period's command was invalid (not finite, outside the failsafe's
    /// envelope, or mixing to non-finite speeds) and was not used; it engages the failsafe.
    /// Controller: the state held a non-finite value, or the wrench computed from it was
    /// not finite; the last valid command (hover if none yet) went out instead.
    pub const REJECTED: u32 = 1 << 6;
    /// Mixer: the failsafe is engaged and this motor command is its output
    /// ([`crate::failsafe`]).
    pub const FAILSAFE: u32 = 1 << 7;
    /// Mixer, with FAILSAFE: it engaged because the commands went stale (without this bit:
    /// because a command was invalid).
    pub const FAILSAFE_STALE: u32 = 1 << 8;
    /// Controller: it re-initialised its memories this cycle (fresh laws, filters at the
    /// measured attitude): the plant's time went backwards or its sequence restarted (a
    /// plant restart), a gap was longer than `control::MAX_GAP_S`, or its output was not
    /// finite (then with REJECTED).
    pub const RESET: u32 = 1 << 9;
    /// Plant: no fresh motor command for the command age limit's periods; the safe output
    /// (every motor at its lower limit) was applied instead.
    pub const CMD_EXPIRED: u32 = 1 << 10;
    /// Plant, over a bridge: no fresh state has come from the far end for the bridge's link
    /// timeout; the state is the newest one held. It engages the mixer's failsafe, and the
    /// plant process ends the run a few periods later, naming the link. Mixer, with
    /// FAILSAFE: it engaged because of that.
    pub const LINK_LOST: u32 = 1 << 11;
}

const _: () = assert!(core::mem::size_of::<Header>() == 24);
const _: () = assert!(core::mem::size_of::<PlantState>() == 24 + 8 * 19 + 8);
const _: () = assert!(core::mem::size_of::<ControlCmd>() == 24 + 8 * 10 + 8);
const _: () = assert!(core::mem::size_of::<MotorCmd>() == 24 + 8 * 9 + 8);
