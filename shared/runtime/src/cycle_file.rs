//! The crash-safe cycle log: a process's [`CycleRecord`]s in a memory-mapped file of the
//! run directory (`<role>.cycles`), written in place once per cycle with no system call,
//! so a process killed mid-flight (`kill -9`) loses no cycle it completed: the pages of a
//! shared file mapping belong to the kernel's page cache, which writes them back whatever
//! becomes of the process.
//!
//! Layout (docs/design.md, "The cycle file"): a [`HEADER_BYTES`] header, then `capacity`
//! slots of [`CycleFile::SLOT_BYTES`], slot `k` at [`CycleFile::slot_offset`]`(k)`: the
//! record's bytes followed by an 8-byte completion marker, written last with a release
//! store. The marker of a complete record of cycle `k` is `generation << 40 | (k + 1)`
//! (`generation`: 1 for the process that created the file, one more for each process
//! that reopened it), so a zero marker, or one of another slot, means "not complete".
//! Integers are in native byte order (little-endian on every target the rig builds for).
//!
//! Where it lives ([`open_in_memory`]): in memory (tmpfs, `/dev/shm` by default), linked
//! from the run directory while the flight lasts and moved into it after
//! ([`settle`]). A file on disk would be written back while the flight goes on, and
//! writeback write-protects the pages it cleans: the loop's next store to one of them
//! faults (through the filesystem's `page_mkwrite`, which can wait on its journal), and
//! `mlockall` does not prevent it. tmpfs pages are never written back.
//!
//! One writer per file: the process of its role. A restarted process of the same role
//! reopens the file of its flight ([`CycleFile::open_or_create`]: same role, type, record
//! size, capacity, configuration hash, period and run id) without truncating it and writes
//! its cycles into their slots; any reader can [`CycleFile::recover`] a file at any time,
//! also while it is being written.

mod place;

pub use place::{memory_dir, open_in_memory, orphans, settle, MemoryDir, CYCLE_DIR_ENV};

use crate::sched::SchedReport;
use crate::{Mode, Role};
use bytemuck::{Pod, Zeroable};
use memmap2::MmapMut;
use quadrig_msg::{CycleRecord, Topic};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::marker::PhantomData;
use std::mem::size_of;
use std::path::Path;
use std::ptr;
use std::sync::atomic::{fence, AtomicU64, Ordering};

/// The first 8 bytes of a cycle file.
pub const MAGIC: [u8; 8] = *b"QRIGCYC\0";
/// The format version this build writes and reads.
pub const VERSION: u32 = 2;
/// Size of the header; slot 0 starts here.
pub const HEADER_BYTES: usize = 256;
/// Size of a slot's completion marker.
pub const MARKER_BYTES: usize = quadrig_msg::record::SLOT_MARKER_BYTES;
/// The most slots a cycle file has (the marker keeps `k + 1` in its low 40 bits).
pub const MAX_CAPACITY: u64 = 1 << 39;
/// The most writers (the creator, then each reopening process) a file counts.
pub const MAX_GENERATION: u32 = (1 << 24) - 1;
const CYCLE_BITS: u32 = 40;
/// `mode` in the header before START.
const NOT_ARMED: u32 = u32::MAX;
/// Prefault stride: every page is touched at least once (pages are 4 KiB or larger).
const TOUCH_STRIDE: usize = 4096;

/// The header as stored (256 bytes, no padding).
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
#[repr(C)]
struct RawHeader {
    magic: [u8; 8],
    version: u32,
    header_bytes: u32,
    role: u32,
    record_bytes: u32,
    slot_bytes: u32,
    generation: u32,
    capacity: u64,
    config_hash: u64,
    period_ns: u64,
    run_id: u64,
    t0_ns: u64,
    mode: u32,
    pid: u32,
    sched_priority: i32,
    sched_cpu: i32,
    sched_mlocked: u32,
    _pad0: u32,
    sched_timer_slack_ns: u64,
    sched_policy: [u8; 16],
    type_name: [u8; 64],
    /// The cycles planned for the flight (the plant's include x_N).
    planned: u64,
    // From here on, the words written while the flight goes on, each on its own (never
    // through `update_header`): by the writer, `newest` and the `lost` counters; by the
    // drainer, `drained` and its check word.
    /// One past the newest cycle written (0: none), stored last with release ordering.
    newest: u64,
    /// The drainer's cursor: every cycle before it was read out of the ring.
    drained: u64,
    /// `!drained` when `drained` is whole (the drainer writes both with `pwrite`).
    drained_check: u64,
    /// Cycles overwritten before the drainer read them.
    lost: u64,
    /// The first and the last of them (valid when `lost > 0`).
    lost_first: u64,
    lost_last: u64,
    _reserved: [u64; 2],
}

/// The header bytes that `update_header` rewrites: those before the live words.
const STATIC_HEADER_BYTES: usize = std::mem::offset_of!(RawHeader, newest);
/// Byte offset of the live word `newest`, then `drained`, `drained_check`, `lost`,
/// `lost_first`, `lost_last`, 8 bytes each.
const NEWEST_AT: usize = STATIC_HEADER_BYTES;
const DRAINED_AT: usize = std::mem::offset_of!(RawHeader, drained);
const LOST_AT: usize = std::mem::offset_of!(RawHeader, lost);

const _: () = assert!(size_of::<RawHeader>() == HEADER_BYTES);

/// What a writer asks of its cycle file: the header fields that must match to reopen it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleFileSpec {
    /// The process writing it.
    pub role: Role,
    /// Slots of the ring: cycle `k` goes into slot `k % capacity` (`sim.ring_slots()`).
    pub capacity: u64,
    /// The cycles planned (the plant's include x_N).
    pub planned: u64,
    /// Hash of the configuration flown.
    pub config_hash: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// The flight's id ([`run_id`] of its service prefix).
    pub run_id: u64,
}

