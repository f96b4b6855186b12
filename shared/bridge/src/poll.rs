//! Waiting for the far end with a deadline: the bridges' sockets are non-blocking from
//! the moment they are opened, and a receive is one `ppoll(2)` on the socket's file
//! descriptor (nanosecond timeout, which `poll`'s milliseconds cannot give) followed by
//! one `recv`. No socket option is set per cycle.

use super::recv_timed_out;
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::signals::termination_requested;
use std::net::UdpSocket;
use std::os::fd::{AsRawFd, RawFd};

/// The longest single wait, ns: a termination request whose signal went to another
/// thread (so that it interrupted no wait here) is seen within it.
const SLICE_NS: u64 = 5_000_000;

/// Waits until `fd` is readable (or has an error to report) or the monotonic clock
/// ([`now_ns`]) reaches `until_ns`, at most [`SLICE_NS`] at once; a signal (EINTR) is a
/// wake-up. Returns whether the descriptor is ready.
pub(crate) fn wait_readable(fd: RawFd, until_ns: u64) -> bool {
    let now = now_ns();
    if now >= until_ns {
        return false;
    }
    let ns = (until_ns - now).min(SLICE_NS);
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd and a valid timespec, both on the stack for the call; no
    // signal mask is passed.
    let r = unsafe { libc::ppoll(&mut p, 1, &ts, std::ptr::null()) };
    r > 0
}

/// Whether a receive error is silence to wait through: no datagram yet, an interrupted
/// call, or a refused one (ICMP port unreachable: the far end is not listening yet).
pub(crate) fn is_silence(e: &std::io::Error) -> bool {
    recv_timed_out(e) || e.kind() == std::io::ErrorKind::ConnectionRefused
}

/// The next datagram on the non-blocking `sock`, into `buf`: its length, or `Ok(None)`
/// once the monotonic clock reaches `until_ns` (or termination is requested) without one.
/// Silence ([`is_silence`]) is waited through; any other error is returned.
pub(crate) fn recv_until(
    sock: &UdpSocket,
    buf: &mut [u8],
    until_ns: u64,
) -> std::io::Result<Option<usize>> {
    loop {
        if now_ns() >= until_ns || termination_requested() {
            return Ok(None);
        }
        if !wait_readable(sock.as_raw_fd(), until_ns) {
            continue;
        }
        match sock.recv(buf) {
            Ok(n) => return Ok(Some(n)),
            Err(e) if is_silence(&e) => {}
            Err(e) => return Err(e),
        }
    }
}
