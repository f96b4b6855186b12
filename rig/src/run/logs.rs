//! Each process's cycle log as the launcher reads it: the CSV the process wrote after its
//! loop or, for a process that wrote none (killed mid-flight), the records recovered from
//! its memory-mapped cycle file (`<role>.cycles`, [`quadrig_runtime::cycle_file`]). For
//! such a process the launcher writes the CSV, the timing summary and the histograms
//! itself ([`quadrig_runtime::shell::rebuild_timing`]). Either way the report says where
//! each log ends, read from the cycle file.

use crate::output;
use anyhow::Context;
use quadrig_msg::CycleRecord;
use quadrig_msg::Topic;
use quadrig_runtime::cycle_file::{CycleFile, CycleFileError, LogEnd, Recovered};
use quadrig_runtime::log as cyclelog;
use quadrig_runtime::shell::rebuild_timing;
use quadrig_runtime::Role;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Where one process's log ends (`logs.<role>` in `timing.json`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcLog {
    /// The cycle file, in the run directory.
    pub file: String,
    /// The process wrote no log or no timing summary: the launcher rebuilt the missing
    /// ones from the cycle file.
    pub recovered: bool,
    /// Complete records, the last one, torn and unwritten slots.
    #[serde(flatten)]
    pub end: LogEnd,
}

impl ProcLog {
    /// Whether the report should mention it: recovered, or the log does not reach its end.
    pub fn notable(&self) -> bool {
        self.recovered || !self.end.is_full()
    }
}

/// Where each process's log ends (None: no readable cycle file).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogsReport {
    /// plant-proc.
    pub plant: Option<ProcLog>,
    /// ctrl-proc.
    pub ctrl: Option<ProcLog>,
    /// mixer-proc.
    pub mixer: Option<ProcLog>,
}

impl LogsReport {
    /// The three, with the process's binary name.
    pub fn each(&self) -> [(&'static str, &Option<ProcLog>); 3] {
        [
            (Role::Plant.binary(), &self.plant),
            (Role::Ctrl.binary(), &self.ctrl),
            (Role::Mixer.binary(), &self.mixer),
        ]
    }
}

/// One process's log, loaded.
pub struct Loaded<M> {
    /// One record per cycle planned (none when there is no log at all).
    pub records: Vec<CycleRecord<M>>,
    /// Where it ends (None: no readable cycle file).
    pub log: Option<ProcLog>,
}

/// The cycle file of `role` in `dir`.
pub fn cycle_file_name(role: Role) -> String {
    format!("{}.cycles", role.name())
}

/// Reads the cycle file of `role` in `dir`, refusing one of another flight (`flight`:
/// the configuration hash and run id of this one).
fn recover<M: Topic>(dir: &Path, role: Role, flight: (u64, u64)) -> anyhow::Result<Recovered<M>> {
    let path = dir.join(cycle_file_name(role));
    let f = CycleFile::<M>::recover(&path)?;
    if (f.info.config_hash, f.info.run_id) != flight {
        anyhow::bail!(
            "{} is of another flight (configuration {:016x}, run id {:016x})",
            path.display(),
            f.info.config_hash,
            f.info.run_id
        );
    }
    Ok(f)
}

/// Loads the log of `role` from `dir`: its CSV, else its cycle file (then writing the CSV,
/// and the timing summary and histograms if those are missing too). A log found in
/// neither is added to `missing`. `flight`: the configuration hash and the run id
/// ([`quadrig_runtime::cycle_file::run_id`]) of this flight.
pub fn load<M: Topic>(
    dir: &Path,
    role: Role,
    flight: (u64, u64),
    missing: &mut Vec<String>,
) -> anyhow::Result<Loaded<M>> {
    let n = role.name();
    let file_name = cycle_file_name(role);
    let csv_path = dir.join(format!("{n}.csv"));
    let timing_path = dir.join(format!("{n}.timing.json"));
    let file = recover::<M>(dir, role, flight);
    let csv = cyclelog::read::<M>(&csv_path);
    let mut recovered = false;
    let records = match (csv, &file) {
        (Ok(records), _) => records,
        (Err(_), Ok(f)) => {
            cyclelog::write(&csv_path, &f.records)
                .with_context(|| format!("writing {}", csv_path.display()))?;
            recovered = true;
            f.records.clone()
        }
        (Err(csv), Err(cf)) => {
            missing.push(format!("{}: no log ({csv}; {cf:#})", role.binary()));
            Vec::new()
        }
    };
    if let (false, Ok(f)) = (timing_path.exists(), &file) {
        let rebuilt = rebuild_timing(f)?;
        output::write_atomic(
            &timing_path,
            serde_json::to_string_pretty(&rebuilt.timing)?.as_bytes(),
        )?;
        for (name, text) in &rebuilt.hgrm {
            output::write_atomic(&dir.join(name), text.as_bytes())?;
        }
        recovered = true;
    }
    if let Err(e) = &file {
        let absent = e
            .downcast_ref::<CycleFileError>()
            .is_some_and(CycleFileError::is_not_found);
        if !absent {
            eprintln!("rig run: warning: {e:#}");
        }
    }
    Ok(Loaded {
        records,
        log: file.ok().map(|f| ProcLog {
            file: file_name,
            recovered,
            end: f.end,
        }),
    })
}

/// Moves each process's cycle file that is still in memory into `dir` (a process that
/// died or failed could not; [`quadrig_runtime::cycle_file::settle`]). Warns on failure:
/// the file is then still readable through its link.
pub fn settle_all(dir: &Path) {
    for role in Role::ALL {
        let path = dir.join(cycle_file_name(role));
        if let Err(e) = quadrig_runtime::cycle_file::settle(&path) {
            eprintln!(
                "rig run: warning: moving {} out of memory: {e}",
                path.display()
            );
        }
    }
}
