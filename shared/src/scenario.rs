//! Reference trajectories (paper section 5): the fixed point, the spiral, a feasible
//! spiral for realistic airframes, and steps or waypoints from a file.

use crate::control::Reference;
use serde::{Deserialize, Serialize};

/// One waypoint of a file scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Time the waypoint is reached (steps: from which it holds), s.
    pub t: f64,
    /// Position, m.
    pub pos: [f64; 3],
    /// Yaw, rad.
    #[serde(default)]
    pub psi: f64,
}

/// The shape of a scenario's reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ScenarioKind {
    /// A step to a fixed point at t = 0 (section 5.1).
    FixedPoint {
        /// Target position, m.
        target: [f64; 3],
        /// Target yaw, rad.
        psi: f64,
    },
    /// `(R cos wt, R sin wt, c t)` with constant yaw (section 5.2).
    Spiral {
        /// Radius R, m.
        radius: f64,
        /// Angular rate w, rad/s.
        omega: f64,
        /// Climb rate c, m/s.
        climb: f64,
        /// Yaw, rad.
        psi: f64,
    },
    /// Piecewise-constant set-points: each waypoint holds from its time on.
    Steps {
        /// Waypoints in increasing time.
        waypoints: Vec<Waypoint>,
    },
    /// Smooth waypoints: quintic (minimum-jerk) segments, at rest at every waypoint.
    Waypoints {
        /// Waypoints in increasing time.
        waypoints: Vec<Waypoint>,
    },
}

/// A named scenario. (Unknown fields are refused by [`ScenarioKind`]: serde's
/// `deny_unknown_fields` does not combine with `flatten` on this struct.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Name used in results and run directories.
    pub name: String,
    /// The reference.
    #[serde(flatten)]
    pub kind: ScenarioKind,
}

/// The channels the metrics cover, in order.
pub const METRIC_CHANNELS: [&str; 4] = ["x", "y", "z", "psi"];

impl Scenario {
    /// The paper's fixed-point flight: x=10, y=5, z=3, psi=1 from rest at the origin.
    pub fn fixed_point() -> Self {
        Scenario {
            name: "fixed-point".into(),
            kind: ScenarioKind::FixedPoint {
                target: [10.0, 5.0, 3.0],
                psi: 1.0,
            },
        }
    }

    /// The paper's spiral: (4 cos 2t, 4 sin 2t, 0.5 t), psi = 0.2.
    pub fn spiral() -> Self {
        Scenario {
            name: "spiral".into(),
            kind: ScenarioKind::Spiral {
                radius: 4.0,
                omega: 2.0,
                climb: 0.5,
                psi: 0.2,
            },
        }
    }

    /// A spiral a real vehicle can fly: (2 cos t, 2 sin t, 0.5 t), psi = 0.2: 2 m/s^2 of
    /// centripetal acceleration (about 12 degrees of tilt) instead of the paper's 16 m/s^2.
    pub fn spiral_feasible() -> Self {
        Scenario {
            name: "spiral-feasible".into(),
            kind: ScenarioKind::Spiral {
                radius: 2.0,
                omega: 1.0,
                climb: 0.5,
                psi: 0.2,
            },
        }
    }

    /// Built-in scenarios by name.
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "fixed-point" => Some(Self::fixed_point()),
            "spiral" => Some(Self::spiral()),
            "spiral-feasible" => Some(Self::spiral_feasible()),
            _ => None,
        }
    }

    /// Names of the built-in scenarios.
    pub const BUILTIN: &'static [&'static str] = &["fixed-point", "spiral", "spiral-feasible"];

    /// The reference at time `t` (s).
    pub fn reference(&self, t: f64) -> Reference {
        match &self.kind {
            ScenarioKind::FixedPoint { target, psi } => Reference {
                pos: *target,
                psi: *psi,
                ..Default::default()
            },
            ScenarioKind::Spiral {
                radius,
                omega,
                climb,
                psi,
            } => {
                let (s, c) = (omega * t).sin_cos();
                let w2 = omega * omega;
                Reference {
                    pos: [radius * c, radius * s, climb * t],
                    vel: [-radius * omega * s, radius * omega * c, *climb],
                    acc: [-radius * w2 * c, -radius * w2 * s, 0.0],
                    psi: *psi,
                    ..Default::default()
                }
            }
            ScenarioKind::Steps { waypoints } => {
                let wp = waypoints
                    .iter()
                    .rev()
                    .find(|w| w.t <= t)
                    .or(waypoints.first());
                wp.map_or_else(Reference::default, |w| Reference {
                    pos: w.pos,
                    psi: w.psi,
                    ..Default::default()
                })
            }
            ScenarioKind::Waypoints { waypoints } => smooth(waypoints, t),
        }
    }

    /// The 3 % settling band of each metric channel (x, y, z, psi) and what it is 3 % of.
    pub fn bands(&self, start: &[f64; 4]) -> [(f64, String); 4] {
        let pct = |v: f64, what: String| (0.03 * v, what);
        match &self.kind {
            ScenarioKind::FixedPoint { target, psi } => {
                let goal = [target[0], target[1], target[2], *psi];
                std::array::from_fn(|i| {
                    let step = (goal[i] - start[i]).abs();
                    pct(step, format!("3% of the step size {step}"))
                })
            }
            ScenarioKind::Spiral {
                radius, climb, psi, ..
            } => [
                pct(*radius, format!("3% of the radius {radius} m")),
                pct(*radius, format!("3% of the radius {radius} m")),
                pct(
                    *radius,
                    format!("3% of the radius {radius} m (climb {climb} m/s)"),
                ),
                pct(
                    psi.abs().max(0.1),
                    format!("3% of max(|psi_d|, 0.1) = {} rad", psi.abs().max(0.1)),
                ),
            ],
            ScenarioKind::Steps { waypoints } | ScenarioKind::Waypoints { waypoints } => {
                std::array::from_fn(|i| {
                    let vals = waypoints
                        .iter()
                        .map(|w| if i < 3 { w.pos[i] } else { w.psi });
                    let first = if i < 3 { start[i] } else { start[3] };
                    let span = vals.fold(0.0f64, |m, v| m.max((v - first).abs())).max(0.1);
                    pct(
                        span,
                        format!("3% of the largest excursion max(span, 0.1) = {span}"),
                    )
                })
            }
        }
    }
}

/// Quintic rest-to-rest interpolation between waypoints.
fn smooth(wps: &[Waypoint], t: f64) -> Reference {
    let Some(first) = wps.first() else {
        return Reference::default();
    };
    if t <= first.t {
        return Reference {
            pos: first.pos,
            psi: first.psi,
            ..Default::default()
        };
    }
    for pair in wps.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        if t < b.t {
            let d = b.t - a.t;
            let s = (t - a.t) / d;
            let p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            let v = 30.0 * s * s * (1.0 - s) * (1.0 - s) / d;
            let ac = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (d * d);
            let lerp = |x: f64, y: f64| (x + (y - x) * p, (y - x) * v, (y - x) * ac);
            let mut r = Reference::default();
            for i in 0..3 {
                (r.pos[i], r.vel[i], r.acc[i]) = lerp(a.pos[i], b.pos[i]);
            }
            (r.psi, r.psi_d, r.psi_dd) = lerp(a.psi, b.psi);
            return r;
        }
    }
    let last = wps[wps.len() - 1];
    Reference {
        pos: last.pos,
        psi: last.psi,
        ..Default::default()
    }
}
