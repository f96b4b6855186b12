//! The chunks: the messages of [`CYCLES_PER_CHUNK`] cycles each, cut from row 0 so the
//! cuts do not depend on which thread builds them, and a last chunk with the reference
//! path, the events and the last pose; each compressed on its own.

use super::channels::id;
use super::compress::Compression;
use super::error::WriteError;
use super::tail::Tail;
use crate::cdr::{ControlMsg, MotorMsg, ReferenceMsg, StateMsg};
use crate::events::events;
use crate::foxglove::{body_pose, path_scene};
use crate::logs::ProcLogs;
use crate::records::{op, Put};
use quadrig::config::RunConfig;
use quadrig::telemetry::TelemetryRow;
use rayon::prelude::*;
use serde::Serialize;

/// The `/tf` and `/pose` messages come every `POSE_PERIOD_NS` of sim time (50 Hz; every
/// cycle below 50 Hz): the 3D view needs no more, and the full-rate state is on
/// `/plant/state`.
const POSE_PERIOD_NS: u64 = 20_000_000;

/// The cycles between two poses at a period of `pn` ns: 20 at 1 kHz.
fn pose_every(pn: u64) -> u64 {
    (POSE_PERIOD_NS / pn.max(1)).max(1)
}

/// Cycles per chunk: about 1.9 MB of messages in `rig sim`, 3.3 MB in `rig run`, before
/// compression. Fixed, so the file does not depend on the number of threads. Larger
/// chunks would compress no better: LZ4 looks back 64 KiB at most. The simulator hands
/// the [`crate::Streamer`] blocks of this many rows.
pub const CYCLES_PER_CHUNK: usize = 4096;

/// The rig's period in ns: log times are tick x this.
pub(crate) fn period_ns(cfg: &RunConfig) -> u64 {
    (1e9 / cfg.sim.rate_hz).round() as u64
}

/// The messages of one chunk being built.
struct ChunkBuf {
    raw: Vec<u8>,
    /// Messages per channel id.
    counts: [u64; id::COUNT + 1],
    start: u64,
    end: u64,
}

impl ChunkBuf {
    /// A chunk built into `raw` (cleared; its capacity is reused).
    fn new(mut raw: Vec<u8>) -> Self {
        raw.clear();
        Self {
            raw,
            counts: [0; id::COUNT + 1],
            start: u64::MAX,
            end: 0,
        }
    }

    /// Appends one message record; `data` writes the payload.
    fn put(&mut self, ch: u16, seq: u32, log: u64, publ: u64, data: impl FnOnce(&mut Vec<u8>)) {
        let at = self.raw.open(op::MESSAGE);
        self.raw.u16(ch);
        self.raw.u32(seq);
        self.raw.u64(log);
        self.raw.u64(publ);
        data(&mut self.raw);
        self.raw.close(at);
        self.counts[ch as usize] += 1;
        self.start = self.start.min(log);
        self.end = self.end.max(log);
    }

    /// Appends one message record of `msg` as JSON.
    fn json<T: Serialize>(&mut self, ch: u16, seq: u32, log: u64, publ: u64, msg: &T) {
        self.put(ch, seq, log, publ, |b| {
            serde_json::to_writer(b, msg).expect("JSON into a Vec cannot fail")
        });
    }
}

/// A compressed chunk, ready to be written.
pub(crate) struct BuiltChunk {
    /// Earliest log time of its messages (0 if it has none).
    pub start: u64,
    /// Latest log time of its messages.
    pub end: u64,
    /// Bytes of its records before compression.
    pub uncompressed_size: u64,
    /// CRC-32 of its records before compression.
    pub uncompressed_crc: u32,
    /// How it is compressed.
    pub compression: Compression,
    /// Its records, compressed.
    pub compressed: Vec<u8>,
    /// Messages per channel id.
    pub counts: [u64; id::COUNT + 1],
}

impl ChunkBuf {
    /// Compresses the chunk; gives back the raw buffer.
    fn finish(self, compression: Compression) -> Result<(BuiltChunk, Vec<u8>), WriteError> {
        let compressed = compression.compress(&self.raw).map_err(WriteError::Lz4)?;
        let built = BuiltChunk {
            start: if self.start == u64::MAX {
                0
            } else {
                self.start
            },
            end: self.end,
            uncompressed_size: self.raw.len() as u64,
            uncompressed_crc: crc32fast::hash(&self.raw),
            compression,
            compressed,
            counts: self.counts,
        };
        Ok((built, self.raw))
    }
}

/// The `/tf` and `/pose` messages of row `r`.
fn put_pose(b: &mut ChunkBuf, r: &TelemetryRow, seq: u32, log: u64, publ: u64) {
    let (tf, pose) = body_pose(&r.pos, &r.euler, log);
    b.json(id::TF, seq, log, publ, &tf);
    b.json(id::POSE, seq, log, publ, &pose);
}

/// A row carries a `/tf` and `/pose` message in its row chunk when its tick is a multiple
/// of [`pose_every`] (the last row also gets one, in the last chunk, if it is not).
pub(crate) fn pose_due(r: &TelemetryRow, pn: u64) -> bool {
    r.tick.is_multiple_of(pose_every(pn))
}

/// The publish stamps of entry `j` of `procs`: plant, ctrl, mixer (the log time in the
/// simulator).
fn publish_times(procs: Option<&ProcLogs>, j: usize, log: u64) -> (u64, u64, u64) {
    procs.map_or((log, log, log), |p| p.publish_times(j, log))
}

