//! Motor mixer and limiter: eq. 2's inverse with per-motor limits and a saturation
//! priority (docs/equations.md, eq. 2).

use crate::model::{signed_sq, signed_sqrt, Airframe};
use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

/// What the mixer gives up when the demanded wrench does not fit the motor limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SaturationPriority {
    /// PX4's multicopter order: keep roll and pitch (scaled only if they alone do not fit),
    /// shift collective thrust to make room, and give up yaw first.
    #[default]
    Px4,
    /// Keep collective thrust; scale all three torques down together until they fit.
    Thrust,
    /// Clamp each motor on its own (no priority; distorts every axis).
    Clip,
}

/// Result of one mix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mix {
    /// Motor speed commands, rad/s (signed for an ideal actuator).
    pub omega: [f64; 4],
    /// The wrench the commanded speeds produce.
    pub wrench: [f64; 4],
    /// Whether any motor was limited.
    pub saturated: bool,
    /// Largest change of any motor's w^2, as a fraction of the w^2 range.
    pub clamp_depth: f64,
}

/// The mixer for one airframe.
#[derive(Debug, Clone)]
pub struct Mixer {
    alloc: Matrix4<f64>,
    inv: Matrix4<f64>,
    ideal: bool,
    lo: f64,
    hi: f64,
    priority: SaturationPriority,
}

impl Mixer {
    /// Builds the mixer; the allocation matrix of a valid airframe is invertible.
    pub fn new(af: &Airframe, priority: SaturationPriority) -> Self {
        let alloc = af.allocation();
        let inv = alloc.try_inverse().unwrap_or_else(Matrix4::zeros);
        Mixer {
            alloc,
            inv,
            ideal: af.motor.ideal,
            lo: af.motor.w_min * af.motor.w_min,
            hi: af.motor.w_max * af.motor.w_max,
            priority,
        }
    }

    /// Eq. 2's inverse: the (signed) w^2 that produce `u` exactly.
    pub fn inverse(&self, u: &[f64; 4]) -> [f64; 4] {
        let s = self.inv * Vector4::new(u[0], u[1], u[2], u[3]);
        [s[0], s[1], s[2], s[3]]
    }

    /// Eq. 2: the wrench of the (signed) w^2 vector `sq`.
    pub fn forward(&self, sq: &[f64; 4]) -> [f64; 4] {
        let u = self.alloc * Vector4::new(sq[0], sq[1], sq[2], sq[3]);
        [u[0], u[1], u[2], u[3]]
    }

    /// Every motor at its lower limit (zero speed on an ideal actuator): what goes out when
    /// no valid command has been seen.
    pub fn idle(&self) -> Mix {
        let sq = if self.ideal { [0.0; 4] } else { [self.lo; 4] };
        Mix {
            omega: sq.map(f64::sqrt),
            wrench: self.forward(&sq),
            saturated: false,
            clamp_depth: 0.0,
        }
    }

    /// Mixes a demanded wrench `(U1, U2, U3, U4)` into motor speeds within limits. The input
    /// must be finite ([`crate::node::MixerNode`] refuses any other).
    pub fn mix(&self, u: &[f64; 4]) -> Mix {
        let want = self.inverse(u);
        if self.ideal {
            let omega = want.map(signed_sqrt);
            let sq = omega.map(signed_sq);
            return Mix {
                omega,
                wrench: self.forward(&sq),
                saturated: false,
                clamp_depth: 0.0,
            };
        }
        let (lo, hi) = (self.lo, self.hi);
        let sq = match self.priority {
            SaturationPriority::Clip => want,
            SaturationPriority::Thrust => {
                let t = self.inverse(&[u[0], 0.0, 0.0, 0.0]);
                let tq = self.inverse(&[0.0, u[1], u[2], u[3]]);
                let k = fit_scale(&t, &tq, lo, hi);
                add(&t, &tq, k)
            }
            SaturationPriority::Px4 => {
                let t = self.inverse(&[u[0], 0.0, 0.0, 0.0]);
                let rp = self.inverse(&[0.0, u[1], u[2], 0.0]);
                let yaw = self.inverse(&[0.0, 0.0, 0.0, u[3]]);
                // 1. Roll and pitch alone must fit in the range: scale them only if not.
                let spread = max4(&rp) - min4(&rp);
                let k_rp = if spread > hi - lo {
                    (hi - lo) / spread
                } else {
                    1.0
                };
                let mut m = add(&t, &rp, k_rp);
                // 2. Shift collective to bring roll/pitch inside the limits.
                let (mx, mn) = (max4(&m), min4(&m));
                let shift = if mx > hi {
                    hi - mx
                } else if mn < lo {
                    lo - mn
                } else {
                    0.0
                };
                m = m.map(|v| v + shift);
                // 3. Yaw gets what room is left.
                let k_y = fit_scale(&m, &yaw, lo, hi);
                add(&m, &yaw, k_y)
            }
        };
        let sq = sq.map(|v| v.clamp(lo, hi));
        let mut depth: f64 = 0.0;
        for i in 0..4 {
            depth = depth.max((want[i] - sq[i]).abs() / (hi - lo));
        }
        let saturated = depth > 1e-12;
        let omega = sq.map(f64::sqrt);
        Mix {
            omega,
            wrench: self.forward(&sq),
            saturated,
            clamp_depth: if saturated { depth } else { 0.0 },
        }
    }
}

fn add(a: &[f64; 4], b: &[f64; 4], k: f64) -> [f64; 4] {
    [
        a[0] + k * b[0],
        a[1] + k * b[1],
        a[2] + k * b[2],
        a[3] + k * b[3],
    ]
}

fn max4(a: &[f64; 4]) -> f64 {
    a[0].max(a[1]).max(a[2]).max(a[3])
}

fn min4(a: &[f64; 4]) -> f64 {
    a[0].min(a[1]).min(a[2]).min(a[3])
}

/// Largest `k` in `[0, 1]` with `lo <= base + k d <= hi` per motor (base assumed inside).
fn fit_scale(base: &[f64; 4], d: &[f64; 4], lo: f64, hi: f64) -> f64 {
    let mut k: f64 = 1.0;
    for i in 0..4 {
        let b = base[i].clamp(lo, hi);
        if d[i] > 0.0 {
            k = k.min((hi - b) / d[i]);
        } else if d[i] < 0.0 {
            k = k.min((lo - b) / d[i]);
        }
    }
    k.max(0.0)
}
