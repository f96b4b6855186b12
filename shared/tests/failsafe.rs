//! The mixer's safety layer (`quadrig::failsafe`): when it engages and lets go, counted in
//! periods; what each action sends; that normal flight is untouched; that `land` brings
//! both airframes down softly with no controller at all; and a property test over
//! arbitrary f64 bit patterns and arrival patterns.

use proptest::prelude::*;
use quadrig::config::{Overrides, RunConfig};
use quadrig::failsafe::{events, Action, LevelLaw, Reason, State};
use quadrig::mixer::Mixer;
use quadrig::model::Airframe;
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig::scenario::{Scenario, ScenarioKind};
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};

fn config(af: Airframe, action: Action) -> RunConfig {
    let mut cfg = RunConfig::defaults(af);
    cfg.failsafe.action = action;
    cfg
}

fn cmd(seq: u64, w: [f64; 4]) -> ControlCmd {
    let mut c = ControlCmd {
        wrench: w,
        ..ControlCmd::default()
    };
    c.header.seq = seq;
    c.header.tick = seq;
    c
}

/// A hover command of the airframe (thrust m g, no torque).
fn hover(cfg: &RunConfig) -> [f64; 4] {
    [cfg.airframe.mass * cfg.airframe.g, 0.001, -0.002, 0.0005]
}

/// A state hovering level at 1.5 m.
fn level_state(tick: u64) -> PlantState {
    let mut s = PlantState::default();
    s.header.tick = tick;
    s.pos = [0.0, 0.0, 1.5];
    s
}

fn engaged(m: &MotorCmd) -> bool {
    m.flags & flags::FAILSAFE != 0
}

#[test]
fn stale_engages_in_exactly_the_nth_period_without_a_command() {
    for n_stale in [1u32, 2, 3, 7] {
        let mut cfg = config(Airframe::hummingbird(), Action::Cut);
        cfg.failsafe.stale_periods = n_stale;
        let mut m = MixerNode::new(&cfg);
        let u = hover(&cfg);
        for k in 0..10 {
            let out = m.step(k, Some(&cmd(k, u)), Some(&level_state(k)));
            assert!(!engaged(&out), "fresh commands: normal at {k}");
            assert_eq!(out.flags & flags::STALE, 0);
        }
        let last_valid = Mixer::new(&cfg.airframe, cfg.mixer.priority).mix(&u);
        for j in 1..=u64::from(n_stale) + 2 {
            let k = 9 + j;
            let out = m.step(k, None, Some(&level_state(k)));
            assert_ne!(out.flags & flags::STALE, 0, "no command: STALE");
            assert_eq!(out.header.tick, k);
            if j < u64::from(n_stale) {
                assert!(
                    !engaged(&out),
                    "N = {n_stale}: engaged after only {j} periods"
                );
                assert_eq!(out.omega, last_valid.omega, "the last valid mix is held");
            } else {
                assert!(
                    engaged(&out),
                    "N = {n_stale}: not engaged after {j} periods"
                );
                assert_ne!(out.flags & flags::FAILSAFE_STALE, 0);
                if j == u64::from(n_stale) {
                    assert_eq!(
                        m.safety().state(),
                        State::Engaged {
                            action: Action::Cut,
                            since_tick: k,
                            reason: Reason::Stale
                        }
                    );
                }
            }
        }
    }
}

#[test]
fn without_any_command_it_engages_after_n_periods_from_the_start() {
    let cfg = config(Airframe::hummingbird(), Action::Land);
    let mut m = MixerNode::new(&cfg);
    let s = level_state(0);
    assert!(!engaged(&m.step(0, None, Some(&s))));
    assert!(!engaged(&m.step(1, None, Some(&s))));
    assert!(
        engaged(&m.step(2, None, Some(&s))),
        "3rd period without one"
    );
}

#[test]
fn skipped_periods_count_as_stale() {
    // A stage that skips slots (a late realtime mixer) calls with a tick gap: the periods
    // in between had no command either.
    let cfg = config(Airframe::hummingbird(), Action::Cut);
    let mut m = MixerNode::new(&cfg);
    let u = hover(&cfg);
    m.step(0, Some(&cmd(0, u)), None);
    assert!(engaged(&m.step(5, None, None)));
}

