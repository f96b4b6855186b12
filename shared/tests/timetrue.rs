//! The controller is time-true (docs/equations.md, time-true memory): a gap of `g` ticks
//! advances every memory by `g` periods with the inputs held, a non-finite state is
//! rejected with the memories untouched, time going backwards or a plant restart
//! re-initialises, the same tick twice repeats the command, and no input makes the output
//! non-finite.

use proptest::prelude::*;
use quadrig::config::{Overrides, RunConfig};
use quadrig::control::filter::CommandFilter;
use quadrig::control::pid::{Pid, PidGains};
use quadrig::control::{ControlModel, Controller, ControllerKind, Measured, Reference};
use quadrig::fractional::{FoMethod, FractionalOperator};
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig::scenario::Scenario;
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};

fn cfg(kind: ControllerKind, method: Option<FoMethod>, scenario: &str) -> RunConfig {
    let ov = Overrides {
        controller: Some(kind),
        scenario: Scenario::builtin(scenario),
        duration_s: Some(1.0),
        fo_method: method,
        fo_window: method.map(|_| 200),
        ..Default::default()
    };
    RunConfig::resolve(None, &ov).expect("config")
}

/// Every closed-loop controller, FOBSMC with each discretisation.
fn all_cfgs(scenario: &str) -> Vec<RunConfig> {
    let mut v: Vec<RunConfig> = [
        ControllerKind::Bc,
        ControllerKind::Smc,
        ControllerKind::Bsmc,
        ControllerKind::Pid,
    ]
    .into_iter()
    .map(|k| cfg(k, None, scenario))
    .collect();
    for m in [FoMethod::Oustaloup, FoMethod::Gl, FoMethod::GlFull] {
        v.push(cfg(ControllerKind::Fobsmc, Some(m), scenario));
    }
    v
}

/// The states of a closed-loop flight (ticks 0..n, seq = tick).
fn flight_states(cfg: &RunConfig, n: usize) -> Vec<PlantState> {
    let mut plant = PlantNode::new(cfg);
    let mut ctrl = CtrlNode::new(cfg);
    let mut mixer = MixerNode::new(cfg);
    let mut last: Option<MotorCmd> = None;
    (0..n)
        .map(|_| {
            let s = plant.step(last.as_ref());
            let c = ctrl.step(&s).unwrap();
            last = Some(mixer.step(s.header.tick, Some(&c), Some(&s)));
            s
        })
        .collect()
}

fn at(s: &PlantState, tick: u64, seq: u64) -> PlantState {
    let mut s = *s;
    s.header.tick = tick;
    s.header.seq = seq;
    s
}

fn bits(c: &ControlCmd) -> Vec<u64> {
    c.wrench
        .iter()
        .chain(&c.euler_ref)
        .chain(&c.pos_ref)
        .map(|v| v.to_bits())
        .collect()
}

