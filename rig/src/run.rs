//! `rig run`: the three-process real-time rig. PLACEHOLDER until the rig issue lands.

use std::path::Path;

/// Options of `rig run`.
#[derive(clap::Args, Debug, Default)]
pub struct RunArgs {}

/// Entry point of `rig run`.
pub fn main(_a: RunArgs) -> anyhow::Result<()> {
    anyhow::bail!("rig run is not built yet")
}

/// `rig report` for a `rig run` directory.
pub fn report(_dir: &Path, _json: bool, _no_plots: bool) -> anyhow::Result<()> {
    anyhow::bail!("rig run reports are not built yet")
}
