//! The per-process cycle log: one record per cycle. During the flight it lives in the
//! process's memory-mapped cycle file ([`crate::cycle_file`]), which survives a kill; after
//! the loop the process also writes it as CSV. It is the authoritative record of a
//! process; the launcher merges the three by cycle.

use quadrig_msg::{CycleRecord, Header, Topic};
use std::fmt::Write as _;
use std::io::{BufRead, Write as _};
use std::path::Path;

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
pub fn header<M: Topic>() -> String {
    format!("{FIXED},{}", M::FLOAT_NAMES)
}

/// Writes a log as CSV (floats in shortest round-trip form, so they read back bit-exact).
pub fn write<M: Topic>(path: &Path, records: &[CycleRecord<M>]) -> std::io::Result<()> {
    let mut w = LogWriter::<M>::create(path)?;
    for (k, r) in (0u64..).zip(records) {
        w.record(k, r)?;
    }
    w.finish()
}

/// A log being written as CSV record by record, as [`write`] writes it: into
/// `<path>.tmp`, renamed into place by [`LogWriter::finish`] (a log cut short never
/// stands at `path`).
pub struct LogWriter<M> {
    tmp: std::path::PathBuf,
    path: std::path::PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    line: String,
    _msg: std::marker::PhantomData<M>,
}

impl<M: Topic> LogWriter<M> {
    /// Starts the log at `path`: its header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let tmp = path.with_extension("tmp");
        let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        writeln!(w, "{}", header::<M>())?;
        Ok(LogWriter {
            tmp,
            path: path.to_path_buf(),
            w,
            line: String::with_capacity(1024),
            _msg: std::marker::PhantomData,
        })
    }

    /// Cycle `k`'s record.
    pub fn record(&mut self, k: u64, r: &CycleRecord<M>) -> std::io::Result<()> {
        let line = &mut self.line;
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
        self.w.write_all(line.as_bytes())
    }

    /// Flushes the log and renames it into place.
    pub fn finish(mut self) -> std::io::Result<()> {
        self.w.flush()?;
        drop(self.w);
        std::fs::rename(&self.tmp, &self.path)
    }
}

/// Reads a log written by [`write`].
pub fn read<M: Topic>(path: &Path) -> Result<Vec<CycleRecord<M>>, LogReadError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| LogReadError::Io {
        path: p.clone(),
        source,
    })?;
    parse(&p, std::io::BufReader::new(f))
}

/// Parses the text of a log written by [`write`] (named `p` in errors). Any text gives a
/// log or an error, never a panic.
pub fn parse<M: Topic>(p: &str, text: impl BufRead) -> Result<Vec<CycleRecord<M>>, LogReadError> {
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
