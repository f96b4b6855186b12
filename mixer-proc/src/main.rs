//! mixer-proc: the motor mixer process of the quadrig rig. Reads `ControlCmd`, runs the
//! mixer, limiter and saturation policy (`quadrig::node::MixerNode`), publishes `MotorCmd`, all over
//! iceoryx2. Normally started by `rig run`; see `--help` to start it by hand.

// Counts the loop's heap allocations for its timing summary (quadrig_runtime::hygiene).
quadrig_runtime::count_allocations!();

use clap::Parser;
use quadrig::node::MixerNode;
use quadrig_runtime::args::{exit, ShellArgs};
use quadrig_runtime::shell::run_stage;

/// The quadrig mixer process: ControlCmd in, MotorCmd out (iceoryx2, zero-copy).
/// The mode (realtime, lockstep, event), start epoch and phases come from the starter's
/// START command.
#[derive(Parser, Debug)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(flatten)]
    shell: ShellArgs,
}

fn main() {
    let args = Args::parse();
    let result = args
        .shell
        .options()
        .map_err(anyhow::Error::from)
        .and_then(|o| {
            let mut node = MixerNode::new(&o.config);
            Ok(run_stage(&o, &mut node)?)
        });
    exit("mixer-proc", result);
}
