//! Why a process shell fails.

use crate::cycle_file::CycleFileError;
use crate::ipc::IpcSetupError;
use crate::signals;
use crate::timing::HistCreateError;
use quadrig::node::BackendError;

/// Why a process shell failed.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// Signal handlers could not be installed.
    #[error(transparent)]
    Signals(#[from] signals::SignalInstallError),
    /// iceoryx2 setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcSetupError),
    /// The cycle file could not be created or reopened.
    #[error(transparent)]
    CycleFile(#[from] CycleFileError),
    /// A histogram could not be created.
    #[error(transparent)]
    Hist(#[from] HistCreateError),
    /// No START arrived in time.
    #[error("no START from the starter within {secs} s (is `rig run` running with this --prefix?{})", foreign_note(*foreign))]
    StartTimeout {
        /// Seconds waited.
        secs: u64,
        /// Commands ignored meanwhile for carrying another run's nonce.
        foreign: u64,
    },
    /// The starter sent ABORT before the start.
    #[error("the starter aborted the run before the start")]
    Aborted,
    /// START carried another configuration hash.
    #[error(
        "START is for configuration {theirs:016x}, this process has {ours:016x}: refusing to fly"
    )]
    HashMismatch {
        /// Our hash.
        ours: u64,
        /// The starter's.
        theirs: u64,
    },
    /// An input stopped arriving (lockstep and event mode).
    #[error("no {topic} for {secs} s at cycle {cycle}: upstream process gone?")]
    InputTimeout {
        /// The topic.
        topic: &'static str,
        /// The cycle waited for.
        cycle: u64,
        /// Seconds waited.
        secs: u64,
    },
    /// An iceoryx2 operation failed in the loop.
    #[error("iceoryx2 {op} on {topic} failed: {reason}")]
    Io {
        /// Operation (receive, loan, send, notify, wait).
        op: &'static str,
        /// The topic.
        topic: &'static str,
        /// The error.
        reason: String,
    },
    /// The plant backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The plant's bridge heard nothing from its far end for the link timeout; the run
    /// was ended once the mixer's failsafe had flown for a few periods.
    #[error("link lost: {link} sent no fresh state for the link timeout (from cycle {since}); the mixer's failsafe engaged and the run ended at cycle {cycle}")]
    LinkLost {
        /// The bridge (`describe()`): protocol and address.
        link: String,
        /// The first cycle flagged LINK_LOST.
        since: u64,
        /// The cycle the run ended at.
        cycle: u64,
    },
    /// The outside controller exited, hung, or its relay failed.
    #[error(transparent)]
    Foreign(#[from] crate::foreign::ForeignError),
    /// The configured law cannot be built in this process.
    #[error(transparent)]
    Law(#[from] quadrig::control::law::LawError),
    /// Writing the outputs failed.
    #[error("writing {path}: {source}")]
    Write {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

fn foreign_note(foreign: u64) -> String {
    if foreign == 0 {
        return String::new();
    }
    format!(
        " {foreign} command(s) with another run's nonce were ignored: give this process the starter's {} or {}",
        crate::nonce::ENV,
        crate::nonce::ENV_FILE
    )
}

pub(super) fn io_err(
    op: &'static str,
    topic: &'static str,
    e: impl core::fmt::Debug,
) -> ShellError {
    ShellError::Io {
        op,
        topic,
        reason: format!("{e:?}"),
    }
}
