//! Plant dynamics: equilibria, free fall, eq. 2 round trips, invariants and RK4 order.

use quadrig::mixer::{Mixer, SaturationPriority};
use quadrig::model::{
    idx, signed_sq, signed_sqrt, Airframe, Dynamics, ExternalWrench, Geometry, Plant, StateVec,
};

const NONE: ExternalWrench = ExternalWrench {
    force: [0.0; 3],
    torque: [0.0; 3],
};

fn max_dev(a: &StateVec, b: &StateVec) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn paper_hover_holds() {
    // Table 1: hover speed sqrt(m g / 4b) = sqrt(19.6 / 20) ~ 0.99 rad/s, commanded as signed w.
    let af = Airframe::paper();
    let w = af.hover_speed();
    assert!((4.0 * af.b * signed_sq(w) - af.mass * af.g).abs() < 1e-12);
    let plant = Plant::new(af);
    let mut x = [0.0; 16];
    x[idx::POS + 2] = 3.0;
    let x0 = {
        let mut s = x;
        for i in 0..4 {
            s[idx::MOT + i] = w;
        }
        s
    };
    let h = 1e-3;
    let mut worst: f64 = 0.0;
    for _ in 0..10_000 {
        plant.rk4(&mut x, &[w; 4], &NONE, h);
        worst = worst.max(max_dev(&x, &x0));
    }
    eprintln!("paper hover: max deviation over 10 s {worst:.2e}");
    assert!(worst < 1e-9, "paper hover drifted by {worst:e}");
}

#[test]
fn hummingbird_hover_holds() {
    // Realistic airframe: motor lag, limits, ground. Motors start at hover speed, the state at
    // hover altitude (1 m, clear of the ground).
    let af = Airframe::hummingbird();
    let w = af.hover_speed();
    assert!(
        w > af.motor.w_min && w < af.motor.w_max,
        "hover speed {w} outside the limits"
    );
    let plant = Plant::new(af);
    let mut x = [0.0; 16];
    x[idx::POS + 2] = 1.0;
    for i in 0..4 {
        x[idx::MOT + i] = w;
    }
    let x0 = x;
    let h = 1e-3;
    let mut worst: f64 = 0.0;
    for _ in 0..10_000 {
        let crashed = plant.rk4(&mut x, &[w; 4], &NONE, h);
        assert!(!crashed);
        worst = worst.max(max_dev(&x, &x0));
    }
    eprintln!("hummingbird hover: max deviation over 10 s {worst:.2e}");
    assert!(worst < 1e-9, "hummingbird hover drifted by {worst:e}");
}

#[test]
fn paper_free_fall() {
    // Zero motors: z = z0 - g t^2 / 2, vz = -g t. RK4 is exact on this quadratic up to rounding.
    let af = Airframe::paper();
    let g = af.g;
    let plant = Plant::new(af);
    let mut x = [0.0; 16];
    let h = 1e-3;
    for k in 1..=5_000 {
        plant.rk4(&mut x, &[0.0; 4], &NONE, h);
        let t = k as f64 * h;
        let z = -0.5 * g * t * t;
        assert!(
            (x[idx::POS + 2] - z).abs() <= 1e-9 * (1.0 + z.abs()),
            "t = {t}: z {} vs {z}",
            x[idx::POS + 2]
        );
        assert!((x[idx::VEL + 2] + g * t).abs() <= 1e-9 * (1.0 + g * t));
        for i in [0, 1, 3, 4, 6, 7, 8, 9, 10, 11] {
            assert_eq!(x[i], 0.0, "state[{i}] moved in free fall");
        }
    }
}

/// Deterministic wrenches spanning signs and magnitudes.
fn wrenches() -> Vec<[f64; 4]> {
    let mut v = vec![
        [19.6, 0.0, 0.0, 0.0],
        [20.0, 1.0, -2.0, 0.5],
        [5.0, -3.0, 0.7, -1.2],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for k in 0..20 {
        let f = k as f64;
        v.push([
            10.0 + 5.0 * (0.7 * f).sin(),
            3.0 * (1.3 * f).cos(),
            -2.0 * (0.4 * f + 1.0).sin(),
            (2.1 * f).cos(),
        ]);
    }
    v
}

fn close4(a: &[f64; 4], b: &[f64; 4], tol: f64) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= tol * (1.0 + y.abs()))
}

