//! Rotor layouts from the configuration: `custom` geometry against `plus` and `x`, the
//! RotorPy presets against RotorPy's own formulas, validation of bad layouts, a TOML round
//! trip, and closed-loop flights of the RotorPy presets in the in-process simulator.

use nalgebra::Matrix4;
use quadrig::config::{ConfigError, Overrides, RunConfig};
use quadrig::control::{wrap_angle, ControllerKind};
use quadrig::mixer::{Mixer, SaturationPriority};
use quadrig::model::{Airframe, Geometry, Plant, Rotor, Spin};
use quadrig::scenario::Scenario;
use quadrig::sim::{evaluate, simulate, Flight, MetricsReport, Status};

/// `af` with its layout given as `custom` rotors at the same positions and spins.
fn as_custom(af: &Airframe) -> Airframe {
    let (p, s) = (af.rotor_positions(), af.spins());
    let mut c = af.clone();
    c.geometry = Geometry::Custom;
    c.rotors = (0..4)
        .map(|i| Rotor {
            x: p[i][0],
            y: p[i][1],
            spin: Spin::of_sign(s[i]),
        })
        .collect();
    c
}

/// Largest entry-wise difference relative to the largest entry of its row.
fn row_rel_diff(a: &Matrix4<f64>, b: &Matrix4<f64>) -> f64 {
    let mut worst: f64 = 0.0;
    for r in 0..4 {
        let scale = (0..4).map(|c| b[(r, c)].abs()).fold(0.0, f64::max);
        for c in 0..4 {
            worst = worst.max((a[(r, c)] - b[(r, c)]).abs() / scale);
        }
    }
    worst
}

#[test]
fn custom_reproduces_plus_and_x() {
    for base in [Airframe::paper(), Airframe::hummingbird()] {
        for geom in [Geometry::Plus, Geometry::X] {
            let mut af = base.clone();
            af.geometry = geom;
            let c = as_custom(&af);
            let (want, got) = (af.allocation(), c.allocation());
            if geom == Geometry::Plus {
                // Every entry is b, +-b l, 0 or +-d: the same numbers bit for bit.
                assert_eq!(got, want, "{} plus", base.preset);
            } else {
                // x: b (l / sqrt 2) against (b l) / sqrt 2, at most one rounding apart.
                let e = row_rel_diff(&got, &want);
                eprintln!(
                    "{} x as custom: largest relative difference {e:.1e}",
                    base.preset
                );
                assert!(e <= 4.0 * f64::EPSILON, "{} x: {e:e}", base.preset);
                assert_eq!(got.row(0), want.row(0));
                assert_eq!(got.row(3), want.row(3));
            }
            assert_eq!(c.spins(), af.spins());
            assert_eq!(c.rotor_positions(), af.rotor_positions());
            // Both validate; the plus/x one refuses the rotors it does not take.
            let mut cfg = RunConfig::defaults(c.clone());
            cfg.validate().expect("custom copy of a valid layout");
            cfg.airframe.geometry = geom;
            let e = cfg.validate().expect_err("rotors with plus or x");
            assert!(e.to_string().contains("airframe.rotors"), "{e}");
        }
    }
}

#[test]
fn plus_and_x_positions_and_spins_match_their_matrices() {
    // rotor_positions and spins, put through the custom formulas, give the hard-coded rows.
    for geom in [Geometry::Plus, Geometry::X] {
        let mut af = Airframe::hummingbird();
        af.geometry = geom;
        let (a, p, s) = (af.allocation(), af.rotor_positions(), af.spins());
        for i in 0..4 {
            assert_eq!(a[(0, i)], af.b);
            assert!((a[(1, i)] - af.b * p[i][1]).abs() <= 1e-15 * af.b);
            assert!((a[(2, i)] + af.b * p[i][0]).abs() <= 1e-15 * af.b);
            assert_eq!(a[(3, i)], s[i] * af.d);
        }
        assert_eq!(s, [-1.0, 1.0, -1.0, 1.0]);
    }
}

