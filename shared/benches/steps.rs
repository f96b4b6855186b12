//! Per-step cost of the controllers and of the closed loop (divan).
//!
//! Targets: FOBSMC `Controller::step` (all six channels) <= 1 us with Oustaloup and <= 10 us
//! with GL at L = 2000; the closed loop (plant + controller + mixer) >= 1e6 steps/s.

use divan::{black_box, counter::ItemsCount, Bencher};
use quadrig::config::{Overrides, RunConfig};
use quadrig::control::{ControlModel, Controller, ControllerKind, Measured};
use quadrig::fractional::FoMethod;
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig_msg::MotorCmd;

fn main() {
    divan::main();
}

fn config(kind: ControllerKind, method: FoMethod, window: usize) -> RunConfig {
    let ov = Overrides {
        controller: Some(kind),
        fo_method: Some(method),
        fo_window: Some(window),
        ..Default::default()
    };
    RunConfig::resolve(None, &ov).expect("valid configuration")
}

fn controller(cfg: &RunConfig) -> Controller {
    let af = &cfg.airframe;
    let model = ControlModel {
        mass: af.mass,
        inertia: af.inertia,
        jr: af.jr,
        g: af.g,
    };
    Controller::new(
        &cfg.controller,
        model,
        cfg.sim.period(),
        cfg.sim.cycles(),
        [0.0; 4],
    )
}

/// One controller step on a slowly varying measured state (the fixed-point reference).
fn bench_controller(bencher: Bencher, cfg: RunConfig) {
    let mut ctrl = controller(&cfg);
    let r = cfg.scenario.reference(0.0);
    let mut k = 0u64;
    bencher.bench_local(move || {
        k += 1;
        let t = (k % 10_000) as f64 * 1e-3;
        let s = (0.7 * t).sin();
        let m = Measured {
            pos: [s, 0.5 * s, 0.2 * s],
            vel: [0.1 * s, -0.1 * s, 0.05],
            euler: [0.01 * s, -0.02 * s, 0.3 * s],
            euler_rates: [0.01, -0.01 * s, 0.02],
            body_rates: [0.01, -0.01 * s, 0.02],
            motor_speeds: [1.0, 1.01, 0.99, 1.0],
        };
        ctrl.step(black_box(&m), black_box(&r), 1)
    });
}

#[divan::bench(sample_count = 100, sample_size = 1000)]
fn fobsmc_oustaloup(bencher: Bencher) {
    bench_controller(
        bencher,
        config(ControllerKind::Fobsmc, FoMethod::Oustaloup, 1000),
    );
}

#[divan::bench(sample_count = 100, sample_size = 1000)]
fn fobsmc_gl_l2000(bencher: Bencher) {
    bench_controller(bencher, config(ControllerKind::Fobsmc, FoMethod::Gl, 2000));
}

#[divan::bench(sample_count = 100, sample_size = 1000, args = [ControllerKind::Bc, ControllerKind::Smc, ControllerKind::Bsmc, ControllerKind::Pid])]
fn other_laws(bencher: Bencher, kind: ControllerKind) {
    bench_controller(bencher, config(kind, FoMethod::Oustaloup, 1000));
}

/// One cycle of the closed loop: PlantNode (RK4) + CtrlNode (FOBSMC, Oustaloup) + MixerNode.
#[divan::bench(sample_count = 100, sample_size = 1000)]
fn closed_loop_fobsmc_oustaloup(bencher: Bencher) {
    let cfg = config(ControllerKind::Fobsmc, FoMethod::Oustaloup, 1000);
    let mut plant = PlantNode::new(&cfg);
    let mut ctrl = CtrlNode::new(&cfg);
    let mut mixer = MixerNode::new(&cfg);
    let mut last: Option<MotorCmd> = None;
    bencher
        .counter(ItemsCount::new(1usize))
        .bench_local(move || {
            let s = plant.step(last.as_ref());
            let c = ctrl.step(&s).unwrap();
            let m = mixer.step(s.header.tick, Some(&c), Some(&s));
            last = Some(m);
            black_box(m)
        });
}
