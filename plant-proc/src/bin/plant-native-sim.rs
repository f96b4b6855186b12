//! plant-native-sim: the built-in simulator as a vehicle speaking the rig's native protocol
//! over UDP (`quadrig_bridge::native`, docs/bridges.md). A stand-in for hardware:
//! `plant-proc --backend native --peer HOST:PORT` (or `rig run --plant native
//! --plant-addr HOST:PORT`) flies against it exactly as against its own simulator.

use anyhow::Context;
use clap::Parser;
use quadrig::config::{seconds_in, RunConfig};
use quadrig::node::PlantNode;
use quadrig_bridge::native::serve;
use quadrig_runtime::signals::install_termination_handlers;
use std::net::UdpSocket;
use std::path::PathBuf;

/// Serve the quadrig plant simulator over UDP in the native protocol (HELLO opens a session
/// and resets the vehicle; each COMMAND steps it one period and is answered with a STATE).
/// Ends on SIGTERM/SIGINT or when idle.
#[derive(Parser, Debug)]
#[command(version, about, long_about = None)]
struct Args {
    /// Address to listen on, HOST:PORT (port 0 picks a free one; the address is printed).
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:0")]
    listen: String,
    /// The resolved run configuration (from `rig run --print-config`).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Exit after this many seconds without a frame.
    #[arg(long, value_name = "SEC", default_value_t = 30.0)]
    idle_timeout: f64,
}

fn run(a: &Args) -> anyhow::Result<()> {
    install_termination_handlers()?;
    // Refused outside (0, one day], as the processes' own timeouts are, before anything
    // is opened.
    let idle = seconds_in("--idle-timeout", a.idle_timeout, 0.0, 86_400.0)?;
    let text = std::fs::read_to_string(&a.config)
        .with_context(|| format!("reading config {}", a.config.display()))?;
    let cfg = RunConfig::from_toml(&a.config.display().to_string(), &text)?;
    let sock = UdpSocket::bind(&a.listen).with_context(|| format!("binding {}", a.listen))?;
    println!("listening on {}", sock.local_addr()?);
    let n = serve(&sock, || PlantNode::new(&cfg), idle)?;
    eprintln!("plant-native-sim: applied {n} commands");
    Ok(())
}

fn main() {
    let a = Args::parse();
    if let Err(e) = run(&a) {
        eprintln!("plant-native-sim: error: {e:#}");
        std::process::exit(2);
    }
}
