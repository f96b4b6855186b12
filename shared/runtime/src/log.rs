//! The per-process cycle log: one record per cycle. During the flight it lives in the
//! process's memory-mapped cycle file ([`crate::cycle_file`]), which survives a kill; after
//! the loop the process also writes it as CSV. It is the authoritative record of a
//! process; the launcher merges the three by cycle.

use super::wire::Wire;
use quadrig::msg::{ControlCmd, Header, MotorCmd, PlantState};
use std::fmt::Write as _;
use std::io::{BufRead, Write as _};
use std::path::Path;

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
    /// The input's [`crate::wire::fnv`] hash, to compare with the sender's message of the
    /// same sequence number (0 if none).
    pub input_fnv: u64,
    /// Shell flags of the cycle ([`quadrig::msg::flags`]: STALE, LOST, MISSED).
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

mod sealed {
    pub trait Sealed {}
}

/// A topic type a cycle log holds: its [`CycleRecord`] has no padding, checked at compile
/// time for each implementation. Sealed: implemented for the three topic types only.
pub trait Logged: bytemuck::Pod + sealed::Sealed {
    /// The type name in a cycle file's header (the iceoryx2 type name, with its version).
    const TYPE_NAME: &'static str;
}

macro_rules! logged {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        impl sealed::Sealed for $t {}
        impl Logged for $t {
            const TYPE_NAME: &'static str = $name;
        }
        // No padding: the record is exactly its fields (the message is 8-aligned and a
        // multiple of 8 bytes, after 80 bytes of integers).
        const _: () = assert!(
            core::mem::size_of::<CycleRecord<$t>>()
                == RECORD_FIXED_BYTES + core::mem::size_of::<$t>()
        );
        const _: () = assert!(core::mem::align_of::<CycleRecord<$t>>() == 8);
    )*};
}

logged!(
    PlantState => "quadrig::PlantState/v1",
    ControlCmd => "quadrig::ControlCmd/v1",
    MotorCmd => "quadrig::MotorCmd/v1",
);

// SAFETY: `CycleRecord<M>` is `#[repr(C)]` over integers, byte arrays and `M: Pod`, so
// every bit pattern is valid and all-zero is a valid value; `Logged` is sealed and each of
// its implementations asserts above that the record has no padding bytes.
unsafe impl<M: Logged> bytemuck::Zeroable for CycleRecord<M> {}
// SAFETY: as above; `M: Pod` makes the record `Copy + 'static`.
unsafe impl<M: Logged> bytemuck::Pod for CycleRecord<M> {}

// The core's memory budget (`RunConfig::memory`) counts a record as its message plus
// `LOG_RECORD_OVERHEAD`: keep that an upper bound.
const _: () = {
    use core::mem::size_of;
    use quadrig::config::LOG_RECORD_OVERHEAD;
    use quadrig::msg::{ControlCmd, MotorCmd, PlantState};
    // A slot of the cycle file is the record and its 8-byte completion marker.
    const M: usize = crate::cycle_file::MARKER_BYTES;
    assert!(
        size_of::<CycleRecord<PlantState>>() + M <= LOG_RECORD_OVERHEAD + size_of::<PlantState>()
    );
    assert!(
        size_of::<CycleRecord<ControlCmd>>() + M <= LOG_RECORD_OVERHEAD + size_of::<ControlCmd>()
    );
    assert!(size_of::<CycleRecord<MotorCmd>>() + M <= LOG_RECORD_OVERHEAD + size_of::<MotorCmd>());
};

/// Reading a cycle log failed.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line did not parse.
    #[error("{path}:{line}: {what}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        what: String,
    },
}

const FIXED: &str = "cycle,present,published,flags,overrun,deadline_ns,wake_ns,end_ns,\
in_seq,in_tick,in_t_ns,publish_ns,receive_ns,seq,tick,t_ns,msg_flags,in_fnv";

/// The CSV header of a log of `M`.
pub fn header<M: Wire>() -> String {
    format!("{FIXED},{}", M::FLOAT_NAMES)
}

/// Writes a log as CSV (floats in shortest round-trip form, so they read back bit-exact).
pub fn write<M: Wire>(path: &Path, records: &[CycleRecord<M>]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    writeln!(w, "{}", header::<M>())?;
    let mut line = String::with_capacity(1024);
    for (k, r) in records.iter().enumerate() {
        line.clear();
        let h = r.msg.header();
        let _ = write!(
            line,
            "{k},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.present,
            r.published,
            r.flags,
            r.overrun,
            r.deadline_ns,
            r.wake_ns,
            r.end_ns,
            r.input.seq,
            r.input.tick,
            r.input.t_ns,
            r.publish_ns,
            r.receive_ns,
            h.seq,
            h.tick,
            h.t_ns,
            r.msg.flags(),
            r.input_fnv
        );
        for v in r.msg.floats() {
            let _ = write!(line, ",{v:?}");
        }
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    w.flush()?;
    drop(w);
    std::fs::rename(&tmp, path)
}

/// Reads a log written by [`write`].
pub fn read<M: Wire>(path: &Path) -> Result<Vec<CycleRecord<M>>, LogReadError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| LogReadError::Io {
        path: p.clone(),
        source,
    })?;
    parse(&p, std::io::BufReader::new(f))
}

/// Parses the text of a log written by [`write`] (named `p` in errors). Any text gives a
/// log or an error, never a panic.
pub fn parse<M: Wire>(p: &str, text: impl BufRead) -> Result<Vec<CycleRecord<M>>, LogReadError> {
    let p = p.to_string();
    let io = |source| LogReadError::Io {
        path: p.clone(),
        source,
    };
    let want = header::<M>();
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.map_err(io)?;
        let perr = |what: String| LogReadError::Parse {
            path: p.clone(),
            line: n + 1,
            what,
        };
        if n == 0 {
            if line != want {
                return Err(perr("unexpected header (not a log of this topic)".into()));
            }
            continue;
        }
        let cols: Vec<&str> = line.split(',').collect();
        if cols.len() < 18 {
            return Err(perr(format!(
                "expected at least 18 columns, got {}",
                cols.len()
            )));
        }
        let u = |i: usize| -> Result<u64, LogReadError> {
            cols[i]
                .parse()
                .map_err(|_| perr(format!("column {}: bad integer `{}`", i + 1, cols[i])))
        };
        let mut floats = Vec::with_capacity(cols.len() - 18);
        for (i, c) in cols[18..].iter().enumerate() {
            floats.push(
                c.parse::<f64>()
                    .map_err(|_| perr(format!("column {}: bad float `{c}`", i + 19)))?,
            );
        }
        let header = Header {
            seq: u(13)?,
            tick: u(14)?,
            t_ns: u(15)?,
        };
        let msg = M::from_parts(header, &floats, u(16)? as u32)
            .ok_or_else(|| perr("wrong number of message fields".into()))?;
        let flag = |i: usize| -> Result<u8, LogReadError> { Ok(u8::from(u(i)? != 0)) };
        out.push(CycleRecord {
            present: flag(1)?,
            published: flag(2)?,
            flags: u(3)? as u32,
            overrun: flag(4)?,
            deadline_ns: u(5)?,
            wake_ns: u(6)?,
            end_ns: u(7)?,
            input: Header {
                seq: u(8)?,
                tick: u(9)?,
                t_ns: u(10)?,
            },
            input_fnv: u(17)?,
            publish_ns: u(11)? as u32,
            receive_ns: u(12)? as u32,
            lost: 0,
            _pad: [0; 5],
            msg,
        });
    }
    Ok(out)
}
