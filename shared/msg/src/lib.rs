//! quadrig-msg: the messages of the quadrig rig, what an outside program depends on to
//! speak to it (a controller of its own, a logger, a bridge).
//!
//! - [`topic`]: the three `#[repr(C)]` topic types, [`PlantState`], [`ControlCmd`] and
//!   [`MotorCmd`], each with a [`Header`], and [`Topic`], what the rig knows of each (names,
//!   bytes, its payload as floats);
//! - [`flags`]: the bits of their `flags` words;
//! - [`record`]: [`CycleRecord`], what one process did in one cycle, and the sizes a
//!   flight's memory budget counts;
//! - [`digest`]: FNV-1a digests of the messages sent and received.
//!
//! With the `zero-copy` feature the topic types derive iceoryx2's `ZeroCopySend`, and
//! [`Topic`] requires it; without it the crate depends on nothing but `bytemuck`.

pub mod digest;
pub mod flags;
pub mod foreign;
pub mod record;
pub mod topic;

/// The version of the rig's shared-memory ABI: the layouts of the topic types, of
/// [`foreign`]'s relay types, and the meaning of their fields and flags. A process announces
/// it at the handshake (the status `abi` field, or [`foreign::ForeignHello::abi`]), and the
/// starter refuses one of another version, naming both. Bumped with every layout change.
pub const ABI_VERSION: u32 = 1;

pub use digest::{fnv, Digest};
pub use record::CycleRecord;
pub use topic::{ControlCmd, Header, MotorCmd, PlantState, Topic};
