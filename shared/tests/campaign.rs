//! The pure campaign pieces: seeds, statistics, distributions, gain vectors and the
//! tuned-gains config path.

use quadrig::campaign::*;
use quadrig::config::{Overrides, RunConfig};
use quadrig::control::ControllerKind;
use quadrig::model::Airframe;

#[test]
fn quantiles_and_bootstrap() {
    let v: Vec<f64> = (1..=101).map(f64::from).collect();
    let s = summarize(&v, 1);
    assert_eq!(s.median, 51.0);
    assert_eq!(s.q05, 6.0);
    assert_eq!(s.q95, 96.0);
    assert!(s.ci_lo < 51.0 && s.ci_hi > 51.0);
    assert_eq!(summarize(&v, 1), s, "same seed, same interval");
    assert_eq!(summarize(&[], 1).n, 0);
}

#[test]
fn seeds_depend_on_index_and_stream() {
    assert_ne!(derive_seed(1, 1, 0), derive_seed(1, 1, 1));
    assert_ne!(derive_seed(1, 1, 0), derive_seed(1, 2, 0));
    assert_eq!(derive_seed(9, 3, 4), derive_seed(9, 3, 4));
}

#[test]
fn drawn_flights_validate_and_nominal_draws_change_nothing() {
    for af in [Airframe::paper(), Airframe::hummingbird()] {
        let base = RunConfig::defaults(af);
        for i in 0..50 {
            let c = Distributions::default().sample(&base, derive_seed(1, 3, i));
            c.validate()
                .expect("a drawn flight is a valid configuration");
        }
        let mut short = base.clone();
        short.sim.duration_s = 2.0;
        let n = Distributions::nominal().sample(&short, 5);
        assert_eq!(fly(&n, &Cost::default()), fly(&short, &Cost::default()));
    }
}

#[test]
fn gain_vectors_round_trip_and_the_tuned_file_resolves() {
    let base = RunConfig::defaults(Airframe::hummingbird());
    for kind in ControllerKind::COMPARED {
        let mut c = base.clone();
        c.controller.kind = kind;
        let p = to_params(&c.controller, true);
        assert_eq!(p.len(), param_names(&c.controller, true).len());
        let t = from_params(&c.controller, &p, true);
        let tuned = with_tuned(&c, &t);
        let (a, b) = (
            c.controller.resolved_gains(),
            tuned.controller.resolved_gains(),
        );
        for i in [0, 2, 3, 5] {
            let (x, y) = (a.channels[i], b.channels[i]);
            for (u, v) in [(x.k1, y.k1), (x.c, y.c), (x.eta, y.eta), (x.h, y.h)] {
                assert!((u - v).abs() <= 1e-9 * u.abs().max(1.0), "{kind:?} ch {i}");
            }
        }
        // The same gains through a config file.
        let text = toml::to_string(&tuned.controller.tuned).expect("toml");
        let file = format!(
            "[controller.tuned]\n{}",
            text.replace("[", "[controller.tuned.")
        );
        let ov = Overrides {
            airframe: Some("hummingbird".into()),
            controller: Some(kind),
            ..Default::default()
        };
        let r = RunConfig::resolve(Some(("tuned.toml", &file)), &ov).expect("resolves");
        assert_eq!(r.controller.resolved_gains(), b);
        let back = RunConfig::from_toml("resolved", &r.to_toml()).expect("round trip");
        assert_eq!(back.to_toml(), r.to_toml());
        assert_eq!(back.controller.resolved_gains(), b);
    }
}

#[test]
fn tuned_gains_out_of_range_name_the_field() {
    let file = "[controller.tuned.smc.x]\nk1 = -1.0\nc = 1.0\neta = 0.1\nk2 = 0.0\nh = 0.0\n";
    let e = RunConfig::resolve(Some(("f.toml", file)), &Overrides::default()).unwrap_err();
    assert!(e.to_string().contains("controller.tuned.smc.x.k1"), "{e}");
}

#[test]
fn a_flight_scores_like_the_simulator() {
    let cfg = RunConfig::defaults(Airframe::paper());
    let o = fly(&cfg, &Cost::default());
    let f = quadrig::sim::simulate(&cfg);
    let m = quadrig::sim::evaluate(&cfg, &f.rows, &f.final_state);
    assert_eq!(o.iae[0], m.channels.x.iae);
    assert_eq!(o.iae[3], m.channels.psi.iae);
    assert_eq!(o.status, m.status);
}