/// RotorPy 3.0's `hummingbird_params.py`, as its `Multirotor` turns them into the body
/// wrench: `T_i = k_eta w_i^2` along body z; `M_force = sum r_i x T_i` (`-hat(r_i) T_i`),
/// so `(M_x, M_y) = (y_i T_i, -x_i T_i)`; `M_yaw = rotor_directions[i] k_m w_i^2` about z.
#[test]
fn rotorpy_hummingbird_allocation_is_rotorpys() {
    let d = 0.17;
    // RotorPy's constant as written in the file (not FRAC_1_SQRT_2).
    #[allow(clippy::approx_constant)]
    let c = 0.70710678118;
    let rotor_pos = [
        [d * c, d * c],
        [d * c, -d * c],
        [-d * c, -d * c],
        [-d * c, d * c],
    ];
    let rotor_directions = [1.0, -1.0, 1.0, -1.0];
    let (k_eta, k_m) = (5.57e-06, 1.36e-07);
    let mut want = Matrix4::zeros();
    for i in 0..4 {
        // r x (0, 0, T) = (r_y T, -r_x T, 0).
        let (rx, ry) = (rotor_pos[i][0], rotor_pos[i][1]);
        want[(0, i)] = k_eta;
        want[(1, i)] = ry * k_eta;
        want[(2, i)] = -rx * k_eta;
        want[(3, i)] = rotor_directions[i] * k_m;
    }
    let af = Airframe::rotorpy_hummingbird();
    let got = af.allocation();
    let e = row_rel_diff(&got, &want);
    assert!(e <= 4.0 * f64::EPSILON, "{got} vs {want}: {e:e}");
    assert_eq!(af.spins(), rotor_directions);
    assert_eq!(af.rotors[0].spin, Spin::Cw);
    assert_eq!(af.rotors[1].spin, Spin::Ccw);
    // Parameters as in the file.
    assert_eq!(af.mass, 0.5);
    assert_eq!(af.inertia, [3.65e-3, 3.68e-3, 7.03e-3]);
    assert_eq!(
        (af.motor.w_min, af.motor.w_max, af.motor.tau),
        (0.0, 1500.0, 0.005)
    );
    assert_eq!(
        (af.g, af.jr, af.drag_lin, af.drag_rot),
        (9.81, 0.0, [0.0; 3], [0.0; 3])
    );
    assert!(af.ground);
    assert!(af.source.contains("not modelled"));
    // Physical check: speeding up rotor 1 (front-left, RotorPy direction +1) alone rolls
    // right-side down (+M_x), pitches nose down (-M_y in FLU) and yaws left (+M_z).
    let plant = Plant::new(af.clone());
    let w0 = af.hover_speed();
    let base = plant.wrench(&[w0; 4]);
    let up = plant.wrench(&[w0 + 10.0, w0, w0, w0]);
    assert!(up[1] - base[1] > 0.0 && up[2] - base[2] < 0.0 && up[3] - base[3] > 0.0);
    // The crazyflie from the same formulas.
    let cf = Airframe::rotorpy_crazyflie();
    let (k_eta, k_m, d) = (2.3e-08, 7.8e-10, 0.043);
    let a = cf.allocation();
    for i in 0..4 {
        let (sx, sy) = ([1.0, 1.0, -1.0, -1.0][i], [1.0, -1.0, -1.0, 1.0][i]);
        let want = [
            k_eta,
            sy * d * c * k_eta,
            -sx * d * c * k_eta,
            rotor_directions[i] * k_m,
        ];
        for (r, w) in want.iter().enumerate() {
            assert!(
                (a[(r, i)] - w).abs() <= 1e-15 * w.abs(),
                "crazyflie ({r}, {i})"
            );
        }
    }
    assert_eq!(
        (cf.mass, cf.motor.w_max, cf.motor.tau),
        (0.03, 2500.0, 0.072)
    );
}