fn assert_same(a: &ControlCmd, b: &ControlCmd, what: &str) {
    assert_eq!(bits(a), bits(b), "{what}: {a:?} vs {b:?}");
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn operator_hold_equals_committing_the_newest_sample_again() {
    let h = 1e-3;
    for method in [FoMethod::Gl, FoMethod::GlFull, FoMethod::Oustaloup] {
        for order in [-0.3, 0.01, 0.5] {
            for n in [1, 2, 7, 40, 500] {
                let mk = || FractionalOperator::new(method, order, h, 64, [1e-3, 1e3], 5);
                let (mut a, mut b) = (mk(), mk());
                let mut last = 0.0;
                for i in 0..100 {
                    let x = (i as f64 * 0.37).sin() + 0.1 * i as f64;
                    assert_eq!(a.apply(x).to_bits(), b.apply(x).to_bits());
                    last = x;
                }
                a.hold(n);
                for _ in 0..n {
                    b.commit(last);
                }
                let (fa, fb) = (a.affine(), b.affine());
                assert_eq!(fa.e.to_bits(), fb.e.to_bits(), "{method:?} {order} n={n}");
                assert_eq!(a.apply(0.25).to_bits(), b.apply(0.25).to_bits());
                // reset: exactly as freshly built.
                a.reset();
                let mut fresh = mk();
                for i in 0..10 {
                    let x = i as f64 - 3.0;
                    assert_eq!(a.apply(x).to_bits(), fresh.apply(x).to_bits());
                }
            }
        }
    }
}

#[test]
fn hold_zero_and_hold_before_any_sample_change_nothing() {
    for method in [FoMethod::Gl, FoMethod::Oustaloup] {
        let mut a = FractionalOperator::new(method, 0.2, 1e-3, 32, [1e-3, 1e3], 5);
        let mut b = a.clone();
        a.hold(0);
        a.hold(10); // zero pre-history held: still zero
        for x in [1.0, -2.0, 0.5] {
            assert_eq!(a.apply(x).to_bits(), b.apply(x).to_bits(), "{method:?}");
        }
        a.hold(0);
        assert_eq!(a.affine(), b.affine());
    }
}

#[test]
fn filter_gap_equals_stepping_with_the_raw_reference_held() {
    let (w, h) = (40.0, 1e-3);
    for g in [2u64, 3, 10, 250] {
        let mut a = CommandFilter::new(w, h, 0.1);
        let mut b = a;
        for r in [0.2, 0.25, 0.3] {
            let (fa, fb) = (a.step(r), b.step_after(r, 1));
            assert_eq!(fa, fb, "step_after(r, 1) is step(r)");
        }
        let held = 0.3;
        for _ in 0..g - 1 {
            a.step(held);
        }
        let (fa, fb) = (a.step(-0.1), b.step_after(-0.1, g));
        for (x, y) in [(fa.x, fb.x), (fa.xd, fb.xd), (fa.xdd, fb.xdd)] {
            assert!(close(x, y, 1e-10), "g = {g}: {fa:?} vs {fb:?}");
        }
    }
}

#[test]
fn pid_integrator_adds_e_times_the_elapsed_time() {
    let g = PidGains {
        kp: 0.0,
        ki: 1.0,
        kd: 0.0,
        i_limit: 1e9,
    };
    let h = 1e-3;
    let mut p = Pid::default();
    p.step(&g, 2.0, Some(0.0), h);
    let out = p.step(&g, 2.0, Some(0.0), 3.0 * h);
    assert!(close(out, 2.0 * 4.0 * h, 1e-15), "{out}");
}

/// The controller a [`CtrlNode`] of `c` holds.
fn controller_of(c: &RunConfig) -> Controller {
    let af = &c.airframe;
    let model = ControlModel {
        mass: af.mass,
        inertia: af.inertia,
        jr: af.jr,
        g: af.g,
    };
    Controller::new(
        &c.controller,
        model,
        c.sim.period(),
        c.sim.cycles(),
        [0.0; 4],
    )
}

fn controller(kind: ControllerKind) -> Controller {
    controller_of(&cfg(kind, None, "fixed-point"))
}

fn measured(s: &PlantState) -> Measured {
    Measured::of(s)
}

/// The integer-order laws keep no memory but the command filter, and their raw attitude
/// reference depends on the measurement and reference only: so a gap of `g` equals `g - 1`
/// steps on the previous measurement and reference (the raw reference held), then the new one.
#[test]
fn gap_of_g_ticks_equals_stepping_with_held_inputs() {
    let c = cfg(ControllerKind::Smc, None, "spiral-feasible");
    let states = flight_states(&c, 300);
    let sc = c.scenario.clone();
    let h = c.sim.period();
    for kind in [
        ControllerKind::Bc,
        ControllerKind::Smc,
        ControllerKind::Bsmc,
    ] {
        for g in [2u64, 3, 17] {
            let (mut a, mut b) = (controller(kind), controller(kind));
            let r = |k: usize| sc.reference(k as f64 * h);
            for (k, s) in states.iter().enumerate().take(200) {
                let (ca, cb) = (
                    a.step(&measured(s), &r(k), 1),
                    b.step(&measured(s), &r(k), 1),
                );
                assert_eq!(ca, cb);
            }
            for _ in 0..g - 1 {
                b.step(&measured(&states[199]), &r(199), 1);
            }
            let k = 199 + g as usize;
            let ca = a.step(&measured(&states[k]), &r(k), g);
            let cb = b.step(&measured(&states[k]), &r(k), 1);
            for (x, y) in ca.wrench.iter().zip(&cb.wrench) {
                assert!(close(*x, *y, 1e-9), "{kind:?} g = {g}: {ca:?} vs {cb:?}");
            }
            // ... and is not the same as pretending the ticks were consecutive.
            let mut d = controller(kind);
            for (k, s) in states.iter().enumerate().take(200) {
                d.step(&measured(s), &r(k), 1);
            }
            let cd = d.step(&measured(&states[k]), &r(k), 1);
            assert_ne!(ca.euler_ref, cd.euler_ref, "{kind:?} g = {g}");
        }
    }
}

#[test]
fn node_gap_is_a_controller_step_over_the_ticks_elapsed() {
    for c in all_cfgs("spiral-feasible") {
        let states = flight_states(&c, 200);
        let mut node = CtrlNode::new(&c);
        let mut ctrl = controller_of(&c);
        let r = |k: u64| c.scenario.reference(k as f64 * c.sim.period());
        let mut tick = 0;
        for (i, gap) in [1u64, 1, 1, 3, 1, 2, 5, 1, 1, 9, 1].iter().enumerate() {
            tick += gap;
            let s = at(&states[tick as usize], tick, i as u64);
            let out = node.step(&s).unwrap();
            let want = ctrl.step(&measured(&s), &r(tick), if i == 0 { 1 } else { *gap });
            assert_eq!(
                out.wrench, want.wrench,
                "{:?} tick {tick}",
                c.controller.kind
            );
            assert_eq!(out.flags, 0);
            assert!(out.wrench.iter().all(|v| v.is_finite()));
        }
        assert_eq!(node.stats().tick_gaps, 4);
        assert_eq!(node.stats().resets, 0);
    }
}

#[test]
fn sequence_gap_is_counted_and_time_comes_from_the_tick() {
    let c = cfg(ControllerKind::Fobsmc, None, "fixed-point");
    let states = flight_states(&c, 50);
    let (mut a, mut b) = (CtrlNode::new(&c), CtrlNode::new(&c));
    for k in 0..10u64 {
        a.step(&at(&states[k as usize], k, k)).unwrap();
        b.step(&at(&states[k as usize], k, k)).unwrap();
    }
    // Five samples lost on the way to a (sequence 10..14 and ticks 10..14 never seen).
    let oa = a.step(&at(&states[15], 15, 15)).unwrap();
    // b saw the same tick gap with no sequence gap.
    let ob = b.step(&at(&states[15], 15, 10)).unwrap();
    assert_same(&oa, &ob, "same elapsed time, same command");
    assert_eq!(a.stats().lost_samples, 5);
    assert_eq!(b.stats().lost_samples, 0);
    assert_eq!(a.stats().tick_gaps, 1);
}

#[test]
fn non_finite_state_is_rejected_and_memory_untouched() {
    for mut c in all_cfgs("spiral-feasible") {
        c.disturbance.noise.pos = 0.01;
        c.disturbance.noise.rate = 0.01;
        c.disturbance.noise.seed = 3;
        let states = flight_states(&c, 40);
        // Before any valid state: hover thrust m g, zero torques.
        let mut first = CtrlNode::new(&c);
        let mut bad = states[0];
        bad.vel[1] = f64::NAN;
        let o = first.step(&bad).unwrap();
        let mg = c.airframe.mass * c.airframe.g;
        assert_eq!(o.wrench, [mg, 0.0, 0.0, 0.0]);
        assert_ne!(o.flags & flags::REJECTED, 0);

        let (mut a, mut b) = (CtrlNode::new(&c), CtrlNode::new(&c));
        let mut last = ControlCmd::default();
        for k in 0..20u64 {
            let s = at(&states[k as usize], k, k);
            last = a.step(&s).unwrap();
            assert_same(&last, &b.step(&s).unwrap(), "before");
        }
        for field in 0..6 {
            let mut s = at(&states[20], 20, 20);
            let v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][field % 3];
            match field {
                0 => s.pos[0] = v,
                1 => s.euler[2] = v,
                2 => s.euler_rates[1] = v,
                3 => s.body_rates[0] = v,
                4 => s.motor_speeds[3] = v,
                _ => s.vel[2] = v,
            }
            let o = a.step(&s).unwrap();
            assert_ne!(o.flags & flags::REJECTED, 0, "field {field}");
            assert_eq!(o.wrench, last.wrench, "the last valid command is held");
            assert_eq!(o.euler_ref, last.euler_ref);
        }
        assert_eq!(a.stats().rejected_states, 6);
        // a never took the rejected samples in: it agrees with b, which never saw them.
        for k in 21..30u64 {
            let s = at(&states[k as usize], k, k);
            let (oa, ob) = (a.step(&s).unwrap(), b.step(&s).unwrap());
            assert_same(&oa, &ob, &format!("{:?} after", c.controller.kind));
            assert_eq!(oa.flags, 0);
        }
    }
}

