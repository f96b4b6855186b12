//! Regression: the limiter let NaN through. `v.clamp(lo, hi)` returns NaN for a NaN input,
//! the clamp-depth bookkeeping ignored it, so a NaN command went to the motors reading as
//! not saturated; and a finite but huge wrench overflowed the PX4 priority scaling into
//! `0 x inf = NaN`. The mixer node now refuses such a command, flags it REJECTED and
//! engages the failsafe (`shared/src/failsafe.rs`, whose property test covers the rest).
//! Driven here with arbitrary f64 bit patterns.

use quadrig::config::RunConfig;
use quadrig::disturbance::Gaussian;
use quadrig::mixer::SaturationPriority;
use quadrig::model::Airframe;
use quadrig::node::MixerNode;
use quadrig_msg::{flags, ControlCmd, MotorCmd};

fn node(af: Airframe, p: SaturationPriority) -> (MixerNode, f64, f64, bool) {
    let mut cfg = RunConfig::defaults(af);
    cfg.mixer.priority = p;
    let m = &cfg.airframe.motor;
    (MixerNode::new(&cfg), m.w_min, m.w_max, m.ideal)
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
                let out = n.step(i, Some(&cmd(i, w)), None);
                check(&out, lo, hi, ideal, &format!("{p:?} #{i} {w:?}"));
                rejected += usize::from(out.flags & flags::REJECTED != 0);
                if w.iter().any(|v| !v.is_finite()) {
                    assert!(out.flags & flags::REJECTED != 0, "{w:?} not flagged");
                }
            }
            assert!(rejected > 0, "random bit patterns include NaN and inf");
            for (j, special) in [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::MAX,
                -f64::MAX,
            ]
            .into_iter()
            .enumerate()
            {
                let k = 20_000 + j as u64;
                let out = n.step(k, Some(&cmd(k, [special, 1.0, -1.0, special])), None);
                check(&out, lo, hi, ideal, &format!("{p:?} {special}"));
            }
        }
    }
}

#[test]
fn an_invalid_command_is_refused_flagged_and_engages_the_failsafe() {
    let (mut n, lo, hi, ideal) = node(Airframe::hummingbird(), SaturationPriority::Px4);
    // Before any valid command, and with no plant state: motors at their lower limit.
    let first = n.step(0, Some(&cmd(0, [f64::NAN, 0.0, 0.0, 0.0])), None);
    assert_ne!(first.flags & flags::REJECTED, 0);
    assert_ne!(first.flags & flags::FAILSAFE, 0, "invalid engages at once");
    check(&first, lo, hi, ideal, "first");
    assert!(first.omega.iter().all(|w| *w == lo), "{:?}", first.omega);
    let held = n.step(1, Some(&cmd(1, [5.0, f64::INFINITY, 0.0, 0.0])), None);
    assert_ne!(held.flags & flags::REJECTED, 0);
    assert_eq!(held.header.seq, first.header.seq + 1, "still a new message");
    check(&held, lo, hi, ideal, "held");
    let back = n.step(2, Some(&cmd(2, [5.0, 0.0, 0.0, 0.0])), None);
    assert_eq!(
        back.flags & flags::REJECTED,
        0,
        "a valid command is not refused"
    );
    assert_ne!(
        back.flags & flags::FAILSAFE,
        0,
        "but the failsafe lets go only after recover_periods"
    );
}