#[test]
fn an_invalid_command_engages_at_once() {
    let af = Airframe::hummingbird();
    let cfg = config(af.clone(), Action::Cut);
    let env = cfg.failsafe.envelope(&af);
    let u = hover(&cfg);
    let bad: Vec<[f64; 4]> = vec![
        [f64::NAN, 0.0, 0.0, 0.0],
        [u[0], f64::INFINITY, 0.0, 0.0],
        [-0.1, 0.0, 0.0, 0.0],
        [env.max_thrust * 1.01, 0.0, 0.0, 0.0],
        [u[0], 0.0, -env.max_torque * 1.01, 0.0],
        [u[0], 0.0, 0.0, env.max_torque * 1.01],
        [f64::MAX, f64::MAX, -f64::MAX, f64::MAX],
    ];
    for (i, w) in bad.into_iter().enumerate() {
        let mut m = MixerNode::new(&cfg);
        for k in 0..5 {
            m.step(k, Some(&cmd(k, u)), None);
        }
        let out = m.step(5, Some(&cmd(5, w)), None);
        assert!(engaged(&out), "#{i} {w:?}: not engaged");
        assert_ne!(out.flags & flags::REJECTED, 0, "#{i}");
        assert_eq!(out.flags & flags::FAILSAFE_STALE, 0, "#{i}: reason invalid");
        assert_eq!(m.safety().counters().rejected, 1);
    }
    // The bounds themselves are valid.
    let mut m = MixerNode::new(&cfg);
    for (k, w) in [
        [0.0, 0.0, 0.0, 0.0],
        [
            env.max_thrust,
            env.max_torque,
            -env.max_torque,
            env.max_torque,
        ],
    ]
    .into_iter()
    .enumerate()
    {
        let out = m.step(k as u64, Some(&cmd(k as u64, w)), None);
        assert!(!engaged(&out), "{w:?} is inside the envelope");
    }
}

#[test]
fn recovery_takes_exactly_m_consecutive_fresh_valid_periods() {
    for m_rec in [1u32, 2, 10] {
        let mut cfg = config(Airframe::hummingbird(), Action::Cut);
        cfg.failsafe.recover_periods = m_rec;
        let mut m = MixerNode::new(&cfg);
        let u = hover(&cfg);
        let mut seq = 0;
        let mut next = |m: &mut MixerNode, k: u64, w: Option<[f64; 4]>| {
            let c = w.map(|w| {
                seq += 1;
                cmd(seq, w)
            });
            m.step(k, c.as_ref(), None)
        };
        next(&mut m, 0, Some(u));
        assert!(engaged(&next(&mut m, 1, Some([f64::NAN; 4]))));
        // An interruption restarts the count: valid, then stale, then invalid.
        let mut k = 2;
        for _ in 1..m_rec {
            assert!(engaged(&next(&mut m, k, Some(u))));
            k += 1;
        }
        if m_rec > 1 {
            assert!(engaged(&next(&mut m, k, None)), "stale: still engaged");
            k += 1;
        }
        for _ in 1..m_rec {
            assert!(engaged(&next(&mut m, k, Some(u))));
            k += 1;
        }
        if m_rec > 1 {
            assert!(engaged(&next(&mut m, k, Some([-1.0, 0.0, 0.0, 0.0]))));
            k += 1;
        }
        for j in 1..=m_rec {
            let out = next(&mut m, k, Some(u));
            if j < m_rec {
                assert!(engaged(&out), "M = {m_rec}: free after {j}");
            } else {
                assert!(!engaged(&out), "M = {m_rec}: still engaged after {j}");
                let plain = Mixer::new(&cfg.airframe, cfg.mixer.priority).mix(&u);
                assert_eq!(out.omega, plain.omega, "the command itself goes out");
            }
            k += 1;
        }
        assert_eq!(m.safety().state(), State::Normal);
    }
}

#[test]
fn cut_sends_every_motor_to_its_lower_limit() {
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        let cfg = config(af.clone(), Action::Cut);
        let mut m = MixerNode::new(&cfg);
        m.step(0, Some(&cmd(0, hover(&cfg))), Some(&level_state(0)));
        let out = m.step(1, Some(&cmd(1, [f64::NAN; 4])), Some(&level_state(1)));
        let idle = Mixer::new(&af, cfg.mixer.priority).idle();
        assert_eq!(out.omega, idle.omega, "{}", af.preset);
        assert!(engaged(&out));
    }
}