/// The flight's id in a cycle file header: FNV-1a 64 of the run's service prefix (unique
/// per `rig run` unless `--prefix` is given).
pub fn run_id(prefix: &str) -> u64 {
    prefix.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A cycle file's header, as read.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleFileInfo {
    /// The process that writes it.
    pub role: Role,
    /// The message type name ([`Topic::TYPE_NAME`]).
    pub type_name: String,
    /// Slots of the ring.
    pub capacity: u64,
    /// The cycles planned.
    pub planned: u64,
    /// One past the newest cycle written (0: none yet).
    pub newest: u64,
    /// Cycles the writer overwrote before a drainer read them, and the first and last of
    /// them.
    pub lost: (u64, Option<[u64; 2]>),
    /// Hash of the configuration flown.
    pub config_hash: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// The flight's id ([`run_id`]).
    pub run_id: u64,
    /// Start epoch from START, CLOCK_MONOTONIC ns (0 before START).
    pub t0_ns: u64,
    /// The mode from START (None before START).
    pub mode: Option<Mode>,
    /// Pid of the last process that opened it for writing.
    pub pid: u32,
    /// Writers so far: 1 for the creator, one more per reopening process.
    pub generation: u32,
    /// The scheduling the last writer obtained (None if it never reported it).
    pub sched: Option<SchedReport>,
}

/// Where a log ends (`logs` in `rig run`'s report): what its reader got out of the ring.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogEnd {
    /// Slots in the ring.
    pub capacity: u64,
    /// The cycles planned.
    #[serde(default)]
    pub planned: u64,
    /// Complete records (marker valid).
    pub completed: u64,
    /// The last cycle with a complete record (None: none).
    pub last_cycle: Option<u64>,
    /// Slots with bytes written but no valid marker: torn by a kill mid-write (or being
    /// written while read).
    pub torn: u64,
    /// The first torn cycles (at most 16).
    pub torn_cycles: Vec<u64>,
    /// Slots never written (all zero).
    pub unwritten: u64,
    /// Of those, the ones before `last_cycle` (cycles skipped, or not run by this process).
    pub unwritten_before_end: u64,
    /// Cycles overwritten in the ring before they were read out: lost from the record (the
    /// process ran them; its timing summary counts them).
    #[serde(default)]
    pub lost: u64,
    /// The first ranges of them, `[first, last]` (at most 16).
    #[serde(default)]
    pub lost_ranges: Vec<[u64; 2]>,
    /// Writers of the file: 1, plus one per restart of the process.
    pub generations: u32,
}

/// Ranges of cycles kept in a log's report.
const RANGES_KEPT: usize = 16;

/// Adds cycles `a..=b` to `ranges` (merging with the last one), keeping the first
/// [`RANGES_KEPT`].
fn add_range(ranges: &mut Vec<[u64; 2]>, a: u64, b: u64) {
    if let Some(last) = ranges.last_mut().filter(|l| l[1] + 1 == a) {
        last[1] = b;
    } else if ranges.len() < RANGES_KEPT {
        ranges.push([a, b]);
    }
}

impl LogEnd {
    /// One line for the report: `4321 of 6000 cycles complete, last cycle 4320, 0 torn,
    /// 1679 unwritten`.
    pub fn line(&self) -> String {
        let mut s = format!("{} of {} cycles complete", self.completed, self.planned);
        match self.last_cycle {
            Some(k) => {
                let _ = write!(s, ", last cycle {k}");
            }
            None => s.push_str(", none"),
        }
        let _ = write!(s, ", {} torn, {} unwritten", self.torn, self.unwritten);
        if self.unwritten_before_end > 0 {
            let _ = write!(
                s,
                " ({} of them before the last)",
                self.unwritten_before_end
            );
        }
        if !self.torn_cycles.is_empty() {
            let _ = write!(s, ", torn at {:?}", self.torn_cycles);
        }
        if self.lost > 0 {
            let _ = write!(
                s,
                ", {} lost from the record (overwritten in the ring before they were read: {:?})",
                self.lost, self.lost_ranges
            );
        }
        if self.generations > 1 {
            let _ = write!(s, ", {} writers", self.generations);
        }
        s
    }

    /// Whether every cycle planned was read out complete.
    pub fn is_full(&self) -> bool {
        self.completed == self.planned
    }
}

/// A cycle file read back: its header, one record per cycle the ring can hold now, from
/// `first_cycle` on (a cycle without a complete record reads as the default record,
/// `present == 0`) and where the log ends.
#[derive(Debug, Clone)]
pub struct Recovered<M> {
    /// The header.
    pub info: CycleFileInfo,
    /// The cycle of `records[0]`: 0 until the ring wrapped, then the oldest cycle it holds.
    pub first_cycle: u64,
    /// One record per slot, in cycle order.
    pub records: Vec<CycleRecord<M>>,
    /// Where the log ends.
    pub end: LogEnd,
}

/// How [`CycleFile::open_or_create`] found the file.
#[derive(Debug)]
pub enum Opened {
    /// There was none: created.
    Created,
    /// The file of this flight and role was there: reopened as writer `generation`.
    Reopened {
        /// This writer's generation (2 for the first restart).
        generation: u32,
    },
    /// A file of another flight (or no cycle file) was there: replaced by a new one.
    Replaced {
        /// Why the old one was not reopened.
        reason: CycleFileError,
    },
}

