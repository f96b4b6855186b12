//! `rig bench`. PLACEHOLDER until the rig issue lands.

/// Options of `rig bench`.
#[derive(clap::Args, Debug, Default)]
pub struct BenchArgs {}

/// Entry point of `rig bench`.
pub fn main(_a: BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("rig bench is not built yet")
}