#[test]
fn hold_eases_from_the_last_valid_wrench_to_the_level_hover() {
    let af = Airframe::hummingbird();
    let mut cfg = config(af.clone(), Action::Hold);
    cfg.failsafe.ease_s = 0.1; // 100 periods at 1 kHz
    let mixer = Mixer::new(&af, cfg.mixer.priority);
    let mut m = MixerNode::new(&cfg);
    let u = [9.0, 0.05, -0.04, 0.01];
    m.step(0, Some(&cmd(0, u)), Some(&level_state(0)));
    // A tilted, yawing, sinking state: the law must push back on every axis.
    let mut s = level_state(1);
    s.euler = [0.1, -0.05, 0.3];
    s.euler_rates = [0.0, 0.0, 0.0];
    s.vel = [0.0, 0.0, -0.2];
    let first = m.step(1, Some(&cmd(1, [f64::NAN; 4])), Some(&s));
    assert!(engaged(&first));
    // At entry: exactly the last valid mix.
    assert_eq!(
        first.omega,
        mixer.mix(&u).omega,
        "hold starts from the last wrench"
    );
    let law = LevelLaw::new(&af);
    // Yaw is held at its value on entry (0.3): the state's own yaw gives no yaw error.
    let target = law.wrench(&s, 0.3, 0.0).expect("finite");
    assert!(
        target[0] > af.mass * af.g,
        "sinking and tilted: more than m g"
    );
    assert!(
        target[1] < 0.0 && target[2] > 0.0,
        "torques level roll and pitch"
    );
    assert_eq!(target[3], 0.0, "yaw held where it was");
    // Halfway through the ease: the mean of the two wrenches; at the end: the law.
    let half = m.step(51, None, Some(&s));
    let mid = [0, 1, 2, 3].map(|i| u[i] + 0.5 * (target[i] - u[i]));
    assert_eq!(half.omega, mixer.mix(&mid).omega, "linear ease");
    let end = m.step(101, None, Some(&s));
    assert_eq!(end.omega, mixer.mix(&target).omega, "eased in");
    assert_eq!(m.step(500, None, Some(&s)).omega, mixer.mix(&target).omega);
}

#[test]
fn land_descends_on_the_level_law_and_idles_on_the_ground() {
    let af = Airframe::hummingbird();
    let cfg = config(af.clone(), Action::Land);
    let mixer = Mixer::new(&af, cfg.mixer.priority);
    let law = LevelLaw::new(&af);
    let mut m = MixerNode::new(&cfg);
    let s = level_state(0);
    m.step(0, Some(&cmd(0, hover(&cfg))), Some(&s));
    let out = m.step(1, Some(&cmd(1, [f64::NAN; 4])), Some(&s));
    let want = law.wrench(&s, 0.0, -0.5).expect("finite");
    assert!(
        want[0] < af.mass * af.g,
        "at rest: less than m g to start sinking"
    );
    assert_eq!(out.omega, mixer.mix(&want).omega);
    let mut ground = level_state(2);
    ground.pos[2] = 0.0;
    ground.flags = flags::ON_GROUND;
    assert_eq!(m.step(2, None, Some(&ground)).omega, mixer.idle().omega);
    // Landed stays landed, even if the state says otherwise for a moment.
    assert_eq!(m.step(3, None, Some(&s)).omega, mixer.idle().omega);
}

#[test]
fn without_a_plant_state_hold_and_land_cut() {
    for action in [Action::Hold, Action::Land] {
        let af = Airframe::hummingbird();
        let cfg = config(af.clone(), action);
        let mut m = MixerNode::new(&cfg);
        m.step(0, Some(&cmd(0, hover(&cfg))), None);
        let out = m.step(1, Some(&cmd(1, [f64::NAN; 4])), None);
        assert_eq!(out.omega, Mixer::new(&af, cfg.mixer.priority).idle().omega);
        // A state with a NaN in it is no state.
        let mut s = level_state(2);
        s.euler[0] = f64::NAN;
        let out = m.step(2, None, Some(&s));
        assert_eq!(out.omega, Mixer::new(&af, cfg.mixer.priority).idle().omega);
        assert!(out.omega.iter().all(|w| w.is_finite()));
    }
}

