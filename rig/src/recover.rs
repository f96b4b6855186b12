//! `rig recover`: a run whose launcher was killed mid-flight (`kill -9`, a crash, a power
//! cut after the chunks reached the disk) made whole: its recording cut short
//! (`flight.mcap.tmp`, every chunk the drain wrote whole) closed as `flight.mcap`, its
//! metrics computed from it, its cycle files moved out of memory.

use crate::output;
use anyhow::Context;
use quadrig::config::RunConfig;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState, Topic};
use quadrig_runtime::cycle_file::CycleFile;
use quadrig_runtime::Role;
use std::path::{Path, PathBuf};

/// Options of `rig recover`.
#[derive(clap::Args, Debug)]
pub struct RecoverArgs {
    /// The run directory of a `rig run` whose launcher did not finish it (it holds
    /// `flight.mcap.tmp` and no `flight.mcap`).
    run_dir: PathBuf,
    /// Print only the result as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// What a ring still held when it was recovered.
#[derive(Debug, serde::Serialize)]
struct RingLeft {
    process: &'static str,
    /// Cycles `[first, last]` it holds (None: none).
    holds: Option<[u64; 2]>,
    /// Cycles its writer overwrote before anyone read them.
    lost: u64,
}

fn ring_left<M: Topic>(dir: &Path, role: Role) -> Option<RingLeft> {
    let r = CycleFile::<M>::recover(&dir.join(format!("{}.cycles", role.name()))).ok()?;
    Some(RingLeft {
        process: role.binary(),
        holds: r.end.last_cycle.map(|l| [r.first_cycle, l]),
        lost: r.info.lost.0,
    })
}

/// Entry point of `rig recover`.
pub fn main(a: RecoverArgs) -> anyhow::Result<()> {
    let dir = &a.run_dir;
    if !dir.is_dir() {
        anyhow::bail!("run directory {} does not exist", dir.display());
    }
    let path = dir.join("config.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = RunConfig::from_toml(&path.display().to_string(), &text)?;
    let cut = match quadrig_mcap::finish_cut_short(dir, &cfg) {
        Err(quadrig_mcap::RecoverError::NoPartial { .. })
            if dir.join(quadrig_mcap::FILE).exists() =>
        {
            anyhow::bail!(
                "{}: its recording is whole already (flight.mcap); nothing to recover",
                dir.display()
            )
        }
        r => r.with_context(|| format!("recovering the recording of {}", dir.display()))?,
    };
    let rings: Vec<RingLeft> = [
        ring_left::<PlantState>(dir, Role::Plant),
        ring_left::<ControlCmd>(dir, Role::Ctrl),
        ring_left::<MotorCmd>(dir, Role::Mixer),
    ]
    .into_iter()
    .flatten()
    .collect();
    crate::run::logs::settle_all(dir);
    let rows = quadrig_mcap::read_rows(dir)?;
    // The recording holds no state after its last row: the flight is evaluated as one
    // that stopped there.
    let last = rows
        .last()
        .map_or_else(PlantState::default, |r| PlantState {
            pos: r.pos,
            vel: r.vel,
            euler: r.euler,
            body_rates: r.rates,
            motor_speeds: r.motor_speeds,
            ..PlantState::default()
        });
    let m = quadrig::sim::evaluate(&cfg, &rows, &last);
    let metrics = dir.join("metrics.json");
    if !metrics.exists() {
        output::write_atomic(&metrics, serde_json::to_string_pretty(&m)?.as_bytes())?;
    }
    if a.json {
        let v = serde_json::json!({
            "run_dir": dir.display().to_string(),
            "rows": cut.rows,
            "chunks": cut.chunks,
            "kept_bytes": cut.kept_bytes,
            "cut_bytes": cut.cut_bytes,
            "rings": rings,
            "metrics": m,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: recording closed: {} rows in {} chunks kept ({} bytes), {} bytes of a torn record cut",
            dir.display(),
            cut.rows,
            cut.chunks,
            cut.kept_bytes,
            cut.cut_bytes
        );
        for r in &rings {
            match r.holds {
                Some([a, b]) => println!(
                    "{}: its ring still holds cycles {a}..={b} (not in the recording){}",
                    r.process,
                    if r.lost > 0 {
                        format!("; {} cycles were overwritten unread", r.lost)
                    } else {
                        String::new()
                    }
                ),
                None => println!("{}: its ring holds no cycle", r.process),
            }
        }
        print!("{}", crate::report::table::metrics_table(&m));
    }
    Ok(())
}
