//! Frames and conversions between the rig and the external plants it bridges to
//! (docs/bridges.md, frames).
//!
//! The rig's world frame is ENU (x east, y north, z up) and its body frame is FLU (x
//! forward, y left, z up); its attitude is the ZYX Euler triple `(phi, theta, psi)` with
//! `R = Rz(psi) Ry(theta) Rx(phi)` taking body vectors to world vectors (eq. 1's angles).
//! PX4 and ArduPilot speak NED (x north, y east, z down) and FRD bodies, with the
//! aerospace quaternion `q = (w, x, y, z)` taking FRD vectors to NED vectors.
//!
//! The two worlds differ by the swap-and-flip `T = [[0,1,0],[1,0,0],[0,0,-1]]` (its own
//! inverse), the two bodies by `B = diag(1,-1,-1)`, so `R_enu_flu = T R_ned_frd B`.
//! Every function here has its inverse beside it, and the tests check both directions on
//! known poses.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// A NED vector in ENU (or back: the map is its own inverse).
pub fn ned_to_enu(v: [f64; 3]) -> [f64; 3] {
    [v[1], v[0], -v[2]]
}

/// An ENU vector in NED (the same swap as [`ned_to_enu`]).
pub fn enu_to_ned(v: [f64; 3]) -> [f64; 3] {
    ned_to_enu(v)
}

/// An FRD body vector (rates, accelerations) in FLU (or back: its own inverse).
pub fn frd_to_flu(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// An FLU body vector in FRD.
pub fn flu_to_frd(v: [f64; 3]) -> [f64; 3] {
    frd_to_flu(v)
}

const T: Matrix3<f64> = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
const B: Matrix3<f64> = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);

