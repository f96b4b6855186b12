//! Airframes and the plant dynamics (paper section 2, eqs. 1-2; docs/equations.md, eq. 1).
//!
//! Two dynamics models share one 16-element state `[pos, vel, euler, rates, motors]`:
//! - [`Dynamics::PaperEq1`]: eq. 1 as printed, where `rates` are Euler-angle rates;
//! - [`Dynamics::RigidBody`]: full rigid body, `rates` are body rates `(p, q, r)` and the
//!   Euler angles follow the ZYX kinematics.
//!
//! Integration is RK4 with the motor command held over the step (zero-order hold).

use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

/// Standard gravity used by the presets, m/s^2 (Table 1 uses 9.8).
pub const G_PAPER: f64 = 9.8;

/// Rotor arrangement; each has its own allocation matrix (eq. 2 for `Plus`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Geometry {
    /// Motors on the body axes (eq. 2).
    Plus,
    /// Motors at 45 degrees between the body axes.
    X,
    /// Four rotors placed by [`Airframe::rotors`] (TOML `[[airframe.rotors]]`).
    Custom,
}

/// The direction a rotor turns, seen from above (from +z of the body FLU frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Spin {
    /// Counter-clockwise seen from above: its reaction torque on the body is clockwise (-z).
    Ccw,
    /// Clockwise seen from above: its reaction torque on the body is counter-clockwise (+z).
    Cw,
}

impl Spin {
    /// The sign `s` of the rotor's yaw moment `s d w^2` about body +z: +1 for `Cw`, -1 for
    /// `Ccw`.
    pub fn sign(self) -> f64 {
        match self {
            Spin::Cw => 1.0,
            Spin::Ccw => -1.0,
        }
    }

    /// The spin whose [`Spin::sign`] has the sign of `s` (`Cw` for `s > 0`).
    pub fn of_sign(s: f64) -> Self {
        if s > 0.0 {
            Spin::Cw
        } else {
            Spin::Ccw
        }
    }
}

/// One rotor of a [`Geometry::Custom`] airframe: its hub in the body FLU frame (x forward,
/// y left, metres; thrust along body +z) and the direction it turns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rotor {
    /// Forward offset of the hub from the centre of mass, m.
    pub x: f64,
    /// Leftward offset of the hub from the centre of mass, m.
    pub y: f64,
    /// Direction of rotation seen from above.
    pub spin: Spin,
}

/// Which equations of motion the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Dynamics {
    /// Eq. 1 as printed: Euler-angle rates used as body rates.
    PaperEq1,
    /// Full rigid-body dynamics with ZYX Euler kinematics and rotor gyroscopics.
    RigidBody,
}

/// Motor model: limits and first-order lag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    /// Ideal actuator: signed w^2, no limits, no lag (the `paper` airframe).
    pub ideal: bool,
    /// Minimum speed, rad/s (ignored when ideal).
    pub w_min: f64,
    /// Maximum speed, rad/s (ignored when ideal).
    pub w_max: f64,
    /// First-order time constant, s (0 = instantaneous).
    pub tau: f64,
}

/// A vehicle: mass, geometry, inertia, rotor coefficients and plant options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Airframe {
    /// Preset this airframe started from.
    pub preset: String,
    /// Where the numbers come from.
    pub source: String,
    /// Mass m, kg.
    pub mass: f64,
    /// Arm length l (centre to rotor), m.
    pub arm: f64,
    /// Principal inertia (Ix, Iy, Iz), kg m^2.
    pub inertia: [f64; 3],
    /// Thrust coefficient b: thrust = b w^2, N s^2.
    pub b: f64,
    /// Yaw-moment coefficient d: torque = d w^2, N m s^2.
    pub d: f64,
    /// Gravity g, m/s^2.
    pub g: f64,
    /// Rotor inertia Jr, kg m^2.
    pub jr: f64,
    /// Rotor arrangement.
    pub geometry: Geometry,
    /// The four rotors of a [`Geometry::Custom`] airframe, in motor order (empty for `plus`
    /// and `x`, whose layout is fixed; left out of the TOML when empty).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rotors: Vec<Rotor>,
    /// Equations of motion.
    pub dynamics: Dynamics,
    /// Motor model.
    pub motor: Motor,
    /// Ground plane at z = 0.
    pub ground: bool,
    /// Vertical speed at ground contact above which the flight is `crashed`, m/s.
    pub crash_speed: f64,
    /// Linear translational drag (kdx, kdy, kdz), N s/m.
    pub drag_lin: [f64; 3],
    /// Linear rotational drag (kax, kay, kaz), N m s/rad.
    pub drag_rot: [f64; 3],
}

