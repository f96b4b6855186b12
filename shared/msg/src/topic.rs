//! The topic types the three rig processes exchange, and [`Topic`], what the rig knows of
//! each.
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
    /// Flags ([`crate::flags`]): ON_GROUND, CRASHED; the shell ORs in STALE, LOST and MISSED.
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
    /// Flags ([`crate::flags`]): REJECTED when the state was not finite or the computed wrench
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
    /// Flags ([`crate::flags`]): SATURATED when any motor was clamped, STALE when no new command
    /// came this period, REJECTED when it was invalid, FAILSAFE (and FAILSAFE_STALE) while
    /// the failsafe flies; the shell ORs in STALE, LOST and MISSED of the cycle.
    pub flags: u32,
    /// Padding, always zero.
    pub _pad: u32,
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for super::PlantState {}
    impl Sealed for super::ControlCmd {}
    impl Sealed for super::MotorCmd {}
}

/// What a topic type may additionally have to be: with the `zero-copy` feature, iceoryx2's
/// `ZeroCopySend` (so the process side can send it); without it, nothing.
#[cfg(feature = "zero-copy")]
pub trait Transport: ZeroCopySend {}
#[cfg(feature = "zero-copy")]
impl<T: ZeroCopySend> Transport for T {}
/// What a topic type may additionally have to be: with the `zero-copy` feature, iceoryx2's
/// `ZeroCopySend` (so the process side can send it); without it, nothing.
#[cfg(not(feature = "zero-copy"))]
pub trait Transport {}
#[cfg(not(feature = "zero-copy"))]
impl<T> Transport for T {}

/// A topic type of the rig, one of [`PlantState`], [`ControlCmd`] and [`MotorCmd`]
/// (sealed): `#[repr(C)]`, `Copy` and [`bytemuck::Pod`] (no padding, every bit pattern
/// valid; checked at compile time by the derive), so its bytes are well defined; its
/// [`CycleRecord`](crate::record::CycleRecord) is a plain byte record too (asserted per
/// type in [`crate::record`]). The same trait gives its names on the wire and in the logs,
/// and its payload as floats (the logs' exact text form).
pub trait Topic: Pod + Default + core::fmt::Debug + Transport + sealed::Sealed + 'static {
    /// Short topic name (`plant_state`, `control_cmd`, `motor_cmd`): the last part of the
    /// iceoryx2 service name.
    const TOPIC: &'static str;
    /// The versioned type name (the iceoryx2 type name and a cycle file's header type):
    /// a layout change bumps its version.
    const TYPE_NAME: &'static str;
    /// Comma-separated names of [`Topic::floats`].
    const FLOAT_NAMES: &'static str;
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable (the shell stamps `t_ns`).
    fn header_mut(&mut self) -> &mut Header;
    /// The message's own flag word, mutable.
    fn flags_mut(&mut self) -> &mut u32;
    /// The message's flag word.
    fn flags(&self) -> u32;
    /// The payload floats in a fixed order (the names of [`Topic::FLOAT_NAMES`]).
    fn floats(&self) -> Vec<f64>;
    /// Rebuilds a message from its header, floats and flags (the inverse of the above).
    fn from_parts(header: Header, floats: &[f64], flags: u32) -> Option<Self>;
    /// A message from exactly `size_of::<Self>()` bytes at any alignment (as sent by
    /// [`Topic::bytes`]); `None` for any other length.
    fn from_bytes(b: &[u8]) -> Option<Self> {
        bytemuck::try_pod_read_unaligned(b).ok()
    }
    /// The message's bytes.
    #[inline]
    fn bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }
}

fn take<const N: usize>(f: &[f64], at: &mut usize) -> Option<[f64; N]> {
    let s = f.get(*at..*at + N)?;
    *at += N;
    s.try_into().ok()
}

impl Topic for PlantState {
    const TOPIC: &'static str = "plant_state";
    const TYPE_NAME: &'static str = "quadrig::PlantState/v1";
    const FLOAT_NAMES: &'static str =
        "x,y,z,vx,vy,vz,phi,theta,psi,dphi,dtheta,dpsi,p,q,r,w1,w2,w3,w4";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        [
            &self.pos[..],
            &self.vel,
            &self.euler,
            &self.euler_rates,
            &self.body_rates,
            &self.motor_speeds,
        ]
        .concat()
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let s = PlantState {
            header,
            pos: take(f, &mut i)?,
            vel: take(f, &mut i)?,
            euler: take(f, &mut i)?,
            euler_rates: take(f, &mut i)?,
            body_rates: take(f, &mut i)?,
            motor_speeds: take(f, &mut i)?,
            flags,
            _pad: 0,
        };
        (i == f.len()).then_some(s)
    }
}

impl Topic for ControlCmd {
    const TOPIC: &'static str = "control_cmd";
    const TYPE_NAME: &'static str = "quadrig::ControlCmd/v1";
    const FLOAT_NAMES: &'static str = "U1,U2,U3,U4,phi_ref,theta_ref,psi_ref,x_ref,y_ref,z_ref";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        [&self.wrench[..], &self.euler_ref, &self.pos_ref].concat()
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let c = ControlCmd {
            header,
            wrench: take(f, &mut i)?,
            euler_ref: take(f, &mut i)?,
            pos_ref: take(f, &mut i)?,
            flags,
            _pad: 0,
        };
        (i == f.len()).then_some(c)
    }
}

impl Topic for MotorCmd {
    const TOPIC: &'static str = "motor_cmd";
    const TYPE_NAME: &'static str = "quadrig::MotorCmd/v1";
    const FLOAT_NAMES: &'static str =
        "w1_cmd,w2_cmd,w3_cmd,w4_cmd,U1_applied,U2_applied,U3_applied,U4_applied,clamp_depth";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn flags_mut(&mut self) -> &mut u32 {
        &mut self.flags
    }
    fn flags(&self) -> u32 {
        self.flags
    }
    fn floats(&self) -> Vec<f64> {
        let mut v = [&self.omega[..], &self.wrench_applied].concat();
        v.push(self.clamp_depth);
        v
    }
    fn from_parts(header: Header, f: &[f64], flags: u32) -> Option<Self> {
        let mut i = 0;
        let m = MotorCmd {
            header,
            omega: take(f, &mut i)?,
            wrench_applied: take(f, &mut i)?,
            clamp_depth: *f.get(i)?,
            flags,
            _pad: 0,
        };
        (i + 1 == f.len()).then_some(m)
    }
}

const _: () = assert!(core::mem::size_of::<Header>() == 24);
const _: () = assert!(core::mem::size_of::<PlantState>() == 24 + 8 * 19 + 8);
const _: () = assert!(core::mem::size_of::<ControlCmd>() == 24 + 8 * 10 + 8);
const _: () = assert!(core::mem::size_of::<MotorCmd>() == 24 + 8 * 9 + 8);