/// Opening, creating or reading a cycle file failed.
#[derive(Debug, thiserror::Error)]
pub enum CycleFileError {
    /// The file could not be opened, sized, mapped or renamed.
    #[error("{op} {path}: {source}")]
    Io {
        /// What was done: opening, sizing, mapping, renaming.
        op: &'static str,
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not a cycle file: shorter than the header, another magic, or an unknown role.
    #[error("{path} is not a cycle file ({why})")]
    NotACycleFile {
        /// The file.
        path: String,
        /// What gave it away.
        why: &'static str,
    },
    /// A cycle file of another format version.
    #[error("{path}: cycle file version {found}, this build reads version {expected}")]
    Version {
        /// The file.
        path: String,
        /// Its version.
        found: u32,
        /// [`VERSION`].
        expected: u32,
    },
    /// The header is of another log (role, message type, record size, capacity,
    /// configuration, period or flight): refused.
    #[error("{path}: header {field} is {found}, expected {expected} (the log of another process or flight)")]
    Mismatch {
        /// The file.
        path: String,
        /// The header field that differs.
        field: &'static str,
        /// Its value in the file.
        found: String,
        /// The value wanted.
        expected: String,
    },
    /// The file is shorter than its header says.
    #[error("{path}: {len} bytes, its header needs {expected}")]
    Truncated {
        /// The file.
        path: String,
        /// Its length.
        len: u64,
        /// Header plus capacity slots.
        expected: u64,
    },
    /// More slots than a cycle file holds ([`MAX_CAPACITY`]) or this machine can map.
    #[error("{0} slots: more than a cycle file holds ({MAX_CAPACITY}) or this machine can map")]
    TooLarge(u64),
    /// Reopened [`MAX_GENERATION`] times already.
    #[error("{path}: opened by {MAX_GENERATION} writers already, the most a cycle file counts")]
    Generations {
        /// The file.
        path: String,
    },
}

impl CycleFileError {
    /// The file does not exist.
    pub fn is_not_found(&self) -> bool {
        matches!(self, CycleFileError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound)
    }

    /// The file is there but is not the log asked for (another flight, role or format).
    fn is_other_log(&self) -> bool {
        matches!(
            self,
            CycleFileError::NotACycleFile { .. }
                | CycleFileError::Version { .. }
                | CycleFileError::Mismatch { .. }
                | CycleFileError::Truncated { .. }
        )
    }
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> CycleFileError + 'a {
    move |source| CycleFileError::Io {
        op,
        path: path.display().to_string(),
        source,
    }
}

fn text_field<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let n = s.len().min(N - 1);
    out[..n].copy_from_slice(&s.as_bytes()[..n]);
    out
}

