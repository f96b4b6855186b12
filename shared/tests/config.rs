//! Configuration validation: bad input is refused with the dotted field name and the
//! allowed range in the message.

use quadrig::config::{ConfigError, Overrides, RunConfig};

fn from_toml(text: &str) -> Result<RunConfig, ConfigError> {
    RunConfig::resolve(Some(("test.toml", text)), &Overrides::default())
}

/// Asserts the error's Display text contains every one of `parts`.
fn assert_err(r: Result<RunConfig, ConfigError>, parts: &[&str]) {
    let e = match r {
        Ok(_) => panic!("accepted; expected an error mentioning {parts:?}"),
        Err(e) => e,
    };
    let msg = e.to_string();
    eprintln!("refused: {msg}");
    for p in parts {
        assert!(msg.contains(p), "error `{msg}` does not mention `{p}`");
    }
}

#[test]
fn defaults_and_valid_files_are_accepted() {
    // Guards the tests below: they fail for the value, not for the file's shape.
    for preset in ["paper", "hummingbird"] {
        let ov = Overrides {
            airframe: Some(preset.into()),
            ..Default::default()
        };
        RunConfig::resolve(None, &ov).expect("preset defaults must validate");
    }
    let cfg = from_toml(
        "[controller.fo]\nalpha = 0.5\n[airframe]\nmass = 2.5\ninertia = [1.0, 1.1, 2.0]\n[sim]\nrate_hz = 500.0\nduration_s = 2.0\n",
    )
    .expect("valid file");
    assert_eq!(cfg.controller.fo.alpha, 0.5);
    assert_eq!(cfg.airframe.mass, 2.5);
    assert_eq!(cfg.sim.cycles(), 1000);
}

#[test]
fn unknown_field_is_refused() {
    // serde's message names the unknown key and lists the allowed ones.
    assert_err(
        from_toml("[controller.fo]\nalpha = 0.5\nwindow_size = 10\n"),
        &[
            "test.toml",
            "window_size",
            "controller.fo",
            "alpha",
            "window",
        ],
    );
    assert_err(
        from_toml("[sim]\nrate = 100.0\n"),
        &["rate", "rate_hz", "duration_s"],
    );
    assert_err(from_toml("bogus = 1\n"), &["bogus"]);
}

#[test]
fn nan_is_refused() {
    assert_err(
        from_toml("[controller.fo]\nalpha = nan\n"),
        &["controller.fo.alpha", "NaN", "(0, 1)"],
    );
    assert_err(
        from_toml("[airframe]\nmass = nan\n"),
        &["airframe.mass", "(0, inf), finite"],
    );
    assert_err(
        from_toml("[sim]\nrate_hz = nan\n"),
        &["sim.rate_hz", "(0, 100000]"],
    );
}

#[test]
fn negative_mass_and_inertia_are_refused() {
    assert_err(
        from_toml("[airframe]\nmass = -1.0\n"),
        &["airframe.mass", "-1", "(0, inf), finite"],
    );
    assert_err(
        from_toml("[airframe]\nmass = 0.0\n"),
        &["airframe.mass", "(0, inf)"],
    );
    assert_err(
        from_toml("[airframe]\ninertia = [1.22, -0.5, 2.2]\n"),
        &["airframe.inertia[1]", "-0.5", "(0, inf), finite"],
    );
    assert_err(
        from_toml("[airframe]\npreset = \"hummingbird\"\ninertia = [0.007, 0.007, 0.0]\n"),
        &["airframe.inertia[2]", "(0, inf)"],
    );
}

#[test]
fn alpha_outside_unit_interval_is_refused() {
    for a in ["0.0", "1.0", "1.5", "-0.2"] {
        assert_err(
            from_toml(&format!("[controller.fo]\nalpha = {a}\n")),
            &["controller.fo.alpha", "(0, 1)"],
        );
    }
    // The command-line path is validated too.
    for a in [0.0, 1.0, 1.5] {
        let ov = Overrides {
            alpha: Some(a),
            ..Default::default()
        };
        assert_err(
            RunConfig::resolve(None, &ov),
            &["controller.fo.alpha", "(0, 1)"],
        );
    }
}