impl Airframe {
    /// Table 1 with eq. 1 as written: "+" layout, ideal actuator, no ground, no drag.
    pub fn paper() -> Self {
        Airframe {
            preset: "paper".into(),
            source: "Zhang et al., Table 1 and eqs. 1-2 (ideal actuator, as printed)".into(),
            mass: 2.0,
            arm: 0.21,
            inertia: [1.22, 1.22, 2.2],
            b: 5.0,
            d: 2.0,
            g: G_PAPER,
            jr: 0.2,
            geometry: Geometry::Plus,
            rotors: Vec::new(),
            dynamics: Dynamics::PaperEq1,
            motor: Motor {
                ideal: true,
                w_min: 0.0,
                w_max: f64::INFINITY,
                tau: 0.0,
            },
            ground: false,
            crash_speed: f64::INFINITY,
            drag_lin: [0.0; 3],
            drag_rot: [0.0; 3],
        }
    }

    /// The AscTec Hummingbird as modelled in RotorS (Furrer et al., "RotorS - A Modular
    /// Gazebo MAV Simulator Framework", Robot Operating System, Springer 2016;
    /// `rotors_description/urdf/hummingbird.xacro`): m = 0.68 kg body + 4 x 0.009 kg rotors,
    /// arm 0.17 m, I = diag(0.007, 0.007, 0.012) kg m^2, motor constant 8.54858e-6 N s^2,
    /// moment constant 0.016 m, max 838 rad/s, time constant 0.0125 s (up), "+" layout.
    /// Rotor inertia estimated from a 9 g, 0.1 m radius rotor (thin rod about its centre).
    pub fn hummingbird() -> Self {
        let b = 8.54858e-6;
        Airframe {
            preset: "hummingbird".into(),
            source: "AscTec Hummingbird, RotorS hummingbird.xacro (Furrer et al. 2016)".into(),
            mass: 0.716,
            arm: 0.17,
            inertia: [0.007, 0.007, 0.012],
            b,
            d: b * 0.016,
            g: 9.81,
            jr: 0.009 * 0.2 * 0.2 / 12.0,
            geometry: Geometry::Plus,
            rotors: Vec::new(),
            dynamics: Dynamics::RigidBody,
            motor: Motor {
                ideal: false,
                w_min: 0.0,
                w_max: 838.0,
                tau: 0.0125,
            },
            ground: true,
            crash_speed: 3.0,
            drag_lin: [0.0; 3],
            drag_rot: [0.0; 3],
        }
    }

    /// RotorPy 3.0's AscTec Hummingbird (`rotorpy/vehicles/hummingbird_params.py`):
    /// m = 0.5 kg, I = diag(3.65e-3, 3.68e-3, 7.03e-3) kg m^2, k_eta = 5.57e-6 N s^2 (b),
    /// k_m = 1.36e-7 N m s^2 (d), 0..1500 rad/s, tau_m = 0.005 s, g = 9.81, rotors in RotorPy's
    /// order (r1..r4 front-left, front-right, rear-right, rear-left, spins cw, ccw, cw, ccw).
    pub fn rotorpy_hummingbird() -> Self {
        Self::rotorpy(
            "rotorpy-hummingbird",
            "RotorPy 3.0 hummingbird_params.py (AscTec Hummingbird)",
            RotorPyParams {
                mass: 0.5,
                inertia: [3.65e-3, 3.68e-3, 7.03e-3],
                arm: 0.17,
                k_eta: 5.57e-6,
                k_m: 1.36e-7,
                w_max: 1500.0,
                tau_m: 0.005,
            },
        )
    }