#[test]
fn normal_flight_is_the_plain_mix_bit_for_bit() {
    // With a fresh valid command every period the node sends exactly what the mixer alone
    // gives for that wrench: the safety layer changes nothing in normal flight.
    for af in ["paper", "hummingbird"] {
        for sc in ["fixed-point", "spiral"] {
            let ov = Overrides {
                airframe: Some(af.into()),
                scenario: Scenario::builtin(sc),
                duration_s: Some(5.0),
                ..Default::default()
            };
            let cfg = RunConfig::resolve(None, &ov).expect("valid");
            let mixer = Mixer::new(&cfg.airframe, cfg.mixer.priority);
            let mut plant = PlantNode::new(&cfg);
            let mut ctrl = CtrlNode::new(&cfg);
            let mut node = MixerNode::new(&cfg);
            let mut last = None;
            for _ in 0..cfg.sim.cycles() {
                let s = plant.step(last.as_ref());
                let c = ctrl.step(&s).unwrap();
                let m = node.step(s.header.tick, Some(&c), Some(&s));
                let plain = mixer.mix(&c.wrench);
                assert_eq!(m.omega.map(f64::to_bits), plain.omega.map(f64::to_bits));
                assert_eq!(m.wrench_applied, plain.wrench);
                assert_eq!(m.clamp_depth.to_bits(), plain.clamp_depth.to_bits());
                assert_eq!(m.flags & !flags::SATURATED, 0, "{af} {sc}: {:#x}", m.flags);
                assert_eq!(m.header.tick, c.header.tick);
                last = Some(m);
            }
        }
    }
}

/// What a flight whose controller went silent did: the vertical speed just before
/// touchdown (`None`: no touchdown), whether it crashed, the last state, the failsafe
/// events.
struct Landing {
    touchdown_vz: Option<f64>,
    crashed: bool,
    last: PlantState,
    events: Vec<quadrig::failsafe::FailsafeEvent>,
}

/// Flies to a hover at `z` m with the controller, which goes silent after 8 s (tick 8000);
/// the mixer's failsafe then flies alone for 12 s.
fn fly_then_lose_the_controller(af: Airframe, action: Action, z: f64) -> Landing {
    let hover = Scenario {
        name: "hover".into(),
        kind: ScenarioKind::FixedPoint {
            target: [0.0, 0.0, z],
            psi: 0.3,
        },
    };
    fly_scenario_then_lose_the_controller(af, action, hover)
}

fn fly_scenario_then_lose_the_controller(af: Airframe, action: Action, sc: Scenario) -> Landing {
    let mut cfg = config(af, action);
    cfg.airframe.ground = true;
    cfg.scenario = sc;
    cfg.sim.duration_s = 20.0;
    cfg.validate().expect("valid");
    let cut = 8.0 / cfg.sim.period();
    let mut plant = PlantNode::new(&cfg);
    let mut ctrl = CtrlNode::new(&cfg);
    let mut mixer = MixerNode::new(&cfg);
    let mut last: Option<MotorCmd> = None;
    let mut prev: Option<PlantState> = None;
    let mut touchdown_vz = None;
    let mut flags_seq = Vec::new();
    let mut crashed = false;
    for k in 0..cfg.sim.cycles() as u64 {
        let s = plant.step(last.as_ref());
        if (k as f64) < cut {
            let c = ctrl.step(&s).unwrap();
            last = Some(mixer.step(k, Some(&c), Some(&s)));
        } else {
            last = Some(mixer.step(k, None, Some(&s)));
        }
        let m = last.as_ref().expect("sent");
        assert!(m.omega.iter().all(|w| w.is_finite()));
        flags_seq.push((k, m.flags));
        crashed |= s.flags & flags::CRASHED != 0;
        if touchdown_vz.is_none() && (k as f64) > cut && s.flags & flags::ON_GROUND != 0 {
            touchdown_vz = prev.map(|p| p.vel[2]);
        }
        prev = Some(s);
    }
    Landing {
        touchdown_vz,
        crashed,
        last: prev.expect("flown"),
        events: events(flags_seq, action, cfg.sim.period()),
    }
}

#[test]
fn land_brings_both_airframes_down_softly_without_a_controller() {
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        for z in [1.0, 2.0] {
            let name = format!("{} from {z} m", af.preset);
            let l = fly_then_lose_the_controller(af.clone(), Action::Land, z);
            let vz = l
                .touchdown_vz
                .unwrap_or_else(|| panic!("{name}: never landed"));
            eprintln!("{name}: touchdown at {vz:.3} m/s, final {:?}", l.last.pos);
            assert!(vz > -1.0 && vz < 0.0, "{name}: touchdown at {vz} m/s");
            assert!(!l.crashed, "{name}: crashed");
            assert!(l.last.euler[0].abs() < 0.05 && l.last.euler[1].abs() < 0.05);
            assert_eq!(l.last.pos[2], 0.0, "{name}: on the ground at the end");
            assert!(l.last.motor_speeds.iter().all(|w| *w < 1.0), "{name}: idle");
            // One entry, 3 periods after the last command, for staleness.
            assert_eq!(l.events.len(), 1, "{name}: {:?}", l.events);
            assert_eq!(l.events[0].kind, "enter");
            assert_eq!(l.events[0].reason, "stale");
            assert_eq!(l.events[0].action, "land");
            assert_eq!(l.events[0].tick, 8000 + 2, "{name}: N = 3 periods");
        }
    }
}