#[test]
fn rate_and_duration_are_checked() {
    assert_err(
        from_toml("[sim]\nrate_hz = 0.0\n"),
        &["sim.rate_hz", "(0, 100000]"],
    );
    assert_err(
        from_toml("[sim]\nrate_hz = -100.0\n"),
        &["sim.rate_hz", "(0, 100000]"],
    );
    for d in ["0.0", "-1.0"] {
        assert_err(
            from_toml(&format!("[sim]\nduration_s = {d}\n")),
            &["sim.duration_s", "(0, 604800]"],
        );
    }
    for (rate, dur) in [(Some(0.0), None), (None, Some(0.0)), (None, Some(-5.0))] {
        let ov = Overrides {
            rate_hz: rate,
            duration_s: dur,
            ..Default::default()
        };
        let field = if rate.is_some() {
            "sim.rate_hz"
        } else {
            "sim.duration_s"
        };
        assert_err(RunConfig::resolve(None, &ov), &[field]);
    }
}

#[test]
fn resolved_config_round_trips_and_validates() {
    let cfg =
        from_toml("[controller.fo]\nalpha = 0.3\nmethod = \"gl\"\nwindow = 500\n").expect("valid");
    let back = RunConfig::from_toml("resolved", &cfg.to_toml()).expect("round trip");
    assert_same_flight(&back, &cfg);
    assert_eq!(back.hash(), cfg.hash());
    // A resolved file edited to an invalid value is refused on load as well.
    let bad = cfg.to_toml().replace("alpha = 0.3", "alpha = 1.5");
    assert_ne!(bad, cfg.to_toml());
    match RunConfig::from_toml("resolved", &bad) {
        Err(e) => assert!(e.to_string().contains("controller.fo.alpha")),
        Ok(_) => panic!("accepted alpha = 1.5"),
    }
}

#[test]
fn failsafe_section_has_defaults_and_every_field_is_checked() {
    use quadrig::failsafe::Action;
    // Absent: the defaults; partial: the rest defaulted.
    let cfg = from_toml("[sim]\nduration_s = 2.0\n").expect("no [failsafe]");
    assert_eq!(cfg.failsafe, Default::default());
    assert_eq!(cfg.failsafe.action, Action::Land);
    assert_eq!(
        (cfg.failsafe.stale_periods, cfg.failsafe.recover_periods),
        (3, 10)
    );
    let cfg = from_toml("[failsafe]\naction = \"hold\"\nmax_thrust_n = 40.0\n").expect("partial");
    assert_eq!(cfg.failsafe.action, Action::Hold);
    assert_eq!(cfg.failsafe.max_thrust_n, Some(40.0));
    assert_eq!(cfg.failsafe.land_speed_mps, 0.5);
    // The resolved form round-trips (an unset bound stays unset).
    let back = RunConfig::from_toml("resolved", &cfg.to_toml()).expect("round trip");
    assert_same_flight(&back, &cfg);
    assert_eq!(back.failsafe, cfg.failsafe);
    assert_err(
        from_toml("[failsafe]\naction = \"panic\"\n"),
        &["action", "hold", "land", "cut"],
    );
    assert_err(
        from_toml("[failsafe]\nstale = 3\n"),
        &["stale", "stale_periods"],
    );
    for (text, field, allowed) in [
        ("stale_periods = 0", "failsafe.stale_periods", "[1, 10000]"),
        (
            "stale_periods = 10001",
            "failsafe.stale_periods",
            "[1, 10000]",
        ),
        (
            "recover_periods = 0",
            "failsafe.recover_periods",
            "[1, 100000]",
        ),
        (
            "recover_periods = 100001",
            "failsafe.recover_periods",
            "[1, 100000]",
        ),
        ("max_thrust_n = 0.0", "failsafe.max_thrust_n", "(0, inf)"),
        ("max_thrust_n = -1.0", "failsafe.max_thrust_n", "(0, inf)"),
        ("max_thrust_n = inf", "failsafe.max_thrust_n", "(0, inf)"),
        ("max_torque_nm = nan", "failsafe.max_torque_nm", "(0, inf)"),
        ("land_speed_mps = 0.0", "failsafe.land_speed_mps", "(0, 2]"),
        ("land_speed_mps = 2.5", "failsafe.land_speed_mps", "(0, 2]"),
        ("ease_s = -0.1", "failsafe.ease_s", "[0, 60]"),
        ("ease_s = 61.0", "failsafe.ease_s", "[0, 60]"),
    ] {
        assert_err(
            from_toml(&format!("[failsafe]\n{text}\n")),
            &[field, allowed],
        );
    }
}

