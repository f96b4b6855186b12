//! `lee-rig`: the quadrig launcher with the Lee SE(3) law registered, so that every command
//! that flies in process takes `--controller lee` (`lee-rig compare --controllers
//! fobsmc,bsmc,lee`, `lee-rig tune --controllers lee`, ...).

use clap::Parser;

fn main() {
    if let Err(e) = lee_controller::register() {
        eprintln!("lee-rig: error: {e}");
        std::process::exit(2);
    }
    if let Err(e) = rig::run(rig::Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}