    /// RotorPy 3.0's Crazyflie 2.0 (`rotorpy/vehicles/crazyflie_params.py`): m = 0.03 kg,
    /// I = diag(1.43e-5, 1.43e-5, 2.89e-5) kg m^2, k_eta = 2.3e-8 N s^2 (b), k_m = 7.8e-10
    /// N m s^2 (d), 0..2500 rad/s, tau_m = 0.072 s, g = 9.81, rotors in RotorPy's order (as
    /// [`Airframe::rotorpy_hummingbird`]).
    pub fn rotorpy_crazyflie() -> Self {
        Self::rotorpy(
            "rotorpy-crazyflie",
            "RotorPy 3.0 crazyflie_params.py (Crazyflie 2.0)",
            RotorPyParams {
                mass: 0.03,
                inertia: [1.43e-5, 1.43e-5, 2.89e-5],
                arm: 0.043,
                k_eta: 2.3e-8,
                k_m: 7.8e-10,
                w_max: 2500.0,
                tau_m: 0.072,
            },
        )
    }

    /// A RotorPy quadrotor: rigid body, ground on, custom geometry with RotorPy's rotors
    /// r1..r4 at `arm * (+-0.70710678118, +-0.70710678118)` (front-left, front-right,
    /// rear-right, rear-left in FLU) and `rotor_directions = [1, -1, 1, -1]`. RotorPy's yaw
    /// moment of rotor i is `rotor_directions[i] k_m w_i^2` about body +z
    /// (`Multirotor.compute_body_wrench`), our [`Spin::sign`]: direction +1 is
    /// [`Spin::Cw`]. So rig motor i is RotorPy's rotor i (identity bridge channels).
    /// RotorPy's parasitic drag, rotor drag, induced inflow and translational lift are not
    /// modelled (drag and rotor inertia are zero here).
    fn rotorpy(preset: &str, source: &str, p: RotorPyParams) -> Self {
        // RotorPy's own 11-digit constant, kept so that the positions are RotorPy's.
        #[allow(clippy::approx_constant)]
        const C: f64 = 0.70710678118;
        let r = p.arm * C;
        let rotors = [(r, r, 1.0), (r, -r, -1.0), (-r, -r, 1.0), (-r, r, -1.0)]
            .map(|(x, y, dir)| Rotor {
                x,
                y,
                spin: Spin::of_sign(dir),
            })
            .to_vec();
        Airframe {
            preset: preset.into(),
            source: format!(
                "{source}; not modelled: parasitic drag, rotor drag, induced inflow, \
                 translational lift (drag and rotor inertia set to zero)"
            ),
            mass: p.mass,
            arm: p.arm,
            inertia: p.inertia,
            b: p.k_eta,
            d: p.k_m,
            g: 9.81,
            jr: 0.0,
            geometry: Geometry::Custom,
            rotors,
            dynamics: Dynamics::RigidBody,
            motor: Motor {
                ideal: false,
                w_min: 0.0,
                w_max: p.w_max,
                tau: p.tau_m,
            },
            ground: true,
            crash_speed: 3.0,
            drag_lin: [0.0; 3],
            drag_rot: [0.0; 3],
        }
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "hummingbird" => Some(Self::hummingbird()),
            "rotorpy-hummingbird" => Some(Self::rotorpy_hummingbird()),
            "rotorpy-crazyflie" => Some(Self::rotorpy_crazyflie()),
            _ => None,
        }
    }

    /// Names of all presets.
    pub const PRESETS: &'static [&'static str] = &[
        "paper",
        "hummingbird",
        "rotorpy-hummingbird",
        "rotorpy-crazyflie",
    ];

    /// Hub positions `(x, y)` of motors 1..4 in the body FLU frame, m: `plus` has them at
    /// 180, 270, 0 and 90 degrees (rear, right, front, left) at distance `arm`, `x` at 225,
    /// 315, 45 and 135 degrees, `custom` takes [`Airframe::rotors`] (missing rotors of an
    /// invalid layout read as the origin).
    pub fn rotor_positions(&self) -> [[f64; 2]; 4] {
        let l = self.arm;
        match self.geometry {
            Geometry::Plus => [[-l, 0.0], [0.0, -l], [l, 0.0], [0.0, l]],
            Geometry::X => {
                let a = l * std::f64::consts::FRAC_1_SQRT_2;
                [[-a, -a], [a, -a], [a, a], [-a, a]]
            }
            Geometry::Custom => {
                let mut p = [[0.0; 2]; 4];
                for (slot, r) in p.iter_mut().zip(&self.rotors) {
                    *slot = [r.x, r.y];
                }
                p
            }
        }
    }

    /// Spin signs `s_i` of motors 1..4 ([`Spin::sign`]: +1 clockwise seen from above, whose
    /// yaw moment `s_i d w_i^2` is +z): `[-1, 1, -1, 1]` for `plus` and `x` (the yaw row
    /// `-d, d, -d, d` of their matrices), [`Airframe::rotors`] for `custom`.
    pub fn spins(&self) -> [f64; 4] {
        match self.geometry {
            Geometry::Plus | Geometry::X => [-1.0, 1.0, -1.0, 1.0],
            Geometry::Custom => {
                let mut s = [0.0; 4];
                for (slot, r) in s.iter_mut().zip(&self.rotors) {
                    *slot = r.spin.sign();
                }
                s
            }
        }
    }

    /// The allocation matrix `A`: `(U1, U2, U3, U4) = A w^2` (eq. 2 for `Plus`).
    pub fn allocation(&self) -> Matrix4<f64> {
        let (b, d, l) = (self.b, self.d, self.arm);
        match self.geometry {
            Geometry::Plus => Matrix4::new(
                b,
                b,
                b,
                b, //
                0.0,
                -b * l,
                0.0,
                b * l, //
                b * l,
                0.0,
                -b * l,
                0.0, //
                -d,
                d,
                -d,
                d,
            ),
            Geometry::X => {
                let a = b * l * std::f64::consts::FRAC_1_SQRT_2;
                // Motors 1..4 at 225, 315, 45, 135 degrees (the plus layout turned by 45).
                Matrix4::new(
                    b, b, b, b, //
                    -a, -a, a, a, //
                    a, -a, -a, a, //
                    -d, d, -d, d,
                )
            }
            Geometry::Custom => {
                // U1 = sum b w^2, U2 = sum b y w^2, U3 = sum -b x w^2, U4 = sum s d w^2.
                let (p, s) = (self.rotor_positions(), self.spins());
                Matrix4::from_fn(|row, i| match row {
                    0 => b,
                    1 => b * p[i][1],
                    2 => -b * p[i][0],
                    _ => s[i] * d,
                })
            }
        }
    }

    /// Hover speed of each motor, rad/s.
    pub fn hover_speed(&self) -> f64 {
        (self.mass * self.g / (4.0 * self.b)).sqrt()
    }
}