#[test]
fn time_backwards_and_sequence_reset_reinitialise_like_a_fresh_controller() {
    for c in all_cfgs("spiral-feasible") {
        let states = flight_states(&c, 120);
        let kind = c.controller.kind;
        // Time backwards: tick 40 after tick 99, sequence still rising.
        let mut a = CtrlNode::new(&c);
        for k in 0..100u64 {
            a.step(&at(&states[k as usize], k, k)).unwrap();
        }
        let back = at(&states[40], 40, 100);
        let o = a.step(&back).unwrap();
        let mut fresh = CtrlNode::new(&c);
        assert_same(
            &o,
            &fresh.step(&back).unwrap(),
            &format!("{kind:?} backwards"),
        );
        assert_ne!(o.flags & flags::RESET, 0);
        // Both go on as one.
        for k in 41..60u64 {
            let s = at(&states[k as usize], k, 60 + k);
            assert_same(
                &a.step(&s).unwrap(),
                &fresh.step(&s).unwrap(),
                "after the reset",
            );
        }

        // A plant restart: its sequence starts again at 0, at a later tick.
        let mut b = CtrlNode::new(&c);
        for k in 0..100u64 {
            b.step(&at(&states[k as usize], k, k)).unwrap();
        }
        let restart = at(&states[5], 105, 0);
        let o = b.step(&restart).unwrap();
        let mut fresh = CtrlNode::new(&c);
        assert_same(
            &o,
            &fresh.step(&restart).unwrap(),
            &format!("{kind:?} restart"),
        );
        assert_ne!(o.flags & flags::RESET, 0);
        assert_eq!(b.stats().resets, 1);
    }
}