fn field_text(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// The writer's end of a cycle file (and, with [`CycleFile::recover`], its reader).
pub struct CycleFile<M> {
    map: MmapMut,
    role: Role,
    capacity: usize,
    generation: u64,
    /// The drainer's cursor as last read whole.
    drained: u64,
    /// The live words as this writer keeps them: newest, lost, first and last lost.
    newest: u64,
    lost: (u64, u64, u64),
    _msg: PhantomData<M>,
}

impl<M: Topic> CycleFile<M> {
    /// Bytes of one record.
    pub const RECORD_BYTES: usize = size_of::<CycleRecord<M>>();
    /// Bytes of one slot: the record and its marker.
    pub const SLOT_BYTES: usize = Self::RECORD_BYTES + MARKER_BYTES;

    /// Byte offset of slot `slot` in the file (its marker follows at `+ RECORD_BYTES`);
    /// cycle `k` is in slot `k % capacity`.
    pub fn slot_offset(slot: u64) -> u64 {
        HEADER_BYTES as u64 + slot * Self::SLOT_BYTES as u64
    }

    /// The marker of a complete record of cycle `k` written by writer `generation`.
    pub fn marker(generation: u32, k: u64) -> u64 {
        u64::from(generation) << CYCLE_BITS | (k + 1)
    }

    fn file_len(capacity: u64) -> Result<usize, CycleFileError> {
        if capacity > MAX_CAPACITY {
            return Err(CycleFileError::TooLarge(capacity));
        }
        usize::try_from(capacity)
            .ok()
            .and_then(|c| c.checked_mul(Self::SLOT_BYTES))
            .and_then(|b| b.checked_add(HEADER_BYTES))
            .ok_or(CycleFileError::TooLarge(capacity))
    }

    /// Creates the file afresh (replacing any file at `path`), every slot zero, and maps
    /// it. It is built beside `path` and renamed into place, so a reader never sees it
    /// half-made; every page is written once here, so the cycles never fault on a page.
    pub fn create(path: &Path, spec: &CycleFileSpec) -> Result<Self, CycleFileError> {
        let len = Self::file_len(spec.capacity)?;
        let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
        tmp_name.push(".tmp");
        let tmp = path.with_file_name(tmp_name);
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&tmp)
            .map_err(io("creating", &tmp))?;
        f.set_len(len as u64).map_err(io("sizing", &tmp))?;
        // SAFETY: a shared mapping of a file we just created and sized. Invariant for the
        // life of the mapping: the file is not truncated (only `create` truncates, and
        // only its own new file) and this process is its only writer; other processes
        // may read it concurrently, which the markers make safe for them.
        let mut map = unsafe { MmapMut::map_mut(&f) }.map_err(io("mapping", &tmp))?;
        // Writes every page (the file is zero already): no page fault in the cycles.
        map.fill(0);
        let h = RawHeader {
            magic: MAGIC,
            version: VERSION,
            header_bytes: HEADER_BYTES as u32,
            role: spec.role as u32,
            record_bytes: Self::RECORD_BYTES as u32,
            slot_bytes: Self::SLOT_BYTES as u32,
            generation: 1,
            capacity: spec.capacity,
            config_hash: spec.config_hash,
            period_ns: spec.period_ns,
            run_id: spec.run_id,
            t0_ns: 0,
            mode: NOT_ARMED,
            pid: std::process::id(),
            sched_cpu: -1,
            type_name: text_field(M::TYPE_NAME),
            planned: spec.planned,
            ..RawHeader::zeroed()
        };
        map[..HEADER_BYTES].copy_from_slice(bytemuck::bytes_of(&h));
        std::fs::rename(&tmp, path).map_err(io("renaming", &tmp))?;
        Ok(CycleFile {
            map,
            role: spec.role,
            capacity: spec.capacity as usize,
            generation: 1,
            drained: 0,
            newest: 0,
            lost: (0, 0, 0),
            _msg: PhantomData,
        })
    }

    /// Opens the existing file at `path` for writing, without truncating it, if its
    /// header is the one `spec` describes; counts this process as its next writer.
    pub fn open(path: &Path, spec: &CycleFileSpec) -> Result<Self, CycleFileError> {
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io("opening", path))?;
        let len = f.metadata().map_err(io("reading", path))?.len();
        if len < HEADER_BYTES as u64 {
            return Err(CycleFileError::NotACycleFile {
                path: path.display().to_string(),
                why: "shorter than the header",
            });
        }
        // SAFETY: as in `create`: a shared mapping whose file nobody truncates while
        // mapped, this process its only writer (the previous writer of the role is gone).
        let mut map = unsafe { MmapMut::map_mut(&f) }.map_err(io("mapping", path))?;
        let mut h = read_header(&map);
        let info = check_header::<M>(path, &h, len)?;
        let want = |field: &'static str, found: u64, expected: u64| {
            if found == expected {
                Ok(())
            } else {
                Err(CycleFileError::Mismatch {
                    path: path.display().to_string(),
                    field,
                    found: found.to_string(),
                    expected: expected.to_string(),
                })
            }
        };
        if info.role != spec.role {
            return Err(CycleFileError::Mismatch {
                path: path.display().to_string(),
                field: "role",
                found: info.role.name().into(),
                expected: spec.role.name().into(),
            });
        }
        want("capacity", h.capacity, spec.capacity)?;
        want("planned cycles", h.planned, spec.planned)?;
        want("config hash", h.config_hash, spec.config_hash)?;
        want("period", h.period_ns, spec.period_ns)?;
        want("run id", h.run_id, spec.run_id)?;
        if h.generation >= MAX_GENERATION {
            return Err(CycleFileError::Generations {
                path: path.display().to_string(),
            });
        }
        h.generation += 1;
        h.pid = std::process::id();
        map[..STATIC_HEADER_BYTES].copy_from_slice(&bytemuck::bytes_of(&h)[..STATIC_HEADER_BYTES]);
        // Touch every page (rewriting a byte with its own value) so the cycles do not
        // fault on pages of the file that are not resident.
        let base = map.as_mut_ptr();
        for off in (0..map.len()).step_by(TOUCH_STRIDE) {
            // SAFETY: `off < map.len()`; no other thread of this process uses the mapping
            // yet, and the byte keeps its value.
            unsafe { ptr::write_volatile(base.add(off), ptr::read_volatile(base.add(off))) };
        }
        Ok(CycleFile {
            map,
            role: spec.role,
            capacity: h.capacity as usize,
            generation: u64::from(h.generation),
            drained: 0,
            newest: h.newest,
            lost: (h.lost, h.lost_first, h.lost_last),
            _msg: PhantomData,
        })
    }

    /// Opens the file of this flight and role if it is there (a restarted process goes on
    /// writing into it), else creates it; a file of another flight is replaced.
    pub fn open_or_create(
        path: &Path,
        spec: &CycleFileSpec,
    ) -> Result<(Self, Opened), CycleFileError> {
        match Self::open(path, spec) {
            Ok(f) => {
                let generation = f.generation as u32;
                Ok((f, Opened::Reopened { generation }))
            }
            Err(e) if e.is_not_found() => Ok((Self::create(path, spec)?, Opened::Created)),
            Err(e) if e.is_other_log() => {
                Ok((Self::create(path, spec)?, Opened::Replaced { reason: e }))
            }
            Err(e) => Err(e),
        }
    }

    /// Slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// This writer's generation (1: it created the file).
    pub fn generation(&self) -> u32 {
        self.generation as u32
    }

    /// Rewrites the header's static part (never the live words a drainer writes).
    fn update_header(&mut self, f: impl FnOnce(&mut RawHeader)) {
        let mut h = read_header(&self.map);
        f(&mut h);
        self.map[..STATIC_HEADER_BYTES]
            .copy_from_slice(&bytemuck::bytes_of(&h)[..STATIC_HEADER_BYTES]);
    }

    /// The live header word at byte `at` (8-aligned, in the header).
    #[inline]
    fn word(&mut self, at: usize) -> &AtomicU64 {
        debug_assert!(at.is_multiple_of(8) && at + 8 <= HEADER_BYTES);
        // SAFETY: `at` is an 8-aligned offset inside the header of a page-aligned mapping
        // at least HEADER_BYTES long; this process touches the live words only
        // atomically, and other processes only through the file (pread/pwrite of whole
        // words).
        unsafe { AtomicU64::from_ptr(self.map.as_mut_ptr().add(at).cast::<u64>()) }
    }

    /// The drainer's cursor, if it reads whole (`drained` and its check word agree); else
    /// the last one read.
    #[inline]
    fn drained(&mut self) -> u64 {
        let d = self.word(DRAINED_AT).load(Ordering::Relaxed);
        let check = self.word(DRAINED_AT + 8).load(Ordering::Relaxed);
        if check == !d {
            self.drained = self.drained.max(d);
        }
        self.drained
    }

    /// Notes the start epoch and mode from START in the header.
    pub fn arm(&mut self, t0_ns: u64, mode: Mode) {
        self.update_header(|h| {
            h.t0_ns = t0_ns;
            h.mode = mode as u32;
        });
    }

    /// Notes the scheduling this process obtained in the header.
    pub fn set_sched(&mut self, rep: &SchedReport) {
        self.update_header(|h| {
            h.sched_policy = text_field(&rep.policy);
            h.sched_priority = rep.priority;
            h.sched_cpu = rep.cpu.map_or(-1, |c| c as i32);
            h.sched_mlocked = u32::from(rep.mlocked);
            h.sched_timer_slack_ns = rep.timer_slack_ns;
        });
    }

    /// Writes cycle `k`'s record into its slot, `k % capacity` (ignored past the cycles
    /// that the marker counts): the marker is cleared, the bytes copied, then the marker
    /// stored with release ordering, so a reader (or a kill at any instruction) sees
    /// either the complete record or no valid marker. Never waits: a slot whose cycle the
    /// drainer has not read yet is overwritten and counted lost (the header's `lost`
    /// words). No system call, no allocation.
    #[inline]
    pub fn write(&mut self, k: usize, rec: &CycleRecord<M>) {
        if k as u64 >= MAX_CAPACITY {
            return;
        }
        let slot = k % self.capacity;
        let off = HEADER_BYTES + slot * Self::SLOT_BYTES;
        let marker = self.generation << CYCLE_BITS | (k as u64 + 1);
        let base = self.map.as_mut_ptr();
        // SAFETY: `slot < capacity` and the mapping is `HEADER_BYTES + capacity *
        // SLOT_BYTES` long (checked when created or opened), so the record and its marker
        // lie inside it. The mapping is page-aligned and the header and slots are
        // multiples of 8 bytes, so the marker is 8-aligned. This process accesses marker
        // words only atomically (after the one-time fill or touch in create/open), and
        // the record bytes only through this writer, `&mut self`.
        unsafe {
            let m = AtomicU64::from_ptr(base.add(off + Self::RECORD_BYTES).cast::<u64>());
            let old = m.load(Ordering::Relaxed) & ((1 << CYCLE_BITS) - 1);
            // The slot holds cycle `old - 1`: lost if it is older than this one and the
            // drainer has not passed it.
            if old != 0 && old - 1 < k as u64 && old > self.drained() {
                self.count_lost(old - 1);
            }
            m.store(0, Ordering::Relaxed);
            // The clear is ordered before the record's bytes (a slot rewritten after a
            // restart never shows the old marker over new bytes).
            fence(Ordering::Release);
            ptr::copy_nonoverlapping(
                bytemuck::bytes_of(rec).as_ptr(),
                base.add(off),
                Self::RECORD_BYTES,
            );
            m.store(marker, Ordering::Release);
        }
        if k as u64 + 1 > self.newest {
            let newest = k as u64 + 1;
            self.newest = newest;
            self.word(NEWEST_AT).store(newest, Ordering::Release);
        }
    }

    /// Counts cycle `k` lost from the record (overwritten before it was drained).
    #[cold]
    fn count_lost(&mut self, k: u64) {
        let (n, first, last) = &mut self.lost;
        if *n == 0 {
            *first = k;
        }
        *n += 1;
        *last = (*last).max(k);
        let (n, first, last) = self.lost;
        self.word(LOST_AT + 8).store(first, Ordering::Relaxed);
        self.word(LOST_AT + 16).store(last, Ordering::Relaxed);
        self.word(LOST_AT).store(n, Ordering::Release);
    }

    /// Cycles this file's writers overwrote before they were drained.
    pub fn lost(&self) -> u64 {
        self.lost.0
    }

    /// This writer's own file read back (as [`CycleFile::recover`] would).
    pub fn records(&self) -> Recovered<M> {
        let map: &[u8] = &self.map;
        let h = read_header(map);
        let n = slots_in(h.capacity, map.len() as u64, Self::SLOT_BYTES);
        let slots = &map[HEADER_BYTES..HEADER_BYTES + n * Self::SLOT_BYTES];
        let mut out = Recovered::empty(info_of(self.role, &h));
        // The writer reads its own slots, which nobody else writes: one copy is both.
        out.scan(slots, slots, 0);
        out.finish()
    }

    /// Reads the cycle file at `path` (any process, any time, also while it is written):
    /// every complete record the ring holds, and where the log ends. The header must be of
    /// a log of `M`.
    pub fn recover(path: &Path) -> Result<Recovered<M>, CycleFileError> {
        let (f, info, len) = open_for_reading::<M>(path)?;
        let sb = Self::SLOT_BYTES;
        let cap = slots_in(info.capacity, len, sb);
        let mut out = Recovered::empty(info);
        // In chunks of whole slots, each read twice (see `read_slot`).
        let per = (READ_CHUNK / sb).max(1);
        let (mut first, mut second) = (vec![0u8; per * sb], vec![0u8; per * sb]);
        let mut slot = 0;
        while slot < cap {
            let n = per.min(cap - slot);
            let off = Self::slot_offset(slot as u64);
            let bytes = n * sb;
            read_at(&f, path, &mut first[..bytes], off)?;
            fence(Ordering::Acquire);
            read_at(&f, path, &mut second[..bytes], off)?;
            out.scan(&first[..bytes], &second[..bytes], slot);
            slot += n;
        }
        Ok(out.finish())
    }
}

