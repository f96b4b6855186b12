//! The host the rig runs on: what limits its real-time behaviour, read from the real
//! system and judged, and the host probe.
//!
//! - [`parse`]: pure parsers of /proc and /sys contents;
//! - [`facts`]: reading the system into [`facts::HostFacts`] (never fails: unknown is
//!   `None`);
//! - [`verdict`]: the findings (ok, warn, info, with advice) from the facts, pure;
//! - [`probe`]: the host probe as `rig probe` and `rig doctor` run it.
//!
//! `rig doctor` and `rig probe` are the subcommands on top of it.

pub mod facts;
pub mod parse;
pub mod probe;
pub mod verdict;
