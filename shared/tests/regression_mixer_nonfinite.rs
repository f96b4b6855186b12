//! Regression: the limiter let NaN through. `v.clamp(lo, hi)` returns NaN for a NaN input,
//! the clamp-depth bookkeeping ignored it, so a NaN command went to the motors reading as
//! not saturated; and a finite but huge wrench overflowed the PX4 priority scaling into
//! `0 x inf = NaN`. The mixer node now holds the last valid mix (idle before the first) and
//! flags the command REJECTED. Driven here with arbitrary f64 bit patterns.

use quadrig::config::RunConfig;
use quadrig::disturbance::Gaussian;
use quadrig::mixer::SaturationPriority;
use quadrig::model::Airframe;
use quadrig::msg::{flags, ControlCmd, MotorCmd};
use quadrig::node::MixerNode;

fn node(af: Airframe, p: SaturationPriority) -> (MixerNode, f64, f64, bool) {
    let mut cfg = RunConfig::defaults(af);
    cfg.mixer.priority = p;
    let m = &cfg.airframe.motor;
    (MixerNode::new(&cfg), m.w_min, m.w_max, m.ideal)
}

fn cmd(w: [f64; 4]) -> ControlCmd {
    ControlCmd {
        wrench: w,
        ..ControlCmd::default()
    }
}

fn check(out: &MotorCmd, lo: f64, hi: f64, ideal: bool, what: &str) {
    for w in out.omega {
        assert!(w.is_finite(), "{what}: motor command {w}");
        if !ideal {
            assert!((lo..=hi).contains(&w), "{what}: {w} outside [{lo}, {hi}]");
        }
    }
    assert!(out.wrench_applied.iter().all(|v| v.is_finite()), "{what}");
    assert!(out.clamp_depth.is_finite(), "{what}");
}

#[test]
fn no_non_finite_or_out_of_range_value_reaches_a_motor() {
    let mut rng = Gaussian::new(7);
    let mut bits = || {
        // Two uniform draws make 64 random bits: any f64, NaN and inf included.
        let a = (rng.uniform() * 4_294_967_296.0) as u64;
        let b = (rng.uniform() * 4_294_967_296.0) as u64;
        f64::from_bits(a << 32 | b)
    };
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        for p in [
            SaturationPriority::Px4,
            SaturationPriority::Thrust,
            SaturationPriority::Clip,
        ] {
            let (mut n, lo, hi, ideal) = node(af.clone(), p);
            let mut rejected = 0;
            for i in 0..20_000 {
                let w = [bits(), bits(), bits(), bits()];
                let out = n.step(&cmd(w));
                check(&out, lo, hi, ideal, &format!("{p:?} #{i} {w:?}"));
                rejected += usize::from(out.flags & flags::REJECTED != 0);
                if w.iter().any(|v| !v.is_finite()) {
                    assert!(out.flags & flags::REJECTED != 0, "{w:?} not flagged");
                }
            }
            assert!(rejected > 0, "random bit patterns include NaN and inf");
            for special in [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::MAX,
                -f64::MAX,
            ] {
                let out = n.step(&cmd([special, 1.0, -1.0, special]));
                check(&out, lo, hi, ideal, &format!("{p:?} {special}"));
            }
        }
    }
}

#[test]
fn an_invalid_command_holds_the_last_valid_one_and_is_flagged() {
    let (mut n, lo, hi, ideal) = node(Airframe::hummingbird(), SaturationPriority::Px4);
    // Before any valid command: motors at their lower limit.
    let first = n.step(&cmd([f64::NAN, 0.0, 0.0, 0.0]));
    assert_ne!(first.flags & flags::REJECTED, 0);
    check(&first, lo, hi, ideal, "first");
    assert!(first.omega.iter().all(|w| *w == lo), "{:?}", first.omega);
    let hover = n.step(&cmd([5.0, 0.01, -0.02, 0.003]));
    assert_eq!(hover.flags & flags::REJECTED, 0);
    let held = n.step(&cmd([5.0, f64::INFINITY, 0.0, 0.0]));
    assert_ne!(held.flags & flags::REJECTED, 0);
    assert_eq!(
        held.omega, hover.omega,
        "the last valid motor command is held"
    );
    assert_eq!(held.wrench_applied, hover.wrench_applied);
    assert_eq!(held.header.seq, hover.header.seq + 1, "still a new message");
    let back = n.step(&cmd([5.0, 0.0, 0.0, 0.0]));
    assert_eq!(back.flags & flags::REJECTED, 0, "valid again at once");
}
