//! No input makes the configuration layer panic: the TOML parser and validation
//! (`RunConfig::from_toml`, `RunConfig::resolve`) on arbitrary text and on arbitrary
//! values in the known keys, the command-line overrides, the scenario parser and the
//! duration helper. Every input is either accepted (and then round-trips and builds the
//! three nodes) or refused with an error.

use proptest::prelude::*;
use quadrig::config::{
    parse_seconds_in, scenario_from_toml, seconds_in, ConfigError, Overrides, RunConfig,
    MAX_MEMORY_BUDGET_MB,
};
use quadrig::control::ControllerKind;
use quadrig::fractional::FoMethod;
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig_msg::MotorCmd;

/// Keys of the resolved configuration, as TOML `[table]` and `key`.
const KEYS: &[(&str, &str)] = &[
    ("sim", "rate_hz"),
    ("sim", "duration_s"),
    ("sim", "substeps"),
    ("sim", "memory_budget_mb"),
    ("airframe", "preset"),
    ("airframe", "mass"),
    ("airframe", "arm"),
    ("airframe", "inertia"),
    ("airframe", "b"),
    ("airframe", "d"),
    ("airframe", "g"),
    ("airframe", "jr"),
    ("airframe", "ground"),
    ("airframe", "crash_speed"),
    ("airframe", "drag_lin"),
    ("airframe.motor", "ideal"),
    ("airframe.motor", "w_min"),
    ("airframe.motor", "w_max"),
    ("airframe.motor", "tau"),
    ("controller", "kind"),
    ("controller", "motor_speeds"),
    ("controller.fo", "method"),
    ("controller.fo", "alpha"),
    ("controller.fo", "window"),
    ("controller.fo", "band"),
    ("controller.fo", "n"),
    ("controller.tuning", "position_bandwidth"),
    ("controller.tuning", "attitude_bandwidth"),
    ("controller.tuning", "k2"),
    ("controller.tuning", "filter_bandwidth"),
    ("controller.tuning", "tilt_limit_deg"),
    ("controller.gains.z", "k1"),
    ("controller.gains.pid.position", "ki"),
    ("mixer", "priority"),
    ("scenario", "name"),
    ("scenario", "kind"),
    ("scenario", "radius"),
    ("scenario", "target"),
    ("disturbance.noise", "pos"),
    ("disturbance.noise", "seed"),
    ("disturbance.wind", "turbulence_sigma"),
    ("disturbance.wind", "turbulence_tau_s"),
    ("disturbance.wind", "gust_duration_s"),
    ("disturbance.force", "frequency_hz"),
    ("disturbance.mismatch", "mass_scale"),
    ("disturbance.initial", "pos"),
];

/// Any f64 as a TOML literal (TOML spells the specials `nan`, `inf`, `-inf`).
fn float_literal(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:?}")
    }
}

fn value() -> impl Strategy<Value = String> {
    let float = prop_oneof![
        any::<u64>().prop_map(f64::from_bits),
        -1e6f64..1e6,
        0.0f64..2.0,
    ]
    .prop_map(float_literal);
    prop_oneof![
        4 => float.clone(),
        2 => (0.01f64..2.0).prop_map(float_literal),
        1 => any::<i64>().prop_map(|i| i.to_string()),
        1 => (0i64..2_000_000).prop_map(|i| i.to_string()),
        1 => any::<bool>().prop_map(|b| b.to_string()),
        1 => "[a-z-]{0,12}".prop_map(|s| format!("\"{s}\"")),
        2 => prop::collection::vec(float, 0..5).prop_map(|v| format!("[{}]", v.join(", "))),
        2 => prop::collection::vec((0.01f64..2.0).prop_map(float_literal), 3..5)
            .prop_map(|v| format!("[{}]", v.join(", "))),
        1 => Just("\"gl-full\"".to_string()),
        1 => Just("\"gl\"".to_string()),
        1 => Just("\"spiral\"".to_string()),
        1 => Just("\"steps\"".to_string()),
        1 => Just("\"hummingbird\"".to_string()),
        1 => Just("{}".to_string()),
    ]
}

fn toml_from(entries: &[(usize, String)]) -> String {
    let mut tables: std::collections::BTreeMap<&str, std::collections::BTreeMap<&str, &str>> =
        Default::default();
    for (i, v) in entries {
        let (table, key) = KEYS[i % KEYS.len()];
        tables.entry(table).or_default().insert(key, v);
    }
    tables
        .iter()
        .map(|(t, kv)| {
            let body: String = kv.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
            format!("[{t}]\n{body}")
        })
        .collect()
}