/// One cycle as a [`RingReader`] drains it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drained<M> {
    /// Its complete record.
    Record(CycleRecord<M>),
    /// The writer did not write it (a slot it skipped, or not run by this process).
    NotRun,
    /// Overwritten in the ring before it was read: lost from the record.
    Lost,
    /// Its slot was torn (a writer killed mid-write).
    Torn,
}

/// The drainer's end of a cycle file: reads the cycles out of the ring in order as the
/// writer completes them ([`RingReader::drain`]) and tells the writer how far it got (the
/// header's `drained` word, written with `pwrite`), so the writer can count what it
/// overwrites unread. Never maps the file: `pread` and `pwrite` only.
pub struct RingReader<M> {
    file: File,
    path: std::path::PathBuf,
    info: CycleFileInfo,
    /// The next cycle to hand out.
    next: u64,
    first: Vec<u8>,
    second: Vec<u8>,
    /// What was handed out so far.
    end: LogEnd,
    _msg: PhantomData<M>,
}

impl<M: Topic> RingReader<M> {
    /// Opens the cycle file at `path` for draining from cycle `from` (0: the start); its
    /// header must be of a log of `M`.
    pub fn open(path: &Path, from: u64) -> Result<Self, CycleFileError> {
        let (_, info, len) = open_for_reading::<M>(path)?;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io("opening", path))?;
        let sb = CycleFile::<M>::SLOT_BYTES;
        if slots_in(info.capacity, len, sb) as u64 != info.capacity || info.capacity == 0 {
            return Err(CycleFileError::Truncated {
                path: path.display().to_string(),
                len,
                expected: CycleFile::<M>::file_len(info.capacity)? as u64,
            });
        }
        let per = (READ_CHUNK / sb).max(1);
        let end = LogEnd {
            capacity: info.capacity,
            planned: info.planned,
            ..LogEnd::default()
        };
        Ok(Self {
            file,
            path: path.to_path_buf(),
            info,
            next: from,
            first: vec![0; per * sb],
            second: vec![0; per * sb],
            end,
            _msg: PhantomData,
        })
    }

    /// The header as last read.
    pub fn info(&self) -> &CycleFileInfo {
        &self.info
    }

    /// The next cycle [`RingReader::drain`] hands out.
    pub fn next_cycle(&self) -> u64 {
        self.next
    }

    /// What was handed out so far, with the writer's own count of lost cycles.
    pub fn end(&self) -> LogEnd {
        let mut e = self.end.clone();
        e.generations = self.info.generation;
        e.unwritten = e
            .planned
            .saturating_sub(e.completed + e.torn + e.lost + e.unwritten_before_end);
        e.unwritten += e.unwritten_before_end;
        e
    }

    /// Hands `each` every cycle from the next one up to the newest the writer completed
    /// (at most `limit` of them), in order, and publishes the new cursor. Returns how many
    /// it handed out.
    pub fn drain(
        &mut self,
        limit: u64,
        each: &mut impl FnMut(u64, Drained<M>),
    ) -> Result<u64, CycleFileError> {
        let mut hb = [0u8; HEADER_BYTES];
        read_at(&self.file, &self.path, &mut hb, 0)?;
        let h = read_header(&hb);
        self.info = info_of(self.info.role, &h);
        let newest = h.newest.min(self.next.saturating_add(limit));
        let cap = self.info.capacity;
        let sb = CycleFile::<M>::SLOT_BYTES;
        let start = self.next;
        // Overwritten already: the ring holds the last `cap` cycles at most.
        while self.next + cap < newest {
            self.hand(self.next, Drained::Lost, each);
        }
        while self.next < newest {
            let slot = self.next % cap;
            let n = ((self.first.len() / sb) as u64)
                .min(cap - slot)
                .min(newest - self.next);
            let bytes = n as usize * sb;
            let off = CycleFile::<M>::slot_offset(slot);
            read_at(&self.file, &self.path, &mut self.first[..bytes], off)?;
            fence(Ordering::Acquire);
            read_at(&self.file, &self.path, &mut self.second[..bytes], off)?;
            for i in 0..n as usize {
                let k = self.next;
                let (a, b) = (
                    &self.first[i * sb..(i + 1) * sb],
                    &self.second[i * sb..(i + 1) * sb],
                );
                let d = match read_slot::<M>(a, b, h.generation) {
                    Slot::Complete(c, rec) if c == k => Drained::Record(rec),
                    Slot::Complete(c, _) if c > k => Drained::Lost,
                    Slot::Complete(..) | Slot::Unwritten => Drained::NotRun,
                    Slot::Torn => Drained::Torn,
                };
                self.hand(k, d, each);
            }
        }
        if self.next > start {
            self.publish()?;
        }
        Ok(self.next - start)
    }

    fn hand(&mut self, k: u64, d: Drained<M>, each: &mut impl FnMut(u64, Drained<M>)) {
        let e = &mut self.end;
        match d {
            Drained::Record(_) => {
                e.completed += 1;
                e.last_cycle = Some(k);
            }
            Drained::NotRun => e.unwritten_before_end += 1,
            Drained::Lost => {
                e.lost += 1;
                add_range(&mut e.lost_ranges, k, k);
            }
            Drained::Torn => {
                e.torn += 1;
                if e.torn_cycles.len() < RANGES_KEPT {
                    e.torn_cycles.push(k);
                }
            }
        }
        self.next = k + 1;
        each(k, d);
    }

    /// Writes the cursor into the header: `drained`, then its check word.
    fn publish(&self) -> Result<(), CycleFileError> {
        use std::os::unix::fs::FileExt;
        let mut w = [0u8; 16];
        w[..8].copy_from_slice(&self.next.to_ne_bytes());
        w[8..].copy_from_slice(&(!self.next).to_ne_bytes());
        self.file
            .write_all_at(&w, DRAINED_AT as u64)
            .map_err(io("writing the drained cursor of", &self.path))
    }
}

