//! Merging the three processes' own logs, cycle by cycle, into the run's telemetry.

use quadrig::config::RunConfig;
use quadrig::sim::divergence;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::CycleRecord;
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::timing::Hist;

/// The merged flight.
pub struct Merged {
    /// One row per cycle (TelemetryRow::from_msgs of the three messages in effect, with
    /// every flag of the three processes OR-ed in).
    pub rows: Vec<TelemetryRow>,
    /// x_N (or the state the flight stopped at).
    pub final_state: PlantState,
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator: Hist,
}

fn in_effect<M: Copy + Default>(log: &[CycleRecord<M>], k: usize, last: &mut M) -> (M, u32) {
    match log.get(k) {
        Some(r) if r.is_present() => {
            *last = r.msg;
            (r.msg, r.flags)
        }
        _ => (*last, flags::MISSED | flags::STALE),
    }
}

/// Merges the logs. Rows stop at the first cycle without a plant state, or (as in the
/// in-process simulator) at the first diverged state.
pub fn merge(
    cfg: &RunConfig,
    plant: &[CycleRecord<PlantState>],
    ctrl: &[CycleRecord<ControlCmd>],
    mixer: &[CycleRecord<MotorCmd>],
) -> anyhow::Result<Merged> {
    let n = cfg.sim.cycles();
    let h = cfg.sim.period();
    let mut rows = Vec::with_capacity(n);
    let mut s2a = Hist::new()?;
    let mut last_c = ControlCmd::default();
    let mut last_m = MotorCmd::default();
    let mut final_state = None;
    for k in 0..n {
        let Some(p) = plant.get(k).filter(|r| r.is_present()) else {
            break;
        };
        if divergence(&p.msg).is_some() {
            final_state = Some(p.msg);
            break;
        }
        let (c, cf) = in_effect(ctrl, k, &mut last_c);
        let (m, mf) = in_effect(mixer, k, &mut last_m);
        let mut row = TelemetryRow::from_msgs(&p.msg, &c, &m, h);
        row.flags |= p.flags | cf | mf;
        rows.push(row);
        if let Some(mr) = mixer.get(k) {
            // Only a motor command mixed from cycle k's own command: the mixer publishes
            // every cycle, with a held or failsafe command when none came.
            let own = mr.input.tick == k as u64 && mr.flags & flags::STALE == 0;
            if mr.is_present()
                && mr.is_published()
                && own
                && mr.msg.header.tick == k as u64
                && p.is_published()
            {
                s2a.record(mr.msg.header.t_ns.saturating_sub(p.msg.header.t_ns));
            }
        }
    }
    let final_state = final_state.unwrap_or_else(|| match plant.get(n) {
        Some(r) if r.is_present() && rows.len() == n => r.msg,
        _ => plant
            .iter()
            .rev()
            .find(|r| r.is_present())
            .map_or_else(PlantState::default, |r| r.msg),
    });
    Ok(Merged {
        rows,
        final_state,
        sensor_to_actuator: s2a,
    })
}

/// Header of `cycle_timing.csv`.
pub const CYCLE_TIMING_HEADER: &str =
    "tick,flags,plant_wake_ns,plant_exec_ns,ctrl_wake_ns,ctrl_exec_ns,mixer_wake_ns,mixer_exec_ns";

fn wake_exec<M>(log: &[CycleRecord<M>], k: usize) -> (String, String) {
    match log.get(k) {
        Some(r) if r.is_present() => (
            (r.wake_ns as i64 - r.deadline_ns as i64).to_string(),
            r.end_ns.saturating_sub(r.wake_ns).to_string(),
        ),
        _ => (String::new(), String::new()),
    }
}

/// Per-cycle wake-up latency (wake minus deadline) and execution time (wake to end of
/// work) of each process, beside the merged flags of the telemetry row; empty cells
/// where a process did not run that cycle.
pub fn cycle_timing_csv(
    rows: &[TelemetryRow],
    plant: &[CycleRecord<PlantState>],
    ctrl: &[CycleRecord<ControlCmd>],
    mixer: &[CycleRecord<MotorCmd>],
) -> String {
    let mut out = String::with_capacity(64 * (rows.len() + 1));
    out.push_str(CYCLE_TIMING_HEADER);
    out.push('\n');
    for r in rows {
        let k = r.tick as usize;
        let (pw, pe) = wake_exec(plant, k);
        let (cw, ce) = wake_exec(ctrl, k);
        let (mw, me) = wake_exec(mixer, k);
        out.push_str(&format!(
            "{},{},{pw},{pe},{cw},{ce},{mw},{me}\n",
            r.tick, r.flags
        ));
    }
    out
}
