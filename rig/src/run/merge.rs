//! Merging the three processes' own logs, cycle by cycle, into the run's telemetry (the
//! drain merges the rings' cycles as they come; `cycle_timing.csv`'s header is here).

use quadrig::config::RunConfig;
use quadrig::sim::divergence;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::CycleRecord;
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
use quadrig_runtime::timing::Hist;

/// A flight merged from whole logs ([`merge`]).
#[cfg(test)]
pub struct Merged {
    /// One row per cycle (TelemetryRow::from_msgs of the three messages in effect, with
    /// every flag of the three processes OR-ed in).
    pub rows: Vec<TelemetryRow>,
    /// x_N (or the state the flight stopped at).
    pub final_state: PlantState,
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator: Hist,
}

/// The three logs merged cycle by cycle, as the cycles come (the launcher's drain during
/// the flight, or [`merge`] over whole logs). Rows stop at the first cycle without a plant
/// state, or (as in the in-process simulator) at the first diverged state.
pub struct Merger {
    n: u64,
    h: f64,
    last_c: ControlCmd,
    last_m: MotorCmd,
    /// The next cycle to merge.
    next: u64,
    stopped: bool,
    /// The diverged state, or x_N.
    final_state: Option<PlantState>,
    /// The newest plant state seen.
    last_plant: Option<PlantState>,
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator: Hist,
    /// The same, in the latency plot's bins.
    pub sensor_to_actuator_bins: crate::report::plot::LogBins,
}

fn in_effect<M: Copy>(r: Option<&CycleRecord<M>>, last: &mut M) -> (M, u32) {
    match r.filter(|r| r.is_present()) {
        Some(r) => {
            *last = r.msg;
            (r.msg, r.flags)
        }
        None => (*last, flags::MISSED | flags::STALE),
    }
}

impl Merger {
    /// Nothing merged yet, of a flight of `cfg`.
    pub fn new(cfg: &RunConfig) -> anyhow::Result<Self> {
        Ok(Merger {
            n: cfg.sim.cycles() as u64,
            h: cfg.sim.period(),
            last_c: ControlCmd::default(),
            last_m: MotorCmd::default(),
            next: 0,
            stopped: false,
            final_state: None,
            last_plant: None,
            sensor_to_actuator: Hist::new()?,
            sensor_to_actuator_bins: Default::default(),
        })
    }

    /// The next cycle [`Merger::cycle`] takes (`N`: the plant's x_N).
    pub fn next_cycle(&self) -> u64 {
        self.next
    }

    /// Whether nothing more is taken.
    pub fn done(&self) -> bool {
        self.stopped || self.next > self.n
    }

    /// A plant state of the flight, in cycle order (the last one seen is the state a
    /// flight that stopped early stopped at).
    pub fn saw_plant(&mut self, p: &CycleRecord<PlantState>) {
        if p.is_present() {
            self.last_plant = Some(p.msg);
        }
    }

    /// The next cycle's records (None or not present: that process did not run it); its
    /// row, unless the rows are over. Cycle `N` takes the plant's x_N only.
    pub fn cycle(
        &mut self,
        p: Option<&CycleRecord<PlantState>>,
        c: Option<&CycleRecord<ControlCmd>>,
        m: Option<&CycleRecord<MotorCmd>>,
    ) -> Option<TelemetryRow> {
        if self.done() {
            return None;
        }
        let k = self.next;
        self.next += 1;
        let Some(p) = p.filter(|r| r.is_present()) else {
            self.stopped = true;
            return None;
        };
        self.saw_plant(p);
        if k == self.n {
            self.final_state = Some(p.msg);
            return None;
        }
        if divergence(&p.msg).is_some() {
            self.final_state = Some(p.msg);
            self.stopped = true;
            return None;
        }
        let (cm, cf) = in_effect(c, &mut self.last_c);
        let (mm, mf) = in_effect(m, &mut self.last_m);
        let mut row = TelemetryRow::from_msgs(&p.msg, &cm, &mm, self.h);
        row.flags |= p.flags | cf | mf;
        if let Some(mr) = m {
            // Only a motor command mixed from cycle k's own command: the mixer publishes
            // every cycle, with a held or failsafe command when none came.
            let own = mr.input.tick == k && mr.flags & flags::STALE == 0;
            if mr.is_present()
                && mr.is_published()
                && own
                && mr.msg.header.tick == k
                && p.is_published()
            {
                let ns = mr.msg.header.t_ns.saturating_sub(p.msg.header.t_ns);
                self.sensor_to_actuator.record(ns);
                self.sensor_to_actuator_bins.record(ns);
            }
        }
        Some(row)
    }

    /// x_N (or the state the flight stopped at).
    pub fn final_state(&self) -> PlantState {
        self.final_state.or(self.last_plant).unwrap_or_default()
    }
}