#[test]
fn eq2_round_trips_for_each_geometry() {
    for geom in [Geometry::Plus, Geometry::X] {
        for base in [Airframe::paper(), Airframe::hummingbird()] {
            let mut af = base;
            af.geometry = geom;
            let mixer = Mixer::new(&af, SaturationPriority::Px4);
            let plant = Plant::new(af.clone());
            for u in wrenches() {
                // Scale to the airframe so both presets see comparable demands.
                let s = af.mass * af.g / 19.6;
                let u = [
                    u[0] * s,
                    u[1] * s * af.arm,
                    u[2] * s * af.arm,
                    u[3] * s * af.d / af.b,
                ];
                let sq = mixer.inverse(&u);
                let back = mixer.forward(&sq);
                assert!(
                    close4(&back, &u, 1e-12),
                    "{geom:?}: forward(inverse(u)) = {back:?} vs {u:?}"
                );
                // Through signed motor speeds and the plant's own eq. 2.
                let w = sq.map(signed_sqrt);
                let pw = plant.wrench(&w);
                assert!(
                    close4(&pw, &u, 1e-11),
                    "{geom:?}: plant.wrench = {pw:?} vs {u:?}"
                );
                // And inverse(forward(sq)) = sq.
                let sq2 = mixer.inverse(&mixer.forward(&sq));
                let scale = sq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(sq2
                    .iter()
                    .zip(&sq)
                    .all(|(a, b)| (a - b).abs() <= 1e-12 * (1.0 + scale)));
            }
        }
    }
}

#[test]
fn plus_inverse_is_the_printed_formula() {
    // docs/equations.md, eq. 2: the inverse as printed.
    let af = Airframe::paper();
    let (b, d, l) = (af.b, af.d, af.arm);
    let mixer = Mixer::new(&af, SaturationPriority::Px4);
    for u in wrenches() {
        let [u1, u2, u3, u4] = u;
        let want = [
            u1 / (4.0 * b) + u3 / (2.0 * b * l) - u4 / (4.0 * d),
            u1 / (4.0 * b) - u2 / (2.0 * b * l) + u4 / (4.0 * d),
            u1 / (4.0 * b) - u3 / (2.0 * b * l) - u4 / (4.0 * d),
            u1 / (4.0 * b) + u2 / (2.0 * b * l) + u4 / (4.0 * d),
        ];
        let got = mixer.inverse(&u);
        assert!(close4(&got, &want, 1e-12), "{got:?} vs {want:?}");
        // Eq. 2 forward as printed.
        let sq = want;
        let fwd = [
            b * (sq[0] + sq[1] + sq[2] + sq[3]),
            b * l * (-sq[1] + sq[3]),
            b * l * (sq[0] - sq[2]),
            d * (-sq[0] + sq[1] - sq[2] + sq[3]),
        ];
        assert!(close4(&mixer.forward(&sq), &fwd, 1e-12));
    }
}

#[test]
fn x_geometry_differs_from_plus() {
    // The X layout must have its own matrix: a pure roll torque needs all four motors.
    let mut af = Airframe::paper();
    af.geometry = Geometry::X;
    let sq = Mixer::new(&af, SaturationPriority::Px4).inverse(&[0.0, 1.0, 0.0, 0.0]);
    assert!(
        sq.iter().all(|v| v.abs() > 1e-6),
        "X roll should use every motor: {sq:?}"
    );
    // Collective thrust and yaw are the same as "+".
    let sq = Mixer::new(&af, SaturationPriority::Px4).inverse(&[4.0 * af.b, 0.0, 0.0, 0.0]);
    assert!(sq.iter().all(|v| (v - 1.0).abs() < 1e-12));
}

#[test]
fn zero_torque_keeps_attitude() {
    // Nonzero angles, zero rates, equal motors at hover speed: U2 = U3 = U4 = 0 and wr = 0, so
    // the rates stay zero and the angles do not move (the thrust tilt moves the position only).
    for (name, mut af) in [
        ("paper", Airframe::paper()),
        ("hummingbird", Airframe::hummingbird()),
    ] {
        af.ground = false;
        let w = af.hover_speed();
        let plant = Plant::new(af);
        let mut x = [0.0; 16];
        x[idx::EUL] = 0.3;
        x[idx::EUL + 1] = -0.2;
        x[idx::EUL + 2] = 1.1;
        for i in 0..4 {
            x[idx::MOT + i] = w;
        }
        let e0 = [x[idx::EUL], x[idx::EUL + 1], x[idx::EUL + 2]];
        for _ in 0..5_000 {
            plant.rk4(&mut x, &[w; 4], &NONE, 1e-3);
        }
        for i in 0..3 {
            assert!(
                (x[idx::EUL + i] - e0[i]).abs() < 1e-12,
                "{name}: angle {i} moved to {}",
                x[idx::EUL + i]
            );
            assert!(
                x[idx::RATE + i].abs() < 1e-12,
                "{name}: rate {i} = {}",
                x[idx::RATE + i]
            );
        }
        // The tilted thrust did accelerate the vehicle sideways (the test flies something).
        assert!(
            x[idx::VEL].abs() + x[idx::VEL + 1].abs() > 1.0,
            "{name}: no sideways motion"
        );
    }
}

