//! The recording thread: a flight recorded while it flies, a simulator's or a `rig run`'s.

use super::chunk::{final_chunk, period_ns, row_chunk, BuiltChunk, CYCLES_PER_CHUNK};
use super::compress::Compression;
use super::error::WriteError;
use super::file::RunFile;
use super::tail::Tail;
use crate::logs::ProcLogs;
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::{ControlCmd, CycleRecord, MotorCmd, PlantState};
use rayon::prelude::*;
use std::path::Path;
use std::sync::mpsc::{channel, sync_channel, Receiver, SyncSender};

/// Blocks waiting for the recording thread at most: a flight that hands over rows faster
/// than they are compressed (zstd in lockstep) waits for it, and its memory stays bounded.
pub const QUEUED_BLOCKS: usize = 6;

/// One block of cycles: its rows and, in a `rig run`, the processes' records of them.
#[derive(Default)]
struct Block {
    /// The flight's row index of `rows[0]`.
    r0: usize,
    /// The sequence number of its first pose.
    pose_seq: u32,
    rows: Vec<TelemetryRow>,
    plant: Vec<CycleRecord<PlantState>>,
    ctrl: Vec<CycleRecord<ControlCmd>>,
    mixer: Vec<CycleRecord<MotorCmd>>,
}

impl Block {
    fn with_capacity(n: usize, procs: bool) -> Self {
        let p = if procs { n } else { 0 };
        Block {
            rows: Vec::with_capacity(n),
            plant: Vec::with_capacity(p),
            ctrl: Vec::with_capacity(p),
            mixer: Vec::with_capacity(p),
            ..Block::default()
        }
    }

    fn clear(&mut self, r0: usize, pose_seq: u32) {
        (self.r0, self.pose_seq) = (r0, pose_seq);
        self.rows.clear();
        self.plant.clear();
        self.ctrl.clear();
        self.mixer.clear();
    }

    fn procs(&self, timing: bool) -> Option<ProcLogs<'_>> {
        timing.then(|| ProcLogs {
            plant: &self.plant,
            ctrl: &self.ctrl,
            mixer: &self.mixer,
            verdict: None,
        })
    }
}

/// Records a flight while it flies: rows come one at a time ([`Streamer::push_run`]) or in
/// blocks ([`Streamer::push`]); each completed block of [`CYCLES_PER_CHUNK`] goes to a
/// thread that builds, compresses and writes its chunk to the run directory's
/// `flight.mcap.tmp` (flushed chunk by chunk, so a recording cut short by a kill holds
/// every chunk written whole). [`Streamer::finish`] adds the last, partial chunk, the
/// closing chunk and the summary. What it holds does not grow with the flight: the block
/// being filled, at most [`QUEUED_BLOCKS`] waiting and those being compressed, the
/// closing chunk's [`Tail`]; a flight faster than its compression waits in
/// [`Streamer::push_run`]. The file is byte for byte the one
/// [`crate::write`] makes of the same rows.
pub struct Streamer {
    cfg: RunConfig,
    compression: Compression,
    pn: u64,
    timing: bool,
    tail: Tail,
    block: Block,
    tx: Option<SyncSender<Block>>,
    back: Receiver<Block>,
    worker: Option<std::thread::JoinHandle<Result<RunFile, WriteError>>>,
    /// The rows handed over.
    pub(super) rows: usize,
}

impl Streamer {
    /// Starts recording a simulator flight of `cfg` (no process logs) into `dir`.
    pub fn start(
        dir: &Path,
        cfg: &RunConfig,
        compression: Compression,
    ) -> Result<Self, WriteError> {
        Self::begin(dir, cfg, compression, false)
    }

    /// Starts recording a `rig run` of `cfg` into `dir`, with the processes' `/timing/*`
    /// channels ([`Streamer::push_run`]).
    pub fn start_run(
        dir: &Path,
        cfg: &RunConfig,
        compression: Compression,
    ) -> Result<Self, WriteError> {
        Self::begin(dir, cfg, compression, true)
    }

