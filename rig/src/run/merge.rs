//! Merging the three processes' own logs, cycle by cycle, into the run's telemetry.

use quadrig::config::RunConfig;
use quadrig::msg::{flags, ControlCmd, MotorCmd, PlantState};
use quadrig::runtime::log::CycleRecord;
use quadrig::runtime::timing::Hist;
use quadrig::sim::divergence;
use quadrig::telemetry::TelemetryRow;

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
        Some(r) if r.present => {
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
        let Some(p) = plant.get(k).filter(|r| r.present) else {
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
            if mr.present && mr.published && mr.msg.header.tick == k as u64 && p.published {
                s2a.record(mr.msg.header.t_ns.saturating_sub(p.msg.header.t_ns));
            }
        }
    }
    let final_state = final_state.unwrap_or_else(|| match plant.get(n) {
        Some(r) if r.present && rows.len() == n => r.msg,
        _ => plant
            .iter()
            .rev()
            .find(|r| r.present)
            .map_or_else(PlantState::default, |r| r.msg),
    });
    Ok(Merged {
        rows,
        final_state,
        sensor_to_actuator: s2a,
    })
}
