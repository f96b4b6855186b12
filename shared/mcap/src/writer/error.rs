//! Why writing a recording failed.

use std::path::PathBuf;

/// Writing `flight.mcap` failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file being written (`flight.mcap.tmp`) could not be created.
    #[error("creating {}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Writing to the file failed (a full disk, an I/O error).
    #[error("writing {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The whole file could not be renamed into place.
    #[error("renaming to {}", path.display())]
    Rename {
        /// The recording's final path (`flight.mcap`).
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A chunk could not be compressed with LZ4.
    #[error("LZ4 compression of a chunk")]
    Lz4(#[source] lz4_flex::block::CompressError),
    /// The thread that writes the chunks during a flight could not be started.
    #[error("starting the recording thread")]
    Thread(#[source] std::io::Error),
    /// The thread that writes the chunks during a flight panicked.
    #[error("the recording thread panicked")]
    Panicked,
}
