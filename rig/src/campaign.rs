//! Shared machinery of the seeded campaigns (`tune`, `montecarlo`, `sweep-alpha --tuned`):
//! `--shard I/N`, `--threads`, shard files (written by a shard, read back by `rig merge`,
//! the subcommand in `merge.rs`) and where a finished campaign is written ([`Finish`]).
//! This module imports none of the campaigns.
//!
//! A campaign is a list of units (a controller to tune, a flight to fly, an alpha to
//! re-tune), each a pure function of the campaign spec and its index. A shard computes the
//! units `index * total / N .. (index + 1) * total / N` and writes them with the spec; the
//! final result is always made by one function from the spec and all units in index order,
//! so a merge of the shards and an unsharded run write the same bytes.

use anyhow::{bail, Context};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `--shard I/N` (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// I, 1..=N.
    pub index: usize,
    /// N.
    pub count: usize,
}

/// Parses `I/N`.
pub fn parse_shard(s: &str) -> Result<Shard, String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("shard `{s}`: expected I/N, e.g. 1/4"))?;
    let index: usize = i
        .trim()
        .parse()
        .map_err(|_| format!("shard `{s}`: I is not a number"))?;
    let count: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("shard `{s}`: N is not a number"))?;
    if count == 0 || index == 0 || index > count {
        return Err(format!("shard `{s}`: need 1 <= I <= N"));
    }
    Ok(Shard { index, count })
}

impl Shard {
    /// The units of `total` this shard computes.
    pub fn range(&self, total: usize) -> std::ops::Range<usize> {
        (self.index - 1) * total / self.count..self.index * total / self.count
    }
}

/// Options every campaign takes.
#[derive(clap::Args, Debug, Clone)]
pub struct CampaignOptions {
    /// Campaign seed: every flight's and the optimizer's seeds derive from it and an index.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Compute only shard I of N (1-based) and write `<kind>.shard-I-of-N.json`; combine the
    /// shards with `rig merge`.
    #[arg(long, value_name = "I/N", value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Worker threads, 1..=1024 [default: RAYON_NUM_THREADS, else the number of CPUs].
    /// Results do not depend on it.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Where and how the result is written.
    #[command(flatten)]
    pub output: Finish,
}

/// Sets up rayon's global pool once.
pub fn init_threads(threads: Option<usize>) -> anyhow::Result<()> {
    if let Some(n) = threads {
        quadrig::config::count_in("--threads", n as u64, 1, 1024)?;
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting up the worker threads")?;
    }
    Ok(())
}

/// A shard's file: the spec, which shard, and its units with their indices.
#[derive(Debug, Serialize, Deserialize)]
pub struct ShardFile<S, U> {
    /// `tune`, `montecarlo` or `sweep-alpha-tuned`.
    pub kind: String,
    /// The campaign spec (identical in every shard).
    pub spec: S,
    /// Which shard.
    pub shard: Shard,
    /// Total units of the campaign.
    pub total: usize,
    /// `(index, unit)` pairs.
    pub units: Vec<(usize, U)>,
}

/// Writes a shard file into `out` and returns its path.
pub fn write_shard<S: Serialize, U: Serialize>(
    out: &Path,
    kind: &str,
    spec: &S,
    shard: Shard,
    total: usize,
    units: Vec<(usize, U)>,
) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(format!(
        "{kind}.shard-{}-of-{}.json",
        shard.index, shard.count
    ));
    let f = ShardFile {
        kind: kind.into(),
        spec,
        shard,
        total,
        units,
    };
    crate::output::write_atomic(&path, serde_json::to_string(&f)?.as_bytes())?;
    Ok(path)
}

