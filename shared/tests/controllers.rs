//! Closed-loop flights of every compared controller (in-process simulator), and FOBSMC's
//! alpha -> 0 limit (docs/equations.md, alpha to zero).

use quadrig::config::{Overrides, RunConfig};
use quadrig::control::{wrap_angle, ControllerKind};
use quadrig::fractional::FoMethod;
use quadrig::scenario::Scenario;
use quadrig::sim::{evaluate, simulate, Flight, MetricsReport, Status};
use quadrig::telemetry::TelemetryRow;

fn run(
    airframe: &str,
    kind: ControllerKind,
    scenario: &str,
    extra: Overrides,
) -> (RunConfig, Flight, MetricsReport) {
    let ov = Overrides {
        airframe: Some(airframe.into()),
        controller: Some(kind),
        scenario: Scenario::builtin(scenario),
        ..extra
    };
    let cfg = RunConfig::resolve(None, &ov).expect("valid configuration");
    let flight = simulate(&cfg);
    let report = evaluate(&cfg, &flight.rows, &flight.final_state);
    (cfg, flight, report)
}

fn all_finite(rows: &[TelemetryRow]) -> bool {
    rows.iter()
        .all(|r| r.floats().iter().all(|v| v.is_finite()))
}

fn pos_error(r: &TelemetryRow) -> f64 {
    (0..3)
        .map(|i| (r.pos[i] - r.pos_ref[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Checks of the fixed-point flight on the `paper` airframe: the state x_N at t = 10 s
/// within 0.1 m of (10, 5, 3) and within 0.01 rad of psi = 1.
fn check_fixed_point_paper(kind: ControllerKind) {
    let (cfg, f, m) = run("paper", kind, "fixed-point", Overrides::default());
    assert_eq!(m.status, Status::Ok, "{kind:?}: {:?}", m.status_reason);
    assert_eq!(f.rows.len(), cfg.sim.cycles());
    assert!(all_finite(&f.rows), "{kind:?}: non-finite telemetry");
    let target = [10.0, 5.0, 3.0];
    let fs = &f.final_state;
    let e = (0..3)
        .map(|i| (fs.pos[i] - target[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let ey = wrap_angle(fs.euler[2] - 1.0).abs();
    eprintln!(
        "paper fixed-point {:7}: |e_pos(10 s)| = {e:.2e} m, |e_psi(10 s)| = {ey:.2e} rad",
        kind.as_str()
    );
    assert!(e < 0.1, "{kind:?}: position error {e} m at t = 10 s");
    assert!(ey < 0.01, "{kind:?}: yaw error {ey} rad at t = 10 s");
}

#[test]
fn paper_fixed_point_model_based_laws() {
    for kind in ControllerKind::COMPARED {
        if kind != ControllerKind::Pid {
            check_fixed_point_paper(kind);
        }
    }
}

/// PID under the shared tuning rule (`kp = 1.5w^2`, `kd = 2.25w`, `ki = w^3/4`: error
/// dynamics `(s + w)^2 (s + w/4)`, anti-windup). An earlier rule (`ki = w^3/20`, `kp = w^2`) left a slow pole near -0.1 rad/s
/// and 0.46 m of error at t = 10 s; this test caught it.
#[test]
fn paper_fixed_point_pid() {
    check_fixed_point_paper(ControllerKind::Pid);
}

#[test]
fn paper_spiral_bounded_after_5_s() {
    // The spiral (4 cos 2t, 4 sin 2t, 0.5 t) starts 4 m from the vehicle at rest at the
    // origin; after the 5 s transient each controller must keep the 3-D tracking error below
    // 1.5 m: well under the 4 m radius (a controller that lost the spiral or only followed it
    // in phase lag would exceed it) while leaving room for PID's integrator transient.
    // Measured: 0.18 m for the model-based laws (the 40 rad/s command filter delays the
    // attitude by ~0.05 s against 16 m/s^2 of centripetal acceleration), 0.55 m for PID.
    for kind in ControllerKind::COMPARED {
        let (_, f, m) = run("paper", kind, "spiral", Overrides::default());
        assert_eq!(m.status, Status::Ok, "{kind:?}: {:?}", m.status_reason);
        assert!(all_finite(&f.rows), "{kind:?}: non-finite telemetry");
        let worst = f
            .rows
            .iter()
            .filter(|r| r.t >= 5.0)
            .map(pos_error)
            .fold(0.0, f64::max);
        let yaw = f
            .rows
            .iter()
            .filter(|r| r.t >= 5.0)
            .map(|r| wrap_angle(r.euler[2] - r.euler_ref[2]).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "paper spiral {:7}: max |e_pos| after 5 s = {worst:.3} m, max |e_psi| = {yaw:.2e} rad",
            kind.as_str()
        );
        assert!(worst < 1.5, "{kind:?}: tracking error {worst} m after 5 s");
        assert!(yaw < 0.05, "{kind:?}: yaw error {yaw} rad after 5 s");
    }
}

#[test]
fn fobsmc_approaches_matching_smc_as_alpha_goes_to_zero() {
    // Tuning::gains gives FOBSMC eta_fo = eta (1 + k2)/k2 and h = w/k2, so its alpha -> 0 limit
    // is SMC with c' = h k2 = w and eta' = eta_fo k2/(1 + k2) = eta: exactly the SMC the rule
    // gives. The largest position difference between the two flights must shrink with alpha.
    for method in [FoMethod::Oustaloup, FoMethod::Gl] {
        let (_, smc, _) = run(
            "paper",
            ControllerKind::Smc,
            "fixed-point",
            Overrides::default(),
        );
        let mut diffs = Vec::new();
        for alpha in [0.1, 0.01, 0.001] {
            let ov = Overrides {
                alpha: Some(alpha),
                fo_method: Some(method),
                ..Default::default()
            };
            let (cfg, fo, m) = run("paper", ControllerKind::Fobsmc, "fixed-point", ov);
            assert_eq!(m.status, Status::Ok);
            // The gains really are the matching pair.
            let gf = cfg.controller.tuning.gains(ControllerKind::Fobsmc).channels;
            let gs = cfg.controller.tuning.gains(ControllerKind::Smc).channels;
            for (a, b) in gf.iter().zip(&gs) {
                assert!((a.h * a.k2 - b.c).abs() < 1e-12);
                assert!((a.eta * a.k2 / (1.0 + a.k2) - b.eta).abs() < 1e-12);
                assert_eq!(a.k1, b.k1);
            }
            assert_eq!(fo.rows.len(), smc.rows.len());
            let d = fo
                .rows
                .iter()
                .zip(&smc.rows)
                .map(|(a, b)| {
                    (0..3)
                        .map(|i| (a.pos[i] - b.pos[i]).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            diffs.push(d);
        }
        eprintln!(
            "fobsmc ({}) vs matching smc, max |dpos| for alpha = 0.1, 0.01, 0.001: {diffs:?}",
            method.as_str()
        );
        assert!(
            diffs[1] < diffs[0] && diffs[2] < diffs[1],
            "{method:?}: not shrinking: {diffs:?}"
        );
        // At alpha = 0.001 the two flights of a 10 m step agree within 5 mm (measured 0.6 mm
        // with Oustaloup, 0.1 mm with GL L = 1000).
        assert!(
            diffs[2] < 0.005,
            "{method:?}: alpha = 0.001 still {} m from SMC",
            diffs[2]
        );
    }
}

#[test]
fn hummingbird_flies_within_tilt_limit() {
    // Realistic airframe: limited motors with lag, ground, rigid-body dynamics, tilt limit
    // 35 deg on phi_d and theta_d. The vehicle's own angles lag the (filtered) references
    // by the attitude tracking error; allow 1.5 deg for it (measured: the model-based laws
    // reach 35.0 deg, PID 35.4 deg on the fixed point). Angles are checked per axis, as the
    // limit is applied per axis.
    let margin_deg = 1.5;
    for scenario in ["fixed-point", "spiral-feasible"] {
        for kind in ControllerKind::COMPARED {
            let (cfg, f, m) = run("hummingbird", kind, scenario, Overrides::default());
            let limit = cfg.controller.tuning.tilt_limit_deg;
            assert_eq!(limit, 35.0);
            assert_eq!(
                m.status,
                Status::Ok,
                "{kind:?} {scenario}: {:?}",
                m.status_reason
            );
            assert_eq!(f.rows.len(), cfg.sim.cycles());
            assert!(
                all_finite(&f.rows),
                "{kind:?} {scenario}: non-finite telemetry"
            );
            let tilt = f
                .rows
                .iter()
                .map(|r| r.euler[0].abs().max(r.euler[1].abs()))
                .fold(0.0, f64::max)
                .to_degrees();
            let sat = m.saturation_fraction;
            eprintln!("hummingbird {scenario:16} {:7}: max |phi|,|theta| = {tilt:.2} deg, saturation fraction {sat:.4}", kind.as_str());
            assert!(
                tilt <= limit + margin_deg,
                "{kind:?} {scenario}: tilt {tilt} deg"
            );
            assert!(
                sat.is_finite() && (0.0..=1.0).contains(&sat),
                "{kind:?}: saturation {sat}"
            );
        }
    }
}