/// Bytes a reader copies at a time.
const READ_CHUNK: usize = 1 << 20;

/// Slots of a file of `len` bytes whose header says `capacity` (never past its end).
fn slots_in(capacity: u64, len: u64, slot_bytes: usize) -> usize {
    let in_file = len.saturating_sub(HEADER_BYTES as u64) / slot_bytes as u64;
    usize::try_from(capacity.min(in_file)).unwrap_or(usize::MAX)
}

/// `pread` of all of `buf` at `off`: a file cut shorter meanwhile is an error, not a
/// SIGBUS as a mapping would raise.
fn read_at(f: &File, path: &Path, buf: &mut [u8], off: u64) -> Result<(), CycleFileError> {
    use std::os::unix::fs::FileExt;
    f.read_exact_at(buf, off).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            CycleFileError::NotACycleFile {
                path: path.display().to_string(),
                why: "cut shorter while being read",
            }
        } else {
            io("reading", path)(e)
        }
    })
}

/// A cycle file that its process may still be writing, read one slot at a time: the
/// newest cycles for a watcher (the live view), without copying the log. Read with
/// `pread`, never mapped: the writer's bytes are never behind a Rust reference here, and a
/// file cut short is an error, not a SIGBUS.
pub struct CycleFileView<M> {
    file: File,
    path: std::path::PathBuf,
    slots: usize,
    _msg: PhantomData<M>,
}

