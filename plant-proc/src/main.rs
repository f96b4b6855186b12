//! plant-proc: the plant process of the quadrig rig. Each cycle it steps its backend
//! (the built-in RK4 simulator, `quadrig::node::PlantNode`) with the newest `MotorCmd` and
//! publishes `PlantState`, over iceoryx2. Normally started by `rig run`; see `--help` to
//! start it by hand.

// Counts the loop's heap allocations for its timing summary (quadrig_runtime::hygiene).
quadrig_runtime::count_allocations!();

use clap::Parser;
use quadrig::config::seconds_in;
use quadrig_bridge::{open, BackendKind, BridgeOptions, LinkAuth};
use quadrig_runtime::args::{exit, ShellArgs};
use quadrig_runtime::shell::{run_plant, Outcome};
use std::time::Duration;

/// The quadrig plant process: MotorCmd in, PlantState out (iceoryx2, zero-copy). The mode
/// (realtime, lockstep, event), start epoch and phases come from the starter's START
/// command. In realtime mode the plant never waits for a command: it uses the newest one it
/// has and flags the cycle stale when there is none.
#[derive(Parser, Debug)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(flatten)]
    shell: ShellArgs,
    /// Plant backend: `sim` (the built-in simulator), `px4-mavlink` (PX4's simulator
    /// MAVLink interface: the rig connects to a simulator serving it, as PX4 would),
    /// `ardupilot-json` (ArduPilot's JSON interface: servo packets to the physics backend,
    /// JSON state back) or `native` (the rig's own protocol, for custom hardware; see
    /// docs/bridges.md).
    #[arg(long, value_name = "BACKEND", default_value = "sim", value_parser = parse_backend)]
    backend: BackendKind,
    /// The far end's address. px4-mavlink: `tcp:HOST:PORT` (default tcp:127.0.0.1:4560) or
    /// `udp:HOST:PORT`; ardupilot-json: HOST:PORT (default 127.0.0.1:9002); native:
    /// HOST:PORT (default 127.0.0.1:9100).
    #[arg(long, value_name = "ADDR")]
    peer: Option<String>,
    /// Over a bridge: how long a realtime step waits for a fresh state at most before it
    /// flies on with the newest one held, in milliseconds, (0, 60000]; never past the
    /// plant's slot (its deadline, less a margin for the publish). In lockstep a step
    /// waits on to the link timeout (ArduPilot and native re-send after this long).
    #[arg(long, value_name = "MS", default_value_t = 20.0)]
    step_timeout_ms: f64,
    /// Over a bridge in realtime: fly even when the far end's round trip, measured before
    /// cycle 0, does not fit the plant's slot (refused otherwise): its states then come a
    /// period late.
    #[arg(long)]
    accept_stale_steps: bool,
    /// Over px4-mavlink in lockstep: how long the far end waits for a command before it
    /// flies the step without one, in milliseconds, (0, 60000] (RotorPy's PX4 vehicle:
    /// 10). A command the rig could not send within half of it is dropped and counted, so
    /// that it never reaches the far end queued behind its next state.
    #[arg(long, value_name = "MS")]
    peer_wait_ms: Option<f64>,
    /// Over a bridge: silence after which the link is lost, in milliseconds, (0, 60000].
    /// A lost link flags the state LINK_LOST (the mixer's failsafe engages) and, a few
    /// periods later, ends the run with an error naming the link.
    #[arg(long, value_name = "MS", default_value_t = 250.0)]
    link_timeout_ms: f64,
    /// Over a bridge: how long to wait for the far end to connect or answer at setup, and
    /// for its first state once the flight begins (the heartbeat goes on meanwhile), in
    /// seconds, (0, 86400].
    #[arg(long, value_name = "SEC", default_value_t = 30.0)]
    connect_timeout: f64,
    /// Over a bridge: the link's authentication, `key` (native: every frame's MAC;
    /// px4-mavlink: MAVLink 2 signing) or `none` (native: loopback only, with a warning)
    /// [default: key for native, none for px4-mavlink and ardupilot-json].
    #[arg(long, value_name = "AUTH", value_parser = parse_auth)]
    link_auth: Option<LinkAuth>,
    /// Over a bridge with `--link-auth key`: a file holding the link key, 64 hex digits,
    /// mode 0600 (else the file QUADRIG_LINK_KEY_FILE names, or QUADRIG_LINK_KEY itself).
    #[arg(long, value_name = "FILE")]
    link_key_file: Option<std::path::PathBuf>,
}

fn parse_auth(s: &str) -> Result<LinkAuth, String> {
    LinkAuth::parse(s).ok_or_else(|| {
        format!(
            "unknown link authentication `{s}` (allowed: {})",
            LinkAuth::NAMES.join(", ")
        )
    })
}

fn parse_backend(s: &str) -> Result<BackendKind, String> {
    BackendKind::parse(s).ok_or_else(|| {
        format!(
            "unknown backend `{s}` (allowed: {})",
            BackendKind::NAMES.join(", ")
        )
    })
}

/// A millisecond flag, refused outside (0, 60000].
fn millis(name: &str, v: f64) -> anyhow::Result<Duration> {
    if !(v > 0.0 && v <= 60_000.0) {
        anyhow::bail!("{name}: {v} is outside the allowed range (0, 60000] ms");
    }
    Ok(Duration::from_secs_f64(v / 1e3))
}

fn run(args: &Args) -> anyhow::Result<Outcome> {
    // The bridge's flags are checked before the shell's options create anything.
    let bridge = BridgeOptions {
        step_timeout: millis("--step-timeout-ms", args.step_timeout_ms)?,
        link_timeout: millis("--link-timeout-ms", args.link_timeout_ms)?,
        connect_timeout: seconds_in("--connect-timeout", args.connect_timeout, 0.0, 86_400.0)?,
        key: args
            .backend
            .link_key(args.link_auth, args.link_key_file.as_deref())?,
        accept_stale: args.accept_stale_steps,
        peer_wait: args
            .peer_wait_ms
            .map(|v| millis("--peer-wait-ms", v))
            .transpose()?,
    };
    let o = args.shell.options()?;
    let mut backend = open(args.backend, args.peer.as_deref(), &o.config, &bridge)?;
    Ok(run_plant(&o, backend.as_mut())?)
}

fn main() {
    let args = Args::parse();
    exit("plant-proc", run(&args));
}
