//! A recording cut short (its writer killed mid-flight: `flight.mcap.tmp` with no summary)
//! made whole: the chunks written whole are kept, a torn last record is cut off, and the
//! closing chunk, the summary and the footer are added from what the kept chunks hold.

use super::chunk::{final_chunk, period_ns};
use super::compress::Compression;
use super::error::WriteError;
use super::file::{FileWriter, RunFile};
use super::tail::Tail;
use crate::reader::{chunk_records, rows_from_bytes, ReadError};
use crate::records::{op, records, FILE};
use quadrig::config::RunConfig;
use std::path::{Path, PathBuf};

/// What [`finish_cut_short`] kept and cut.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CutShort {
    /// Telemetry rows in the chunks kept.
    pub rows: usize,
    /// Chunks kept.
    pub chunks: u32,
    /// Bytes kept of the file cut short.
    pub kept_bytes: u64,
    /// Bytes cut off its end (a record torn by the kill).
    pub cut_bytes: u64,
}

/// Making a recording cut short whole failed.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// There is no recording cut short in the run directory.
    #[error("{} is not there (a whole recording is flight.mcap; nothing to recover)", path.display())]
    NoPartial {
        /// The file looked for.
        path: PathBuf,
    },
    /// Reading the file failed.
    #[error("reading {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start as this configuration's recording would.
    #[error("{} does not start as the recording of this run's config.toml would", path.display())]
    NotThisFlight {
        /// The file.
        path: PathBuf,
    },
    /// A chunk kept could not be read back.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// Writing the rest failed.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Makes `dir/flight.mcap.tmp`, the recording of a flight of `cfg` whose writer was killed,
/// whole as `dir/flight.mcap`: its whole chunks kept, the rest cut, the closing chunk (the
/// path and the events of the rows kept; no host verdict, none was made) and the summary
/// added.
pub fn finish_cut_short(dir: &Path, cfg: &RunConfig) -> Result<CutShort, RecoverError> {
    let tmp = dir.join(FILE).with_extension("mcap.tmp");
    let bytes = match std::fs::read(&tmp) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(RecoverError::NoPartial { path: tmp })
        }
        Err(source) => return Err(RecoverError::Io { path: tmp, source }),
    };
    let io = |source| RecoverError::Io {
        path: tmp.clone(),
        source,
    };
    // The start this writer makes, with the process timing channels or without.
    let start = [true, false].into_iter().find_map(|timing| {
        let w = FileWriter::new(Vec::new(), cfg, timing).ok()?;
        bytes.starts_with(w.bytes()).then_some((timing, w))
    });
    let Some((_, w)) = start else {
        return Err(RecoverError::NotThisFlight { path: tmp });
    };
    let mut end = w.bytes().len();
    let mut chunks = Vec::new();
    for r in records(&bytes[end..]) {
        let Ok((opcode, body)) = r else { break };
        if opcode != op::CHUNK {
            break;
        }
        chunks.push((end, body));
        end += 9 + body.len();
    }
    // The rows of the whole chunks, read as any recording (each chunk's CRC checked).
    let rows = rows_from_bytes(&bytes[..end], &tmp)?;
    let compression = chunks
        .first()
        .and_then(|(_, body)| chunk_compression(body))
        .unwrap_or(Compression::Lz4);
    let pn = period_ns(cfg);
    let mut tail = Tail::new(cfg, pn, false);
    rows.iter().for_each(|r| tail.push(r, None, 0));
    let mut w = w;
    for (_, body) in &chunks {
        let (start, stop, raw) = chunk_records(body).map_err(|source| ReadError::Malformed {
            path: tmp.clone(),
            source,
        })?;
        w.count(start, stop, &raw);
    }
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&tmp)
        .map_err(io)?;
    f.set_len(end as u64).map_err(io)?;
    drop(f);
    let mut file = RunFile::append(dir, w, end as u64)?;
    file.chunk(&final_chunk(cfg, &tail, None, (pn, compression))?)?;
    file.finish()?;
    Ok(CutShort {
        rows: rows.len(),
        chunks: chunks.len() as u32,
        kept_bytes: end as u64,
        cut_bytes: (bytes.len() - end) as u64,
    })
}

/// The compression a chunk record's header names.
fn chunk_compression(body: &[u8]) -> Option<Compression> {
    // start, end, uncompressed size (8 each), CRC (4), then the compression string.
    let at = 28;
    let n = u32::from_le_bytes(body.get(at..at + 4)?.try_into().ok()?) as usize;
    match std::str::from_utf8(body.get(at + 4..at + 4 + n)?).ok()? {
        "lz4" => Some(Compression::Lz4),
        "zstd" => Some(Compression::Zstd(Compression::ZSTD_DEFAULT_LEVEL)),
        _ => None,
    }
}