#[test]
fn land_levels_and_lands_from_a_turning_climb() {
    // Lost at 8 s of the feasible spiral: 4 m up, 2 m/s sideways, tilted.
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        let sc = Scenario::spiral_feasible();
        let l = fly_scenario_then_lose_the_controller(af.clone(), Action::Land, sc);
        let vz = l
            .touchdown_vz
            .unwrap_or_else(|| panic!("{}: never landed", af.preset));
        eprintln!(
            "{} spiral: touchdown at {vz:.3} m/s, final {:?}",
            af.preset, l.last.pos
        );
        assert!(vz > -1.0, "{}: touchdown at {vz} m/s", af.preset);
        assert!(!l.crashed);
        assert!(l.last.euler[0].abs() < 0.05 && l.last.euler[1].abs() < 0.05);
    }
}

#[test]
fn hold_keeps_both_airframes_aloft_and_level_without_a_controller() {
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        let l = fly_then_lose_the_controller(af.clone(), Action::Hold, 1.5);
        let p = &l.last;
        eprintln!("{} hold: final {:?} vel {:?}", af.preset, p.pos, p.vel);
        assert!(l.touchdown_vz.is_none(), "{}: came down", af.preset);
        assert!(p.vel[2].abs() < 0.01, "{}: vz {}", af.preset, p.vel[2]);
        assert!(p.pos[2] > 1.0, "{}: z {}", af.preset, p.pos[2]);
        assert!((p.euler[2] - 0.3).abs() < 0.05, "{}: yaw held", af.preset);
        assert!(p.euler[0].abs() < 0.01 && p.euler[1].abs() < 0.01);
    }
}

#[test]
fn events_are_the_flag_transitions() {
    let s = flags::FAILSAFE | flags::FAILSAFE_STALE;
    let seq = [
        (0, 0),
        (1, s),
        (2, s),
        (3, 0),
        (4, flags::FAILSAFE),
        (5, flags::FAILSAFE),
    ];
    let e = events(seq, Action::Hold, 0.01);
    let got: Vec<(&str, u64, &str)> = e
        .iter()
        .map(|e| (e.kind.as_str(), e.tick, e.reason.as_str()))
        .collect();
    assert_eq!(
        got,
        [
            ("enter", 1, "stale"),
            ("leave", 3, "stale"),
            ("enter", 4, "invalid")
        ]
    );
    assert_eq!(e[1].t_s, 0.03);
    assert!(e.iter().all(|e| e.action == "hold"));
}