impl<M: Topic> CycleFileView<M> {
    /// Opens the cycle file at `path` for reading; its header must be of a log of `M`.
    pub fn open(path: &Path) -> Result<Self, CycleFileError> {
        let (file, info, len) = open_for_reading::<M>(path)?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            slots: slots_in(info.capacity, len, CycleFile::<M>::SLOT_BYTES),
            _msg: PhantomData,
        })
    }

    /// The record of cycle `k` if its slot holds it complete now (by any writer
    /// generation so far).
    pub fn get(&self, k: u64) -> Option<CycleRecord<M>> {
        if self.slots == 0 {
            return None;
        }
        let slot = k % self.slots as u64;
        let mut h = [0u8; HEADER_BYTES];
        read_at(&self.file, &self.path, &mut h, 0).ok()?;
        let generations = read_header(&h).generation;
        let sb = CycleFile::<M>::SLOT_BYTES;
        let off = CycleFile::<M>::slot_offset(slot);
        let (mut a, mut b) = ([0u8; 1024], [0u8; 1024]);
        let (a, b) = if sb <= a.len() {
            (&mut a[..sb], &mut b[..sb])
        } else {
            return None;
        };
        read_at(&self.file, &self.path, a, off).ok()?;
        fence(Ordering::Acquire);
        read_at(&self.file, &self.path, b, off).ok()?;
        match read_slot::<M>(a, b, generations) {
            Slot::Complete(c, r) if c == k => Some(r),
            _ => None,
        }
    }
}

/// Opens the cycle file at `path` for reading and checks its header against a log of `M`;
/// returns the file, the header's facts and the file's length.
fn open_for_reading<M: Topic>(path: &Path) -> Result<(File, CycleFileInfo, u64), CycleFileError> {
    let f = File::open(path).map_err(io("opening", path))?;
    let len = f.metadata().map_err(io("reading", path))?.len();
    if len < HEADER_BYTES as u64 {
        return Err(CycleFileError::NotACycleFile {
            path: path.display().to_string(),
            why: "shorter than the header",
        });
    }
    let mut hb = [0u8; HEADER_BYTES];
    read_at(&f, path, &mut hb, 0)?;
    let h = read_header(&hb);
    let info = check_header::<M>(path, &h, len)?;
    Ok((f, info, len))
}

impl<M> std::fmt::Debug for CycleFile<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CycleFile")
            .field("capacity", &self.capacity)
            .field("generation", &self.generation)
            .finish()
    }
}

/// The header from its bytes (at least `HEADER_BYTES` of them): the writer's own mapping,
/// or a reader's copy.
fn read_header(bytes: &[u8]) -> RawHeader {
    bytemuck::pod_read_unaligned(&bytes[..HEADER_BYTES])
}

fn info_of(role: Role, h: &RawHeader) -> CycleFileInfo {
    let policy = field_text(&h.sched_policy);
    CycleFileInfo {
        role,
        type_name: field_text(&h.type_name),
        capacity: h.capacity,
        planned: h.planned,
        newest: h.newest,
        lost: (h.lost, (h.lost > 0).then_some([h.lost_first, h.lost_last])),
        config_hash: h.config_hash,
        period_ns: h.period_ns,
        run_id: h.run_id,
        t0_ns: h.t0_ns,
        mode: Mode::from_u32(h.mode),
        pid: h.pid,
        generation: h.generation,
        sched: (!policy.is_empty()).then(|| SchedReport {
            policy,
            priority: h.sched_priority,
            cpu: usize::try_from(h.sched_cpu).ok(),
            mlocked: h.sched_mlocked != 0,
            timer_slack_ns: h.sched_timer_slack_ns,
            warnings: Vec::new(),
        }),
    }
}

