//! Plug-in laws: the registry refuses what it should, the node around a plug-in keeps the
//! same rules as around a built-in (steps of the plant's clock, resets, a non-finite output
//! refused, no answer published as nothing), and the configuration names what is wrong.

use quadrig::config::{Overrides, RunConfig};
use quadrig::control::law::{self, ControlLaw, LawError, LawSetup, LawSpec, Param};
use quadrig::control::{Command, ControllerKind, Measured, Reference};
use quadrig::node::CtrlNode;
use quadrig_msg::{flags, Header, PlantState};
use std::cell::Cell;

thread_local! {
    /// What the scripted law saw last on this test's thread: its steps, and its resets.
    static STEPS: Cell<u64> = const { Cell::new(0) };
    static RESETS: Cell<u64> = const { Cell::new(0) };
}

/// Answers thrust `gain * m g` from the start, NaN when the position's x is 13, and no
/// answer when it is 17.
struct Scripted {
    thrust: f64,
}

impl ControlLaw for Scripted {
    fn step(&mut self, m: &Measured, _r: &Reference, steps: u64) -> Option<Command> {
        STEPS.set(steps);
        match m.pos[0] {
            13.0 => Some(Command {
                wrench: [f64::NAN; 4],
                euler_ref: [0.0; 3],
            }),
            17.0 => None,
            _ => Some(Command {
                wrench: [self.thrust, 0.0, 0.0, 0.0],
                euler_ref: [0.0; 3],
            }),
        }
    }
    fn reset(&mut self) {
        RESETS.set(RESETS.get() + 1);
    }
}

const PARAMS: [Param; 1] = [Param {
    name: "gain",
    about: "thrust over m g",
    default: 1.0,
    min: 0.5,
    max: 2.0,
}];

fn build(s: &LawSetup) -> Box<dyn ControlLaw> {
    Box::new(Scripted {
        thrust: s.param("gain").unwrap() * s.model.mass * s.model.g,
    })
}

fn register_once() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        law::register(LawSpec {
            name: "scripted",
            about: "a test law",
            params: &PARAMS,
            build,
        })
        .expect("registers");
    });
}

fn cfg(params: &[(&str, f64)]) -> RunConfig {
    register_once();
    let mut c = RunConfig::resolve(
        None,
        &Overrides {
            plugin: Some("scripted".into()),
            ..Default::default()
        },
    )
    .expect("valid");
    for (k, v) in params {
        c.controller
            .plugin
            .as_mut()
            .unwrap()
            .params
            .insert(k.to_string(), *v);
    }
    c
}

fn state(tick: u64, x: f64) -> PlantState {
    PlantState {
        header: Header {
            seq: tick,
            tick,
            t_ns: 0,
        },
        pos: [x, 0.0, 1.0],
        ..Default::default()
    }
}

#[test]
fn the_registry_refuses_bad_names_parameters_and_twins() {
    register_once();
    let spec = |name: &'static str, params: &'static [Param]| LawSpec {
        name,
        about: "",
        params,
        build,
    };
    for bad in ["fobsmc", "plugin", "Lee", "", "9lives"] {
        assert!(
            matches!(
                law::register(spec(bad, &[])),
                Err(LawError::Register { .. })
            ),
            "{bad:?} was registered"
        );
    }
    assert!(matches!(
        law::register(spec("scripted", &PARAMS)),
        Err(LawError::Register { .. })
    ));
    const BAD: [Param; 1] = [Param {
        name: "k",
        about: "",
        default: 5.0,
        min: 0.0,
        max: 1.0,
    }];
    let e = law::register(spec("bad-default", &BAD)).unwrap_err();
    assert!(e.to_string().contains("min <= default <= max"), "{e}");
    let e = law::lookup("nothing").unwrap_err().to_string();
    assert!(
        e.contains("no controller `nothing`") && e.contains("registered: scripted"),
        "{e}"
    );
}

#[test]
fn parameters_are_checked_by_name_and_range_and_written_as_given() {
    let c = cfg(&[("gain", 3.0)]);
    let e = quadrig::control::check_law(&c.controller)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("controller.plugin.params.gain = 3") && e.contains("[0.5, 2]"),
        "{e}"
    );
    let c = cfg(&[("gian", 1.0)]);
    let e = quadrig::control::check_law(&c.controller)
        .unwrap_err()
        .to_string();
    assert!(e.contains("gian") && e.contains("it has: gain"), "{e}");
    // The written config carries the parameters as given (a program that does not know
    // the law writes and hashes the same file), and reads back to the same hash.
    let c = cfg(&[("gain", 1.25)]);
    let text = c.to_toml();
    assert!(
        text.contains("[controller.plugin.params]") && text.contains("gain = 1.25"),
        "{text}"
    );
    let back = RunConfig::from_toml("written", &text).expect("reads back");
    assert_eq!(back.controller.kind, ControllerKind::Plugin);
    assert_eq!(
        back.hash(),
        RunConfig::from_toml("again", &back.to_toml())
            .unwrap()
            .hash()
    );
}