#[test]
fn same_tick_twice_repeats_the_command_and_advances_nothing() {
    for c in all_cfgs("spiral-feasible") {
        let states = flight_states(&c, 40);
        let (mut a, mut b) = (CtrlNode::new(&c), CtrlNode::new(&c));
        let mut prev = ControlCmd::default();
        for k in 0..20u64 {
            let s = at(&states[k as usize], k, k);
            prev = a.step(&s).unwrap();
            b.step(&s).unwrap();
        }
        // Tick 19 again, with other values and a new sequence number.
        let again = at(&states[30], 19, 20);
        let o = a.step(&again).unwrap();
        assert_eq!(o.wrench, prev.wrench, "{:?}", c.controller.kind);
        assert_eq!(o.flags, 0);
        assert_eq!(a.stats().repeated_ticks, 1);
        for k in 20..30u64 {
            let s = at(&states[k as usize], k, k + 1);
            assert_same(
                &a.step(&s).unwrap(),
                &b.step(&s).unwrap(),
                "memories not advanced",
            );
        }
    }
}

#[test]
fn gap_beyond_the_bound_resets_and_one_at_the_bound_does_not() {
    for c in all_cfgs("fixed-point") {
        let states = flight_states(&c, 30);
        let bound = (quadrig::control::MAX_GAP_S * c.sim.rate_hz).round() as u64;
        let mut a = CtrlNode::new(&c);
        for k in 0..10u64 {
            a.step(&at(&states[k as usize], k, k)).unwrap();
        }
        let far = at(&states[12], 9 + bound + 1, 10);
        let o = a.step(&far).unwrap();
        assert_ne!(o.flags & flags::RESET, 0);
        assert_same(
            &o,
            &CtrlNode::new(&c).step(&far).unwrap(),
            "reset like fresh",
        );

        let mut b = CtrlNode::new(&c);
        for k in 0..10u64 {
            b.step(&at(&states[k as usize], k, k)).unwrap();
        }
        let o = b.step(&at(&states[12], 9 + bound, 10)).unwrap();
        assert_eq!(o.flags & flags::RESET, 0, "{:?}", c.controller.kind);
        assert!(o.wrench.iter().all(|v| v.is_finite()));
    }
}

