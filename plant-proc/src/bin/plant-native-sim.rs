//! plant-native-sim: the built-in simulator as a vehicle speaking the rig's native protocol
//! over UDP (`quadrig_bridge::native`, docs/bridges.md). A stand-in for hardware:
//! `plant-proc --backend native --peer HOST:PORT` (or `rig run --plant native
//! --plant-addr HOST:PORT`) flies against it exactly as against its own simulator.
//!
//! Frames are authenticated with the link key (`QUADRIG_LINK_KEY`, or a file of it named
//! by `--link-key-file` or `QUADRIG_LINK_KEY_FILE`, mode 0600); `--link-auth none` serves
//! unauthenticated, on a loopback address only. At its end it prints what it applied and
//! dropped (stderr, one JSON object after `plant-native-sim: report `).

use anyhow::Context;
use clap::Parser;
use quadrig::config::{seconds_in, RunConfig};
use quadrig::node::PlantNode;
use quadrig_bridge::native::{serve, ServeOptions};
use quadrig_bridge::{BackendKind, LinkAuth};
use quadrig_runtime::signals::install_termination_handlers;
use std::net::UdpSocket;
use std::path::PathBuf;

/// Serve the quadrig plant simulator over UDP in the native protocol (the first
/// authenticated HELLO binds its session and resets the vehicle; each COMMAND steps it one
/// period and is answered with a STATE; other HELLOs are ignored until the session ends).
/// The link key comes from QUADRIG_LINK_KEY (64 hex digits) or a file of it (mode 0600)
/// named by --link-key-file or QUADRIG_LINK_KEY_FILE. Ends on SIGTERM/SIGINT or when idle.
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
    /// End a bound session after this many seconds without a new frame of it, in
    /// (0, 86400]: another session may bind then.
    #[arg(long, value_name = "SEC", default_value_t = 10.0)]
    session_timeout: f64,
    /// Frame authentication: `key` (HMAC-SHA256 with the link key) or `none`
    /// (unauthenticated: any local process can command the vehicle; loopback --listen only)
    /// [default: key].
    #[arg(long, value_name = "AUTH",
          value_parser = clap::builder::PossibleValuesParser::new(LinkAuth::NAMES))]
    link_auth: Option<String>,
    /// A file holding the link key, 64 hex digits, mode 0600 (else QUADRIG_LINK_KEY_FILE
    /// or QUADRIG_LINK_KEY).
    #[arg(long, value_name = "FILE")]
    link_key_file: Option<PathBuf>,
}

fn run(a: &Args) -> anyhow::Result<()> {
    install_termination_handlers()?;
    // Refused outside (0, one day], as the processes' own timeouts are, before anything
    // is opened.
    let idle = seconds_in("--idle-timeout", a.idle_timeout, 0.0, 86_400.0)?;
    let session_timeout = seconds_in("--session-timeout", a.session_timeout, 0.0, 86_400.0)?;
    let auth = a.link_auth.as_deref().and_then(LinkAuth::parse);
    let key = BackendKind::Native.link_key(auth, a.link_key_file.as_deref())?;
    let text = std::fs::read_to_string(&a.config)
        .with_context(|| format!("reading config {}", a.config.display()))?;
    let cfg = RunConfig::from_toml(&a.config.display().to_string(), &text)?;
    let sock = UdpSocket::bind(&a.listen).with_context(|| format!("binding {}", a.listen))?;
    let local = sock.local_addr()?;
    if key.is_none() {
        if !local.ip().is_loopback() {
            anyhow::bail!(
                "--link-auth none is allowed on a loopback --listen address only, and {local} \
                 is not: give the link key and leave --link-auth at key"
            );
        }
        eprintln!(
            "plant-native-sim: WARNING: serving unauthenticated on {local} (--link-auth none): \
             any process on this host can command the vehicle"
        );
    }
    println!("listening on {local}");
    let opts = ServeOptions {
        idle,
        session_timeout,
        key,
    };
    let r = serve(&sock, || PlantNode::new(&cfg), &opts)?;
    eprintln!(
        "plant-native-sim: applied {} commands in {} sessions; dropped {} unauthenticated, \
         {} HELLOs of another session, {} replayed HELLOs",
        r.commands, r.sessions, r.unauthenticated, r.ignored_hellos, r.replayed_hellos
    );
    eprintln!("plant-native-sim: report {}", serde_json::to_string(&r)?);
    Ok(())
}

fn main() {
    let a = Args::parse();
    if let Err(e) = run(&a) {
        eprintln!("plant-native-sim: error: {e:#}");
        std::process::exit(2);
    }
}
