//! What a cycle loop did besides its work: heap allocations and frees (counted by
//! [`CountingAlloc`], the process binary's global allocator), page faults and context
//! switches (`getrusage(RUSAGE_THREAD)`). Both are per thread: the loop's own, not the
//! process's other threads.
//!
//! A [`Snapshot`] is taken after the loop's first cycle and another after its last; their
//! difference is the flight's [`LoopHygiene`], written into `<role>.timing.json`. A clean
//! loop allocates nothing, frees nothing and faults no page in between. Voluntary context
//! switches are its sleeps between periods; involuntary ones are preemptions.
//!
//! A binary counts allocations only if it declares the allocator, once, at its top level:
//!
//! ```ignore
//! quadrig_runtime::count_allocations!();
//! ```
//!
//! Without it the allocation counts are `None` ("not counted"), never a false zero.
//!
//! Allocations made inside iceoryx2's publish and receive are counted apart ([`in_ipc`]):
//! iceoryx2 0.10 boxes a 48-byte shared state for every sample it loans and frees it when
//! the sample is sent, one allocation and one free per publish; and a port that meets a
//! new peer (a restarted process) allocates its connection. They are the library's, not
//! the loop's, and the report names them as such. Page faults cannot be told apart that
//! way: connecting to a new peer maps its segments, a few minor faults in the loop of each
//! process that talks to it.
//!
//! Diagnostic: with `QUADRIG_ALLOC_TRAP=1` in its environment, a process aborts at the
//! loop's first own allocation after its first cycle, printing the backtrace that made it.

use serde::{Deserialize, Serialize};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    // Const-initialised and without a destructor: reading them never allocates and never
    // registers anything, so the allocator may touch them.
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
    static BYTES: Cell<u64> = const { Cell::new(0) };
    static IPC_ALLOCS: Cell<u64> = const { Cell::new(0) };
    static IPC_FREES: Cell<u64> = const { Cell::new(0) };
    /// Inside an iceoryx2 call ([`in_ipc`]).
    static IN_IPC: Cell<bool> = const { Cell::new(false) };
    /// The trap is armed on this thread ([`arm_trap`]).
    static TRAP: Cell<bool> = const { Cell::new(false) };
}

/// Set by the first allocation through [`CountingAlloc`]: the binary counts.
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The system allocator, counting each thread's allocations (a reallocation counts as
/// one), frees and bytes requested. Declare it with [`count_allocations!`](crate::count_allocations).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

#[inline]
fn bump(c: &'static std::thread::LocalKey<Cell<u64>>, by: u64) {
    // `try_with`: a thread being torn down has lost its slots; its last frees go uncounted.
    let _ = c.try_with(|n| n.set(n.get().wrapping_add(by)));
}

#[inline]
fn flag(c: &'static std::thread::LocalKey<Cell<bool>>) -> bool {
    c.try_with(Cell::get).unwrap_or(false)
}

#[inline]
fn allocated(size: usize) {
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
    if flag(&IN_IPC) {
        bump(&IPC_ALLOCS, 1);
        return;
    }
    bump(&ALLOCS, 1);
    bump(&BYTES, size as u64);
    if flag(&TRAP) {
        // Disarmed first: the backtrace allocates.
        let _ = TRAP.try_with(|t| t.set(false));
        eprintln!(
            "QUADRIG_ALLOC_TRAP: the loop allocated {size} bytes after its first cycle at\n{}",
            std::backtrace::Backtrace::force_capture()
        );
        std::process::abort();
    }
}

#[inline]
fn freed() {
    if flag(&IN_IPC) {
        bump(&IPC_FREES, 1);
    } else {
        bump(&FREES, 1);
    }
}

/// Runs `f`, an iceoryx2 call, counting what it allocates and frees apart from the loop's
/// own (see the module docs).
#[inline]
pub fn in_ipc<R>(f: impl FnOnce() -> R) -> R {
    let was = IN_IPC.try_with(|c| c.replace(true)).unwrap_or(false);
    let r = f();
    let _ = IN_IPC.try_with(|c| c.set(was));
    r
}

