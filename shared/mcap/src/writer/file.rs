//! The file: its header, schemas, channels and metadata; the chunks as they come; the
//! summary and the footer. [`RunFile`] is one in a run directory.

use super::channels::{
    channel_record, channels, id, schema_record, schemas, ChannelRec, SchemaRec,
};
use super::chunk::BuiltChunk;
use super::error::WriteError;
use crate::records::{op, string_map, Put, FILE, MAGIC};
use quadrig::config::RunConfig;
use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// A byte sink that knows its position.
struct Sink<W: Write> {
    w: W,
    pos: u64,
}

impl<W: Write> Sink<W> {
    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.pos += b.len() as u64;
        self.w.write_all(b)
    }
}

/// A recording being written into `W`: the data section as chunks come, then the summary.
pub(crate) struct FileWriter<W: Write> {
    s: Sink<W>,
    schemas: Vec<SchemaRec>,
    channels: Vec<ChannelRec>,
    meta_offset: u64,
    meta_len: u64,
    chunks: u32,
    /// Earliest and latest log time of the messages written.
    times: Option<(u64, u64)>,
    /// Messages per channel id.
    counts: [u64; id::COUNT + 1],
}

impl<W: Write> FileWriter<W> {
    /// Starts a recording of a flight of `cfg` in `w`, with the `/timing/*` channels if
    /// `timing`: writes the magic, the header, the schemas, the channels and the `quadrig`
    /// metadata record.
    pub(crate) fn new(w: W, cfg: &RunConfig, timing: bool) -> std::io::Result<Self> {
        let mut s = Sink { w, pos: 0 };
        let schemas = schemas();
        let channels = channels(timing);
        s.put(MAGIC)?;
        let mut b = Vec::with_capacity(64 << 10);
        let at = b.open(op::HEADER);
        b.string("");
        // The library: the rig's name and the workspace version (every crate shares it).
        b.string(concat!("quadrig-rig ", env!("CARGO_PKG_VERSION")));
        b.close(at);
        for x in &schemas {
            schema_record(&mut b, x);
        }
        for c in &channels {
            channel_record(&mut b, c);
        }
        let mut meta = BTreeMap::new();
        meta.insert("rate_hz".to_string(), format!("{:?}", cfg.sim.rate_hz));
        meta.insert("period_s".to_string(), format!("{:?}", cfg.sim.period()));
        meta.insert("scenario".to_string(), cfg.scenario.name.clone());
        meta.insert("controller".to_string(), cfg.controller.label().into());
        meta.insert("airframe".to_string(), cfg.airframe.preset.clone());
        meta.insert("config.toml".to_string(), cfg.to_toml());
        let meta_at = b.len();
        let at = b.open(op::METADATA);
        b.string("quadrig");
        string_map(&mut b, &meta);
        b.close(at);
        let meta_offset = s.pos + meta_at as u64;
        let meta_len = (b.len() - meta_at) as u64;
        s.put(&b)?;
        Ok(Self {
            s,
            schemas,
            channels,
            meta_offset,
            meta_len,
            chunks: 0,
            times: None,
            counts: [0; id::COUNT + 1],
        })
    }

