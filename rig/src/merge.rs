//! `rig merge`: combines the shard files of one campaign (`tune`, `montecarlo`,
//! `sweep-alpha --tuned`) and finishes it with the campaign's own `finish`, so a merge of
//! the shards writes the same bytes as an unsharded run. Its arguments are
//! [`crate::campaign::MergeArgs`].

use crate::campaign::{read_shards, shard_kind, MergeArgs};
use crate::{montecarlo, tune};
use anyhow::{bail, Context};
use std::path::PathBuf;

/// Runs `rig merge`.
pub fn main(a: MergeArgs) -> anyhow::Result<()> {
    let paths = shard_paths(&a.inputs)?;
    let first = paths.first().context("no shard files found")?;
    let kind = shard_kind(first)?;
    let opts = &a.output;
    match kind.as_str() {
        montecarlo::KIND => {
            let (spec, units) = read_shards(&paths, &kind)?;
            montecarlo::finish(&spec, units, opts)
        }
        tune::KIND => {
            let (spec, units) = read_shards(&paths, &kind)?;
            tune::finish(&spec, units, opts)
        }
        tune::SWEEP_KIND => {
            let (spec, units) = read_shards(&paths, &kind)?;
            tune::finish_sweep(&spec, units, opts)
        }
        k => bail!("{}: unknown campaign kind `{k}`", first.display()),
    }
}

/// The shard files named on the command line: each file as given, each directory's
/// `*.shard-*` files in name order.
fn shard_paths(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|q| {
                    q.file_name()
                        .is_some_and(|n| n.to_string_lossy().contains(".shard-"))
                })
                .collect();
            v.sort();
            paths.extend(v);
        } else {
            paths.push(p.clone());
        }
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directories_give_their_shard_files_in_name_order_files_stay_as_given() {
        let d = std::env::temp_dir().join(format!("quadrig-merge-paths-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for n in [
            "tune.shard-2-of-2.json",
            "tune.shard-1-of-2.json",
            "tune.json",
        ] {
            std::fs::write(d.join(n), "{}").unwrap();
        }
        let other = PathBuf::from("elsewhere/montecarlo.shard-1-of-1.json");
        let p = shard_paths(&[d.clone(), other.clone()]).unwrap();
        assert_eq!(
            p,
            vec![
                d.join("tune.shard-1-of-2.json"),
                d.join("tune.shard-2-of-2.json"),
                other
            ]
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
