//! The in-process simulator (lockstep, no real time) and the evaluation of a flight, shared
//! with the rig: both turn telemetry rows into the same [`MetricsReport`].

use crate::config::{RunConfig, SCHEMA_VERSION};
use crate::control::CHANNELS;
use crate::metrics::{ChannelMetrics, ClampDepth, Effort, MetricsAccumulator};
use crate::node::{CtrlNode, MixerNode, PlantNode};
use crate::telemetry::TelemetryRow;
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
use serde::{Deserialize, Serialize};

/// Position beyond which a flight counts as diverged, m.
pub const DIVERGED_POS: f64 = 1.0e4;
/// Speed or rate beyond which a flight counts as diverged (m/s or rad/s).
pub const DIVERGED_RATE: f64 = 1.0e4;

/// How a flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    /// Flew the whole duration with a finite, bounded state.
    Ok,
    /// A non-finite state, or one beyond the bounds.
    Diverged,
    /// Hit the ground faster than the airframe's crash speed.
    Crashed,
}

/// Why a state counts as diverged, if it does.
pub fn divergence(s: &PlantState) -> Option<String> {
    let all = s
        .pos
        .iter()
        .chain(&s.vel)
        .chain(&s.euler)
        .chain(&s.body_rates)
        .chain(&s.motor_speeds);
    if all.clone().any(|v| !v.is_finite()) {
        return Some(format!("non-finite state at tick {}", s.header.tick));
    }
    if s.pos.iter().any(|v| v.abs() > DIVERGED_POS) {
        return Some(format!(
            "|position| > {DIVERGED_POS} m at tick {}",
            s.header.tick
        ));
    }
    if s.vel
        .iter()
        .chain(&s.body_rates)
        .any(|v| v.abs() > DIVERGED_RATE)
    {
        return Some(format!(
            "|velocity| or |rate| > {DIVERGED_RATE} at tick {}",
            s.header.tick
        ));
    }
    None
}

/// A flown trajectory: one row per cycle and the final state `x_N`.
#[derive(Debug, Clone)]
pub struct Flight {
    /// Telemetry rows, ticks 0..N-1 (fewer if the flight diverged).
    pub rows: Vec<TelemetryRow>,
    /// The state after the last cycle.
    pub final_state: PlantState,
}

/// Runs the three nodes chained in one process, in lockstep (docs/design.md, timing model).
/// Stops early if the state diverges.
pub fn simulate(cfg: &RunConfig) -> Flight {
    simulate_blocks(cfg, usize::MAX, &mut |_| {})
}

/// [`simulate`], handing each completed block of `block` rows (rows `j * block ..
/// (j + 1) * block`) to `sink` as soon as its last row is computed, so that a caller can
/// work on them while the flight goes on. A last, shorter block is not handed over; all
/// rows are in the returned [`Flight`] as well.
pub fn simulate_blocks(
    cfg: &RunConfig,
    block: usize,
    sink: &mut dyn FnMut(&[TelemetryRow]),
) -> Flight {
    let block = block.max(1);
    let n = cfg.sim.cycles();
    let h = cfg.sim.period();
    let mut plant = PlantNode::new(cfg);
    let mut ctrl = CtrlNode::new(cfg);
    let mut mixer = MixerNode::new(cfg);
    let mut rows = Vec::with_capacity(n);
    let mut last: Option<MotorCmd> = None;
    // The command in effect (a law that gave no answer leaves the previous one).
    let mut held = ControlCmd::default();
    for _ in 0..n {
        let s = plant.step(last.as_ref());
        if divergence(&s).is_some() {
            return Flight {
                rows,
                final_state: s,
            };
        }
        let c = ctrl.step(&s);
        // As the mixer process: once per period, with this period's command and state.
        let m = mixer.step(s.header.tick, c.as_ref(), Some(&s));
        held = c.unwrap_or(held);
        rows.push(TelemetryRow::from_msgs(&s, &held, &m, h));
        if rows.len().is_multiple_of(block) {
            sink(&rows[rows.len() - block..]);
        }
        last = Some(m);
    }
    let final_state = plant.step(last.as_ref());
    Flight { rows, final_state }
}

/// The final state, as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalState {
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Euler angles, rad.
    pub euler: [f64; 3],
    /// Body rates, rad/s.
    pub rates: [f64; 3],
}

/// Fractional-operator settings as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoReport {
    /// Method name.
    pub method: String,
    /// Order.
    pub alpha: f64,
    /// GL window in samples (the whole flight for gl-full).
    pub window: usize,
    /// Oustaloup band, rad/s.
    pub band: [f64; 2],
    /// Oustaloup N.
    pub n: usize,
}

/// The four metric channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Channels {
    /// x.
    pub x: ChannelMetrics,
    /// y.
    pub y: ChannelMetrics,
    /// z.
    pub z: ChannelMetrics,
    /// yaw.
    pub psi: ChannelMetrics,
}

