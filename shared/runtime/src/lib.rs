//! The process side of the rig: everything that reads a clock, opens a service or sets up
//! scheduling. The pure nodes ([`quadrig::node`]) know nothing of it.
//!
//! - [`clock`]: CLOCK_MONOTONIC stamps and absolute-deadline sleeps (EINTR is a wake-up);
//! - [`signals`]: the SIGTERM/SIGINT termination flag every loop polls;
//! - [`sched`]: SCHED_FIFO with fallback, `mlockall`, CPU pinning, timer slack;
//! - [`timing`]: HDR histograms that never allocate while recording, `.hgrm` text;
//! - [`hygiene`]: what a loop did besides its work: allocations (a counting global
//!   allocator), page faults and context switches;
//! - [`ipc`]: iceoryx2 service names and QoS, dead-node cleanup;
//! - [`handshake`]: READY / START(t0, hash) / DONE / STOP between processes and starter;
//! - [`nonce`]: the per-run nonce those commands carry, and the tag statuses echo;
//! - [`log`]: the per-process cycle log's CSV form (its record is
//!   [`quadrig_msg::CycleRecord`]);
//! - [`cycle_file`]: the cycle log in a memory-mapped file that survives a kill, and its
//!   reader (recovery);
//! - [`probe`]: the host probe, a cyclictest-like plain SCHED_FIFO loop the rig is judged against;
//! - [`cycle`]: the per-cycle bookkeeping, pure: STALE/LOST/MISSED, overruns, skipped
//!   slots, loss counts, the lockstep wait decision;
//! - [`shell`]: the cycle loops of the three processes in the three modes;
//! - [`foreign`]: the relay to an outside controller in any language;
//! - [`args`]: the command-line flags every rig process takes, and the shell options they
//!   resolve to.
//!
//! The plant backends over a link (PX4, ArduPilot, native) are the separate
//! `quadrig-bridge` crate, which only the plant process links.

pub mod args;
pub mod clock;
pub mod cycle;
pub mod cycle_file;
pub mod foreign;
pub mod handshake;
pub mod hygiene;
pub mod ipc;
pub mod log;
pub mod nonce;
pub mod probe;
pub mod sched;
pub mod shell;
pub mod signals;
pub mod timing;

use serde::{Deserialize, Serialize};

/// The three processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum Role {
    /// plant-proc.
    Plant = 0,
    /// ctrl-proc.
    Ctrl = 1,
    /// mixer-proc.
    Mixer = 2,
}

impl Role {
    /// All three, in chain order.
    pub const ALL: [Role; 3] = [Role::Plant, Role::Ctrl, Role::Mixer];

    /// `plant`, `ctrl` or `mixer`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Ctrl => "ctrl",
            Role::Mixer => "mixer",
        }
    }

    /// The executable's name.
    pub fn binary(self) -> &'static str {
        match self {
            Role::Plant => "plant-proc",
            Role::Ctrl => "ctrl-proc",
            Role::Mixer => "mixer-proc",
        }
    }

    /// From [`Role`] as u32.
    pub fn from_u32(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| *r as u32 == v)
    }
}

/// How the three processes are scheduled (docs/design.md, timing model).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum Mode {
    /// Time-triggered phases on the wall clock.
    #[default]
    Realtime = 0,
    /// Each process waits for its upstream sample; deterministic, as fast as possible.
    Lockstep = 1,
    /// The plant on its timer; controller and mixer woken by events.
    Event = 2,
}

impl Mode {
    /// `realtime`, `lockstep` or `event`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
            Mode::Event => "event",
        }
    }

    /// Parses a mode name.
    pub fn parse(s: &str) -> Option<Self> {
        [Mode::Realtime, Mode::Lockstep, Mode::Event]
            .into_iter()
            .find(|m| m.name() == s)
    }

    /// From [`Mode`] as u32.
    pub fn from_u32(v: u32) -> Option<Self> {
        [Mode::Realtime, Mode::Lockstep, Mode::Event]
            .into_iter()
            .find(|m| *m as u32 == v)
    }
}