#[test]
fn rigid_body_conserves_rotational_energy() {
    // Jr = 0, no torque (motors off, no drag), asymmetric inertia, tumbling body rates.
    // Euler's equations conserve T = 0.5 sum I_i w_i^2 and |I w| exactly; RK4 at 1 ms drifts
    // by O(h^4) per unit time.
    let mut af = Airframe::hummingbird();
    af.jr = 0.0;
    af.inertia = [0.007, 0.009, 0.012];
    af.ground = false;
    assert_eq!(af.dynamics, Dynamics::RigidBody);
    let inertia = af.inertia;
    let plant = Plant::new(af);
    let mut x = [0.0; 16];
    x[idx::POS + 2] = 100.0;
    x[idx::RATE] = 0.4;
    x[idx::RATE + 1] = -1.5;
    x[idx::RATE + 2] = 0.8;
    let energy = |x: &StateVec| {
        (0..3)
            .map(|i| 0.5 * inertia[i] * x[idx::RATE + i].powi(2))
            .sum::<f64>()
    };
    let momentum = |x: &StateVec| {
        (0..3)
            .map(|i| (inertia[i] * x[idx::RATE + i]).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let (t0, l0) = (energy(&x), momentum(&x));
    let r0 = [x[idx::RATE], x[idx::RATE + 1], x[idx::RATE + 2]];
    let (mut worst_t, mut worst_l): (f64, f64) = (0.0, 0.0);
    for _ in 0..10_000 {
        plant.rk4(&mut x, &[0.0; 4], &NONE, 1e-3);
        worst_t = worst_t.max((energy(&x) / t0 - 1.0).abs());
        worst_l = worst_l.max((momentum(&x) / l0 - 1.0).abs());
    }
    eprintln!("rigid body: energy drift {worst_t:.2e}, momentum drift {worst_l:.2e}");
    assert!(worst_t < 1e-9, "energy drift {worst_t:e}");
    assert!(worst_l < 1e-9, "momentum drift {worst_l:e}");
    // The rates really exchanged energy between axes (an intermediate-axis tumble).
    let moved = (0..3)
        .map(|i| (x[idx::RATE + i] - r0[i]).abs())
        .fold(0.0, f64::max);
    assert!(moved > 0.1, "body rates barely moved: {moved}");
}

/// Flies `steps` RK4 steps of `h` from `x0` with a constant command; returns the final state.
fn fly(plant: &Plant, x0: &StateVec, cmd: &[f64; 4], h: f64, steps: usize) -> StateVec {
    let mut x = *x0;
    for _ in 0..steps {
        plant.rk4(&mut x, cmd, &NONE, h);
    }
    x
}

#[test]
fn rk4_is_fourth_order() {
    // Nontrivial trajectories over T = 1 s: tilted, rotating, with unequal motors (torques,
    // gyroscopic coupling) and, for the hummingbird, motor lag from a different initial speed.
    // Error against a reference at h = 1e-5; halving h must divide it by ~16.
    // Step counts keep h well inside the asymptotic range (the motor lag, tau = 12.5 ms, needs
    // h << tau) and the errors well above rounding.
    type Case = (&'static str, Airframe, [f64; 4], [f64; 4], [usize; 3]);
    let cases: Vec<Case> = vec![
        (
            "paper eq. 1",
            Airframe::paper(),
            [1.1, 0.9, 1.05, 0.95],
            [1.1, 0.9, 1.05, 0.95],
            [25, 50, 100],
        ),
        (
            "hummingbird rigid body",
            Airframe::hummingbird(),
            [420.0, 470.0, 410.0, 480.0],
            [300.0; 4],
            [400, 800, 1600],
        ),
    ];
    for (name, mut af, cmd, w0, steps) in cases {
        af.ground = false;
        let plant = Plant::new(af);
        let mut x0 = [0.0; 16];
        x0[idx::POS + 2] = 50.0;
        x0[idx::VEL] = 1.0;
        x0[idx::EUL] = 0.2;
        x0[idx::EUL + 1] = -0.3;
        x0[idx::RATE] = 0.5;
        x0[idx::RATE + 1] = -0.4;
        x0[idx::RATE + 2] = 1.0;
        x0[idx::MOT..idx::MOT + 4].copy_from_slice(&w0);
        let t_end = 1.0;
        let reference = fly(&plant, &x0, &cmd, t_end / 100_000.0, 100_000);
        let errs: Vec<f64> = steps
            .iter()
            .map(|&n| {
                let x = fly(&plant, &x0, &cmd, t_end / n as f64, n);
                max_dev(&x, &reference)
            })
            .collect();
        let ratios = [errs[0] / errs[1], errs[1] / errs[2]];
        eprintln!("{name}: errors {errs:?}, ratios {ratios:.2?}");
        for r in ratios {
            assert!(
                (13.0..19.0).contains(&r),
                "{name}: error ratio {r} (errors {errs:?})"
            );
        }
    }
}

/// The rotor gyroscopic term takes its spin signs from `Airframe::spins`: for "+" and "X"
/// it is `wr = -w1 + w2 - w3 + w4` as written in eq. 1 (bit for bit), and a custom layout
/// with the opposite spins flips its sign.
#[test]
fn gyroscopic_term_follows_the_spins() {
    use quadrig::model::{Rotor, Spin};
    for dynamics in [Dynamics::PaperEq1, Dynamics::RigidBody] {
        for geom in [Geometry::Plus, Geometry::X] {
            let mut af = Airframe::hummingbird();
            af.geometry = geom;
            af.dynamics = dynamics;
            af.ground = false;
            let mut x = [0.0; 16];
            x[idx::POS + 2] = 5.0;
            x[idx::EUL] = 0.1;
            x[idx::EUL + 1] = -0.2;
            x[idx::RATE] = 0.7;
            x[idx::RATE + 1] = -1.1;
            x[idx::RATE + 2] = 0.3;
            let w = [410.0, 455.5, 398.25, 470.125];
            x[idx::MOT..idx::MOT + 4].copy_from_slice(&w);
            let d = Plant::new(af.clone()).derivative(&x, &w, &NONE);
            let mut no_jr = af.clone();
            no_jr.jr = 0.0;
            let d0 = Plant::new(no_jr).derivative(&x, &w, &NONE);
            let wr = -w[0] + w[1] - w[2] + w[3];
            let (p, q) = (x[idx::RATE], x[idx::RATE + 1]);
            let [ix, iy, _] = af.inertia;
            let gp = d[idx::RATE] - d0[idx::RATE];
            let gq = d[idx::RATE + 1] - d0[idx::RATE + 1];
            assert!(
                (gp - af.jr * q * wr / ix).abs() <= 1e-12 * gp.abs(),
                "{geom:?}"
            );
            assert!(
                (gq + af.jr * p * wr / iy).abs() <= 1e-12 * gq.abs(),
                "{geom:?}"
            );
            assert_eq!(d[idx::RATE + 2], d0[idx::RATE + 2]);
            // The same layout written as custom rotors: the same derivative ("+" exactly).
            let (pos, s) = (af.rotor_positions(), af.spins());
            let mut c = af.clone();
            c.geometry = Geometry::Custom;
            c.rotors = (0..4)
                .map(|i| Rotor {
                    x: pos[i][0],
                    y: pos[i][1],
                    spin: Spin::of_sign(s[i]),
                })
                .collect();
            let dc = Plant::new(c.clone()).derivative(&x, &w, &NONE);
            if geom == Geometry::Plus {
                assert_eq!(dc, d, "{dynamics:?}: custom copy of plus");
            } else {
                assert!(max_dev(&dc, &d) <= 1e-12 * (1.0 + max_dev(&d, &[0.0; 16])));
            }
            // Opposite spins: the gyroscopic torque changes sign.
            for r in &mut c.rotors {
                r.spin = Spin::of_sign(-r.spin.sign());
            }
            let mut c0 = c.clone();
            c0.jr = 0.0;
            let dc = Plant::new(c).derivative(&x, &w, &NONE);
            let dc0 = Plant::new(c0).derivative(&x, &w, &NONE);
            let flipped = dc[idx::RATE] - dc0[idx::RATE];
            assert!((flipped + gp).abs() <= 1e-9 * gp.abs(), "{flipped} vs {gp}");
        }
    }
}
