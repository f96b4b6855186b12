//! Scratch: fly every controller on both paper scenarios and print the metrics.
use quadrig::config::{Overrides, RunConfig};
use quadrig::control::ControllerKind;
use quadrig::scenario::Scenario;
fn main() {
    let af = std::env::args().nth(1).unwrap_or("paper".into());
    for sc in ["fixed-point", "spiral", "spiral-feasible"] {
        for k in ControllerKind::COMPARED {
            let ov = Overrides {
                airframe: Some(af.clone()),
                controller: Some(k),
                scenario: Scenario::builtin(sc),
                ..Default::default()
            };
            let cfg = RunConfig::resolve(None, &ov).unwrap();
            let t = std::time::Instant::now();
            let f = quadrig::sim::simulate(&cfg);
            let el = t.elapsed();
            let m = quadrig::sim::evaluate(&cfg, &f.rows, &f.final_state);
            let c = &m.channels;
            println!("{sc:16} {:7} {:?} {:?} iae x{:.3} y{:.3} z{:.3} psi{:.3} ts {:?} {:?} {:?} {:?} U1pk {:.1} tq {:?} sat {:.3} fin {:?} {:?}", m.controller, m.status, m.status_reason, c.x.iae, c.y.iae, c.z.iae, c.psi.iae, c.x.settling_s, c.y.settling_s, c.z.settling_s, c.psi.settling_s, m.effort.u1_peak, m.effort.torque_peak, m.saturation_fraction, m.final_state.pos, el);
        }
    }
}
