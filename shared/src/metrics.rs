//! Tracking and effort metrics (paper eqs. 45-46, docs/equations.md, eqs. 45-46), computed
//! online from telemetry rows without allocating.

use crate::control::wrap_angle;
use crate::telemetry::TelemetryRow;
use serde::{Deserialize, Serialize};

/// Per-channel tracking metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelMetrics {
    /// Integral of |e| (eq. 45, trapezoid rule).
    pub iae: f64,
    /// Integral of e^2 (eq. 46, trapezoid rule).
    pub ise: f64,
    /// Start of the final stay inside the band, s; `None` when the channel never settles.
    pub settling_s: Option<f64>,
    /// Half-width of the settling band.
    pub band: f64,
    /// What the band is 3 % of.
    pub band_ref: String,
    /// Largest error past the reference, opposite in sign to the initial error, as a
    /// percentage of the initial error (0 when the initial error is zero).
    pub overshoot_pct: f64,
}

/// Actuator effort.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Effort {
    /// Peak of U1, N.
    pub u1_peak: f64,
    /// RMS of U1, N.
    pub u1_rms: f64,
    /// Peak |U2..U4|, N m.
    pub torque_peak: [f64; 3],
    /// RMS of U2..U4, N m.
    pub torque_rms: [f64; 3],
    /// Chattering: total variation of U2..U4 over the flight, N m.
    pub chattering_tv: [f64; 3],
}

/// How hard the mixer clamped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClampDepth {
    /// Largest clamp, fraction of the w^2 range.
    pub max: f64,
    /// Mean clamp over the clamped cycles.
    pub mean: f64,
}

/// Metrics accumulator over the rows of one flight.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    h: f64,
    bands: [f64; 4],
    n: u64,
    sat: u64,
    clamp_sum: f64,
    clamp_max: f64,
    prev_abs: [f64; 4],
    prev_sq: [f64; 4],
    iae: [f64; 4],
    ise: [f64; 4],
    first_err: [f64; 4],
    overshoot: [f64; 4],
    last_outside: [Option<u64>; 4],
    last_tick: u64,
    u1_peak: f64,
    u1_sq: f64,
    tq_peak: [f64; 3],
    tq_sq: [f64; 3],
    tv: [f64; 3],
    prev_tq: [f64; 3],
}

/// The four metric errors (x, y, z, wrapped psi) of a row.
pub fn errors(r: &TelemetryRow) -> [f64; 4] {
    [
        r.pos[0] - r.pos_ref[0],
        r.pos[1] - r.pos_ref[1],
        r.pos[2] - r.pos_ref[2],
        wrap_angle(r.euler[2] - r.euler_ref[2]),
    ]
}

impl MetricsAccumulator {
    /// A new accumulator for step `h` and the half-widths of the four settling bands.
    pub fn new(h: f64, bands: [f64; 4]) -> Self {
        MetricsAccumulator {
            h,
            bands,
            n: 0,
            sat: 0,
            clamp_sum: 0.0,
            clamp_max: 0.0,
            prev_abs: [0.0; 4],
            prev_sq: [0.0; 4],
            iae: [0.0; 4],
            ise: [0.0; 4],
            first_err: [0.0; 4],
            overshoot: [0.0; 4],
            last_outside: [None; 4],
            last_tick: 0,
            u1_peak: 0.0,
            u1_sq: 0.0,
            tq_peak: [0.0; 3],
            tq_sq: [0.0; 3],
            tv: [0.0; 3],
            prev_tq: [0.0; 3],
        }
    }

    /// Adds the next row (rows must come in tick order).
    pub fn push(&mut self, r: &TelemetryRow) {
        let e = errors(r);
        for (i, &ei) in e.iter().enumerate() {
            let (a, s) = (ei.abs(), ei * ei);
            if self.n == 0 {
                self.first_err[i] = ei;
            } else {
                self.iae[i] += 0.5 * self.h * (a + self.prev_abs[i]);
                self.ise[i] += 0.5 * self.h * (s + self.prev_sq[i]);
            }
            self.prev_abs[i] = a;
            self.prev_sq[i] = s;
            if a > self.bands[i] {
                self.last_outside[i] = Some(r.tick);
            }
            let past = -self.first_err[i].signum() * ei;
            if self.first_err[i] != 0.0 && past > self.overshoot[i] {
                self.overshoot[i] = past;
            }
        }
        let u1 = r.wrench[0];
        self.u1_peak = self.u1_peak.max(u1.abs());
        self.u1_sq += u1 * u1;
        for i in 0..3 {
            let t = r.wrench[1 + i];
            self.tq_peak[i] = self.tq_peak[i].max(t.abs());
            self.tq_sq[i] += t * t;
            if self.n > 0 {
                self.tv[i] += (t - self.prev_tq[i]).abs();
            }
            self.prev_tq[i] = t;
        }
        if r.saturated() {
            self.sat += 1;
            self.clamp_sum += r.clamp_depth;
            self.clamp_max = self.clamp_max.max(r.clamp_depth);
        }
        self.last_tick = r.tick;
        self.n += 1;
    }

    /// Number of rows seen.
    pub fn rows(&self) -> u64 {
        self.n
    }

    /// Per-channel metrics; `band_refs` says what each band is 3 % of.
    pub fn channels(&self, band_refs: &[String; 4]) -> [ChannelMetrics; 4] {
        std::array::from_fn(|i| ChannelMetrics {
            iae: self.iae[i],
            ise: self.ise[i],
            settling_s: match self.last_outside[i] {
                None => Some(0.0),
                Some(k) if k == self.last_tick => None,
                Some(k) => Some((k + 1) as f64 * self.h),
            },
            band: self.bands[i],
            band_ref: band_refs[i].clone(),
            overshoot_pct: if self.first_err[i] == 0.0 {
                0.0
            } else {
                100.0 * self.overshoot[i] / self.first_err[i].abs()
            },
        })
    }

    /// Effort figures.
    pub fn effort(&self) -> Effort {
        let n = self.n.max(1) as f64;
        Effort {
            u1_peak: self.u1_peak,
            u1_rms: (self.u1_sq / n).sqrt(),
            torque_peak: self.tq_peak,
            torque_rms: self.tq_sq.map(|s| (s / n).sqrt()),
            chattering_tv: self.tv,
        }
    }

    /// Fraction of cycles with any motor clamped.
    pub fn saturation_fraction(&self) -> f64 {
        self.sat as f64 / self.n.max(1) as f64
    }

    /// How far the mixer clamped: the largest and the mean (over clamped cycles) change of
    /// a motor's w^2, as a fraction of its w^2 range.
    pub fn clamp_depth(&self) -> ClampDepth {
        ClampDepth {
            max: self.clamp_max,
            mean: if self.sat == 0 {
                0.0
            } else {
                self.clamp_sum / self.sat as f64
            },
        }
    }
}
