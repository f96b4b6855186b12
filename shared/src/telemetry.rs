//! One telemetry row per cycle, assembled from the three messages of that cycle.

use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
use serde::{Deserialize, Serialize};

/// A row of the telemetry: the state `x_k`, the command `u_k` and the motor command `m_k`
/// of cycle `k`, with the per-cycle flags and (in the rig) wall-clock timing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TelemetryRow {
    /// Cycle index k.
    pub tick: u64,
    /// Simulated time k T, s.
    pub t: f64,
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
    /// Euler angles, rad.
    pub euler: [f64; 3],
    /// Body rates, rad/s.
    pub rates: [f64; 3],
    /// Motor speeds of the state, rad/s.
    pub motor_speeds: [f64; 4],
    /// Position reference, m.
    pub pos_ref: [f64; 3],
    /// Attitude reference (filtered phi_d, theta_d; psi_d), rad.
    pub euler_ref: [f64; 3],
    /// Commanded wrench U1..U4.
    pub wrench: [f64; 4],
    /// Motor speed command, rad/s.
    pub omega_cmd: [f64; 4],
    /// Wrench after the limiter.
    pub wrench_applied: [f64; 4],
    /// Clamp depth (fraction of the w^2 range).
    pub clamp_depth: f64,
    /// Union of the flags of the three messages ([`quadrig_msg::flags`]).
    pub flags: u32,
}

impl TelemetryRow {
    /// The row of cycle `k` from its three messages; `t = k h`.
    pub fn from_msgs(s: &PlantState, c: &ControlCmd, m: &MotorCmd, h: f64) -> Self {
        TelemetryRow {
            tick: s.header.tick,
            t: s.header.tick as f64 * h,
            pos: s.pos,
            vel: s.vel,
            euler: s.euler,
            rates: s.body_rates,
            motor_speeds: s.motor_speeds,
            pos_ref: c.pos_ref,
            euler_ref: c.euler_ref,
            wrench: c.wrench,
            omega_cmd: m.omega,
            wrench_applied: m.wrench_applied,
            clamp_depth: m.clamp_depth,
            flags: s.flags | c.flags | m.flags,
        }
    }

    /// Whether the mixer clamped a motor in this cycle.
    pub fn saturated(&self) -> bool {
        self.flags & flags::SATURATED != 0
    }

    /// The f64 fields that "bit-identical" compares (state, wrench and motor commands).
    pub fn compared_bits(&self) -> impl Iterator<Item = u64> + '_ {
        self.pos
            .iter()
            .chain(&self.vel)
            .chain(&self.euler)
            .chain(&self.rates)
            .chain(&self.motor_speeds)
            .chain(&self.wrench)
            .chain(&self.omega_cmd)
            .map(|v| v.to_bits())
    }

    /// CSV header matching [`TelemetryRow::csv_fields`].
    pub const CSV_HEADER: &'static str = "tick,t,x,y,z,vx,vy,vz,phi,theta,psi,p,q,r,w1,w2,w3,w4,\
x_ref,y_ref,z_ref,phi_ref,theta_ref,psi_ref,U1,U2,U3,U4,w1_cmd,w2_cmd,w3_cmd,w4_cmd,\
U1_applied,U2_applied,U3_applied,U4_applied,clamp_depth,flags";

    /// The floats of the row in CSV order (after `tick`; `flags` comes last, separately).
    pub fn floats(&self) -> [f64; 36] {
        let mut out = [0.0; 36];
        let parts: [&[f64]; 11] = [
            &[self.t],
            &self.pos,
            &self.vel,
            &self.euler,
            &self.rates,
            &self.motor_speeds,
            &self.pos_ref,
            &self.euler_ref,
            &self.wrench,
            &self.omega_cmd,
            &self.wrench_applied,
        ];
        let mut i = 0;
        for p in parts {
            for v in p {
                out[i] = *v;
                i += 1;
            }
        }
        out[i] = self.clamp_depth;
        out
    }

    /// Rebuilds a row from its tick, floats and flags (the inverse of [`Self::floats`]).
    pub fn from_floats(tick: u64, f: &[f64; 36], flags: u32) -> Self {
        let a3 = |i: usize| [f[i], f[i + 1], f[i + 2]];
        let a4 = |i: usize| [f[i], f[i + 1], f[i + 2], f[i + 3]];
        TelemetryRow {
            tick,
            t: f[0],
            pos: a3(1),
            vel: a3(4),
            euler: a3(7),
            rates: a3(10),
            motor_speeds: a4(13),
            pos_ref: a3(17),
            euler_ref: a3(20),
            wrench: a4(23),
            omega_cmd: a4(27),
            wrench_applied: a4(31),
            clamp_depth: f[35],
            flags,
        }
    }
}