#[test]
fn mixer_inverts_the_custom_allocation() {
    for af in [
        Airframe::rotorpy_hummingbird(),
        Airframe::rotorpy_crazyflie(),
    ] {
        let mixer = Mixer::new(&af, SaturationPriority::Px4);
        let hover = af.mass * af.g;
        let u = [
            hover,
            0.01 * hover * af.arm,
            -0.02 * hover * af.arm,
            1e-3 * hover * af.d / af.b,
        ];
        let m = mixer.mix(&u);
        assert!(!m.saturated, "{}: {m:?}", af.preset);
        for (k, (got, want)) in m.wrench.iter().zip(&u).enumerate() {
            assert!(
                (got - want).abs() <= 1e-9 * (want.abs() + hover * af.arm),
                "{}: U{} {got} vs {want}",
                af.preset,
                k + 1,
            );
        }
        // Hover is inside the motor range.
        let w = af.hover_speed();
        assert!(
            w > af.motor.w_min && w < af.motor.w_max,
            "{}: {w}",
            af.preset
        );
    }
}

fn refused(af: Airframe, field: &str, says: &str) {
    let cfg = RunConfig::defaults(af);
    let e = cfg.validate().expect_err("bad layout accepted");
    let text = e.to_string();
    assert!(matches!(e, ConfigError::OutOfRange { .. }), "{text}");
    assert!(text.contains(field), "`{field}` not named: {text}");
    assert!(text.contains(says), "`{says}` not said: {text}");
}

#[test]
fn bad_layouts_are_refused_naming_the_field() {
    let good = Airframe::rotorpy_hummingbird();
    RunConfig::defaults(good.clone())
        .validate()
        .expect("preset is valid");
    // Three rotors, five rotors, none.
    for n in [0, 3, 5] {
        let mut af = good.clone();
        af.rotors = (0..n).map(|i| good.rotors[i % 4]).collect();
        refused(af, "airframe.rotors", "exactly 4 rotors");
    }
    // A position that is not finite.
    for bad in [f64::NAN, f64::INFINITY] {
        let mut af = good.clone();
        af.rotors[2].y = bad;
        refused(af, "airframe.rotors[2].y", "finite");
        let mut af = good.clone();
        af.rotors[1].x = bad;
        refused(af, "airframe.rotors[1].x", "finite");
    }
    let rank = "cannot produce roll, pitch and yaw independently";
    // All spins alike: no yaw independent of thrust.
    let mut af = good.clone();
    for r in &mut af.rotors {
        r.spin = Spin::Cw;
    }
    refused(af, "airframe.rotors", rank);
    // Diagonal pairs spinning alike in the wrong pairing (front pair cw, rear pair ccw):
    // yaw is pitch.
    let mut af = good.clone();
    af.rotors[0].spin = Spin::Cw;
    af.rotors[1].spin = Spin::Cw;
    af.rotors[2].spin = Spin::Ccw;
    af.rotors[3].spin = Spin::Ccw;
    refused(af, "airframe.rotors", rank);
    // All rotors on one line: no roll.
    let mut af = good.clone();
    for (i, r) in af.rotors.iter_mut().enumerate() {
        r.x = 0.1 * i as f64 - 0.15;
        r.y = 0.0;
    }
    refused(af, "airframe.rotors", rank);
    // All at the centre.
    let mut af = good.clone();
    for r in &mut af.rotors {
        r.x = 0.0;
        r.y = 0.0;
    }
    refused(af, "airframe.rotors", rank);
    // Rotors given with plus.
    let mut af = Airframe::hummingbird();
    af.rotors = good.rotors.clone();
    refused(af, "airframe.rotors", "custom");
    // A tiny but sound layout (1 mm arms) is not refused for its small numbers.
    let mut af = good.clone();
    for r in &mut af.rotors {
        r.x *= 1e-3 / 0.17;
        r.y *= 1e-3 / 0.17;
    }
    RunConfig::defaults(af)
        .validate()
        .expect("a small layout is still full rank");
}

