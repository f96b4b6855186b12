//! Where each process's cycle log ends, as the launcher's drain read its ring
//! (`<role>.cycles`, [`quadrig_runtime::cycle_file`]); and the rings moved out of memory
//! into the run directory after the flight.

use quadrig_runtime::cycle_file::LogEnd;
use quadrig_runtime::Role;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Where one process's log ends (`logs.<role>` in `timing.json`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcLog {
    /// The cycle file, in the run directory.
    pub file: String,
    /// The process wrote no timing summary: the launcher rebuilt it from the records it
    /// read.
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

/// The cycle file of `role` in `dir`.
pub fn cycle_file_name(role: Role) -> String {
    format!("{}.cycles", role.name())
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
