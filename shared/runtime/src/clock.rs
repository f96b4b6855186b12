//! CLOCK_MONOTONIC time and absolute-deadline sleeps.

/// Nanoseconds since an arbitrary fixed point (CLOCK_MONOTONIC). Every stamp in the rig
/// (message headers, deadlines, the start epoch `t0`) uses this clock.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// How an absolute sleep ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The deadline passed.
    Deadline,
    /// A signal interrupted the sleep (EINTR): check the termination flag, then sleep again.
    Interrupted,
}

/// Sleeps until `deadline_ns` (CLOCK_MONOTONIC, `TIMER_ABSTIME`). Returns at once if the
/// deadline has passed. EINTR is reported as [`Wake::Interrupted`], never as an error.
#[inline]
pub fn sleep_until(deadline_ns: u64) -> Wake {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
    if rc == libc::EINTR {
        Wake::Interrupted
    } else {
        Wake::Deadline
    }
}

/// Sleeps for `ns` nanoseconds (absolute deadline, restarted after EINTR).
pub fn sleep_for(ns: u64) {
    let deadline = now_ns() + ns;
    while sleep_until(deadline) == Wake::Interrupted && now_ns() < deadline {}
}