/// Arms the allocation trap on this thread if `QUADRIG_ALLOC_TRAP` is set (see the module
/// docs); the loop calls it after its first cycle (reading the environment allocates).
pub fn arm_trap() {
    if std::env::var_os("QUADRIG_ALLOC_TRAP").is_some_and(|v| v != "0") {
        let _ = TRAP.try_with(|t| t.set(true));
    }
}

/// Disarms the trap (the loop has ended).
pub fn disarm_trap() {
    let _ = TRAP.try_with(|t| t.set(false));
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds GlobalAlloc's
// contract; the counting touches only const thread-locals, which never allocate.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        allocated(layout.size());
        // SAFETY: the caller's layout, forwarded.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        allocated(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        freed();
        // SAFETY: `ptr` came from this allocator (that is, from `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        allocated(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Declares [`CountingAlloc`] as the binary's global allocator (once per binary, at its top
/// level). The rig's three processes declare it; so should a controller binary of your own.
#[macro_export]
macro_rules! count_allocations {
    () => {
        #[global_allocator]
        static QUADRIG_COUNTING_ALLOC: $crate::hygiene::CountingAlloc =
            $crate::hygiene::CountingAlloc;
    };
}

/// Whether this binary counts its allocations (it declared [`CountingAlloc`], and
/// something has allocated through it).
pub fn counting() -> bool {
    INSTALLED.load(Ordering::Relaxed)
}

fn get(c: &'static std::thread::LocalKey<Cell<u64>>) -> u64 {
    c.try_with(Cell::get).unwrap_or(0)
}

/// The calling thread's counters at one moment (one `getrusage` call; no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Snapshot {
    /// Allocations (reallocations included).
    pub allocs: u64,
    /// Frees.
    pub frees: u64,
    /// Bytes requested.
    pub bytes: u64,
    /// Allocations inside iceoryx2 calls ([`in_ipc`]).
    pub ipc_allocs: u64,
    /// Frees inside iceoryx2 calls.
    pub ipc_frees: u64,
    /// Minor page faults (no I/O: a page mapped, copied or write-enabled).
    pub minor_faults: u64,
    /// Major page faults (the page was read from disk).
    pub major_faults: u64,
    /// Voluntary context switches (the thread blocked or slept).
    pub voluntary_switches: u64,
    /// Involuntary context switches (the thread was preempted).
    pub involuntary_switches: u64,
}

impl Snapshot {
    /// The calling thread's counters now.
    pub fn take() -> Self {
        // SAFETY: `getrusage` only writes the struct it is given; all-zero is a valid rusage.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        // SAFETY: as above; RUSAGE_THREAD is the calling thread (Linux >= 2.6.26).
        let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
        let n = |v: libc::c_long| if rc == 0 { v.max(0) as u64 } else { 0 };
        Snapshot {
            allocs: get(&ALLOCS),
            frees: get(&FREES),
            bytes: get(&BYTES),
            ipc_allocs: get(&IPC_ALLOCS),
            ipc_frees: get(&IPC_FREES),
            minor_faults: n(ru.ru_minflt),
            major_faults: n(ru.ru_majflt),
            voluntary_switches: n(ru.ru_nvcsw),
            involuntary_switches: n(ru.ru_nivcsw),
        }
    }
}