#[test]
fn the_node_keeps_the_rules_around_a_plugin() {
    let c = cfg(&[("gain", 1.5)]);
    let mg = {
        let m = CtrlNode::model(&c);
        m.mass * m.g
    };
    let mut node = CtrlNode::try_new(&c).expect("builds");
    let resets = RESETS.get();
    let first = node.step(&state(0, 0.0)).expect("answers");
    assert_eq!(first.wrench[0], 1.5 * mg);
    assert_eq!(STEPS.get(), 1);
    // A gap of 4 ticks: the law is told 4 periods passed.
    node.step(&state(4, 0.0)).unwrap();
    assert_eq!(STEPS.get(), 4);
    // The same tick again: the previous command, the law not asked.
    STEPS.set(99);
    let again = node.step(&state(4, 0.0)).unwrap();
    assert_eq!((again.wrench, STEPS.get()), (first.wrench, 99));
    // A non-finite output: refused, the last valid command flagged REJECTED and RESET.
    let nan = node.step(&state(5, 13.0)).unwrap();
    assert_eq!(nan.wrench, first.wrench);
    assert_eq!(
        nan.flags & (flags::REJECTED | flags::RESET),
        flags::REJECTED | flags::RESET
    );
    assert_eq!(RESETS.get(), resets + 1);
    // After a reset the next step is a first step.
    node.step(&state(9, 0.0)).unwrap();
    assert_eq!(STEPS.get(), 1);
    // No answer: nothing to publish, counted.
    assert!(node.step(&state(10, 17.0)).is_none());
    assert_eq!(node.stats().unanswered, 1);
    // A gap over a second resets the law.
    let r = RESETS.get();
    let far = node.step(&state(10 + 1001 + 1, 0.0)).unwrap();
    assert_ne!(far.flags & flags::RESET, 0);
    assert_eq!(RESETS.get(), r + 1);
    assert_eq!(STEPS.get(), 1);
}

#[test]
fn a_plugin_flies_in_the_simulator_and_its_nan_engages_the_failsafe() {
    // Thrust at 1.2 m g forever: it climbs; the flight is the plug-in's.
    let c = cfg(&[("gain", 1.2)]);
    let f = quadrig::sim::simulate(&c);
    assert_eq!(f.rows.len(), c.sim.cycles());
    assert!(f.final_state.pos[2] > 10.0, "{:?}", f.final_state.pos);
    // A law whose output is NaN: the mixer sees its command REJECTED and engages at once.
    let mut mixer = quadrig::node::MixerNode::new(&c);
    let mut node = CtrlNode::try_new(&c).unwrap();
    let s0 = state(0, 0.0);
    let m0 = mixer.step(0, node.step(&s0).as_ref(), Some(&s0));
    assert_eq!(m0.flags & flags::FAILSAFE, 0);
    let s1 = state(1, 13.0);
    let m1 = mixer.step(1, node.step(&s1).as_ref(), Some(&s1));
    assert_ne!(m1.flags & flags::FAILSAFE, 0, "{:#x}", m1.flags);
    assert!(m1.omega.iter().all(|w| w.is_finite()));
    // A state the controller refused (one bad sample) does not: the last valid command
    // flies on, flagged REJECTED.
    let mut mixer = quadrig::node::MixerNode::new(&c);
    let mut node = CtrlNode::try_new(&c).unwrap();
    let m0 = mixer.step(0, node.step(&s0).as_ref(), Some(&s0));
    assert_eq!(m0.flags & flags::FAILSAFE, 0);
    let mut bad = state(1, 0.0);
    bad.vel[1] = f64::NAN;
    let held = node.step(&bad).unwrap();
    assert_eq!(
        held.flags & (flags::REJECTED | flags::RESET),
        flags::REJECTED
    );
    let m1 = mixer.step(1, Some(&held), Some(&s0));
    assert_eq!(m1.flags & flags::FAILSAFE, 0, "{:#x}", m1.flags);
}