/// The chunk of `rows` (row `r0` of the flight first; `procs`, when given, the processes'
/// records of the same cycles, entry `j` for row `j`): the full-rate messages and the
/// tick-due poses, the first of which has sequence number `pose_seq`. `raw` is a buffer
/// to build in; it comes back with the chunk.
pub(crate) fn row_chunk(
    rows: &[TelemetryRow],
    r0: usize,
    procs: Option<&ProcLogs>,
    (pn, compression): (u64, Compression),
    mut pose_seq: u32,
    raw: Vec<u8>,
) -> Result<(BuiltChunk, Vec<u8>), WriteError> {
    let mut b = ChunkBuf::new(raw);
    let per_cycle = if procs.is_some() { 900 } else { 520 };
    b.raw.reserve(rows.len() * per_cycle);
    for (j, r) in rows.iter().enumerate() {
        let seq = (r0 + j) as u32;
        let k = r.tick;
        let log = k * pn;
        let (pp, cp, mp) = publish_times(procs, j, log);
        let state = StateMsg {
            tick: k,
            pos: r.pos,
            vel: r.vel,
            euler: r.euler,
            rates: r.rates,
            motor_speeds: r.motor_speeds,
            flags: r.flags,
        };
        b.put(id::STATE, seq, log, pp, |w| state.encode(w));
        let reference = ReferenceMsg {
            tick: k,
            pos: r.pos_ref,
            euler: r.euler_ref,
        };
        b.put(id::REF, seq, log, cp, |w| reference.encode(w));
        let control = ControlMsg {
            tick: k,
            wrench: r.wrench,
        };
        b.put(id::CTRL, seq, log, cp, |w| control.encode(w));
        let motor = MotorMsg {
            tick: k,
            omega: r.omega_cmd,
            wrench_applied: r.wrench_applied,
            clamp_depth: r.clamp_depth,
        };
        b.put(id::MOTOR, seq, log, mp, |w| motor.encode(w));
        if let Some(p) = procs {
            for ((ch, publ), m) in id::TIMING.into_iter().zip([pp, cp, mp]).zip(p.timing(j, k)) {
                if let Some(m) = m {
                    b.put(ch, seq, log, publ, |w| m.encode(w));
                }
            }
        }
        if pose_due(r, pn) {
            put_pose(&mut b, r, pose_seq, log, pp);
            pose_seq += 1;
        }
    }
    b.finish(compression)
}

/// The last chunk, from what [`Tail`] gathered of the whole flight: the reference path (at
/// the first tick), the events (each at its tick; the host `verdict` last) and the last
/// row's pose if its tick was not due. Its time range overlaps the row chunks', which
/// MCAP allows.
pub(crate) fn final_chunk(
    cfg: &RunConfig,
    tail: &Tail,
    verdict: Option<&str>,
    (pn, compression): (u64, Compression),
) -> Result<BuiltChunk, WriteError> {
    let mut b = ChunkBuf::new(Vec::with_capacity(64 << 10));
    let t0 = tail.first_tick.unwrap_or(0) * pn;
    b.json(id::PATH, 0, t0, t0, &path_scene(tail.path_points(), t0));
    let events = events(cfg, tail, verdict);
    let mut last_pose = tail
        .last
        .as_ref()
        .filter(|(r, _)| !pose_due(r, pn))
        .map(|(r, publ)| (r, r.tick * pn, *publ));
    for (seq, (tick, e)) in events.iter().enumerate() {
        let log = tick * pn;
        if let Some((r, plog, publ)) = last_pose.filter(|x| x.1 < log) {
            put_pose(&mut b, r, tail.poses, plog, publ);
            last_pose = None;
        }
        b.json(id::EVENTS, seq as u32, log, log, e);
    }
    if let Some((r, plog, publ)) = last_pose {
        put_pose(&mut b, r, tail.poses, plog, publ);
    }
    Ok(b.finish(compression)?.0)
}

/// Every chunk of a flight's `rows` (with the processes' logs `procs`, entry `i` for row
/// `i`), built in parallel and in order: the row chunks of [`CYCLES_PER_CHUNK`] rows each,
/// then the last chunk.
pub(crate) fn all_chunks(
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    procs: Option<&ProcLogs>,
    compression: Compression,
) -> Result<Vec<BuiltChunk>, WriteError> {
    let pn = period_ns(cfg);
    let mut tail = Tail::new(cfg, pn, procs.is_some());
    let mut starts = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        if i.is_multiple_of(CYCLES_PER_CHUNK) {
            starts.push((i, tail.poses));
        }
        tail.push(r, procs, i);
    }
    let mut chunks = starts
        .par_iter()
        .map_init(Vec::new, |raw, &(r0, pose_seq)| {
            let r1 = (r0 + CYCLES_PER_CHUNK).min(rows.len());
            let block = procs.map(|p| p.slice(r0, r1));
            let (c, r) = row_chunk(
                &rows[r0..r1],
                r0,
                block.as_ref(),
                (pn, compression),
                pose_seq,
                std::mem::take(raw),
            )?;
            *raw = r;
            Ok(c)
        })
        .collect::<Result<Vec<BuiltChunk>, WriteError>>()?;
    let verdict = procs.and_then(|p| p.verdict.as_deref());
    chunks.push(final_chunk(cfg, &tail, verdict, (pn, compression))?);
    Ok(chunks)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_come_at_50_hz() {
        assert_eq!(pose_every(1_000_000), 20);
        assert_eq!(pose_every(250_000), 80);
        assert_eq!(pose_every(4_000_000), 5);
        assert_eq!(pose_every(100_000_000), 1);
    }
}