const CUSTOM_TOML: &str = r#"
[airframe]
preset = "hummingbird"
geometry = "custom"

[[airframe.rotors]]
x = 0.2
y = 0.1
spin = "ccw"

[[airframe.rotors]]
x = 0.2
y = -0.1
spin = "cw"

[[airframe.rotors]]
x = -0.15
y = -0.12
spin = "ccw"

[[airframe.rotors]]
x = -0.15
y = 0.12
spin = "cw"
"#;

#[test]
fn custom_airframe_round_trips_through_toml() {
    let cfg = RunConfig::resolve(Some(("custom.toml", CUSTOM_TOML)), &Overrides::default())
        .expect("custom layout from a file");
    assert_eq!(cfg.airframe.geometry, Geometry::Custom);
    assert_eq!(cfg.airframe.rotors.len(), 4);
    assert_eq!(
        cfg.airframe.rotors[2],
        Rotor {
            x: -0.15,
            y: -0.12,
            spin: Spin::Ccw
        }
    );
    assert_eq!(cfg.airframe.spins(), [-1.0, 1.0, -1.0, 1.0]);
    let text = cfg.to_toml();
    assert!(text.contains("[[airframe.rotors]]"), "{text}");
    let back = RunConfig::from_toml("resolved.toml", &text).expect("round trip");
    assert_eq!(back.airframe, cfg.airframe);
    assert_eq!(back.to_toml(), text);
    assert_eq!(back.hash(), cfg.hash());
    assert_eq!(back.airframe.allocation(), cfg.airframe.allocation());
    // plus and x leave `rotors` out of the TOML, as before the field existed.
    for preset in ["paper", "hummingbird"] {
        let ov = Overrides {
            airframe: Some(preset.into()),
            ..Default::default()
        };
        let t = RunConfig::resolve(None, &ov).unwrap().to_toml();
        assert!(!t.contains("rotors"), "{preset}: {t}");
    }
    // The RotorPy preset written out and read back is the preset.
    let ov = Overrides {
        airframe: Some("rotorpy-hummingbird".into()),
        ..Default::default()
    };
    let rp = RunConfig::resolve(None, &ov).unwrap();
    assert_eq!(rp.airframe, Airframe::rotorpy_hummingbird());
    let back = RunConfig::from_toml("rp.toml", &rp.to_toml()).unwrap();
    assert_eq!(back.airframe, rp.airframe);
    assert_eq!(back.to_toml(), rp.to_toml());
}

#[test]
fn files_with_bad_rotors_are_refused() {
    let ov = Overrides::default();
    // A misspelt spin: the parser names the field and the allowed values.
    let bad = CUSTOM_TOML.replacen("spin = \"cw\"", "spin = \"clockwise\"", 1);
    let e = RunConfig::resolve(Some(("bad.toml", &bad)), &ov).unwrap_err();
    let t = e.to_string();
    assert!(
        t.contains("spin") && t.contains("ccw") && t.contains("cw"),
        "{t}"
    );
    // Unknown rotor field.
    let bad = CUSTOM_TOML.replacen("x = 0.2\n", "x = 0.2\nz = 0.0\n", 1);
    let e = RunConfig::resolve(Some(("bad.toml", &bad)), &ov).unwrap_err();
    assert!(e.to_string().contains('z'), "{e}");
    // Custom without rotors.
    let bad = "[airframe]\npreset = \"hummingbird\"\ngeometry = \"custom\"\n";
    let e = RunConfig::resolve(Some(("bad.toml", bad)), &ov).unwrap_err();
    assert!(e.to_string().contains("airframe.rotors"), "{e}");
    // plus with rotors.
    let bad = CUSTOM_TOML.replace("geometry = \"custom\"", "geometry = \"plus\"");
    let e = RunConfig::resolve(Some(("bad.toml", &bad)), &ov).unwrap_err();
    assert!(e.to_string().contains("airframe.rotors"), "{e}");
    // A RotorPy preset turned into `x` by a file drops the preset's rotors.
    let x = "[airframe]\npreset = \"rotorpy-hummingbird\"\ngeometry = \"x\"\n";
    let cfg = RunConfig::resolve(Some(("x.toml", x)), &ov).expect("preset as x");
    assert_eq!(cfg.airframe.geometry, Geometry::X);
    assert!(cfg.airframe.rotors.is_empty());
    // An unknown preset lists the new ones.
    let ov = Overrides {
        airframe: Some("jumbo".into()),
        ..Default::default()
    };
    let e = RunConfig::resolve(None, &ov).unwrap_err().to_string();
    assert!(
        e.contains("rotorpy-hummingbird") && e.contains("rotorpy-crazyflie"),
        "{e}"
    );
}