/// A restarted ctrl-proc joins a running flight: its first state has a tick far from 0.
#[test]
fn joining_a_running_flight_at_a_late_tick() {
    for c in all_cfgs("spiral") {
        let states = flight_states(&c, 50);
        let h = c.sim.period();
        let mut late = CtrlNode::new(&c);
        let base = 7_654_321u64;
        let mut fresh = controller_of(&c);
        for k in 0..20u64 {
            let tick = base + k;
            let s = at(&states[k as usize], tick, 1_000 + k);
            let o = late.step(&s).unwrap();
            let r: Reference = c.scenario.reference(tick as f64 * h);
            assert_eq!(o.pos_ref, r.pos, "the reference comes from the tick");
            assert_eq!(o.header.tick, tick);
            let want = fresh.step(&measured(&s), &r, 1);
            assert_eq!(o.wrench, want.wrench, "memories start fresh");
            assert_eq!(o.flags, 0);
        }
    }
}

#[test]
fn non_finite_output_resets_and_holds_the_last_valid_command() {
    // Finite but absurd states overflow the laws to inf or NaN.
    let mut rejected = 0;
    for c in all_cfgs("fixed-point") {
        let states = flight_states(&c, 20);
        let mut a = CtrlNode::new(&c);
        let mut last = ControlCmd::default();
        for k in 0..10u64 {
            last = a.step(&at(&states[k as usize], k, k)).unwrap();
        }
        let mut huge = at(&states[10], 10, 10);
        huge.pos = [1e308, -1e308, 1e308];
        huge.vel = [1e308; 3];
        huge.euler_rates = [1e300; 3];
        huge.motor_speeds = [1e200; 4];
        let o = a.step(&huge).unwrap();
        assert!(bits(&o).iter().all(|b| f64::from_bits(*b).is_finite()));
        if o.flags & flags::REJECTED != 0 {
            rejected += 1;
            assert_eq!(o.wrench, last.wrench);
            assert_ne!(o.flags & flags::RESET, 0);
            // The next state starts a fresh controller.
            let s = at(&states[11], 11, 11);
            assert_same(
                &a.step(&s).unwrap(),
                &CtrlNode::new(&c).step(&s).unwrap(),
                "fresh after",
            );
        }
    }
    assert!(rejected >= 4, "only {rejected} controllers overflowed");
}

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -20.0f64..20.0,
        1 => any::<u64>().prop_map(f64::from_bits),
    ]
}

fn any_header() -> impl Strategy<Value = (u64, u64)> {
    prop_oneof![
        // Mostly a plausible clock: small steps forward, sometimes back or repeated.
        4 => (0u64..2000, 0u64..2000),
        1 => (any::<u64>(), any::<u64>()),
    ]
}

fn any_state() -> impl Strategy<Value = PlantState> {
    (any_header(), prop::collection::vec(any_f64(), 19)).prop_map(|((tick, seq), v)| {
        let mut s = PlantState::default();
        s.header.tick = tick;
        s.header.seq = seq;
        s.pos.copy_from_slice(&v[0..3]);
        s.vel.copy_from_slice(&v[3..6]);
        s.euler.copy_from_slice(&v[6..9]);
        s.euler_rates.copy_from_slice(&v[9..12]);
        s.body_rates.copy_from_slice(&v[12..15]);
        s.motor_speeds.copy_from_slice(&v[15..19]);
        s
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// No state sequence, whatever its bit patterns and clock, makes an output non-finite.
    #[test]
    fn output_is_always_finite(seq in prop::collection::vec(any_state(), 1..40), which in 0usize..7) {
        let c = &all_cfgs("spiral")[which];
        let mut node = CtrlNode::new(c);
        for s in &seq {
            let o = node.step(s).unwrap();
            for v in o.wrench.iter().chain(&o.euler_ref).chain(&o.pos_ref) {
                prop_assert!(v.is_finite(), "{:?} gave {:?} for {:?}", c.controller.kind, o, s);
            }
        }
    }
}
