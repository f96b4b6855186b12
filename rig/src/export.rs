//! `rig export`: a run directory's recordings (flight.mcap) in other formats.

use crate::output;
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Options of `rig export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// A run directory written by rig sim, compare, sweep-alpha or run.
    run_dir: PathBuf,
    /// Write telemetry.csv (the same bytes `--csv` writes) into the run directory and each
    /// flight's sub-directory.
    #[arg(long)]
    csv: bool,
}

/// The flight directories of a run directory: itself, or its sub-directories (batches).
fn flight_dirs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dir.join(quadrig_mcap::FILE).exists() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(quadrig_mcap::FILE).exists())
        .collect();
    v.sort();
    if v.is_empty() {
        anyhow::bail!(
            "{}: no {} found (not a run directory)",
            dir.display(),
            quadrig_mcap::FILE
        );
    }
    Ok(v)
}

/// Entry point of `rig export`.
pub fn main(a: ExportArgs) -> anyhow::Result<()> {
    if !a.csv {
        anyhow::bail!("nothing to export: pass --csv");
    }
    for d in flight_dirs(&a.run_dir)? {
        let rows = quadrig_mcap::read_rows(&d)?;
        let path = d.join("telemetry.csv");
        output::write_telemetry(&path, &rows)?;
        println!("{}", path.display());
    }
    Ok(())
}