/// The plant state vector `[pos(3), vel(3), euler(3), rates(3), motors(4)]`.
pub type StateVec = [f64; 16];

/// Index of the first element of each block in [`StateVec`].
pub mod idx {
    /// Position.
    pub const POS: usize = 0;
    /// Velocity.
    pub const VEL: usize = 3;
    /// Euler angles.
    pub const EUL: usize = 6;
    /// Rates (Euler rates for eq. 1, body rates for the rigid body).
    pub const RATE: usize = 9;
    /// Motor speeds.
    pub const MOT: usize = 12;
}

/// External wrench applied to the plant (disturbances), world-frame force and body torque.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ExternalWrench {
    /// Force, N (world frame).
    pub force: [f64; 3],
    /// Torque, N m (body frame).
    pub torque: [f64; 3],
}

/// Signed square: `w |w|`, the w^2 of a signed (ideal) actuator.
#[inline]
pub fn signed_sq(w: f64) -> f64 {
    w * w.abs()
}

/// Signed square root, the inverse of [`signed_sq`].
#[inline]
pub fn signed_sqrt(x: f64) -> f64 {
    x.signum() * x.abs().sqrt()
}

/// Rotor parameters of a RotorPy vehicle file, as [`Airframe::rotorpy`] takes them.
struct RotorPyParams {
    mass: f64,
    inertia: [f64; 3],
    arm: f64,
    k_eta: f64,
    k_m: f64,
    w_max: f64,
    tau_m: f64,
}

