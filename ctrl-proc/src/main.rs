//! ctrl-proc: the controller process of the quadrig rig. Reads `PlantState`, runs the
//! configured controller (`quadrig::node::CtrlNode` around a built-in law, or the relay to an
//! outside controller), publishes `ControlCmd`, all over iceoryx2. Normally started by
//! `rig run`; see `--help` to start it by hand. A controller process of your own is this
//! same `main` after registering its laws (docs/controllers.md).

// Counts the loop's heap allocations for its timing summary (quadrig_runtime::hygiene).
quadrig_runtime::count_allocations!();

fn main() {
    quadrig_runtime::shell::controller_main(
        "ctrl-proc",
        "The quadrig controller process: PlantState in, ControlCmd out (iceoryx2, zero-copy). \
         The mode (realtime, lockstep, event), start epoch and phases come from the starter's \
         START command.",
    )
}