/// The metrics JSON of one flight (`metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsReport {
    /// Schema version.
    pub schema_version: u32,
    /// How the flight ended.
    pub status: Status,
    /// Why, when not `ok`.
    pub status_reason: Option<String>,
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// Airframe preset.
    pub airframe: String,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Planned duration, s.
    pub duration_s: f64,
    /// Cycles evaluated.
    pub cycles: u64,
    /// Cycles planned.
    pub cycles_planned: u64,
    /// Resolved gains per channel (and the PID cascade).
    pub gains: serde_json::Value,
    /// Fractional operator settings.
    pub fo: FoReport,
    /// Tracking metrics.
    pub channels: Channels,
    /// Effort.
    pub effort: Effort,
    /// Fraction of cycles with a motor clamped.
    pub saturation_fraction: f64,
    /// How far the mixer clamped.
    pub clamp_depth: ClampDepth,
    /// Cycles flagged stale, lost or missed (0 in the simulator).
    pub flagged_cycles: u64,
    /// The state after the last cycle.
    pub final_state: FinalState,
    /// Hash of the resolved configuration.
    pub config_hash: String,
}

/// Evaluates a flight from its rows: status, tracking, effort, saturation.
pub fn evaluate(cfg: &RunConfig, rows: &[TelemetryRow], final_state: &PlantState) -> MetricsReport {
    let mut e = Evaluator::new(cfg);
    rows.iter().for_each(|r| e.push(r));
    e.finish(final_state)
}

/// [`evaluate`] row by row, as a flight goes: its memory does not grow with the flight.
#[derive(Debug, Clone)]
pub struct Evaluator {
    cfg: RunConfig,
    /// Set by the first row (the settling bands are around its start).
    acc: Option<(MetricsAccumulator, [String; 4])>,
    rows: u64,
    flagged: u64,
    crashed: Option<u64>,
}

impl Evaluator {
    /// Nothing evaluated yet, of a flight of `cfg`.
    pub fn new(cfg: &RunConfig) -> Self {
        Evaluator {
            cfg: cfg.clone(),
            acc: None,
            rows: 0,
            flagged: 0,
            crashed: None,
        }
    }

    /// The flight's next row.
    pub fn push(&mut self, r: &TelemetryRow) {
        let (acc, _) = self.acc.get_or_insert_with(|| {
            let start = [r.pos[0], r.pos[1], r.pos[2], r.euler[2]];
            let bands = self.cfg.scenario.bands(&start);
            let acc = MetricsAccumulator::new(self.cfg.sim.period(), bands.clone().map(|b| b.0));
            (acc, bands.map(|b| b.1))
        });
        acc.push(r);
        self.rows += 1;
        if r.flags & (flags::STALE | flags::LOST | flags::MISSED) != 0 {
            self.flagged += 1;
        }
        if self.crashed.is_none() && r.flags & flags::CRASHED != 0 {
            self.crashed = Some(r.tick);
        }
    }

    /// The rows pushed.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The report, the flight having ended in `final_state`.
    pub fn finish(self, final_state: &PlantState) -> MetricsReport {
        let cfg = &self.cfg;
        let (acc, refs) = self.acc.unwrap_or_else(|| {
            let bands = cfg.scenario.bands(&[0.0; 4]);
            (
                MetricsAccumulator::new(cfg.sim.period(), bands.clone().map(|b| b.0)),
                bands.map(|b| b.1),
            )
        });
        let (flagged, crashed, n) = (self.flagged, self.crashed, self.rows);
        let planned = cfg.sim.cycles() as u64;
        let (status, reason) = if let Some(why) = divergence(final_state) {
            (Status::Diverged, Some(why))
        } else if n < planned {
            (
                Status::Diverged,
                Some(format!("stopped after {n} of {planned} cycles")),
            )
        } else if let Some(k) =
            crashed.or((final_state.flags & flags::CRASHED != 0).then_some(planned))
        {
            (
                Status::Crashed,
                Some(format!(
                    "ground impact faster than {} m/s at tick {k}",
                    cfg.airframe.crash_speed
                )),
            )
        } else {
            (Status::Ok, None)
        };
        let [x, y, z, psi] = acc.channels(&refs);
        let g = cfg.controller.resolved_gains();
        let mut gains = serde_json::Map::new();
        for (name, ch) in CHANNELS.iter().zip(g.channels) {
            gains.insert((*name).into(), serde_json::to_value(ch).unwrap_or_default());
        }
        gains.insert(
            "pid".into(),
            serde_json::to_value(g.pid).unwrap_or_default(),
        );
        gains.insert(
            "tuning".into(),
            serde_json::to_value(cfg.controller.tuning).unwrap_or_default(),
        );
        let fo = &cfg.controller.fo;
        let window = if fo.method == crate::fractional::FoMethod::GlFull {
            cfg.sim.cycles() + 1
        } else {
            fo.window
        };
        MetricsReport {
            schema_version: SCHEMA_VERSION,
            status,
            status_reason: reason,
            scenario: cfg.scenario.name.clone(),
            controller: cfg.controller.label().into(),
            airframe: cfg.airframe.preset.clone(),
            rate_hz: cfg.sim.rate_hz,
            duration_s: cfg.sim.duration_s,
            cycles: acc.rows(),
            cycles_planned: planned,
            gains: serde_json::Value::Object(gains),
            fo: FoReport {
                method: fo.method.as_str().into(),
                alpha: fo.alpha,
                window,
                band: fo.band,
                n: fo.n,
            },
            channels: Channels { x, y, z, psi },
            effort: acc.effort(),
            saturation_fraction: acc.saturation_fraction(),
            clamp_depth: acc.clamp_depth(),
            flagged_cycles: flagged,
            final_state: FinalState {
                pos: final_state.pos,
                vel: final_state.vel,
                euler: final_state.euler,
                rates: final_state.body_rates,
            },
            config_hash: format!("{:016x}", cfg.hash()),
        }
    }
}
