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
pub mod record;
pub mod topic;

pub use digest::{fnv, Digest};
pub use record::CycleRecord;
pub use topic::{ControlCmd, Header, MotorCmd, PlantState, Topic};
