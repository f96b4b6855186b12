//! plant-proc: the plant process of the quadrig rig. Each cycle it steps its backend
//! (the built-in RK4 simulator, `quadrig::node::PlantNode`) with the newest `MotorCmd` and
//! publishes `PlantState`, over iceoryx2. Normally started by `rig run`; see `--help` to
//! start it by hand.

mod shell_args;

use clap::Parser;
use quadrig::node::{PlantBackend, PlantNode};
use quadrig_runtime::bridge::UdpBridge;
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
    shell: shell_args::ShellArgs,
    /// Plant backend: `sim` (the built-in simulator) or `udp:HOST:PORT` (a bridge to
    /// hardware or an external simulator speaking the quadrig UDP frames, e.g.
    /// `plant-udp-sim`; see `quadrig_runtime::bridge`).
    #[arg(long, value_name = "BACKEND", default_value = "sim")]
    backend: String,
    /// With `--backend udp:..`: how long one step may wait for the reply, in microseconds,
    /// 1..=60000000 (one minute). A timeout ends the run with an error.
    #[arg(long, value_name = "US", default_value_t = 100_000,
          value_parser = clap::value_parser!(u64).range(1..=60_000_000))]
    backend_timeout_us: u64,
}

fn run(args: &Args) -> anyhow::Result<Outcome> {
    let o = args.shell.options()?;
    let mut backend: Box<dyn PlantBackend> = match args.backend.as_str() {
        "sim" => Box::new(PlantNode::new(&o.config)),
        other => match other.strip_prefix("udp:") {
            Some(addr) => Box::new(UdpBridge::connect(
                addr,
                Duration::from_micros(args.backend_timeout_us),
            )?),
            None => anyhow::bail!("unknown --backend `{other}` (allowed: sim, udp:HOST:PORT)"),
        },
    };
    Ok(run_plant(&o, backend.as_mut())?)
}

fn main() {
    let args = Args::parse();
    shell_args::exit("plant-proc", run(&args));
}