/// Plant dynamics for one airframe: the state derivative and the RK4 step.
#[derive(Debug, Clone)]
pub struct Plant {
    af: Airframe,
    alloc: Matrix4<f64>,
    spins: [f64; 4],
}

impl Plant {
    /// Builds the plant for an airframe.
    pub fn new(af: Airframe) -> Self {
        let alloc = af.allocation();
        let spins = af.spins();
        Plant { af, alloc, spins }
    }

    /// The airframe.
    pub fn airframe(&self) -> &Airframe {
        &self.af
    }

    /// The wrench (U1..U4) the motors at speeds `w` produce (eq. 2).
    pub fn wrench(&self, w: &[f64; 4]) -> [f64; 4] {
        let sq = Vector4::new(
            signed_sq(w[0]),
            signed_sq(w[1]),
            signed_sq(w[2]),
            signed_sq(w[3]),
        );
        let u = self.alloc * sq;
        [u[0], u[1], u[2], u[3]]
    }

    /// Clamps a motor command to what the motor can do.
    #[inline]
    fn clamp_cmd(&self, w: f64) -> f64 {
        if self.af.motor.ideal {
            w
        } else {
            w.clamp(self.af.motor.w_min, self.af.motor.w_max)
        }
    }

    /// State derivative for motor command `cmd` and external wrench `ext`.
    pub fn derivative(&self, x: &StateVec, cmd: &[f64; 4], ext: &ExternalWrench) -> StateVec {
        let af = &self.af;
        let mut dx = [0.0; 16];
        let w = [
            x[idx::MOT],
            x[idx::MOT + 1],
            x[idx::MOT + 2],
            x[idx::MOT + 3],
        ];
        let u = self.wrench(&w);
        // Net rotor speed about -z (sum s_i w_i): minus the rotors' angular momentum / Jr.
        let s = &self.spins;
        let wr = s[0] * w[0] + s[1] * w[1] + s[2] * w[2] + s[3] * w[3];
        let (sph, cph) = x[idx::EUL].sin_cos();
        let (sth, cth) = x[idx::EUL + 1].sin_cos();
        let (sps, cps) = x[idx::EUL + 2].sin_cos();
        let m = af.mass;
        let dir = [
            cph * sth * cps + sph * sps,
            cph * sth * sps - sph * cps,
            cph * cth,
        ];
        for i in 0..3 {
            dx[idx::POS + i] = x[idx::VEL + i];
            dx[idx::VEL + i] =
                (dir[i] * u[0] - af.drag_lin[i] * x[idx::VEL + i] + ext.force[i]) / m;
        }
        dx[idx::VEL + 2] -= af.g;
        if af.ground && x[idx::POS + 2] <= 0.0 && dx[idx::VEL + 2] <= 0.0 && x[idx::VEL + 2] <= 0.0
        {
            // Resting on the ground: the normal force and friction hold the vehicle.
            for i in 0..3 {
                dx[idx::POS + i] = 0.0;
                dx[idx::VEL + i] = 0.0;
            }
        }
        let [ix, iy, iz] = af.inertia;
        let (r0, r1, r2) = (x[idx::RATE], x[idx::RATE + 1], x[idx::RATE + 2]);
        let tau = [
            u[1] - af.drag_rot[0] * r0 + ext.torque[0],
            u[2] - af.drag_rot[1] * r1 + ext.torque[1],
            u[3] - af.drag_rot[2] * r2 + ext.torque[2],
        ];
        match af.dynamics {
            Dynamics::PaperEq1 => {
                // Eq. 1: rates are (phid, thetad, psid).
                dx[idx::EUL] = r0;
                dx[idx::EUL + 1] = r1;
                dx[idx::EUL + 2] = r2;
                dx[idx::RATE] = r1 * r2 * (iy - iz) / ix + af.jr / ix * r1 * wr + tau[0] / ix;
                dx[idx::RATE + 1] = r0 * r2 * (iz - ix) / iy - af.jr / iy * r0 * wr + tau[1] / iy;
                dx[idx::RATE + 2] = r0 * r1 * (ix - iy) / iz + tau[2] / iz;
            }
            Dynamics::RigidBody => {
                // ZYX kinematics: euler_dot = W(phi, theta) * (p, q, r).
                let tth = sth / cth;
                dx[idx::EUL] = r0 + sph * tth * r1 + cph * tth * r2;
                dx[idx::EUL + 1] = cph * r1 - sph * r2;
                dx[idx::EUL + 2] = (sph * r1 + cph * r2) / cth;
                // Euler's equations with the rotor gyroscopic torque (same sign as eq. 1).
                dx[idx::RATE] = (tau[0] + (iy - iz) * r1 * r2 + af.jr * r1 * wr) / ix;
                dx[idx::RATE + 1] = (tau[1] + (iz - ix) * r0 * r2 - af.jr * r0 * wr) / iy;
                dx[idx::RATE + 2] = (tau[2] + (ix - iy) * r0 * r1) / iz;
            }
        }
        for i in 0..4 {
            let c = self.clamp_cmd(cmd[i]);
            dx[idx::MOT + i] = if af.motor.ideal || af.motor.tau <= 0.0 {
                0.0
            } else {
                (c - x[idx::MOT + i]) / af.motor.tau
            };
        }
        dx
    }