/// The `kind` of a shard file.
pub fn shard_kind(path: &Path) -> anyhow::Result<String> {
    #[derive(Deserialize)]
    struct Head {
        kind: String,
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let h: Head = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a shard file", path.display()))?;
    Ok(h.kind)
}

/// Reads shard files of one campaign and returns its spec and all units in index order;
/// refuses files of different campaigns, missing or repeated shards.
pub fn read_shards<S, U>(paths: &[PathBuf], kind: &str) -> anyhow::Result<(S, Vec<U>)>
where
    S: DeserializeOwned + Serialize,
    U: DeserializeOwned,
{
    let mut spec_text: Option<String> = None;
    let mut spec: Option<S> = None;
    let mut count = None;
    let mut total = 0;
    let mut seen = Vec::new();
    let mut units: Vec<(usize, U)> = Vec::new();
    for p in paths {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let f: ShardFile<S, U> = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a {kind} shard file", p.display()))?;
        if f.kind != kind {
            bail!("{}: a {} shard, not {kind}", p.display(), f.kind);
        }
        let st = serde_json::to_string(&f.spec)?;
        match &spec_text {
            Some(s) if *s != st => bail!(
                "{}: a different campaign (spec differs from {})",
                p.display(),
                paths[0].display()
            ),
            Some(_) => {}
            None => {
                spec_text = Some(st);
                spec = Some(f.spec);
                count = Some(f.shard.count);
                total = f.total;
            }
        }
        if Some(f.shard.count) != count {
            bail!(
                "{}: shard of {} (others of {count:?})",
                p.display(),
                f.shard.count
            );
        }
        if seen.contains(&f.shard.index) {
            bail!("{}: shard {} given twice", p.display(), f.shard.index);
        }
        seen.push(f.shard.index);
        units.extend(f.units);
    }
    let (Some(spec), Some(count)) = (spec, count) else {
        bail!("no shard files given");
    };
    if seen.len() != count {
        let mut missing: Vec<usize> = (1..=count).filter(|i| !seen.contains(i)).collect();
        missing.sort();
        bail!("shards {missing:?} of {count} are missing");
    }
    units.sort_by_key(|u| u.0);
    if units.len() != total || units.iter().enumerate().any(|(i, u)| u.0 != i) {
        bail!("the shards do not hold units 0..{total} exactly once");
    }
    Ok((spec, units.into_iter().map(|u| u.1).collect()))
}

/// `rig merge`: combine shard files.
#[derive(clap::Args, Debug)]
#[command(mut_arg("out", crate::cli::campaign_out))]
pub struct MergeArgs {
    /// Shard files (`*.shard-I-of-N.json`) of one campaign, or directories holding them.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Where and how the merged result is written.
    #[command(flatten)]
    pub output: Finish,
}

/// Where and how a finished campaign is written (`--out`, `--json`, `--no-plots`): the
/// rig's output options, with `--out` the directory itself (required: the `Args` of a
/// campaign apply [`crate::cli::campaign_out`] to it).
pub type Finish = crate::cli::OutputOptions;

/// Formats a float for tables: 4 significant-ish decimals.
pub fn f4(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        "-".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_cover_every_unit_once() {
        assert_eq!(parse_shard("2/4"), Ok(Shard { index: 2, count: 4 }));
        for bad in ["0/4", "5/4", "1/0", "x/2", "3"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        for total in [0, 1, 5, 7, 100] {
            for count in 1..=8 {
                let units: Vec<usize> = (1..=count)
                    .flat_map(|index| Shard { index, count }.range(total))
                    .collect();
                assert_eq!(units, (0..total).collect::<Vec<_>>(), "{total} in {count}");
            }
        }
    }

    #[test]
    fn shard_files_read_back_in_index_order_and_refuse_gaps_repeats_and_strangers() {
        let d = std::env::temp_dir().join(format!("quadrig-shards-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let spec = "spec".to_string();
        let write = |index, units: Vec<(usize, u32)>| {
            write_shard(&d, "tune", &spec, Shard { index, count: 2 }, 3, units).unwrap()
        };
        let b = write(2, vec![(2, 20)]);
        let a = write(1, vec![(0, 0), (1, 10)]);
        assert_eq!(a, d.join("tune.shard-1-of-2.json"));
        assert_eq!(shard_kind(&a).unwrap(), "tune");
        let (s, units): (String, Vec<u32>) = read_shards(&[b.clone(), a.clone()], "tune").unwrap();
        assert_eq!((s, units), (spec.clone(), vec![0, 10, 20]));
        let e = read_shards::<String, u32>(std::slice::from_ref(&a), "tune").unwrap_err();
        assert!(e.to_string().contains("shards [2] of 2 are missing"), "{e}");
        let e = read_shards::<String, u32>(&[a.clone(), a.clone()], "tune").unwrap_err();
        assert!(e.to_string().contains("given twice"), "{e}");
        let e = read_shards::<String, u32>(&[a.clone(), b.clone()], "montecarlo").unwrap_err();
        assert!(
            e.to_string().contains("a tune shard, not montecarlo"),
            "{e}"
        );
        let other = write_shard(
            &d.join("o"),
            "tune",
            &"other",
            Shard { index: 2, count: 2 },
            3,
            vec![(2, 1u32)],
        )
        .unwrap();
        let e = read_shards::<String, u32>(&[a, other], "tune").unwrap_err();
        assert!(e.to_string().contains("a different campaign"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
