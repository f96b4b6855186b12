//! The termination flag: SIGTERM and SIGINT set it, every loop polls it once per cycle.
//!
//! iceoryx2 nodes and wait sets are created with `SignalHandlingMode::Disabled`, so these
//! handlers are the only ones. The handler only stores to an atomic (async-signal-safe)
//! and is installed without `SA_RESTART`, so a blocking sleep returns `EINTR` at once.

use core::sync::atomic::{AtomicBool, Ordering};

static TERM: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: libc::c_int) {
    TERM.store(true, Ordering::Relaxed);
}

/// Installing the signal handlers failed.
#[derive(Debug, thiserror::Error)]
pub enum SignalInstallError {
    /// `sigaction` refused.
    #[error("sigaction({signal}) failed: {source}")]
    Sigaction {
        /// The signal number.
        signal: i32,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Installs the SIGTERM/SIGINT handlers that set the termination flag.
pub fn install_termination_handlers() -> Result<(), SignalInstallError> {
    for signal in [libc::SIGTERM, libc::SIGINT] {
        // SAFETY: a zeroed sigaction is a valid starting point; the handler is
        // async-signal-safe (a relaxed atomic store).
        let rc = unsafe {
            let mut sa: libc::sigaction = core::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = 0;
            libc::sigaction(signal, &sa, core::ptr::null_mut())
        };
        if rc != 0 {
            return Err(SignalInstallError::Sigaction {
                signal,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// Whether SIGTERM or SIGINT has arrived.
#[inline]
pub fn termination_requested() -> bool {
    TERM.load(Ordering::Relaxed)
}

/// Sets the termination flag by hand (as a signal would).
pub fn request_termination() {
    TERM.store(true, Ordering::Relaxed);
}