fn fly(airframe: &str, scenario: &str) -> (RunConfig, Flight, MetricsReport) {
    let ov = Overrides {
        airframe: Some(airframe.into()),
        controller: Some(ControllerKind::Fobsmc),
        scenario: Scenario::builtin(scenario),
        ..Default::default()
    };
    let cfg = RunConfig::resolve(None, &ov).expect("valid configuration");
    let flight = simulate(&cfg);
    let report = evaluate(&cfg, &flight.rows, &flight.final_state);
    (cfg, flight, report)
}

fn report_line(airframe: &str, scenario: &str, f: &Flight, m: &MetricsReport) -> f64 {
    let last = f.rows.last().expect("rows");
    let e = (0..3)
        .map(|i| (f.final_state.pos[i] - last.pos_ref[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let c = &m.channels;
    eprintln!(
        "{airframe} {scenario} fobsmc: status {:?}, |e_pos(T)| = {e:.3e} m, \
         |e_psi(T)| = {:.2e} rad, IAE x {:.4} y {:.4} z {:.4} psi {:.4}, saturation {:.4}",
        m.status,
        wrap_angle(f.final_state.euler[2] - last.euler_ref[2]).abs(),
        c.x.iae,
        c.y.iae,
        c.z.iae,
        c.psi.iae,
        m.saturation_fraction
    );
    e
}

#[test]
fn rotorpy_hummingbird_reaches_the_fixed_point() {
    let (_, f, m) = fly("rotorpy-hummingbird", "fixed-point");
    assert_eq!(m.status, Status::Ok, "{:?}", m.status_reason);
    let e = report_line("rotorpy-hummingbird", "fixed-point", &f, &m);
    let target = [10.0, 5.0, 3.0];
    let fs = &f.final_state;
    let e_target = (0..3)
        .map(|i| (fs.pos[i] - target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(e_target < 0.1, "{e_target} m from (10, 5, 3) at t = 10 s");
    assert!(e < 0.1);
    assert!(
        wrap_angle(fs.euler[2] - 1.0).abs() < 0.02,
        "yaw {}",
        fs.euler[2]
    );
}

#[test]
fn rotorpy_presets_fly_the_scenarios() {
    // Numbers for the record; the assertions are only that each flight stays sane and the
    // feasible spiral is tracked.
    for airframe in ["rotorpy-hummingbird", "rotorpy-crazyflie"] {
        for scenario in ["fixed-point", "spiral", "spiral-feasible"] {
            let (_, f, m) = fly(airframe, scenario);
            let e = report_line(airframe, scenario, &f, &m);
            assert!(f.rows.iter().all(|r| r.pos.iter().all(|v| v.is_finite())));
            if airframe == "rotorpy-hummingbird" && scenario == "spiral-feasible" {
                assert_eq!(m.status, Status::Ok, "{:?}", m.status_reason);
                assert!(e < 0.2, "feasible spiral error {e} m at the end");
            }
        }
    }
}