    /// One RK4 step of length `h` with `cmd` held. Returns `true` if the vehicle touched
    /// the ground faster than the airframe's crash speed during this step.
    pub fn rk4(&self, x: &mut StateVec, cmd: &[f64; 4], ext: &ExternalWrench, h: f64) -> bool {
        let instant = self.af.motor.ideal || self.af.motor.tau <= 0.0;
        if instant {
            for i in 0..4 {
                x[idx::MOT + i] = self.clamp_cmd(cmd[i]);
            }
        }
        let k1 = self.derivative(x, cmd, ext);
        let k2 = self.derivative(&axpy(x, &k1, h / 2.0), cmd, ext);
        let k3 = self.derivative(&axpy(x, &k2, h / 2.0), cmd, ext);
        let k4 = self.derivative(&axpy(x, &k3, h), cmd, ext);
        for i in 0..16 {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        let mut crashed = false;
        if self.af.ground && x[idx::POS + 2] < 0.0 {
            crashed = x[idx::VEL + 2] < -self.af.crash_speed;
            x[idx::POS + 2] = 0.0;
            for i in 0..3 {
                x[idx::VEL + i] = 0.0;
            }
        }
        crashed
    }

    /// Euler-angle rates of a state (equal to the rates for eq. 1).
    pub fn euler_rates(&self, x: &StateVec) -> [f64; 3] {
        let (r0, r1, r2) = (x[idx::RATE], x[idx::RATE + 1], x[idx::RATE + 2]);
        match self.af.dynamics {
            Dynamics::PaperEq1 => [r0, r1, r2],
            Dynamics::RigidBody => {
                let (sph, cph) = x[idx::EUL].sin_cos();
                let (sth, cth) = x[idx::EUL + 1].sin_cos();
                [
                    r0 + sph * sth / cth * r1 + cph * sth / cth * r2,
                    cph * r1 - sph * r2,
                    (sph * r1 + cph * r2) / cth,
                ]
            }
        }
    }

    /// Body rates of a state (equal to the Euler rates for eq. 1).
    pub fn body_rates(&self, x: &StateVec) -> [f64; 3] {
        [x[idx::RATE], x[idx::RATE + 1], x[idx::RATE + 2]]
    }

    /// Whether the state rests on the ground plane.
    pub fn on_ground(&self, x: &StateVec) -> bool {
        self.af.ground && x[idx::POS + 2] <= 0.0
    }
}

#[inline]
fn axpy(x: &StateVec, k: &StateVec, a: f64) -> StateVec {
    let mut y = *x;
    for i in 0..16 {
        y[i] += a * k[i];
    }
    y
}
