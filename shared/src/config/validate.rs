//! Validation: every field of a resolved configuration against its allowed range, each
//! refusal naming the field, the value and the range.

use super::{ConfigError, RunConfig, MAX_DURATION_S, MAX_MEMORY_BUDGET_MB, MAX_RATE_HZ};
use crate::control::{ControllerKind, GainOverrides};
use crate::model::{Airframe, Geometry};
use crate::scenario::ScenarioKind;

impl RunConfig {
    /// Checks every field against its allowed range, section by section in the file's
    /// order (the first field out of range is the error), then the memory budget.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_sim()?;
        self.validate_airframe()?;
        self.validate_controller()?;
        self.validate_scenario()?;
        self.validate_disturbance()?;
        self.validate_failsafe()?;
        self.check_memory()
    }

    /// `[sim]`, and the plant's command age limit (`failsafe.plant_age_periods`).
    fn validate_sim(&self) -> Result<(), ConfigError> {
        let s = &self.sim;
        range(
            "sim.rate_hz",
            s.rate_hz,
            Lo::Open(0.0),
            Hi::Closed(MAX_RATE_HZ),
        )?;
        range(
            "sim.duration_s",
            s.duration_s,
            Lo::Open(0.0),
            Hi::Closed(MAX_DURATION_S),
        )?;
        range(
            "sim.ring_s",
            s.ring_s,
            Lo::Open(0.0),
            Hi::Closed(super::MAX_RING_S),
        )?;
        range(
            "sim.memory_budget_mb",
            s.memory_budget_mb as f64,
            Lo::Closed(1.0),
            Hi::Closed(MAX_MEMORY_BUDGET_MB as f64),
        )?;
        range(
            "sim.substeps",
            s.substeps as f64,
            Lo::Closed(1.0),
            Hi::Closed(1000.0),
        )?;
        range(
            "failsafe.plant_age_periods",
            self.failsafe.plant_age_periods as f64,
            Lo::Closed(1.0),
            Hi::Closed(100_000.0),
        )?;
        if s.cycles() < 1 {
            return Err(out(
                "sim.duration_s",
                s.duration_s,
                "at least one cycle: duration * rate >= 0.5",
            ));
        }
        Ok(())
    }

    /// `[airframe]`: mass, inertia, coefficients, drag, rotors and motor.
    fn validate_airframe(&self) -> Result<(), ConfigError> {
        let a = &self.airframe;
        range("airframe.mass", a.mass, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.arm", a.arm, Lo::Open(0.0), Hi::Finite)?;
        for (i, v) in a.inertia.iter().enumerate() {
            range(
                &format!("airframe.inertia[{i}]"),
                *v,
                Lo::Open(0.0),
                Hi::Finite,
            )?;
        }
        range("airframe.b", a.b, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.d", a.d, Lo::Open(0.0), Hi::Finite)?;
        range("airframe.g", a.g, Lo::Closed(0.0), Hi::Finite)?;
        range("airframe.jr", a.jr, Lo::Closed(0.0), Hi::Finite)?;
        range(
            "airframe.crash_speed",
            a.crash_speed,
            Lo::Open(0.0),
            Hi::Infinite,
        )?;
        for i in 0..3 {
            range(
                &format!("airframe.drag_lin[{i}]"),
                a.drag_lin[i],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
            range(
                &format!("airframe.drag_rot[{i}]"),
                a.drag_rot[i],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        validate_rotors(a)?;
        if !a.motor.ideal {
            range(
                "airframe.motor.w_min",
                a.motor.w_min,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
            range(
                "airframe.motor.w_max",
                a.motor.w_max,
                Lo::Open(a.motor.w_min),
                Hi::Finite,
            )?;
            range(
                "airframe.motor.tau",
                a.motor.tau,
                Lo::Closed(0.0),
                Hi::Closed(10.0),
            )?;
        }
        Ok(())
    }

    /// `[controller]`: the fractional operator, the tuning rule's inputs, explicit and tuned
    /// gains, open-loop motor speeds.
    fn validate_controller(&self) -> Result<(), ConfigError> {
        let a = &self.airframe;
        let c = &self.controller;
        let fo = &c.fo;
        range(
            "controller.fo.alpha",
            fo.alpha,
            Lo::Open(0.0),
            Hi::Open(1.0),
        )?;
        range(
            "controller.fo.window",
            fo.window as f64,
            Lo::Closed(1.0),
            Hi::Closed(1_000_000.0),
        )?;
        range(
            "controller.fo.band[0]",
            fo.band[0],
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.fo.band[1]",
            fo.band[1],
            Lo::Open(fo.band[0]),
            Hi::Finite,
        )?;
        range(
            "controller.fo.n",
            fo.n as f64,
            Lo::Closed(1.0),
            Hi::Closed(50.0),
        )?;
        let t = &c.tuning;
        let needs = if matches!(c.kind, ControllerKind::Bc | ControllerKind::Bsmc) {
            1.0
        } else {
            0.0
        };
        range(
            "controller.tuning.position_bandwidth",
            t.position_bandwidth,
            Lo::Open(needs),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.attitude_bandwidth",
            t.attitude_bandwidth,
            Lo::Open(needs),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.position_eta",
            t.position_eta,
            Lo::Closed(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.attitude_eta",
            t.attitude_eta,
            Lo::Closed(0.0),
            Hi::Finite,
        )?;
        range("controller.tuning.k2", t.k2, Lo::Open(0.0), Hi::Finite)?;
        range(
            "controller.tuning.filter_bandwidth",
            t.filter_bandwidth,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "controller.tuning.tilt_limit_deg",
            t.tilt_limit_deg,
            Lo::Closed(0.0),
            Hi::Open(90.0),
        )?;
        validate_gains(
            "controller.gains",
            &c.gains,
            c.kind == ControllerKind::Fobsmc,
        )?;
        for (kind, t) in &c.tuned {
            let prefix = format!("controller.tuned.{}", kind.as_str());
            validate_gains(&prefix, &t.overrides(), *kind == ControllerKind::Fobsmc)?;
            if let Some(a) = t.alpha {
                range(&format!("{prefix}.alpha"), a, Lo::Open(0.0), Hi::Open(1.0))?;
            }
        }
        if c.kind == ControllerKind::Plugin {
            let Some(p) = &c.plugin else {
                return Err(ConfigError::Invalid {
                    field: "controller.plugin".into(),
                    reason: "controller.kind = \"plugin\" needs [controller.plugin] with the law's `name`".into(),
                });
            };
            if !crate::control::law::valid_name(&p.name) {
                return Err(ConfigError::Invalid {
                    field: "controller.plugin.name".into(),
                    reason: format!(
                        "`{}` is not a controller name: 1 to 32 of a-z, 0-9, `-` and `_`, starting with a letter",
                        p.name
                    ),
                });
            }
            for (k, v) in &p.params {
                range(
                    &format!("controller.plugin.params.{k}"),
                    *v,
                    Lo::Finite,
                    Hi::Finite,
                )?;
            }
            if p.command.first().is_some_and(|c| c.is_empty()) {
                return Err(ConfigError::Invalid {
                    field: "controller.plugin.command".into(),
                    reason: "the program to start is empty".into(),
                });
            }
        }
        for (i, w) in c.motor_speeds.iter().enumerate() {
            let lo = if a.motor.ideal {
                Lo::Finite
            } else {
                Lo::Closed(a.motor.w_min)
            };
            let hi = if a.motor.ideal {
                Hi::Finite
            } else {
                Hi::Closed(a.motor.w_max)
            };
            range(&format!("controller.motor_speeds[{i}]"), *w, lo, hi)?;
        }
        Ok(())
    }

    /// `[disturbance]`: force and torque signals, mismatch, noise, wind, initial state.
    fn validate_disturbance(&self) -> Result<(), ConfigError> {
        let a = &self.airframe;
        let d = &self.disturbance;
        for (name, sig) in [("force", d.force), ("torque", d.torque)] {
            for i in 0..3 {
                range(
                    &format!("disturbance.{name}.amplitude[{i}]"),
                    sig.amplitude[i],
                    Lo::Finite,
                    Hi::Finite,
                )?;
            }
            range(
                &format!("disturbance.{name}.frequency_hz"),
                sig.frequency_hz,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        range(
            "disturbance.mismatch.mass_scale",
            d.mismatch.mass_scale,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        range(
            "disturbance.mismatch.inertia_scale",
            d.mismatch.inertia_scale,
            Lo::Open(0.0),
            Hi::Finite,
        )?;
        let n = &d.noise;
        for (k, v) in [
            ("pos", n.pos),
            ("vel", n.vel),
            ("angle", n.angle),
            ("rate", n.rate),
        ] {
            range(
                &format!("disturbance.noise.{k}"),
                v,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        let w = &d.wind;
        range("disturbance.wind.drag", w.drag, Lo::Closed(0.0), Hi::Finite)?;
        for i in 0..3 {
            range(
                &format!("disturbance.wind.mean[{i}]"),
                w.mean[i],
                Lo::Finite,
                Hi::Finite,
            )?;
            range(
                &format!("disturbance.wind.gust_amplitude[{i}]"),
                w.gust_amplitude[i],
                Lo::Finite,
                Hi::Finite,
            )?;
        }
        for (k, v) in [
            ("gust_start_s", w.gust_start_s),
            ("gust_duration_s", w.gust_duration_s),
            ("turbulence_sigma", w.turbulence_sigma),
            ("turbulence_tau_s", w.turbulence_tau_s),
        ] {
            range(
                &format!("disturbance.wind.{k}"),
                v,
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        let init = &d.initial;
        for (k, v) in [("pos", init.pos), ("vel", init.vel), ("euler", init.euler)] {
            for (i, x) in v.iter().enumerate() {
                range(
                    &format!("disturbance.initial.{k}[{i}]"),
                    *x,
                    Lo::Finite,
                    Hi::Finite,
                )?;
            }
        }
        if a.ground {
            range(
                "disturbance.initial.pos[2]",
                init.pos[2],
                Lo::Closed(0.0),
                Hi::Finite,
            )?;
        }
        Ok(())
    }

    fn validate_failsafe(&self) -> Result<(), ConfigError> {
        let f = &self.failsafe;
        range(
            "failsafe.stale_periods",
            f64::from(f.stale_periods),
            Lo::Closed(1.0),
            Hi::Closed(10_000.0),
        )?;
        range(
            "failsafe.recover_periods",
            f64::from(f.recover_periods),
            Lo::Closed(1.0),
            Hi::Closed(100_000.0),
        )?;
        if let Some(v) = f.max_thrust_n {
            range("failsafe.max_thrust_n", v, Lo::Open(0.0), Hi::Finite)?;
        }
        if let Some(v) = f.max_torque_nm {
            range("failsafe.max_torque_nm", v, Lo::Open(0.0), Hi::Finite)?;
        }
        range(
            "failsafe.land_speed_mps",
            f.land_speed_mps,
            Lo::Open(0.0),
            Hi::Closed(2.0),
        )?;
        range(
            "failsafe.ease_s",
            f.ease_s,
            Lo::Closed(0.0),
            Hi::Closed(60.0),
        )
    }

    fn validate_scenario(&self) -> Result<(), ConfigError> {
        match &self.scenario.kind {
            ScenarioKind::FixedPoint { target, psi } => {
                for (i, v) in target.iter().enumerate() {
                    range(&format!("scenario.target[{i}]"), *v, Lo::Finite, Hi::Finite)?;
                }
                range("scenario.psi", *psi, Lo::Finite, Hi::Finite)
            }
            ScenarioKind::Spiral {
                radius,
                omega,
                climb,
                psi,
            } => {
                range("scenario.radius", *radius, Lo::Closed(0.0), Hi::Finite)?;
                range("scenario.omega", *omega, Lo::Finite, Hi::Finite)?;
                range("scenario.climb", *climb, Lo::Finite, Hi::Finite)?;
                range("scenario.psi", *psi, Lo::Finite, Hi::Finite)
            }
            ScenarioKind::Steps { waypoints } | ScenarioKind::Waypoints { waypoints } => {
                if waypoints.is_empty() {
                    return Err(out("scenario.waypoints", 0.0, "at least one waypoint"));
                }
                let mut prev = f64::NEG_INFINITY;
                for (i, w) in waypoints.iter().enumerate() {
                    range(
                        &format!("scenario.waypoints[{i}].t"),
                        w.t,
                        Lo::Closed(0.0),
                        Hi::Finite,
                    )?;
                    if w.t <= prev {
                        return Err(out(
                            &format!("scenario.waypoints[{i}].t"),
                            w.t,
                            "strictly increasing times",
                        ));
                    }
                    prev = w.t;
                    for k in 0..3 {
                        range(
                            &format!("scenario.waypoints[{i}].pos[{k}]"),
                            w.pos[k],
                            Lo::Finite,
                            Hi::Finite,
                        )?;
                    }
                    range(
                        &format!("scenario.waypoints[{i}].psi"),
                        w.psi,
                        Lo::Finite,
                        Hi::Finite,
                    )?;
                }
                Ok(())
            }
        }
    }
}

/// Checks the rotor layout: `custom` needs exactly four rotors at finite positions whose
/// allocation matrix has full rank; `plus` and `x` take no `rotors`.
fn validate_rotors(a: &Airframe) -> Result<(), ConfigError> {
    let n = a.rotors.len();
    if a.geometry != Geometry::Custom {
        if n > 0 {
            return Err(ConfigError::OutOfRange {
                field: "airframe.rotors".into(),
                value: format!("{n} rotors with geometry {:?}", a.geometry).to_lowercase(),
                allowed: "none: rotors are given only with geometry = \"custom\" (plus and x \
                          have a fixed layout)"
                    .into(),
            });
        }
        return Ok(());
    }
    if n != 4 {
        return Err(out(
            "airframe.rotors",
            n as f64,
            "exactly 4 rotors ([[airframe.rotors]] x, y, spin) for geometry = \"custom\"",
        ));
    }
    let mut reach: f64 = 0.0;
    for (i, r) in a.rotors.iter().enumerate() {
        range(
            &format!("airframe.rotors[{i}].x"),
            r.x,
            Lo::Finite,
            Hi::Finite,
        )?;
        range(
            &format!("airframe.rotors[{i}].y"),
            r.y,
            Lo::Finite,
            Hi::Finite,
        )?;
        reach = reach.max(r.x.abs()).max(r.y.abs());
    }
    // Rank of the allocation with its rows scaled to unit size (b, b reach, b reach, d):
    // independent of units, so that a tiny vehicle is not refused for its small numbers.
    let p = a.rotor_positions();
    let s = a.spins();
    let scaled = nalgebra::Matrix4::from_fn(|row, i| match row {
        0 => 1.0,
        1 if reach > 0.0 => p[i][1] / reach,
        2 if reach > 0.0 => -p[i][0] / reach,
        3 => s[i],
        _ => 0.0,
    });
    let sv = scaled.singular_values();
    let (lo, hi) = (sv.min(), sv.max());
    if !(hi > 0.0 && lo / hi > 1e-6) {
        return Err(ConfigError::OutOfRange {
            field: "airframe.rotors".into(),
            value: format!(
                "the layout cannot produce roll, pitch and yaw independently (smallest / \
                 largest singular value of the normalised allocation {:.1e})",
                lo / hi
            ),
            allowed: "4 rotors whose allocation matrix has full rank, e.g. spins alternating \
                      around the centre"
                .into(),
        });
    }
    Ok(())
}

/// Checks explicit gains under `prefix` (`controller.gains` or `controller.tuned.<kind>`).
fn validate_gains(prefix: &str, g: &GainOverrides, fobsmc: bool) -> Result<(), ConfigError> {
    for (name, ch) in crate::control::CHANNELS
        .iter()
        .zip([g.x, g.y, g.z, g.phi, g.theta, g.psi])
    {
        if let Some(ch) = ch {
            for (k, v) in [("k1", ch.k1), ("c", ch.c), ("eta", ch.eta), ("h", ch.h)] {
                range(
                    &format!("{prefix}.{name}.{k}"),
                    v,
                    Lo::Closed(0.0),
                    Hi::Finite,
                )?;
            }
            if fobsmc {
                range(
                    &format!("{prefix}.{name}.k2"),
                    ch.k2,
                    Lo::Open(0.0),
                    Hi::Finite,
                )?;
            }
        }
    }
    if let Some(p) = g.pid {
        for (k, v) in [
            ("position.kp", p.position.kp),
            ("position.ki", p.position.ki),
            ("position.kd", p.position.kd),
            ("attitude_kp", p.attitude_kp),
            ("rate.kp", p.rate.kp),
            ("rate.ki", p.rate.ki),
            ("rate.kd", p.rate.kd),
        ] {
            range(&format!("{prefix}.pid.{k}"), v, Lo::Closed(0.0), Hi::Finite)?;
        }
    }
    Ok(())
}

enum Lo {
    Open(f64),
    Closed(f64),
    Finite,
}

enum Hi {
    Open(f64),
    Closed(f64),
    Finite,
    Infinite,
}

fn out(field: &str, v: f64, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        field: field.into(),
        value: v.to_string(),
        allowed: allowed.into(),
    }
}

fn range(field: &str, v: f64, lo: Lo, hi: Hi) -> Result<(), ConfigError> {
    let ok_lo = match lo {
        Lo::Open(l) => v > l,
        Lo::Closed(l) => v >= l,
        Lo::Finite => v.is_finite(),
    };
    let ok_hi = match hi {
        Hi::Open(h) => v < h,
        Hi::Closed(h) => v <= h,
        Hi::Finite => v.is_finite(),
        Hi::Infinite => !v.is_nan(),
    };
    if ok_lo && ok_hi && !v.is_nan() {
        return Ok(());
    }
    let l = match lo {
        Lo::Open(l) => format!("({l}"),
        Lo::Closed(l) => format!("[{l}"),
        Lo::Finite => "(-inf".into(),
    };
    let h = match hi {
        Hi::Open(h) => format!("{h})"),
        Hi::Closed(h) => format!("{h}]"),
        Hi::Finite => "inf), finite".into(),
        Hi::Infinite => "inf]".into(),
    };
    Err(out(field, v, &format!("{l}, {h}")))
}
