//! `lee-ctrl`: a quadrig controller process that can fly the Lee SE(3) law (and every
//! built-in one): `rig run --ctrl-bin PATH/lee-ctrl --controller lee`.

// Counts the loop's heap allocations for its timing summary, like the rig's own processes.
quadrig_runtime::count_allocations!();

fn main() {
    if let Err(e) = lee_controller::register() {
        eprintln!("lee-ctrl: error: {e}");
        std::process::exit(2);
    }
    quadrig_runtime::shell::controller_main(
        "lee-ctrl",
        "A quadrig controller process with the Lee SE(3) law registered (--controller lee).",
    )
}