/// The rig's rotation matrix `Rz(psi) Ry(theta) Rx(phi)` (body FLU to world ENU).
pub fn euler_to_matrix(e: [f64; 3]) -> Matrix3<f64> {
    let (sf, cf) = e[0].sin_cos();
    let (st, ct) = e[1].sin_cos();
    let (sp, cp) = e[2].sin_cos();
    Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// The ZYX Euler triple of a rotation matrix (the inverse of [`euler_to_matrix`] for
/// `|theta| < pi/2`; at gimbal lock `phi` is taken as 0).
pub fn matrix_to_euler(r: &Matrix3<f64>) -> [f64; 3] {
    let s = (-r[(2, 0)]).clamp(-1.0, 1.0);
    let theta = s.asin();
    if (1.0 - s.abs()) < 1e-12 {
        // Gimbal lock: only psi - sign(theta) phi is defined.
        return [0.0, theta, (-r[(0, 1)]).atan2(r[(1, 1)])];
    }
    [
        r[(2, 1)].atan2(r[(2, 2)]),
        theta,
        r[(1, 0)].atan2(r[(0, 0)]),
    ]
}

/// The rig's Euler angles of an aerospace quaternion `(w, x, y, z)` (FRD to NED). A
/// quaternion that is not finite or has zero norm gives `None`; any other is normalised.
pub fn ned_quaternion_to_euler(q: [f64; 4]) -> Option<[f64; 3]> {
    let q = Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = q.norm();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    let r_ned_frd = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Some(matrix_to_euler(&(T * r_ned_frd.matrix() * B)))
}

/// The aerospace quaternion `(w, x, y, z)` (FRD to NED, `w >= 0`) of the rig's Euler
/// angles: the inverse of [`ned_quaternion_to_euler`].
pub fn euler_to_ned_quaternion(e: [f64; 3]) -> [f64; 4] {
    let r = T * euler_to_matrix(e) * B;
    let q = UnitQuaternion::from_matrix(&r);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Euler-angle rates from body rates `(p, q, r)` in FLU (ZYX kinematics, `W(phi, theta)`).
pub fn body_to_euler_rates(e: [f64; 3], w: [f64; 3]) -> [f64; 3] {
    let (sf, cf) = e[0].sin_cos();
    let (st, ct) = e[1].sin_cos();
    let t = st / ct;
    [
        w[0] + sf * t * w[1] + cf * t * w[2],
        cf * w[1] - sf * w[2],
        (sf * w[1] + cf * w[2]) / ct,
    ]
}

/// Body rates in FLU from Euler-angle rates: the inverse of [`body_to_euler_rates`].
pub fn euler_to_body_rates(e: [f64; 3], de: [f64; 3]) -> [f64; 3] {
    let (sf, cf) = e[0].sin_cos();
    let (st, ct) = e[1].sin_cos();
    [
        de[0] - st * de[2],
        cf * de[1] + sf * ct * de[2],
        -sf * de[1] + cf * ct * de[2],
    ]
}

/// WGS-84 semi-major axis, m: the radius of the local tangent-plane approximation.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// A geodetic point: latitude and longitude in degrees, altitude in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude, m.
    pub alt_m: f64,
}

impl Geodetic {
    /// From MAVLink's integers: lat/lon in 1e-7 degrees, altitude in millimetres.
    pub fn from_mavlink(lat_e7: i32, lon_e7: i32, alt_mm: i32) -> Self {
        Geodetic {
            lat_deg: f64::from(lat_e7) * 1e-7,
            lon_deg: f64::from(lon_e7) * 1e-7,
            alt_m: f64::from(alt_mm) * 1e-3,
        }
    }

    /// The ENU offset of `self` from `home`, m, on the local tangent plane (equirectangular:
    /// good to millimetres within a few kilometres of home).
    pub fn enu_from(&self, home: &Geodetic) -> [f64; 3] {
        let north = (self.lat_deg - home.lat_deg).to_radians() * EARTH_RADIUS_M;
        let east = (self.lon_deg - home.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * home.lat_deg.to_radians().cos();
        [east, north, self.alt_m - home.alt_m]
    }

    /// The point at ENU offset `enu` from `home`: the inverse of [`Geodetic::enu_from`].
    pub fn at_enu(home: &Geodetic, enu: [f64; 3]) -> Self {
        Geodetic {
            lat_deg: home.lat_deg + (enu[1] / EARTH_RADIUS_M).to_degrees(),
            lon_deg: home.lon_deg
                + (enu[0] / (EARTH_RADIUS_M * home.lat_deg.to_radians().cos())).to_degrees(),
            alt_m: home.alt_m + enu[2],
        }
    }
}

/// Body (FLU) vector to world (ENU) at attitude `e`.
pub fn body_to_world(e: [f64; 3], v: [f64; 3]) -> [f64; 3] {
    let w = euler_to_matrix(e) * Vector3::from(v);
    [w.x, w.y, w.z]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn level_facing_north_is_identity_quaternion() {
        // NED identity: nose north, level. In the rig's ENU frame, north is +y: psi = 90 deg.
        let e = ned_quaternion_to_euler([1.0, 0.0, 0.0, 0.0]).unwrap();
        assert!(
            close(&e, &[0.0, 0.0, std::f64::consts::FRAC_PI_2], 1e-12),
            "{e:?}"
        );
        let q = euler_to_ned_quaternion(e);
        assert!(close(&q, &[1.0, 0.0, 0.0, 0.0], 1e-12), "{q:?}");
    }

    #[test]
    fn yaw_east_in_ned_is_zero_yaw_in_enu() {
        // NED yaw +90 deg (nose east): q = (cos 45, 0, 0, sin 45). ENU: nose along +x.
        let h = std::f64::consts::FRAC_PI_4;
        let e = ned_quaternion_to_euler([h.cos(), 0.0, 0.0, h.sin()]).unwrap();
        assert!(close(&e, &[0.0, 0.0, 0.0], 1e-12), "{e:?}");
    }

    #[test]
    fn ned_roll_right_is_enu_roll_right() {
        // Right wing down is +roll about the nose in FRD and in FLU alike (x is shared and
        // y, z both flip). Nose up is +pitch about FRD's y (right) but -pitch about FLU's y
        // (left).
        let a = 0.3_f64;
        let e = ned_quaternion_to_euler([(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0]).unwrap();
        // NED identity yaw maps to psi = 90 deg; the roll about the nose stays a.
        assert!((e[0] - a).abs() < 1e-12, "{e:?}");
        assert!(e[1].abs() < 1e-12);
        let q = [(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0]; // NED pitch a: nose up
        let e = ned_quaternion_to_euler(q).unwrap();
        // FLU pitch about +y (left): nose up is negative.
        assert!((e[1] + a).abs() < 1e-12, "{e:?}");
    }

    #[test]
    fn quaternion_round_trips_on_many_poses() {
        for i in 0..200 {
            let f = i as f64;
            let e = [
                (f * 0.37).sin() * 1.2,
                (f * 0.23).cos() * 1.3,
                (f * 0.71).sin() * 3.0,
            ];
            let q = euler_to_ned_quaternion(e);
            let back = ned_quaternion_to_euler(q).unwrap();
            assert!(close(&back, &e, 1e-9), "{e:?} -> {q:?} -> {back:?}");
            // And the matrix agrees: T R B of the quaternion is the rig's matrix.
            let r = euler_to_matrix(e);
            let rq = T
                * UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
                    .to_rotation_matrix()
                    .matrix()
                * B;
            assert!((r - rq).norm() < 1e-9);
        }
    }

    #[test]
    fn bad_quaternions_are_none() {
        assert!(ned_quaternion_to_euler([0.0; 4]).is_none());
        assert!(ned_quaternion_to_euler([f64::NAN, 0.0, 0.0, 1.0]).is_none());
        // Unnormalised is fine.
        assert!(ned_quaternion_to_euler([2.0, 0.0, 0.0, 0.0]).is_some());
    }

    #[test]
    fn rates_round_trip_and_agree_with_the_kinematics() {
        let e = [0.2, -0.4, 1.0];
        let w = [0.3, -0.7, 1.1];
        let de = body_to_euler_rates(e, w);
        assert!(close(&euler_to_body_rates(e, de), &w, 1e-12));
        // Level: body rates are Euler rates.
        assert!(close(&body_to_euler_rates([0.0, 0.0, 2.0], w), &w, 1e-12));
        // Against a finite difference of the rotation: R(e + de dt) ~ R(e) (I + [w]x dt).
        let dt = 1e-7;
        let e2 = [e[0] + de[0] * dt, e[1] + de[1] * dt, e[2] + de[2] * dt];
        let skew =
            (euler_to_matrix(e).transpose() * euler_to_matrix(e2) - Matrix3::identity()) / dt;
        assert!(close(&[skew[(2, 1)], skew[(0, 2)], skew[(1, 0)]], &w, 1e-5));
    }

    #[test]
    fn vectors_swap_both_ways() {
        assert_eq!(ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0]);
        assert_eq!(enu_to_ned(ned_to_enu([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0]);
        assert_eq!(frd_to_flu([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0]);
        assert_eq!(flu_to_frd(frd_to_flu([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn geodetic_round_trips_and_scales() {
        let home = Geodetic {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        let p = Geodetic::at_enu(&home, [12.5, -30.25, 2.0]);
        assert!(close(&p.enu_from(&home), &[12.5, -30.25, 2.0], 1e-9));
        // 1e-7 degree of latitude is 1.1 cm.
        let a = Geodetic::from_mavlink(473_977_420, 85_455_940, 488_000);
        let b = Geodetic::from_mavlink(473_977_421, 85_455_940, 488_000);
        let d = b.enu_from(&a);
        assert!((d[1] - 0.01113).abs() < 1e-4 && d[0] == 0.0, "{d:?}");
        assert!(close(&[a.alt_m], &[488.0], 1e-12));
    }
}
