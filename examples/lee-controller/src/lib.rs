//! The geometric tracking controller on SE(3) of T. Lee, M. Leok and N. H. McClamroch,
//! "Geometric tracking control of a quadrotor UAV on SE(3)", CDC 2010, as a quadrig plug-in
//! law. The gains are RotorPy's defaults for its Hummingbird, scaled by mass and inertia
//! as RotorPy does.
//!
//! With the position error `e_x`, the velocity error `e_v`, the attitude `R` (ZYX from
//! the measured Euler angles) and the body rates `W`:
//!
//! - `F = m (-Kp e_x - Kd e_v + a_ref + g e3)`, thrust `f = F . R e3` (eq. 12 of the paper);
//! - `R_d = [b2 x b3, b2, b3]` with `b3 = F / |F|`, `b2 = b3 x b1c / |b3 x b1c|` and
//!   `b1c = (cos yaw_ref, sin yaw_ref, 0)`;
//! - `e_R = vee(R_d^T R - R^T R_d) / 2`, `e_W = W - R^T R_d W_d` with `W_d = (0, 0, yaw rate)`;
//! - `M = J (-kR e_R - kW e_W) + W x J W` (eq. 13, its feed-forward of the desired angular
//!   acceleration left out, as RotorPy does).
//!
//! It keeps no memory, so a gap or a reset changes nothing.

use quadrig::control::law::{
    register as register_law, ControlLaw, LawError, LawSetup, LawSpec, Param,
};
use quadrig::control::{Command, Measured, Reference};

/// The law's parameters, in vector order (what `tune` searches).
pub const PARAMS: [Param; 6] = [
    Param {
        name: "kp_xy",
        about: "horizontal position gain, 1/s^2",
        default: 6.5,
        min: 0.1,
        max: 100.0,
    },
    Param {
        name: "kp_z",
        about: "vertical position gain, 1/s^2",
        default: 15.0,
        min: 0.1,
        max: 200.0,
    },
    Param {
        name: "kd_xy",
        about: "horizontal velocity gain, 1/s",
        default: 4.0,
        min: 0.1,
        max: 50.0,
    },
    Param {
        name: "kd_z",
        about: "vertical velocity gain, 1/s",
        default: 9.0,
        min: 0.1,
        max: 50.0,
    },
    Param {
        name: "k_att",
        about: "attitude gain kR, 1/s^2",
        default: 544.0,
        min: 1.0,
        max: 5000.0,
    },
    Param {
        name: "k_rate",
        about: "body-rate gain kW, 1/s",
        default: 46.64,
        min: 0.1,
        max: 500.0,
    },
];

/// The law as the registry knows it.
pub const SPEC: LawSpec = LawSpec {
    name: "lee",
    about: "geometric tracking on SE(3) (Lee, Leok, McClamroch 2010)",
    params: &PARAMS,
    build,
};

/// Registers `lee` for this process.
pub fn register() -> Result<(), LawError> {
    register_law(SPEC)
}

/// One Lee controller.
pub struct Lee {
    kp: [f64; 3],
    kd: [f64; 3],
    k_att: f64,
    k_rate: f64,
    mass: f64,
    inertia: [f64; 3],
    g: f64,
}

fn build(s: &LawSetup) -> Box<dyn ControlLaw> {
    let p = |n: &str| s.param(n).expect("declared");
    Box::new(Lee {
        kp: [p("kp_xy"), p("kp_xy"), p("kp_z")],
        kd: [p("kd_xy"), p("kd_xy"), p("kd_z")],
        k_att: p("k_att"),
        k_rate: p("k_rate"),
        mass: s.model.mass,
        inertia: s.model.inertia,
        g: s.model.g,
    })
}

type M3 = [[f64; 3]; 3];

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// `A^T B`.
fn tmul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[k][i] * b[k][j]).sum();
        }
    }
    c
}

/// `A^T v`.
fn tmulv(a: &M3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| a[k][i] * v[k]).sum())
}

/// ZYX rotation (body to world) of roll, pitch, yaw.
fn rotation(e: [f64; 3]) -> M3 {
    let (sf, cf) = e[0].sin_cos();
    let (st, ct) = e[1].sin_cos();
    let (sp, cp) = e[2].sin_cos();
    [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]
}

impl ControlLaw for Lee {
    fn step(&mut self, m: &Measured, r: &Reference, _steps: u64) -> Option<Command> {
        // F = m (-Kp e_x - Kd e_v + a_ref + g e3).
        let f: [f64; 3] = std::array::from_fn(|i| {
            let acc =
                -self.kp[i] * (m.pos[i] - r.pos[i]) - self.kd[i] * (m.vel[i] - r.vel[i]) + r.acc[i];
            self.mass * (acc + if i == 2 { self.g } else { 0.0 })
        });
        let rot = rotation(m.euler);
        let b3 = [rot[0][2], rot[1][2], rot[2][2]];
        let thrust = dot(f, b3).max(0.0);
        let b3d = unit(f);
        let b1c = [r.psi.cos(), r.psi.sin(), 0.0];
        let b2d = unit(cross(b3d, b1c));
        let b1d = cross(b2d, b3d);
        let rd: M3 = std::array::from_fn(|i| [b1d[i], b2d[i], b3d[i]]);
        let a = tmul(&rd, &rot);
        let b = tmul(&rot, &rd);
        // vee of the skew-symmetric (A - A^T) / 2, A = R_d^T R.
        let e_r = [
            0.5 * (a[2][1] - b[2][1]),
            0.5 * (a[0][2] - b[0][2]),
            0.5 * (a[1][0] - b[1][0]),
        ];
        let w = m.body_rates;
        let wd_body = {
            // R^T R_d (0, 0, yaw rate).
            let v = [rd[0][2] * r.psi_d, rd[1][2] * r.psi_d, rd[2][2] * r.psi_d];
            tmulv(&rot, v)
        };
        let e_w = [w[0] - wd_body[0], w[1] - wd_body[1], w[2] - wd_body[2]];
        let j = self.inertia;
        let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
        let gyro = cross(w, jw);
        let moment: [f64; 3] =
            std::array::from_fn(|i| j[i] * (-self.k_att * e_r[i] - self.k_rate * e_w[i]) + gyro[i]);
        // ZYX angles of R_d, for the telemetry.
        let euler_ref = [
            rd[2][1].atan2(rd[2][2]),
            (-rd[2][0]).clamp(-1.0, 1.0).asin(),
            rd[1][0].atan2(rd[0][0]),
        ];
        Some(Command {
            wrench: [thrust, moment[0], moment[1], moment[2]],
            euler_ref,
        })
    }

    fn reset(&mut self) {}
}
