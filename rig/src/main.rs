//! `rig`: the quadrig launcher. Parses the command line and hands it to the `rig` library
//! ([`rig::run`]); an error is printed on stderr with exit status 2.

use clap::Parser;

fn main() {
    // Behave like a Unix tool when stdout is closed early (`rig compare | head`).
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    if let Err(e) = rig::run(rig::Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}