    /// Writes one chunk record (no message indexes: see [`FileWriter::finish`]).
    pub(crate) fn chunk(&mut self, c: &BuiltChunk) -> std::io::Result<()> {
        let s = &mut self.s;
        let mut h = Vec::with_capacity(64);
        let at = h.open(op::CHUNK);
        h.u64(c.start);
        h.u64(c.end);
        h.u64(c.uncompressed_size);
        h.u32(c.uncompressed_crc);
        h.string(c.compression.mcap_name());
        h.u64(c.compressed.len() as u64);
        let len = (h.len() - at - 9 + c.compressed.len()) as u64;
        h[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
        s.put(&h)?;
        s.put(&c.compressed)?;
        for (n, k) in self.counts.iter_mut().zip(&c.counts) {
            *n += k;
        }
        if c.counts.iter().any(|&k| k > 0) {
            let (a, b) = self.times.unwrap_or((c.start, c.end));
            self.times = Some((a.min(c.start), b.max(c.end)));
        }
        self.chunks += 1;
        Ok(())
    }

    /// Counts a chunk already in the file (a recording resumed): its messages per
    /// channel, from its decompressed `records`, and their time range `start..=end`.
    pub(crate) fn count(&mut self, start: u64, end: u64, records: &[u8]) {
        let mut any = false;
        for (o, body) in crate::records::records(records).map_while(Result::ok) {
            if o == op::MESSAGE && body.len() >= 2 {
                let ch = u16::from_le_bytes([body[0], body[1]]) as usize;
                if let Some(n) = self.counts.get_mut(ch) {
                    *n += 1;
                    any = true;
                }
            }
        }
        if any {
            let (a, b) = self.times.unwrap_or((start, end));
            self.times = Some((a.min(start), b.max(end)));
        }
        self.chunks += 1;
    }

    /// The same recording, its bytes from `pos` on going into `w` (a file reopened at its
    /// end).
    fn into_sink<V: Write>(self, w: V, pos: u64) -> FileWriter<V> {
        FileWriter {
            s: Sink { w, pos },
            schemas: self.schemas,
            channels: self.channels,
            meta_offset: self.meta_offset,
            meta_len: self.meta_len,
            chunks: self.chunks,
            times: self.times,
            counts: self.counts,
        }
    }

    /// Hands what is buffered to the sink.
    pub(crate) fn flush(&mut self) -> std::io::Result<()> {
        self.s.w.flush()
    }

    /// Ends the data section, writes the summary (schemas, channels, statistics, metadata
    /// index), the summary offsets and the footer, and gives back `W`, flushed.
    ///
    /// There are no message indexes and no chunk indexes (both optional in MCAP): they
    /// would be 16 uncompressed bytes per message, a fifth of the file. Readers then read
    /// the chunks in order: PyPI `mcap`'s seeking reader falls back to its stream reader
    /// when the summary has no chunk index, Foxglove to its unindexed loader. (Chunk
    /// indexes without message indexes would not do: Foxglove's indexed reader refuses
    /// them, and PyPI `mcap` before 1.4 yields no message from them.)
    pub(crate) fn finish(mut self) -> std::io::Result<W> {
        let mut b = Vec::new();
        let at = b.open(op::DATA_END);
        b.u32(0); // the data section's CRC is not computed (each chunk has its own)
        b.close(at);
        self.s.put(&b)?;
        let summary_start = self.s.pos;
        let mut sm = Vec::with_capacity(64 << 10);
        let mut groups = Vec::new();
        let mut group = |sm: &Vec<u8>, opcode: u8, from: usize| {
            groups.push((
                opcode,
                summary_start + from as u64,
                (sm.len() - from) as u64,
            ));
        };
        let from = sm.len();
        for x in &self.schemas {
            schema_record(&mut sm, x);
        }
        group(&sm, op::SCHEMA, from);
        let from = sm.len();
        for c in &self.channels {
            channel_record(&mut sm, c);
        }
        group(&sm, op::CHANNEL, from);
        let from = sm.len();
        let at = sm.open(op::STATISTICS);
        sm.u64(self.counts.iter().sum());
        sm.u16(self.schemas.len() as u16);
        sm.u32(self.channels.len() as u32);
        sm.u32(0); // attachments
        sm.u32(1); // metadata
        sm.u32(self.chunks);
        let (t0, t1) = self.times.unwrap_or((0, 0));
        sm.u64(t0);
        sm.u64(t1);
        let used = || (0u16..).zip(self.counts).filter(|&(_, k)| k > 0);
        sm.u32((used().count() * 10) as u32);
        for (ch, k) in used() {
            sm.u16(ch);
            sm.u64(k);
        }
        sm.close(at);
        group(&sm, op::STATISTICS, from);
        let from = sm.len();
        let at = sm.open(op::METADATA_INDEX);
        sm.u64(self.meta_offset);
        sm.u64(self.meta_len);
        sm.string("quadrig");
        sm.close(at);
        group(&sm, op::METADATA_INDEX, from);
        let summary_offset_start = summary_start + sm.len() as u64;
        for (opcode, start, length) in groups {
            let at = sm.open(op::SUMMARY_OFFSET);
            sm.push(opcode);
            sm.u64(start);
            sm.u64(length);
            sm.close(at);
        }
        // The footer's CRC covers the summary through the footer's own summary offset
        // field, its opcode and length included, so the length goes in first (it is fixed).
        sm.push(op::FOOTER);
        sm.u64(8 + 8 + 4);
        sm.u64(summary_start);
        sm.u64(summary_offset_start);
        let crc = crc32fast::hash(&sm);
        sm.u32(crc);
        sm.extend_from_slice(MAGIC);
        self.s.put(&sm)?;
        let mut w = self.s.w;
        w.flush()?;
        Ok(w)
    }
}

impl FileWriter<Vec<u8>> {
    /// The bytes written so far.
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.s.w
    }
}

/// `dir/flight.mcap` being written: as `flight.mcap.tmp`, renamed into place when whole.
pub(crate) struct RunFile {
    tmp: PathBuf,
    path: PathBuf,
    file: FileWriter<BufWriter<std::fs::File>>,
}

impl RunFile {
    /// Creates `dir/flight.mcap.tmp` and starts the recording of a flight of `cfg` in it
    /// ([`FileWriter::new`]).
    pub(crate) fn create(dir: &Path, cfg: &RunConfig, timing: bool) -> Result<Self, WriteError> {
        let path = dir.join(FILE);
        let tmp = path.with_extension("mcap.tmp");
        let f = std::fs::File::create(&tmp).map_err(|source| WriteError::Create {
            path: tmp.clone(),
            source,
        })?;
        let w = BufWriter::with_capacity(64 << 10, f);
        match FileWriter::new(w, cfg, timing) {
            Ok(file) => Ok(Self { tmp, path, file }),
            Err(source) => Err(WriteError::Io { path: tmp, source }),
        }
    }

    /// Goes on writing `dir/flight.mcap.tmp`, `len` bytes long, whose records so far `w`
    /// holds the state of (a recording cut short, resumed).
    pub(crate) fn append(dir: &Path, w: FileWriter<Vec<u8>>, len: u64) -> Result<Self, WriteError> {
        let path = dir.join(FILE);
        let tmp = path.with_extension("mcap.tmp");
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&tmp)
            .map_err(|source| WriteError::Create {
                path: tmp.clone(),
                source,
            })?;
        let file = w.into_sink(BufWriter::with_capacity(64 << 10, f), len);
        Ok(Self { tmp, path, file })
    }

    /// Writes one chunk record, whole, into the file (flushed: a kill of this process
    /// after it returns leaves the chunk in the file).
    pub(crate) fn chunk(&mut self, c: &BuiltChunk) -> Result<(), WriteError> {
        self.file
            .chunk(c)
            .and_then(|()| self.file.flush())
            .map_err(|source| WriteError::Io {
                path: self.tmp.clone(),
                source,
            })
    }

    /// Writes the summary and the footer, closes the file and renames it into place.
    pub(crate) fn finish(self) -> Result<(), WriteError> {
        let Self { tmp, path, file } = self;
        match file.finish() {
            Ok(w) => drop(w),
            Err(source) => return Err(WriteError::Io { path: tmp, source }),
        }
        std::fs::rename(&tmp, &path).map_err(|source| WriteError::Rename { path, source })
    }
}