    fn begin(
        dir: &Path,
        cfg: &RunConfig,
        compression: Compression,
        timing: bool,
    ) -> Result<Self, WriteError> {
        let pn = period_ns(cfg);
        let mut file = RunFile::create(dir, cfg, timing)?;
        let (tx, rx) = sync_channel::<Block>(QUEUED_BLOCKS);
        let (back_tx, back) = channel();
        let worker = std::thread::Builder::new()
            .name("mcap-chunks".into())
            .spawn(move || -> Result<RunFile, WriteError> {
                let mut raws: Vec<Vec<u8>> = Vec::new();
                // The blocks waiting are built at once, in parallel (zstd's optimal parser
                // is slower than the flight), and written in order.
                while let Ok(first) = rx.recv() {
                    let blocks: Vec<Block> = std::iter::once(first).chain(rx.try_iter()).collect();
                    if raws.len() < blocks.len() {
                        raws.resize_with(blocks.len(), Vec::new);
                    }
                    let built = blocks
                        .par_iter()
                        .zip(&mut raws[..blocks.len()])
                        .map(|(b, raw)| {
                            let (c, r) = row_chunk(
                                &b.rows,
                                b.r0,
                                b.procs(timing).as_ref(),
                                (pn, compression),
                                b.pose_seq,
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
            pn,
            timing,
            tail: Tail::new(cfg, pn, timing),
            block: Block::with_capacity(CYCLES_PER_CHUNK, timing),
            tx: Some(tx),
            back,
            worker: Some(worker),
            rows: 0,
        })
    }

    /// The rows handed over so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Hands over simulator rows (copied), the flight's next ones.
    pub fn push(&mut self, rows: &[TelemetryRow]) {
        for r in rows {
            self.block.rows.push(*r);
            self.tail.push(r, None, 0);
            self.row_done();
        }
    }

    /// Hands over the next row of a `rig run` with the three processes' records of its
    /// cycle (a default record where a process did not run it).
    pub fn push_run(
        &mut self,
        row: &TelemetryRow,
        plant: &CycleRecord<PlantState>,
        ctrl: &CycleRecord<ControlCmd>,
        mixer: &CycleRecord<MotorCmd>,
    ) {
        let b = &mut self.block;
        b.rows.push(*row);
        b.plant.push(*plant);
        b.ctrl.push(*ctrl);
        b.mixer.push(*mixer);
        let j = b.rows.len() - 1;
        self.tail.push(row, b.procs(true).as_ref(), j);
        self.row_done();
    }

    fn row_done(&mut self) {
        self.rows += 1;
        if self.block.rows.len() < CYCLES_PER_CHUNK {
            return;
        }
        let mut next = self
            .back
            .try_recv()
            .unwrap_or_else(|_| Block::with_capacity(CYCLES_PER_CHUNK, self.timing));
        next.clear(self.rows, self.tail.poses);
        let full = std::mem::replace(&mut self.block, next);
        if let Some(tx) = &self.tx {
            if tx.send(full).is_err() {
                // The thread stopped on an error; `finish` reports it.
                self.tx = None;
            }
        }
    }

    /// Finishes a simulator flight whose rows are `rows` (those handed over first, the
    /// rest handed over here): see [`Streamer::finish_run`].
    pub fn finish(mut self, rows: &[TelemetryRow]) -> Result<(), WriteError> {
        let done = self.rows.min(rows.len());
        self.push(&rows[done..]);
        self.finish_run(None)
    }

    /// Finishes the file: builds the last, partial chunk and the closing chunk (the path,
    /// the events, the host `verdict`) while the thread finishes its backlog, then writes
    /// them, the summary and the footer, and renames the file into place as
    /// `flight.mcap`.
    pub fn finish_run(mut self, verdict: Option<&str>) -> Result<(), WriteError> {
        drop(self.tx.take());
        let b = &self.block;
        let pc = (self.pn, self.compression);
        let last = (!b.rows.is_empty())
            .then(|| {
                row_chunk(
                    &b.rows,
                    b.r0,
                    b.procs(self.timing).as_ref(),
                    pc,
                    b.pose_seq,
                    Vec::new(),
                )
            })
            .transpose()?;
        let closing = final_chunk(&self.cfg, &self.tail, verdict, pc)?;
        let w = self.worker.take().expect("joined once");
        let mut file = w.join().map_err(|_| WriteError::Panicked)??;
        if let Some((c, _)) = &last {
            file.chunk(c)?;
        }
        file.chunk(&closing)?;
        file.finish()
    }
}
