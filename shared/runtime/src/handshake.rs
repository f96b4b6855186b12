//! The start handshake between the three processes and whoever starts the run (`rig run`,
//! or `rig run --external` for hand-started processes).
//!
//! 1. Each process opens all its ports, then publishes [`Status`] `READY` with its role,
//!    pid, scheduling and the hash of its resolved configuration
//!    ([`quadrig::config::RunConfig::hash`]) every 20 ms on `status`.
//! 2. The starter collects one `READY` per role. If the hashes differ it refuses to fly
//!    (naming the process) and sends `ABORT`.
//! 3. It fixes the start epoch `t0` (CLOCK_MONOTONIC ns, a little in the future) and
//!    publishes [`Command`] `START {mode, t0, hash, phases}` on `command` (history 1), again
//!    every 5 ms until each process has answered `ARMED`. A process refuses a `START`
//!    whose hash is not its own.
//! 4. In flight, each process publishes `FLYING` with its cycle counter, at most every
//!    [`HEARTBEAT_NS`] (the heartbeat the starter's hang detection watches).
//! 5. Each process flies, then publishes `DONE` (or `FAILED`) and waits for `STOP`
//!    (bounded by a linger timeout), so that no sample still in flight loses its reader.
//!
//! Every command carries the run's nonce ([`crate::nonce`]) and every status its tag; each
//! side ignores (and counts) what carries another run's.

use iceoryx2::prelude::ZeroCopySend;

/// A process's status on the `status` service.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quadrig::Status/v4")]
#[repr(C)]
pub struct Status {
    /// [`super::Role`] as u32.
    pub role: u32,
    /// One of the `state` constants.
    pub state: u32,
    /// The process id.
    pub pid: u32,
    /// 1 when SCHED_FIFO was obtained.
    pub fifo: u32,
    /// Real-time priority obtained.
    pub priority: u32,
    /// Pinned CPU, -1 if none.
    pub cpu: i32,
    /// Hash of the process's resolved configuration.
    pub config_hash: u64,
    /// Cycles done so far.
    pub cycles: u64,
    /// Sequence number of this status message.
    pub seq: u64,
    /// [`crate::nonce::RunNonce::status_tag`] of the process's nonce (0: none).
    pub run_tag: u64,
    /// Deadline misses so far (its timing summary's count), in the heartbeat.
    pub misses: u64,
    /// The [`quadrig_msg::ABI_VERSION`] the process was built with: the starter refuses a
    /// process of another version at READY, naming both. (This type's layout is frozen
    /// from v4 on, so that the check always reaches the starter.)
    pub abi: u32,
    /// Always 0.
    pub _pad: u32,
}

/// A command of the starter on the `command` service.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quadrig::Command/v2")]
#[repr(C)]
pub struct Command {
    /// One of the `command` constants.
    pub kind: u32,
    /// [`super::Mode`] as u32.
    pub mode: u32,
    /// Start epoch, CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// The configuration hash everyone agreed on.
    pub config_hash: u64,
    /// Controller phase within the period, ns.
    pub phase_c_ns: u64,
    /// Mixer phase within the period, ns.
    pub phase_m_ns: u64,
    /// Sequence number of this command.
    pub seq: u64,
    /// The run's nonce ([`crate::nonce::RunNonce::wire`], 0: none); a process ignores a
    /// command whose nonce is not its own.
    pub nonce: u64,
}

/// [`Status::state`] values.
pub mod state {
    /// Ports open, waiting for START.
    pub const READY: u32 = 1;
    /// START accepted.
    pub const ARMED: u32 = 2;
    /// Flight done, logs written.
    pub const DONE: u32 = 3;
    /// The process stopped on an error or a termination request (logs written).
    pub const FAILED: u32 = 4;
    /// In flight: the heartbeat, with [`super::Status::cycles`] the cycle counter. Sent at
    /// most every [`super::HEARTBEAT_NS`], from the cycle loop and from its waits.
    pub const FLYING: u32 = 5;
    /// The cycle loop is over; the process is writing its outputs (no more heartbeats;
    /// `DONE` or `FAILED` follows).
    pub const WRITING: u32 = 6;
}

/// The shortest interval between two heartbeats of a process, ns (10 ms).
pub const HEARTBEAT_NS: u64 = 10_000_000;

/// [`Command::kind`] values.
pub mod command {
    /// Fly from `t0`.
    pub const START: u32 = 1;
    /// Exit now (after DONE, or to abort).
    pub const STOP: u32 = 2;
    /// Do not fly (hash mismatch or another process failed); exit.
    pub const ABORT: u32 = 3;
}

const _: () = assert!(core::mem::size_of::<Status>() == 72);
const _: () = assert!(core::mem::size_of::<Command>() == 56);