/// What a loop did from the end of its first cycle to the end of its last
/// (`<role>.timing.json`, `loop_hygiene`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LoopHygiene {
    /// The cycle after which counting began (the first one this process flew).
    pub from_cycle: u64,
    /// The last cycle counted.
    pub to_cycle: u64,
    /// The loop's own heap allocations and reallocations (iceoryx2's apart); `None`: the
    /// binary does not count them.
    pub allocations: Option<u64>,
    /// The loop's own heap frees; `None`: not counted.
    pub frees: Option<u64>,
    /// Bytes requested by the loop's own allocations; `None`: not counted.
    pub alloc_bytes: Option<u64>,
    /// Allocations inside iceoryx2 calls (one per sample loaned in 0.10, and a new peer's
    /// connection); `None`: not
    /// counted.
    #[serde(default)]
    pub ipc_allocations: Option<u64>,
    /// Frees inside iceoryx2 calls; `None`: not counted.
    #[serde(default)]
    pub ipc_frees: Option<u64>,
    /// Minor page faults.
    pub minor_faults: u64,
    /// Major page faults.
    pub major_faults: u64,
    /// Voluntary context switches (its sleeps and waits).
    pub voluntary_switches: u64,
    /// Involuntary context switches (preemptions).
    pub involuntary_switches: u64,
}

impl LoopHygiene {
    /// The difference from `a` (after cycle `from`) to `b` (after cycle `to`).
    pub fn between(a: &Snapshot, from: u64, b: &Snapshot, to: u64) -> Self {
        let counted = |x: u64, y: u64| counting().then(|| y.wrapping_sub(x));
        LoopHygiene {
            from_cycle: from,
            to_cycle: to,
            allocations: counted(a.allocs, b.allocs),
            frees: counted(a.frees, b.frees),
            alloc_bytes: counted(a.bytes, b.bytes),
            ipc_allocations: counted(a.ipc_allocs, b.ipc_allocs),
            ipc_frees: counted(a.ipc_frees, b.ipc_frees),
            minor_faults: b.minor_faults.saturating_sub(a.minor_faults),
            major_faults: b.major_faults.saturating_sub(a.major_faults),
            voluntary_switches: b.voluntary_switches.saturating_sub(a.voluntary_switches),
            involuntary_switches: b
                .involuntary_switches
                .saturating_sub(a.involuntary_switches),
        }
    }

    /// What makes the loop unclean, in words (empty: no allocation, free or page fault of
    /// its own). Context switches are not faults: a loop sleeps every period. iceoryx2's
    /// allocations are named by the report, apart.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut say = |n: u64, what: &str| {
            if n > 0 {
                out.push(format!("{n} {what}"));
            }
        };
        say(self.allocations.unwrap_or(0), "allocations");
        say(self.frees.unwrap_or(0), "frees");
        say(self.minor_faults, "minor page faults");
        say(self.major_faults, "major page faults");
        out
    }
}

/// The peak resident set size of this process so far, KiB (`getrusage(RUSAGE_SELF)`).
pub fn max_rss_kib() -> u64 {
    // SAFETY: `getrusage` only writes the struct it is given; all-zero is a valid rusage.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    if rc == 0 {
        u64::try_from(ru.ru_maxrss).unwrap_or(0)
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_sees_this_threads_faults_grow() {
        let a = Snapshot::take();
        // Touch fresh pages: each first write to an anonymous page is a minor fault.
        let mut v = vec![0u8; 64 << 20];
        for i in (0..v.len()).step_by(4096) {
            v[i] = 1;
        }
        std::hint::black_box(&v);
        let b = Snapshot::take();
        let h = LoopHygiene::between(&a, 0, &b, 1);
        assert!(h.minor_faults >= 1000, "{h:?}");
        // The test binary does not declare the counting allocator.
        assert_eq!(h.allocations, None);
        assert!(h.problems().iter().any(|p| p.contains("minor page faults")));
    }

    #[test]
    fn counts_saturate_rather_than_wrap_when_a_counter_restarts() {
        let a = Snapshot {
            minor_faults: 10,
            ..Snapshot::default()
        };
        let h = LoopHygiene::between(&a, 0, &Snapshot::default(), 1);
        assert_eq!(h.minor_faults, 0);
        assert!(h.problems().is_empty());
    }
}
