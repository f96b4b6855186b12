//! The recording thread of a simulator flight.

use super::chunk::{chunks_from, period_ns, pose_due, row_chunk, BuiltChunk, CYCLES_PER_CHUNK};
use super::compress::Compression;
use super::error::WriteError;
use super::file::RunFile;
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;
use rayon::prelude::*;
use std::path::Path;

/// Records a simulator flight while it flies: a thread builds, compresses and writes each
/// completed block of [`CYCLES_PER_CHUNK`] rows ([`Streamer::push`]) to the run
/// directory's `flight.mcap.tmp`, so that only the last, partial chunk and the summary are
/// left for [`Streamer::finish`]. The file is byte for byte the one [`crate::write`] makes.
pub struct Streamer {
    cfg: RunConfig,
    compression: Compression,
    tx: Option<std::sync::mpsc::Sender<Vec<TelemetryRow>>>,
    back: std::sync::mpsc::Receiver<Vec<TelemetryRow>>,
    worker: Option<std::thread::JoinHandle<Result<RunFile, WriteError>>>,
    /// The rows handed over.
    pub(super) rows: usize,
}

impl Streamer {
    /// Starts recording a flight of `cfg` (the simulator: no process logs) into `dir`.
    pub fn start(
        dir: &Path,
        cfg: &RunConfig,
        compression: Compression,
    ) -> Result<Self, WriteError> {
        let pn = period_ns(cfg);
        let mut file = RunFile::create(dir, cfg, false)?;
        let (tx, rx) = std::sync::mpsc::channel::<Vec<TelemetryRow>>();
        let (back_tx, back) = std::sync::mpsc::channel();
        let worker = std::thread::Builder::new()
            .name("mcap-chunks".into())
            .spawn(move || -> Result<RunFile, WriteError> {
                let (mut r0, mut pose_seq) = (0, 0u32);
                let mut raws: Vec<Vec<u8>> = Vec::new();
                // The blocks waiting are built at once, in parallel (zstd's optimal parser
                // is slower than the flight), and written in order.
                while let Ok(first) = rx.recv() {
                    let blocks: Vec<_> = std::iter::once(first).chain(rx.try_iter()).collect();
                    let starts: Vec<(usize, u32)> = blocks
                        .iter()
                        .map(|b| {
                            let at = (r0, pose_seq);
                            r0 += b.len();
                            pose_seq += b.iter().filter(|r| pose_due(r, pn)).count() as u32;
                            at
                        })
                        .collect();
                    if raws.len() < blocks.len() {
                        raws.resize_with(blocks.len(), Vec::new);
                    }
                    let built = blocks
                        .par_iter()
                        .zip(&starts)
                        .zip(&mut raws[..blocks.len()])
                        .map(|((b, &(r0, seq)), raw)| {
                            let (c, r) = row_chunk(
                                b,
                                r0,
                                None,
                                (pn, compression),
                                seq,
                                std::mem::take(raw),
                            )?;
                            *raw = r;
                            Ok(c)
                        })
                        .collect::<Result<Vec<BuiltChunk>, WriteError>>()?;
                    for c in &built {
                        file.chunk(c)?;
                    }
                    for b in blocks {
                        let _ = back_tx.send(b);
                    }
                }
                Ok(file)
            })
            .map_err(WriteError::Thread)?;
        Ok(Self {
            cfg: cfg.clone(),
            compression,
            tx: Some(tx),
            back,
            worker: Some(worker),
            rows: 0,
        })
    }

    /// Hands over the next block of exactly [`CYCLES_PER_CHUNK`] rows (copied; the copies'
    /// buffers are recycled).
    pub fn push(&mut self, block: &[TelemetryRow]) {
        debug_assert_eq!(block.len(), CYCLES_PER_CHUNK);
        let Some(tx) = &self.tx else { return };
        let mut v = self
            .back
            .try_recv()
            .unwrap_or_else(|_| Vec::with_capacity(CYCLES_PER_CHUNK));
        v.clear();
        v.extend_from_slice(block);
        if tx.send(v).is_ok() {
            self.rows += block.len();
        } else {
            // The thread stopped on an error; `finish` reports it.
            self.tx = None;
        }
    }

    /// Finishes the file with the flight's `rows` (those it was given first): builds the
    /// chunks of the rows not handed over and the last chunk while the thread finishes its
    /// backlog, then writes them, the summary and the footer, and renames the file into
    /// place as `flight.mcap`.
    pub fn finish(mut self, rows: &[TelemetryRow]) -> Result<(), WriteError> {
        let done = self.rows.min(rows.len());
        let chunks = chunks_from(&self.cfg, rows, None, self.compression, done);
        drop(self.tx.take());
        let w = self.worker.take().expect("joined once");
        let mut file = w.join().map_err(|_| WriteError::Panicked)??;
        for c in &chunks? {
            file.chunk(c)?;
        }
        file.finish()
    }
}
