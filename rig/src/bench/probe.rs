//! The host probe of one bench point: a plain loop of the rig's policy and priority on the
//! rig's CPU, for as many cycles as the rig flew, measured after it; and the host verdict
//! (the sentence `rig run` prints) that judges the rig's worst process against it.

use super::report::{us, Row};
use super::{Plan, Sched};
use crate::run::{self, ProcMisses};
use quadrig_runtime::probe::{ProbeConfig, ProbeResult};
use quadrig_runtime::sched::Policy;

/// The probe of a point at `rate` under `sched`: `cycles` wake-ups (at least one) on `cpu`,
/// late from the slot T/3 on, at the bench's priority; SCHED_OTHER points probe under
/// SCHED_OTHER.
pub fn config(
    plan: &Plan,
    rate: f64,
    sched: Sched,
    cycles: u64,
    cpu: Option<usize>,
) -> ProbeConfig {
    let period_ns = (1e9 / rate).round() as u64;
    let mut cfg = ProbeConfig::for_rig(rate, plan.seconds, cpu);
    cfg.period_ns = period_ns;
    cfg.cycles = cycles.max(1);
    cfg.late_ns = period_ns / 3;
    cfg.sched.priority = plan.prio;
    if sched == Sched::Other {
        cfg.sched.policy = Policy::Other;
    }
    cfg
}

/// Fills the probe columns of `row`, and the host verdict on the rig's `worst` process
/// where the rig flew.
pub fn fill(row: &mut Row, p: &ProbeResult, worst: Option<&ProcMisses>) {
    row.probe_policy = Some(p.policy.clone());
    row.probe_count = Some(p.wake_ns.count);
    row.probe_p50_us = Some(us(p.wake_ns.p50));
    row.probe_p90_us = Some(us(p.wake_ns.p90));
    row.probe_p99_us = Some(us(p.wake_ns.p99));
    row.probe_p999_us = Some(us(p.wake_ns.p999));
    row.probe_max_us = Some(us(p.wake_ns.max));
    row.probe_late = Some(p.late);
    row.probe_late_pct = Some(100.0 * p.late_fraction);
    if let Some(w) = worst {
        row.host_explains_misses = Some(run::host::host_explains(w.fraction, p.late_fraction));
        row.host_verdict = Some(run::host_verdict(p, p.late_fraction, w));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::Load;
    use quadrig_runtime::timing::Summary;

    fn plan() -> Plan {
        Plan {
            rates: vec![1000.0],
            seconds: 2.0,
            schedulers: vec![Sched::Fifo],
            loads: vec![Load::Idle],
            prio: 70,
            stress_cpus: 2,
            stress_load: 50,
        }
    }

    #[test]
    fn the_probe_of_a_point_takes_its_rate_cycles_slot_priority_and_policy() {
        let c = config(&plan(), 3000.0, Sched::Fifo, 6000, Some(1));
        assert_eq!(c.period_ns, 333_333);
        assert_eq!(c.late_ns, 111_111);
        assert_eq!(c.cycles, 6000);
        assert_eq!(c.sched.priority, 70);
        assert_eq!(c.sched.policy, Policy::Fifo);
        assert_eq!(c.sched.cpu, Some(1));
        let c = config(&plan(), 1000.0, Sched::Other, 0, None);
        assert_eq!((c.cycles, c.sched.policy), (1, Policy::Other));
    }

    #[test]
    fn the_probe_columns_and_the_host_verdict_fill_in() {
        let p = ProbeResult {
            wake_ns: Summary {
                p50: 4_000,
                p90: 6_000,
                p99: 12_500,
                p999: 40_000,
                max: 900_000,
                mean: 4_500.0,
                count: 2000,
            },
            late: 2,
            late_fraction: 0.001,
            late_ns: 333_333,
            period_ns: 1_000_000,
            policy: "SCHED_FIFO".into(),
            cpu: Some(1),
        };
        let mut row = Row::default();
        fill(&mut row, &p, None);
        assert_eq!(row.probe_p99_us, Some(12.5));
        assert_eq!(row.probe_max_us, Some(900.0));
        assert_eq!(row.probe_late_pct, Some(0.1));
        assert_eq!(row.probe_policy.as_deref(), Some("SCHED_FIFO"));
        assert_eq!(
            (row.host_explains_misses, row.host_verdict.as_ref()),
            (None, None)
        );
        let worst = ProcMisses {
            process: "ctrl",
            misses: 50,
            cycles: 2000,
            fraction: 0.025,
        };
        fill(&mut row, &p, Some(&worst));
        assert_eq!(
            row.host_explains_misses,
            Some(false),
            "2.5 % > 2 x 0.1 % + 0.2 %"
        );
        let v = row.host_verdict.unwrap();
        assert!(
            v.contains("worst process (ctrl)") && v.contains("more than the host explains"),
            "{v}"
        );
    }
}
