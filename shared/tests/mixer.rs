//! Mixer and limiter: ideal pass-through, limits, and the saturation priorities.

use quadrig::mixer::{Mixer, SaturationPriority};
use quadrig::model::{signed_sq, Airframe};

const PRIORITIES: [SaturationPriority; 3] = [
    SaturationPriority::Px4,
    SaturationPriority::Thrust,
    SaturationPriority::Clip,
];

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
fn ideal_actuator_reproduces_any_wrench() {
    // The paper's Table 1 needs signed w^2 for almost any torque: the ideal mixer must give
    // the exact wrench, never saturate, and report the signed speeds.
    let af = Airframe::paper();
    let mixer = Mixer::new(&af, SaturationPriority::Px4);
    for u in [
        [19.6, 100.0, -50.0, 20.0],
        [0.0, 0.0, 0.0, 5.0],
        [19.6, 0.0, 0.0, 0.0],
    ] {
        let m = mixer.mix(&u);
        assert!(!m.saturated && m.clamp_depth == 0.0);
        for i in 0..4 {
            assert!(close(m.wrench[i], u[i], 1e-12), "{:?} vs {u:?}", m.wrench);
        }
        let sq = mixer.inverse(&u);
        for (w, s) in m.omega.iter().zip(&sq) {
            assert!(close(signed_sq(*w), *s, 1e-12));
        }
    }
    // A large roll torque needs a negative w^2 on one motor.
    let m = mixer.mix(&[19.6, 100.0, 0.0, 0.0]);
    assert!(m.omega.iter().any(|w| *w < 0.0), "{:?}", m.omega);
}

#[test]
fn feasible_demand_is_exact_and_unsaturated() {
    let af = Airframe::hummingbird();
    let hover = af.mass * af.g;
    for p in PRIORITIES {
        let mixer = Mixer::new(&af, p);
        let u = [hover, 0.01, -0.02, 0.002];
        let m = mixer.mix(&u);
        assert!(!m.saturated, "{p:?}");
        assert_eq!(m.clamp_depth, 0.0);
        for i in 0..4 {
            assert!(
                close(m.wrench[i], u[i], 1e-9),
                "{p:?}: {:?} vs {u:?}",
                m.wrench
            );
        }
    }
}

#[test]
fn limits_hold_for_every_priority() {
    let af = Airframe::hummingbird();
    let (lo, hi) = (af.motor.w_min, af.motor.w_max);
    let hover = af.mass * af.g;
    for p in PRIORITIES {
        let mixer = Mixer::new(&af, p);
        for k in 0..200 {
            let f = k as f64;
            let u = [
                hover * (1.0 + 1.5 * (0.37 * f).sin()),
                2.0 * (0.91 * f).cos(),
                2.0 * (1.7 * f).sin(),
                0.5 * (0.23 * f).cos(),
            ];
            let m = mixer.mix(&u);
            for w in m.omega {
                assert!(
                    (lo..=hi).contains(&w),
                    "{p:?}: motor {w} outside [{lo}, {hi}]"
                );
            }
            // Clamp depth: the largest change of a motor's w^2 against the unlimited inverse, as
            // a fraction of the w^2 range (can exceed 1 for demands far outside the range).
            let want = mixer.inverse(&u);
            let depth = (0..4)
                .map(|i| (want[i] - m.omega[i] * m.omega[i]).abs() / (hi * hi - lo * lo))
                .fold(0.0, f64::max);
            assert!(m.clamp_depth.is_finite() && m.clamp_depth >= 0.0);
            assert_eq!(m.saturated, m.clamp_depth > 0.0);
            if m.saturated {
                assert!(
                    close(m.clamp_depth, depth, 1e-9),
                    "{p:?}: depth {} vs {depth}",
                    m.clamp_depth
                );
            } else {
                assert!(depth < 1e-9, "{p:?}: unsaturated but moved by {depth}");
            }
            // The reported wrench is what the clamped speeds produce.
            let sq = m.omega.map(|w| w * w);
            let fw = mixer.forward(&sq);
            for (a, b) in m.wrench.iter().zip(&fw) {
                assert!(close(*a, *b, 1e-9));
            }
        }
    }
}

#[test]
fn px4_gives_up_yaw_first() {
    // Hover thrust, a modest roll/pitch demand that fits, and a yaw demand far beyond what the
    // motors can give: PX4 priority keeps roll, pitch and thrust exactly and cuts yaw.
    let af = Airframe::hummingbird();
    let hover = af.mass * af.g;
    let mixer = Mixer::new(&af, SaturationPriority::Px4);
    let u = [hover, 0.05, -0.05, 1.0];
    let m = mixer.mix(&u);
    assert!(m.saturated);
    for i in 0..3 {
        assert!(
            close(m.wrench[i], u[i], 1e-9),
            "axis {i}: {:?} vs {u:?}",
            m.wrench
        );
    }
    assert!(
        m.wrench[3] > 0.0 && m.wrench[3] < u[3],
        "yaw {}",
        m.wrench[3]
    );
    // Clip distorts roll/pitch or thrust for the same demand.
    let c = Mixer::new(&af, SaturationPriority::Clip).mix(&u);
    let distorted = (0..3).any(|i| !close(c.wrench[i], u[i], 1e-6));
    assert!(distorted, "clip kept every axis: {:?}", c.wrench);
}

#[test]
fn px4_shifts_collective_to_keep_roll() {
    // Low thrust with a roll demand that needs a motor below w_min: PX4 raises collective
    // thrust so the roll torque is kept.
    let af = Airframe::hummingbird();
    let hover = af.mass * af.g;
    let mixer = Mixer::new(&af, SaturationPriority::Px4);
    let u = [0.1 * hover, 0.3, 0.0, 0.0];
    let m = mixer.mix(&u);
    assert!(m.saturated);
    assert!(
        close(m.wrench[1], u[1], 1e-9),
        "roll {} vs {}",
        m.wrench[1],
        u[1]
    );
    assert!(m.wrench[0] > u[0], "collective not raised: {}", m.wrench[0]);
}

#[test]
fn thrust_priority_keeps_collective() {
    let af = Airframe::hummingbird();
    let hover = af.mass * af.g;
    let mixer = Mixer::new(&af, SaturationPriority::Thrust);
    let u = [hover, 1.0, -1.0, 0.5];
    let m = mixer.mix(&u);
    assert!(m.saturated);
    assert!(
        close(m.wrench[0], u[0], 1e-9),
        "thrust {} vs {}",
        m.wrench[0],
        u[0]
    );
    // Torques scaled down together: same direction, same ratio.
    let k = m.wrench[1] / u[1];
    assert!(k > 0.0 && k < 1.0);
    for (i, (got, want)) in m.wrench.iter().zip(&u).enumerate().skip(2) {
        let r = got / want;
        assert!(close(r, k, 1e-9), "axis {i} ratio {r} vs {k}");
    }
}
