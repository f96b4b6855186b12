//! The relay to an outside controller (any language; docs/abi.md): the controller process
//! (`ctrl-proc` with `[controller.plugin] command`) starts the program, waits for its
//! [`ForeignHello`], then each cycle sends one [`ForeignRequest`] and takes the
//! [`ForeignReply`] that echoes its `seq`. Everything the rig guards (the handshake, the
//! heartbeats, the nonce, timing, the failsafe) stays in the rig's own processes; the outside
//! program only computes.
//!
//! Services, under the run's prefix `P` (given to the program as `QUADRIG_FOREIGN_PREFIX`):
//!
//! | service | pattern | writer | reader |
//! |---|---|---|---|
//! | `quadrig/P/foreign/hello` | pub-sub, history 1 | the program | ctrl-proc |
//! | `quadrig/P/v<ABI>/foreign/request` | pub-sub + event | ctrl-proc | the program |
//! | `quadrig/P/v<ABI>/foreign/reply` | pub-sub + event | the program | ctrl-proc |
//!
//! The hello's layout never changes, so a program of another ABI version still reaches the
//! check and is refused naming both versions; the data services carry the version in their
//! names, so it never opens a service of another layout.

use bytemuck::{Pod, Zeroable};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

/// The outside program's first message: the ABI it was written for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::ForeignHello")
)]
#[repr(C)]
pub struct ForeignHello {
    /// The [`crate::ABI_VERSION`] the program speaks.
    pub abi: u32,
    /// Its process id.
    pub pid: u32,
}

/// One control step asked of the outside program (336 bytes).
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::ForeignRequest")
)]
#[repr(C)]
pub struct ForeignRequest {
    /// Request number, from 0, one per request; the reply echoes it.
    pub seq: u64,
    /// Control periods since the first request: 0 at the first, then the sum of the
    /// `steps` of every request after it.
    pub periods: u64,
    /// Control periods since the previous request (1 after a reset).
    pub steps: u64,
    /// When ctrl-proc sent it, CLOCK_MONOTONIC ns.
    pub t_ns: u64,
    /// 1: forget every memory before this step (a reset: time went backwards, a long gap,
    /// or a refused output).
    pub reset: u32,
    /// Always 0.
    pub _pad: u32,
    /// Control period h, s.
    pub h: f64,
    /// The controller's model: mass, kg.
    pub mass: f64,
    /// Inertia Ix, Iy, Iz, kg m^2.
    pub inertia: [f64; 3],
    /// Gravity, m/s^2.
    pub g: f64,
    /// Measured position (world, z up), m.
    pub pos: [f64; 3],
    /// Measured velocity, m/s.
    pub vel: [f64; 3],
    /// Measured Euler angles (roll, pitch, yaw; ZYX), rad.
    pub euler: [f64; 3],
    /// Measured Euler-angle rates, rad/s.
    pub euler_rates: [f64; 3],
    /// Measured body rates (p, q, r), rad/s.
    pub body_rates: [f64; 3],
    /// Measured motor speeds, rad/s.
    pub motor_speeds: [f64; 4],
    /// Reference position, m.
    pub ref_pos: [f64; 3],
    /// Reference velocity, m/s.
    pub ref_vel: [f64; 3],
    /// Reference acceleration, m/s^2.
    pub ref_acc: [f64; 3],
    /// Reference yaw, its rate and acceleration: rad, rad/s, rad/s^2.
    pub ref_yaw: [f64; 3],
}

/// The outside program's answer to one [`ForeignRequest`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("quadrig::ForeignReply")
)]
#[repr(C)]
pub struct ForeignReply {
    /// The request's `seq`.
    pub seq: u64,
    /// When the program took the request, CLOCK_MONOTONIC ns.
    pub wake_ns: u64,
    /// When it sent this reply, CLOCK_MONOTONIC ns.
    pub done_ns: u64,
    /// Thrust U1 (N) and body torques U2..U4 (N m).
    pub wrench: [f64; 4],
    /// Attitude reference (roll, pitch, yaw), rad (shown in the telemetry only).
    pub euler_ref: [f64; 3],
}

const _: () = assert!(core::mem::size_of::<ForeignHello>() == 8);
const _: () = assert!(core::mem::size_of::<ForeignRequest>() == 336);
const _: () = assert!(core::mem::size_of::<ForeignReply>() == 80);