/// Merges whole logs (each from cycle 0; a log may end early).
#[cfg(test)]
pub fn merge(
    cfg: &RunConfig,
    plant: &[CycleRecord<PlantState>],
    ctrl: &[CycleRecord<ControlCmd>],
    mixer: &[CycleRecord<MotorCmd>],
) -> anyhow::Result<Merged> {
    let mut mg = Merger::new(cfg)?;
    let mut rows = Vec::with_capacity(cfg.sim.cycles());
    while !mg.done() {
        let k = mg.next_cycle() as usize;
        if let Some(r) = mg.cycle(plant.get(k), ctrl.get(k), mixer.get(k)) {
            rows.push(r);
        }
    }
    if let Some(p) = plant.iter().rev().find(|r| r.is_present()) {
        mg.saw_plant(p);
    }
    Ok(Merged {
        rows,
        final_state: mg.final_state(),
        sensor_to_actuator: mg.sensor_to_actuator,
    })
}

/// Header of `cycle_timing.csv`.
pub const CYCLE_TIMING_HEADER: &str =
    "tick,flags,plant_wake_ns,plant_exec_ns,ctrl_wake_ns,ctrl_exec_ns,mixer_wake_ns,mixer_exec_ns";

#[cfg(test)]
mod tests {
    use super::super::fixture::{self, Logs};
    use super::*;

    fn flight() -> (RunConfig, Logs) {
        let cfg = fixture::config(0.2);
        let logs = fixture::logs(&cfg);
        (cfg, logs)
    }

    fn merged(cfg: &RunConfig, l: &Logs) -> Merged {
        merge(cfg, &l.plant, &l.ctrl, &l.mixer).expect("merge")
    }

    #[test]
    fn three_lockstep_logs_merge_into_the_simulators_flight() {
        let (cfg, logs) = flight();
        let m = merged(&cfg, &logs);
        let sim = quadrig::sim::simulate(&cfg);
        assert_eq!(m.rows.len(), 200);
        assert_eq!(m.rows.len(), sim.rows.len());
        for (a, b) in m.rows.iter().zip(&sim.rows) {
            assert_eq!(a.tick, b.tick);
            assert_eq!(a.flags, b.flags, "tick {}", a.tick);
            assert!(a.compared_bits().eq(b.compared_bits()), "tick {}", a.tick);
        }
        // x_N, the plant's last record, with its stamp.
        assert_eq!(m.final_state, logs.plant[200].msg);
        assert_eq!(m.final_state.pos, sim.final_state.pos);
        assert_eq!(m.final_state.header.tick, 200);
        // One latency per cycle, as stamped.
        let mut want = Hist::new().unwrap();
        for k in 0..200 {
            want.record(fixture::s2a(k));
        }
        assert_eq!(m.sensor_to_actuator.summary(), want.summary());
        assert_eq!(m.sensor_to_actuator.summary().count, 200);
    }

    #[test]
    fn a_cycle_without_a_command_holds_the_last_one_and_is_flagged() {
        let (cfg, mut logs) = flight();
        logs.ctrl[10].present = 0;
        logs.mixer[11].present = 0;
        let m = merged(&cfg, &logs);
        assert_eq!(m.rows.len(), 200);
        let held = &logs.ctrl[9].msg;
        assert_eq!(m.rows[10].pos_ref, held.pos_ref);
        assert_eq!(m.rows[10].wrench, held.wrench);
        assert_ne!(m.rows[10].wrench, logs.ctrl[10].msg.wrench);
        assert_eq!(m.rows[10].flags & flags::MISSED, flags::MISSED);
        assert_eq!(m.rows[10].flags & flags::STALE, flags::STALE);
        assert_eq!(m.rows[11].omega_cmd, logs.mixer[10].msg.omega);
        assert_eq!(m.rows[11].flags & flags::MISSED, flags::MISSED);
        assert_eq!(m.rows[9].flags & (flags::MISSED | flags::STALE), 0);
        assert_eq!(m.rows[12].flags & (flags::MISSED | flags::STALE), 0);
        // No latency for the cycle the mixer did not run.
        assert_eq!(m.sensor_to_actuator.summary().count, 199);
    }

    #[test]
    fn a_stale_or_foreign_motor_command_has_no_latency() {
        let (cfg, mut logs) = flight();
        logs.mixer[5].flags |= flags::STALE;
        logs.mixer[6].input.tick = 5; // mixed from the previous cycle's command
        logs.plant[7].published = 0;
        let m = merged(&cfg, &logs);
        assert_eq!(m.sensor_to_actuator.summary().count, 197);
        assert_eq!(m.rows[5].flags & flags::STALE, flags::STALE);
    }

    #[test]
    fn rows_stop_at_the_first_cycle_without_a_state() {
        let (cfg, mut logs) = flight();
        for r in &mut logs.plant[50..] {
            r.present = 0;
        }
        let m = merged(&cfg, &logs);
        assert_eq!(m.rows.len(), 50);
        assert_eq!(m.rows.last().map(|r| r.tick), Some(49));
        // The state the flight stopped at: the plant's last record.
        assert_eq!(m.final_state, logs.plant[49].msg);
    }

    #[test]
    fn rows_stop_at_a_diverged_state() {
        let (cfg, mut logs) = flight();
        logs.plant[20].msg.pos[2] = f64::NAN;
        let m = merged(&cfg, &logs);
        assert_eq!(m.rows.len(), 20);
        assert_eq!(m.final_state.header.tick, 20);
        assert!(m.final_state.pos[2].is_nan());
    }
}
