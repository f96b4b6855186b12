//! No allocation inside the three nodes' `step` (after construction), for every controller
//! kind and every fractional method.
//!
//! A counting global allocator counts only while a thread-local flag is set, so the test
//! harness's own threads cannot disturb the count. One `#[test]` loops over all cases.

use quadrig::config::{Overrides, RunConfig};
use quadrig::control::ControllerKind;
use quadrig::fractional::FoMethod;
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig::scenario::Scenario;
use quadrig_msg::MotorCmd;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCS.load(Ordering::Relaxed) - before)
}

/// Disturbances on every path: sine force, random torque, sensor noise, model mismatch.
const DISTURBED: &str = r#"
[disturbance.force]
kind = "sine"
amplitude = [0.1, 0.1, 0.05]
frequency_hz = 0.5
[disturbance.torque]
kind = "random"
amplitude = [0.001, 0.001, 0.0005]
seed = 7
[disturbance.noise]
pos = 0.001
vel = 0.001
angle = 0.0005
rate = 0.001
seed = 3
[disturbance.mismatch]
mass_scale = 1.05
inertia_scale = 0.95
"#;

#[test]
fn node_steps_do_not_allocate() {
    // The counter itself must work: a Vec allocates.
    let (_, n) = count(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1, "counting allocator does not count");

    let kinds: Vec<(ControllerKind, Option<FoMethod>)> = vec![
        (ControllerKind::Bc, None),
        (ControllerKind::Smc, None),
        (ControllerKind::Bsmc, None),
        (ControllerKind::Fobsmc, Some(FoMethod::Gl)),
        (ControllerKind::Fobsmc, Some(FoMethod::GlFull)),
        (ControllerKind::Fobsmc, Some(FoMethod::Oustaloup)),
        (ControllerKind::Pid, None),
        (ControllerKind::OpenLoop, None),
    ];
    let mut cases = 0;
    for airframe in ["paper", "hummingbird"] {
        for scenario in ["fixed-point", "spiral"] {
            for disturbed in [false, true] {
                for &(kind, method) in &kinds {
                    let ov = Overrides {
                        airframe: Some(airframe.into()),
                        controller: Some(kind),
                        scenario: Scenario::builtin(scenario),
                        duration_s: Some(2.0),
                        fo_method: method,
                        motor_speeds: (kind == ControllerKind::OpenLoop)
                            .then_some([1.0, 1.0, 1.0, 1.0]),
                        ..Default::default()
                    };
                    let file = disturbed.then_some(("disturbed.toml", DISTURBED));
                    let cfg = RunConfig::resolve(file, &ov).expect("valid configuration");
                    let mut plant = PlantNode::new(&cfg);
                    let mut ctrl = CtrlNode::new(&cfg);
                    let mut mixer = MixerNode::new(&cfg);
                    let mut last: Option<MotorCmd> = None;
                    let steps = cfg.sim.cycles();
                    let ((), n) = count(|| {
                        for _ in 0..steps {
                            let s = plant.step(last.as_ref());
                            let c = ctrl.step(&s).unwrap();
                            let m = mixer.step(s.header.tick, Some(&c), Some(&s));
                            last = Some(m);
                        }
                    });
                    let label = format!(
                        "{airframe} {scenario} {} {} disturbed={disturbed}",
                        kind.as_str(),
                        method.map_or("-", FoMethod::as_str)
                    );
                    assert_eq!(n, 0, "{label}: {n} allocations in {steps} cycles");
                    // The flight really ran (cycle 0 reports x_0, so the last state is x_{N-1})
                    // and stayed finite.
                    let s = plant.state_msg();
                    assert_eq!(s.header.tick as usize, steps - 1, "{label}");
                    assert!(s.pos.iter().all(|v| v.is_finite()), "{label}");
                    cases += 1;
                }
            }
        }
    }
    assert_eq!(cases, 2 * 2 * 2 * kinds.len());
}