/// An accepted configuration round-trips through its TOML and its nodes build and step.
fn check_accepted(cfg: &RunConfig) -> Result<(), TestCaseError> {
    let again = RunConfig::from_toml("again", &cfg.to_toml())
        .map_err(|e| TestCaseError::fail(format!("accepted but not re-read: {e}")))?;
    prop_assert_eq!(again.hash(), cfg.hash());
    prop_assert!(cfg.memory().total() <= cfg.sim.memory_budget_mb << 20);
    // Building the nodes allocates what `memory` counted: only small ones here.
    if cfg.memory().total() < 64 << 20 {
        let mut plant = PlantNode::new(cfg);
        let mut ctrl = CtrlNode::new(cfg);
        let mut mixer = MixerNode::new(cfg);
        let mut last: Option<MotorCmd> = None;
        for _ in 0..cfg.sim.cycles().min(5) {
            let s = plant.step(last.as_ref());
            let c = ctrl.step(&s).unwrap();
            prop_assert!(c.wrench.iter().all(|v| v.is_finite()), "{:?}", c);
            last = Some(mixer.step(s.header.tick, Some(&c), Some(&s)));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in any::<String>()) {
        let _ = RunConfig::from_toml("x.toml", &text);
        let _ = RunConfig::resolve(Some(("x.toml", &text)), &Overrides::default());
        let _ = scenario_from_toml("s.toml", &text);
    }

    #[test]
    fn toml_like_text_never_panics(text in "[\\[\\]a-z_.=\"0-9 \\n{},+-]{0,300}") {
        if let Ok(cfg) = RunConfig::resolve(Some(("x.toml", &text)), &Overrides::default()) {
            check_accepted(&cfg)?;
        }
        let _ = RunConfig::from_toml("x.toml", &text);
        let _ = scenario_from_toml("s.toml", &text);
    }

    #[test]
    fn arbitrary_values_in_known_keys_are_accepted_or_refused(
        entries in prop::collection::vec((any::<usize>(), value()), 1..6)
    ) {
        let text = toml_from(&entries);
        match RunConfig::resolve(Some(("x.toml", &text)), &Overrides::default()) {
            Ok(cfg) => check_accepted(&cfg)?,
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        let _ = RunConfig::from_toml("x.toml", &text);
    }

    #[test]
    fn arbitrary_overrides_are_accepted_or_refused(
        rate in any::<u64>().prop_map(f64::from_bits),
        duration in prop_oneof![any::<u64>().prop_map(f64::from_bits), 0.0f64..3600.0],
        alpha in any::<u64>().prop_map(f64::from_bits),
        window in any::<usize>(),
        method in prop_oneof![Just(FoMethod::Gl), Just(FoMethod::GlFull), Just(FoMethod::Oustaloup)],
        speeds in prop::array::uniform4(any::<u64>().prop_map(f64::from_bits)),
    ) {
        let ov = Overrides {
            rate_hz: Some(rate),
            duration_s: Some(duration),
            alpha: Some(alpha),
            fo_window: Some(window),
            fo_method: Some(method),
            ..Default::default()
        };
        if let Ok(cfg) = RunConfig::resolve(None, &ov) {
            check_accepted(&cfg)?;
        }
        let ov = Overrides {
            controller: Some(ControllerKind::OpenLoop),
            motor_speeds: Some(speeds),
            airframe: Some("hummingbird".into()),
            ..Default::default()
        };
        if let Ok(cfg) = RunConfig::resolve(None, &ov) {
            check_accepted(&cfg)?;
        }
    }

    /// Scenario files: any values in each kind's fields parse or are refused; a parsed one
    /// is then validated by the run configuration, and a valid one gives a finite
    /// reference.
    #[test]
    fn arbitrary_scenarios_are_accepted_or_refused(
        kind in 0usize..5,
        v in prop::collection::vec(value(), 4),
        waypoints in prop::collection::vec(
            (value(), prop::collection::vec((-50.0f64..50.0).prop_map(float_literal), 3), value()),
            0..4,
        ),
        t in any::<u64>().prop_map(f64::from_bits),
    ) {
        let text = match kind {
            0 => format!("name = \"s\"\nkind = \"fixed-point\"\ntarget = {}\npsi = {}\n", v[0], v[1]),
            1 => format!(
                "name = \"s\"\nkind = \"spiral\"\nradius = {}\nomega = {}\nclimb = {}\npsi = {}\n",
                v[0], v[1], v[2], v[3]
            ),
            2 | 3 => {
                let mut text = format!(
                    "name = \"s\"\nkind = \"{}\"\n",
                    if kind == 2 { "steps" } else { "waypoints" }
                );
                for (i, (tw, pos, psi)) in waypoints.iter().enumerate() {
                    // Half the time a plausible increasing time, else the arbitrary value.
                    let tw = if i % 2 == 0 { format!("{}.5", i) } else { tw.clone() };
                    text += &format!("[[waypoints]]\nt = {tw}\npos = [{}]\npsi = {psi}\n", pos.join(", "));
                }
                text
            }
            _ => format!("name = {}\nkind = {}\n", v[0], v[1]),
        };
        if let Ok(sc) = scenario_from_toml("s.toml", &text) {
            let ov = Overrides { scenario: Some(sc), ..Default::default() };
            if let Ok(cfg) = RunConfig::resolve(None, &ov) {
                let r = cfg.scenario.reference(if t.is_finite() { t.abs().min(1e6) } else { 1.0 });
                prop_assert!(r.pos.iter().all(|v| v.is_finite()), "{:?}", r);
                check_accepted(&cfg)?;
            }
            // The same scenario in a run configuration file.
            let _ = RunConfig::resolve(
                Some(("x.toml", &format!("[scenario]\n{text}"))),
                &Overrides::default(),
            );
        }
    }

    #[test]
    fn seconds_are_checked_never_panicking(
        v in any::<u64>().prop_map(f64::from_bits),
        text in any::<String>(),
        hi in prop_oneof![Just(60.0), Just(3600.0), Just(86_400.0)],
    ) {
        match seconds_in("--x", v, 0.0, hi) {
            Ok(d) => prop_assert!(v > 0.0 && v <= hi && d.as_secs_f64() <= hi + 1e-9),
            Err(ConfigError::OutOfRange { field, allowed, .. }) => {
                prop_assert_eq!(field, "--x");
                let want = format!("{hi}]");
                prop_assert!(allowed.contains(&want), "{}", allowed);
            }
            Err(e) => prop_assert!(false, "unexpected {e}"),
        }
        let _ = parse_seconds_in("--x", &text, 0.0, hi);
        let _ = parse_seconds_in("--x", &float_literal(v), 0.0, hi);
    }
}

/// Found by the property test: a `[scenario]` table without a string `name` was dropped
/// without a word, and the default scenario flown.
#[test]
fn a_scenario_table_without_a_name_is_refused() {
    for text in [
        "[scenario]\nkind = \"spiral\"\n",
        "[scenario]\nname = [1.0, 2.0]\n",
        "scenario = 3\n",
    ] {
        let e = RunConfig::resolve(Some(("x.toml", text)), &Overrides::default())
            .expect_err(text)
            .to_string();
        assert!(e.contains("scenario") && e.contains("name"), "{e}");
    }
}

#[test]
fn the_memory_budget_refuses_a_flight_too_large_naming_needed_and_allowed() {
    // A week at 1 kHz fits: the rings, not the flight, are what a rig run holds.
    let week = Overrides {
        duration_s: Some(604_800.0),
        ..Default::default()
    };
    let cfg = RunConfig::resolve(None, &week).expect("a week at 1 kHz");
    let m = cfg.memory();
    assert_eq!(
        m.cycle_rings,
        RunConfig::resolve(None, &Overrides::default())
            .unwrap()
            .memory()
            .cycle_rings
    );
    assert!(m.total() < 64 << 20, "{m:?}");
    // The simulator keeps its rows: it refuses the week under the default budget.
    let e = cfg.check_memory_held().expect_err("refused").to_string();
    for s in [
        "needs",
        "MiB",
        "sim.memory_budget_mb",
        "2048 MiB",
        "604800000 cycles",
        "telemetry kept by the simulator",
    ] {
        assert!(e.contains(s), "`{e}` lacks `{s}`");
    }
    // Rings of an hour at 100 kHz: 3.6e8 slots each, far more than the default budget.
    let fast = Overrides {
        rate_hz: Some(100_000.0),
        duration_s: Some(3600.0),
        ..Default::default()
    };
    let e = RunConfig::resolve(Some(("r.toml", "[sim]\nring_s = 3600\n")), &fast)
        .expect_err("refused")
        .to_string();
    for s in [
        "needs",
        "MiB",
        "sim.memory_budget_mb",
        "2048 MiB",
        "360000000 cycles",
        "sim.ring_s",
    ] {
        assert!(e.contains(s), "`{e}` lacks `{s}`");
    }
    // A budget raised in the file lets a flight through that the default refuses.
    let cfg = RunConfig::resolve(
        Some((
            "b.toml",
            "[sim]\nring_s = 3600\nmemory_budget_mb = 1048576\n",
        )),
        &fast,
    )
    .expect("within 1 TiB");
    assert!(cfg.to_toml().contains("memory_budget_mb = 1048576"));
    // Out-of-range rings are refused naming the field and its range.
    for bad in ["0", "3601", "-1"] {
        let text = format!("[sim]\nring_s = {bad}\n");
        let e = RunConfig::resolve(Some(("r.toml", &text)), &Overrides::default())
            .expect_err(bad)
            .to_string();
        assert!(e.contains("sim.ring_s") && e.contains("(0, 3600]"), "{e}");
    }
    // The default budget is not written, so default configurations keep their hash.
    let d = RunConfig::resolve(None, &Overrides::default()).expect("defaults");
    assert!(!d.to_toml().contains("memory_budget_mb"));
    // Out of range budgets are refused.
    for bad in ["0", &(MAX_MEMORY_BUDGET_MB + 1).to_string(), "-1", "1.5"] {
        let text = format!("[sim]\nmemory_budget_mb = {bad}\n");
        let e = RunConfig::resolve(Some(("b.toml", &text)), &Overrides::default())
            .expect_err(bad)
            .to_string();
        assert!(e.contains("memory_budget_mb"), "{e}");
    }
    // gl-full counts its full-flight memory.
    let gl = Overrides {
        fo_method: Some(FoMethod::GlFull),
        ..Default::default()
    };
    let m = RunConfig::resolve(None, &gl).expect("gl-full").memory();
    assert_eq!(m.fo_memory, 12 * 3 * 8 * 10_000);
}