#[test]
fn failsafe_envelope_defaults_follow_the_airframe() {
    use quadrig::model::Airframe;
    let f = quadrig::failsafe::FailsafeConfig::default();
    let h = Airframe::hummingbird();
    let e = f.envelope(&h);
    let max_total = 4.0 * h.b * h.motor.w_max * h.motor.w_max;
    assert_eq!(e.max_thrust, 2.0 * max_total);
    assert_eq!(e.max_torque, 1.0e4 * 0.012);
    let p = Airframe::paper();
    let e = f.envelope(&p);
    assert_eq!(
        e.max_thrust,
        100.0 * p.mass * p.g,
        "ideal actuator: 100 m g"
    );
    assert_eq!(e.max_torque, 1.0e4 * 2.2);
}

/// A configuration read back from its `config.toml` flies the same flight: the same text
/// again, the same gains, and everything else equal but the pinned `tuned` entry.
fn assert_same_flight(back: &RunConfig, cfg: &RunConfig) {
    assert_eq!(back.to_toml(), cfg.to_toml());
    assert_eq!(
        back.controller.resolved_gains(),
        cfg.controller.resolved_gains()
    );
    let pinned = RunConfig {
        controller: cfg.controller.with_gains_pinned(),
        ..cfg.clone()
    };
    assert_eq!(back, &pinned);
}

#[test]
fn config_toml_holds_the_gains_the_flight_uses_and_only_for_its_family() {
    use quadrig::control::ControllerKind;
    for kind in ControllerKind::COMPARED {
        let ov = Overrides {
            controller: Some(kind),
            ..Default::default()
        };
        let cfg = RunConfig::resolve(None, &ov).expect("resolves");
        let text = cfg.to_toml();
        let g = cfg.controller.resolved_gains();
        let back: toml::Value = toml::from_str(&text).expect("toml");
        let entry = &back["controller"]["tuned"][kind.as_str()];
        if kind == ControllerKind::Pid {
            assert_eq!(
                entry["pid"]["position"]["kp"].as_float(),
                Some(g.pid.position.kp),
                "{text}"
            );
        } else {
            for (i, ch) in quadrig::control::CHANNELS.iter().enumerate() {
                assert_eq!(
                    entry[ch]["k1"].as_float(),
                    Some(g.channels[i].k1),
                    "{kind:?} {ch}"
                );
                assert_eq!(
                    entry[ch]["eta"].as_float(),
                    Some(g.channels[i].eta),
                    "{kind:?} {ch}"
                );
            }
        }
        // Only the flying family is pinned: the file flown with another controller gets
        // that controller's own rule, not these gains.
        let tuned = back["controller"]["tuned"].as_table().expect("table");
        assert_eq!(tuned.len(), 1, "{text}");
        let other = if kind == ControllerKind::Bsmc {
            ControllerKind::Smc
        } else {
            ControllerKind::Bsmc
        };
        let ov = Overrides {
            controller: Some(other),
            ..Default::default()
        };
        let flown = RunConfig::resolve(Some(("config.toml", &text)), &ov).expect("resolves");
        let rule = RunConfig::resolve(None, &ov).expect("resolves");
        assert_eq!(
            flown.controller.resolved_gains(),
            rule.controller.resolved_gains()
        );
    }
}

/// A drawn flight's seeds use all 64 bits; its configuration file still reads back to the
/// same configuration (TOML integers are signed: the large ones are written as hex).
#[test]
fn a_drawn_configuration_round_trips_through_its_file() {
    let base = RunConfig::defaults(quadrig::model::Airframe::hummingbird());
    let d = quadrig::campaign::Distributions::default();
    for seed in 0..20 {
        let c = d.sample(&base, seed);
        let text = c.to_toml();
        assert!(
            !text.is_empty(),
            "seed {seed}: the file could not be written"
        );
        let back = RunConfig::from_toml("drawn", &text).expect("reads back");
        assert_eq!(back.disturbance, c.disturbance, "seed {seed}");
        assert_eq!(back.to_toml(), text, "seed {seed}");
    }
}
