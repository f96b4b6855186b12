//! The timing section of the report: each process's own timing summary, as it wrote it
//! (`<role>.timing.json`) or as the launcher rebuilt it, and the loop's latency from the
//! merged logs.

use quadrig_runtime::shell::ProcTiming;
use quadrig_runtime::timing::Summary;
use quadrig_runtime::Role;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The timing section of the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingReport {
    /// plant-proc's own summary (None if it wrote none).
    pub plant: Option<ProcTiming>,
    /// ctrl-proc's own summary.
    pub ctrl: Option<ProcTiming>,
    /// mixer-proc's own summary.
    pub mixer: Option<ProcTiming>,
    /// The loop as a whole.
    #[serde(rename = "loop")]
    pub loop_: LoopTiming,
}

/// Whole-loop timing.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator_ns: Summary,
}

impl TimingReport {
    /// The three processes' summaries from the run directory `dir` (a summary that is
    /// absent or does not parse is None); the loop's is left empty.
    pub fn read(dir: &Path) -> Self {
        TimingReport {
            plant: read(dir, Role::Plant),
            ctrl: read(dir, Role::Ctrl),
            mixer: read(dir, Role::Mixer),
            loop_: LoopTiming::default(),
        }
    }

    /// Each process whose loop was not clean in flight (its own allocations, frees or page
    /// faults after its first cycle, [`quadrig_runtime::hygiene`]), in words:
    /// `ctrl-proc: 3 allocations, 12 minor page faults in cycles 1..=999`.
    pub fn unclean(&self) -> Vec<String> {
        self.each()
            .into_iter()
            .filter_map(|(role, t)| {
                let h = t.as_ref()?.loop_hygiene?;
                let p = h.problems();
                (!p.is_empty()).then(|| {
                    format!(
                        "{}-proc: {} in cycles {}..={}",
                        role.name(),
                        p.join(", "),
                        h.from_cycle + 1,
                        h.to_cycle
                    )
                })
            })
            .collect()
    }

    /// The three summaries with their role, in plant, ctrl, mixer order.
    pub fn each(&self) -> [(Role, &Option<ProcTiming>); 3] {
        [
            (Role::Plant, &self.plant),
            (Role::Ctrl, &self.ctrl),
            (Role::Mixer, &self.mixer),
        ]
    }
}

/// `<role>.timing.json` in `dir`.
fn read(dir: &Path, r: Role) -> Option<ProcTiming> {
    let text = std::fs::read_to_string(dir.join(format!("{}.timing.json", r.name()))).ok()?;
    serde_json::from_str(&text).ok()
}
