//! ctrl-proc: the controller process of the quadrig rig. Reads `PlantState`, runs the
//! configured controller (`quadrig::node::CtrlNode`), publishes `ControlCmd`, all over
//! iceoryx2. Normally started by `rig run`; see `--help` to start it by hand.

use clap::Parser;
use quadrig::node::CtrlNode;
use quadrig_runtime::args::{exit, ShellArgs};
use quadrig_runtime::shell::run_stage;

/// The quadrig controller process: PlantState in, ControlCmd out (iceoryx2, zero-copy).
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
            let mut node = CtrlNode::new(&o.config);
            Ok(run_stage(&o, &mut node)?)
        });
    exit("ctrl-proc", result);
}