/// Checks the format fields of a header against a log of `M` and the file length.
fn check_header<M: Topic>(
    path: &Path,
    h: &RawHeader,
    len: u64,
) -> Result<CycleFileInfo, CycleFileError> {
    let p = || path.display().to_string();
    if h.magic != MAGIC {
        return Err(CycleFileError::NotACycleFile {
            path: p(),
            why: "no cycle file magic",
        });
    }
    if h.version != VERSION {
        return Err(CycleFileError::Version {
            path: p(),
            found: h.version,
            expected: VERSION,
        });
    }
    let mismatch = |field: &'static str, found: String, expected: String| {
        Err(CycleFileError::Mismatch {
            path: p(),
            field,
            found,
            expected,
        })
    };
    if h.header_bytes as usize != HEADER_BYTES {
        return mismatch(
            "header size",
            h.header_bytes.to_string(),
            HEADER_BYTES.to_string(),
        );
    }
    let name = field_text(&h.type_name);
    if name != <M as Topic>::TYPE_NAME {
        return mismatch("message type", name, M::TYPE_NAME.into());
    }
    if h.record_bytes as usize != CycleFile::<M>::RECORD_BYTES {
        return mismatch(
            "record size",
            h.record_bytes.to_string(),
            CycleFile::<M>::RECORD_BYTES.to_string(),
        );
    }
    if h.slot_bytes as usize != CycleFile::<M>::SLOT_BYTES {
        return mismatch(
            "slot size",
            h.slot_bytes.to_string(),
            CycleFile::<M>::SLOT_BYTES.to_string(),
        );
    }
    let Some(role) = Role::from_u32(h.role) else {
        return Err(CycleFileError::NotACycleFile {
            path: p(),
            why: "unknown role",
        });
    };
    let info = info_of(role, h);
    let need = CycleFile::<M>::file_len(h.capacity)? as u64;
    if len < need {
        return Err(CycleFileError::Truncated {
            path: p(),
            len,
            expected: need,
        });
    }
    Ok(info)
}

/// One slot as read.
enum Slot<M> {
    /// A complete record of the cycle its marker names.
    Complete(u64, CycleRecord<M>),
    /// Never written: a zero marker over zero bytes.
    Unwritten,
    /// Anything else: half written, or torn by a concurrent write.
    Torn,
}

/// Judges a slot from two copies of its bytes, `first` taken before `second`, of a cycle
/// file whose writers so far number `generations`. The writer clears the marker, writes
/// the record, then sets the marker: the record of the second copy is complete if the
/// first copy's marker (read before it) and the second's (read after it) are the same
/// valid marker. A reader that owns its copies never shares memory with the writer; the
/// writer reading itself passes the same bytes twice.
fn read_slot<M: Topic>(first: &[u8], second: &[u8], generations: u32) -> Slot<M> {
    let rb = CycleFile::<M>::RECORD_BYTES;
    let marker = |b: &[u8]| u64::from_ne_bytes(b[rb..rb + MARKER_BYTES].try_into().unwrap());
    let (m1, m2) = (marker(first), marker(second));
    let generation = m1 >> CYCLE_BITS;
    let cycle = m1 & ((1 << CYCLE_BITS) - 1);
    if m1 == m2 && cycle > 0 && (1..=u64::from(generations)).contains(&generation) {
        Slot::Complete(cycle - 1, bytemuck::pod_read_unaligned(&second[..rb]))
    } else if m1 == 0 && m2 == 0 && second[..rb].iter().all(|&b| b == 0) {
        Slot::Unwritten
    } else {
        Slot::Torn
    }
}

impl<M: Topic> Recovered<M> {
    /// Empty, for the ring's window: the cycles `newest - capacity .. newest` (from 0
    /// until it wrapped).
    fn empty(info: CycleFileInfo) -> Self {
        let first_cycle = info.newest.saturating_sub(info.capacity);
        let end = LogEnd {
            capacity: info.capacity,
            planned: info.planned,
            generations: info.generation,
            lost: info.lost.0,
            lost_ranges: info.lost.1.into_iter().collect(),
            ..LogEnd::default()
        };
        Recovered {
            records: vec![CycleRecord::default(); info.capacity as usize],
            first_cycle,
            info,
            end,
        }
    }

    /// Judges the whole slots in `first` and `second` (two copies of the same bytes, see
    /// [`read_slot`]), the first of them slot `s0`: each complete record goes to its
    /// cycle's place in the window.
    fn scan(&mut self, first: &[u8], second: &[u8], s0: usize) {
        let sb = CycleFile::<M>::SLOT_BYTES;
        let cap = self.info.capacity.max(1);
        for (i, (a, b)) in first
            .chunks_exact(sb)
            .zip(second.chunks_exact(sb))
            .enumerate()
        {
            let slot = (s0 + i) as u64;
            match read_slot::<M>(a, b, self.info.generation) {
                Slot::Complete(k, rec)
                    if k % cap == slot
                        && (self.first_cycle..self.first_cycle + cap).contains(&k) =>
                {
                    self.records[(k - self.first_cycle) as usize] = rec;
                    self.end.completed += 1;
                    self.end.last_cycle = self.end.last_cycle.max(Some(k));
                }
                // An older cycle of this slot, or nothing.
                Slot::Complete(k, _) if k % cap == slot => {}
                Slot::Unwritten => {}
                // Torn, or a marker of another slot.
                Slot::Complete(..) | Slot::Torn => {
                    self.end.torn += 1;
                    if self.end.torn_cycles.len() < RANGES_KEPT {
                        // The cycle the slot would hold in this window.
                        let k = self.first_cycle + (slot + cap - self.first_cycle % cap) % cap;
                        self.end.torn_cycles.push(k);
                    }
                }
            }
        }
    }

    /// Counts what the window does not hold: cycles never written up to `planned`, and
    /// those before the last record (skipped).
    fn finish(mut self) -> Self {
        let end = &mut self.end;
        end.torn_cycles.sort_unstable();
        let last = end.last_cycle.map_or(self.first_cycle, |k| k + 1);
        let held = self.records[..(last - self.first_cycle) as usize]
            .iter()
            .filter(|r| r.is_present())
            .count() as u64;
        end.unwritten_before_end = (last - self.first_cycle).saturating_sub(held + end.torn);
        end.unwritten = end
            .planned
            .saturating_sub(self.first_cycle + end.completed + end.torn);
        self
    }
}
