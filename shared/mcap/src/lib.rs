//! `flight.mcap`: every flight of the rig as an MCAP recording. For `rig run` the launcher
//! writes it after the flight from the merged telemetry and the three processes' own cycle
//! logs ([`write`] with [`ProcLogs`]); for the in-process simulator a thread ([`Streamer`])
//! writes each chunk while the flight goes on and the launcher finishes the file
//! ([`Streamer::finish`]). Nothing here runs in a real-time cycle.
//!
//! The full-rate channels (state, commands, reference, per-process timing) are **CDR**
//! messages ([`cdr`]) with **ros2msg** schemas embedded ([`schema`]; plain little-endian
//! CDR, fixed-size arrays, every field naturally aligned so there is no padding): 8 bytes
//! per f64, bit-exact. The Foxglove channels ([`foxglove`]) and the events (failsafe
//! entries and exits, flag edges, the host verdict) are JSON with JSON Schema. Chunks are
//! LZ4 frames (`lz4_flex`, pure Rust) or zstd frames (`structured-zstd`, [`Compression`]),
//! compressed in parallel with rayon; the records are written here, since the `mcap`
//! crate's writer takes no compressor other than its C-backed zstd and lz4 (its record
//! parser reads the file back, [`read_rows`]). The summary has schemas, channels,
//! statistics and the metadata index, but no chunk or message indexes (optional in MCAP).
//! The writer reads no clock and the chunks are cut at fixed cycle counts
//! ([`CYCLES_PER_CHUNK`]), so two identical flights give byte-identical files whatever the
//! number of threads.
//!
//! Log time of every message is the rig's clock: tick x period, in ns. Publish time is the
//! same in the simulator; in `rig run` it is the sending process's own CLOCK_MONOTONIC
//! publish stamp.
//!
//! The modules, each one job:
//!
//! - [`schema`]: the topic names, the ros2msg definitions and their JSON Schemas;
//! - [`cdr`]: the messages of the full-rate channels and their CDR encoding;
//! - [`foxglove`]: the Foxglove JSON types (frame transform, pose, scene) and schemas;
//! - `events`: the `/events` channel, derived from the flags of the logs;
//! - [`logs`]: the processes' own cycle logs a `rig run` recording carries;
//! - `writer`: records, chunks, compression, the streaming thread, the file;
//! - `reader`: the telemetry rows read back from a file.

mod events;
mod reader;
mod records;
mod writer;

pub mod cdr;
pub mod foxglove;
pub mod logs;
pub mod schema;

pub use logs::{failsafe_events, ProcLogs};
pub use reader::{read_rows, Malformed, ReadError};
pub use records::FILE;
pub use writer::{
    finish_cut_short, write, Compression, CompressionParseError, CutShort, RecoverError, Streamer,
    WriteError, CYCLES_PER_CHUNK,
};
