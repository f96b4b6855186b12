//! The per-cycle record of a process's cycle log: what one process did in one cycle, as a
//! plain byte record (the process side writes it to its cycle file by copying its bytes),
//! and the sizes a flight's memory budget counts.

use crate::topic::{ControlCmd, MotorCmd, PlantState, Topic};
use crate::Header;
use core::mem::size_of;

/// What one process did in one cycle (slot `k` of the schedule).
///
/// `#[repr(C)]` and [`bytemuck::Pod`] (integers, byte flags and the message; no padding,
/// checked at compile time per topic type), so a record is written to its cycle file by
/// copying its bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C)]
pub struct CycleRecord<M> {
    /// When the cycle should have started, CLOCK_MONOTONIC ns (in lockstep and for
    /// event-woken stages: the upstream publish stamp).
    pub deadline_ns: u64,
    /// When the process woke, ns.
    pub wake_ns: u64,
    /// When its work ended (after publishing), ns.
    pub end_ns: u64,
    /// The input's header (zero if none).
    pub input: Header,
    /// The input's [`crate::digest::fnv`] hash, to compare with the sender's message of the
    /// same sequence number (0 if none).
    pub input_fnv: u64,
    /// Shell flags of the cycle ([`crate::flags`]: STALE, LOST, MISSED).
    pub flags: u32,
    /// iceoryx2 publish cost (loan, write, send), ns.
    pub publish_ns: u32,
    /// iceoryx2 receive cost (draining the subscriber), ns.
    pub receive_ns: u32,
    /// Input samples lost this cycle (gaps and superseded samples; not in the CSV).
    pub lost: u32,
    /// 1: the process ran this cycle (0: skipped after an overrun, or never reached).
    pub present: u8,
    /// 1: it published a new message this cycle (0: the input was stale; `msg` is held).
    pub published: u8,
    /// 1: the work ended after the next period's start.
    pub overrun: u8,
    /// Padding, always zero.
    pub _pad: [u8; 5],
    /// The message in effect: the one published, or the held one.
    pub msg: M,
}

/// Bytes of a [`CycleRecord`] before its message.
pub const RECORD_FIXED_BYTES: usize = 80;

impl<M> CycleRecord<M> {
    /// The process ran this cycle.
    #[inline]
    pub fn is_present(&self) -> bool {
        self.present != 0
    }

    /// It published a new message this cycle.
    #[inline]
    pub fn is_published(&self) -> bool {
        self.published != 0
    }

    /// The work overran the period.
    #[inline]
    pub fn is_overrun(&self) -> bool {
        self.overrun != 0
    }
}

/// Bytes of the completion marker that follows each record in a cycle-log slot (the
/// process side stores it last, with release ordering).
pub const SLOT_MARKER_BYTES: usize = 8;

/// Bytes of one cycle-log slot of topic `M`: its record and the completion marker.
pub const fn slot_bytes<M: Topic>() -> usize {
    size_of::<CycleRecord<M>>() + SLOT_MARKER_BYTES
}

/// An upper bound of the bytes of one timing histogram of the process side (HDR, 1 ns to
/// 10 s, 3 significant digits); the process side asserts it in a test.
pub const HISTOGRAM_BYTES: usize = 256 * 1024;

/// Timing histograms each process of the process side allocates.
pub const HISTOGRAMS_PER_PROCESS: usize = 7;

// No padding: each record is exactly its fields (the message is 8-aligned and a multiple
// of 8 bytes, after 80 bytes of integers).
macro_rules! no_padding {
    ($($t:ty),*) => {$(
        const _: () = assert!(size_of::<CycleRecord<$t>>() == RECORD_FIXED_BYTES + size_of::<$t>());
        const _: () = assert!(core::mem::align_of::<CycleRecord<$t>>() == 8);
    )*};
}
no_padding!(PlantState, ControlCmd, MotorCmd);

// SAFETY: `CycleRecord<M>` is `#[repr(C)]` over integers, byte arrays and `M: Pod`, so
// every bit pattern is valid and all-zero is a valid value; `Topic` is sealed to the three
// types above, for each of which it is asserted that the record has no padding bytes.
unsafe impl<M: Topic> bytemuck::Zeroable for CycleRecord<M> {}
// SAFETY: as above; `M: Pod` makes the record `Copy + 'static`.
unsafe impl<M: Topic> bytemuck::Pod for CycleRecord<M> {}