/// One period of the property test: `None` no command; else the command's wrench bits,
/// and whether the state is there.
fn period() -> impl Strategy<Value = (Option<[u64; 4]>, bool, bool)> {
    (
        prop::option::weighted(0.7, prop::array::uniform4(any::<u64>())),
        any::<bool>(),
        any::<bool>(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn no_period_sends_a_bad_value_and_the_bookkeeping_holds(
        periods in prop::collection::vec(period(), 1..200),
        airframe in 0usize..2,
        action in 0usize..3,
        sane in any::<bool>(),
    ) {
        let af = [Airframe::paper(), Airframe::hummingbird()][airframe].clone();
        let action = [Action::Hold, Action::Land, Action::Cut][action];
        let cfg = config(af.clone(), action);
        let (n, m_rec) = (cfg.failsafe.stale_periods as u64, cfg.failsafe.recover_periods as u64);
        let env = cfg.failsafe.envelope(&af);
        let mut node = MixerNode::new(&cfg);
        let mut seq = 0;
        let mut run_valid = 0u64; // consecutive fresh valid periods
        let mut since_fresh = 0u64; // periods since the last fresh command
        let mut was = false;
        for (k, (bits, with_state, ground)) in periods.into_iter().enumerate() {
            let k = k as u64;
            let c = bits.map(|b| {
                seq += 1;
                // Half the cases near hover, so that valid commands are common too.
                let w = if sane {
                    let x = b.map(|v| (v % 2001) as f64 / 1000.0 - 1.0);
                    [af.mass * af.g * (1.0 + x[0]), x[1], x[2], x[3]]
                } else {
                    b.map(f64::from_bits)
                };
                cmd(seq, w)
            });
            let mut s = level_state(k);
            if ground {
                s.pos[2] = 0.0;
                s.flags = flags::ON_GROUND;
            }
            let out = node.step(k, c.as_ref(), with_state.then_some(&s));
            for w in out.omega {
                prop_assert!(w.is_finite(), "motor {w}");
                if !af.motor.ideal {
                    prop_assert!((af.motor.w_min..=af.motor.w_max).contains(&w), "motor {w}");
                }
            }
            prop_assert!(out.wrench_applied.iter().all(|v| v.is_finite()));
            prop_assert!(out.clamp_depth.is_finite());
            prop_assert_eq!(out.header.tick, k);
            // Engaged iff flagged.
            let on = node.safety().engaged();
            prop_assert_eq!(on, engaged(&out));
            // The model of the bookkeeping.
            let valid = c.as_ref().map(|c| {
                let m = Mixer::new(&af, cfg.mixer.priority).mix(&c.wrench);
                env.admits(&c.wrench)
                    && m.clamp_depth.is_finite()
                    && m.omega.iter().chain(&m.wrench).all(|w| w.is_finite())
            });
            match valid {
                None => {
                    prop_assert!(out.flags & flags::STALE != 0);
                    run_valid = 0;
                    since_fresh += 1;
                }
                Some(false) => {
                    prop_assert!(out.flags & flags::REJECTED != 0);
                    prop_assert!(on, "invalid engages at once");
                    run_valid = 0;
                    since_fresh = 0;
                }
                Some(true) => {
                    prop_assert_eq!(out.flags & (flags::REJECTED | flags::STALE), 0);
                    run_valid += 1;
                    since_fresh = 0;
                }
            }
            if !was && valid.is_none() {
                prop_assert_eq!(on, since_fresh >= n, "stale engage at {} periods", since_fresh);
            }
            if was && !on {
                prop_assert!(run_valid >= m_rec, "left after {} valid periods", run_valid);
            }
            if was && run_valid < m_rec {
                prop_assert!(on, "recovery before {} valid periods", m_rec);
            }
            was = on;
        }
    }
}

/// A plant state flagged LINK_LOST (the plant's bridge heard nothing for its link
/// timeout) engages the failsafe at once, though fresh commands keep coming; it is
/// reported with reason `link` and is not left while the link stays lost.
#[test]
fn a_lost_link_engages_at_once_and_holds_until_the_link_is_back() {
    let cfg = config(Airframe::hummingbird(), Action::Land);
    let mut m = MixerNode::new(&cfg);
    let u = hover(&cfg);
    let mut seq = Vec::new();
    for k in 0..5 {
        let out = m.step(k, Some(&cmd(k, u)), Some(&level_state(k)));
        assert!(!engaged(&out));
        seq.push((k, out.flags));
    }
    let mut lost = level_state(5);
    lost.flags |= flags::LINK_LOST | flags::STALE;
    let recover = u64::from(cfg.failsafe.recover_periods);
    for k in 5..5 + 2 * recover {
        let out = m.step(k, Some(&cmd(k, u)), Some(&lost));
        assert!(engaged(&out), "link lost: engaged at {k}");
        assert_ne!(out.flags & flags::LINK_LOST, 0);
        assert_eq!(out.flags & flags::FAILSAFE_STALE, 0);
        seq.push((k, out.flags));
    }
    assert!(matches!(
        m.safety().state(),
        State::Engaged {
            reason: Reason::Link,
            since_tick: 5,
            ..
        }
    ));
    // The link is back: fresh states and commands for recover_periods release it.
    let back = 5 + 2 * recover;
    let mut left = None;
    for k in back..back + recover + 1 {
        let out = m.step(k, Some(&cmd(k, u)), Some(&level_state(k)));
        if !engaged(&out) && left.is_none() {
            left = Some(k);
        }
        seq.push((k, out.flags));
    }
    assert_eq!(left, Some(back + recover - 1));
    let ev = events(seq, cfg.failsafe.action, cfg.sim.period());
    assert_eq!(ev.len(), 2, "{ev:?}");
    assert_eq!(
        (ev[0].kind.as_str(), ev[0].reason.as_str(), ev[0].tick),
        ("enter", "link", 5)
    );
    assert_eq!(ev[1].kind, "leave");
}
