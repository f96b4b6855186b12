//! What an in-process plug-in law costs against a built-in one (divan): the same FOBSMC
//! (Oustaloup) flown through the controller node as the built-in family and as a plug-in
//! registered under its own name, and the law called directly, without the node.
//!
//! Both node benchmarks go through the same `Box<dyn ControlLaw>`; the difference between
//! them is what registering a law costs at run time (nothing is looked up per step).

use divan::{black_box, Bencher};
use quadrig::config::{Overrides, RunConfig};
use quadrig::control::law::{self, ControlLaw, LawSetup, LawSpec};
use quadrig::control::{Controller, ControllerKind, Measured};
use quadrig::node::CtrlNode;
use quadrig_msg::{Header, PlantState};

fn main() {
    law::register(LawSpec {
        name: "fobsmc-plugin",
        about: "the built-in FOBSMC, registered as a plug-in",
        params: &[],
        build,
    })
    .expect("registers");
    divan::main();
}

fn fobsmc() -> RunConfig {
    RunConfig::resolve(
        None,
        &Overrides {
            controller: Some(ControllerKind::Fobsmc),
            ..Default::default()
        },
    )
    .expect("valid")
}

fn build(s: &LawSetup) -> Box<dyn ControlLaw> {
    Box::new(Controller::new(
        &fobsmc().controller,
        s.model,
        s.h,
        s.cycles,
        [0.0; 4],
    ))
}

/// The state of tick `k`: slowly varying, always finite.
fn state(k: u64) -> PlantState {
    let s = ((k % 10_000) as f64 * 7e-4).sin();
    PlantState {
        header: Header {
            seq: k,
            tick: k,
            t_ns: 0,
        },
        pos: [s, 0.5 * s, 0.2 * s],
        vel: [0.1 * s, -0.1 * s, 0.05],
        euler: [0.01 * s, -0.02 * s, 0.3 * s],
        euler_rates: [0.01, -0.01 * s, 0.02],
        body_rates: [0.01, -0.01 * s, 0.02],
        motor_speeds: [1.0, 1.01, 0.99, 1.0],
        ..Default::default()
    }
}

fn bench_node(bencher: Bencher, cfg: RunConfig) {
    let mut node = CtrlNode::try_new(&cfg).expect("builds");
    let mut k = 0u64;
    bencher.bench_local(move || {
        k += 1;
        node.step(black_box(&state(k)))
    });
}

/// The built-in FOBSMC through the controller node.
#[divan::bench(sample_count = 100, sample_size = 1000)]
fn node_builtin_fobsmc(bencher: Bencher) {
    bench_node(bencher, fobsmc());
}

/// The same law registered as a plug-in, through the same node.
#[divan::bench(sample_count = 100, sample_size = 1000)]
fn node_plugin_fobsmc(bencher: Bencher) {
    let cfg = RunConfig::resolve(
        None,
        &Overrides {
            plugin: Some("fobsmc-plugin".into()),
            ..Default::default()
        },
    )
    .expect("valid");
    bench_node(bencher, cfg);
}

/// The law alone, called directly (static dispatch, no node).
#[divan::bench(sample_count = 100, sample_size = 1000)]
fn law_direct_fobsmc(bencher: Bencher) {
    let cfg = fobsmc();
    let mut ctrl = Controller::new(
        &cfg.controller,
        CtrlNode::model(&cfg),
        cfg.sim.period(),
        cfg.sim.cycles(),
        [0.0; 4],
    );
    let r = cfg.scenario.reference(0.0);
    let mut k = 0u64;
    bencher.bench_local(move || {
        k += 1;
        let m = Measured::of(&state(k));
        ctrl.step(black_box(&m), black_box(&r), 1)
    });
}
