//! The bench's results: one [`Row`] per point, the summaries across points (the highest
//! rate under the miss limit, the 1 kHz point beside cyclictest) and the files they are
//! written to (`bench.csv`, `bench.json`).

use super::bridges::BridgeRow;
use super::Plan;
use crate::output;
use anyhow::Context;
use serde::Serialize;
use std::path::Path;

/// Nanoseconds in microseconds, the unit of every latency of a [`Row`].
pub fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

/// A point "meets the limit" with fewer misses than this, % of the worst process's cycles.
pub const MISS_LIMIT_PCT: f64 = 0.1;

/// One point of the bench (a row of the table, `bench.csv` and `bench.json`). Latencies in
/// microseconds; `None` (empty in CSV, null in JSON) where not measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Row {
    pub rate_hz: f64,
    pub scheduler: &'static str,
    pub load: &'static str,
    pub seconds: f64,
    /// Loop cycles planned, N = round(rate * seconds).
    pub cycles: u64,
    /// The policy the processes really obtained (read back by each; `mixed` if they differ).
    pub policy_obtained: Option<String>,
    /// Every process flew every cycle and ended normally.
    pub complete: bool,
    /// Why the rig run failed (or could not start).
    pub rig_error: Option<String>,
    pub wake_p50_us: Option<f64>,
    pub wake_p90_us: Option<f64>,
    pub wake_p99_us: Option<f64>,
    pub wake_p999_us: Option<f64>,
    pub wake_max_us: Option<f64>,
    /// Deadline misses summed over the three processes (a count; see miss_pct).
    pub deadline_misses: Option<u64>,
    pub plant_misses: Option<u64>,
    /// % of the plant's own planned cycles.
    pub plant_miss_pct: Option<f64>,
    pub ctrl_misses: Option<u64>,
    pub ctrl_miss_pct: Option<f64>,
    pub mixer_misses: Option<u64>,
    pub mixer_miss_pct: Option<f64>,
    /// The process with the largest miss fraction.
    pub worst_process: Option<&'static str>,
    pub worst_misses: Option<u64>,
    /// The worst process's misses, % of its own planned cycles.
    pub miss_pct: Option<f64>,
    pub overruns: Option<u64>,
    pub stale_inputs: Option<u64>,
    /// The three loops' own heap allocations in flight (after each one's first cycle;
    /// `None` if a process did not count them).
    pub allocations: Option<u64>,
    /// The three loops' allocations inside iceoryx2's publish.
    pub ipc_allocations: Option<u64>,
    /// The three loops' page faults in flight, minor and major.
    pub page_faults: Option<u64>,
    pub s2a_p50_us: Option<f64>,
    pub s2a_p99_us: Option<f64>,
    pub s2a_max_us: Option<f64>,
    pub rig_run_dir: Option<String>,
    pub ct_command: Option<String>,
    pub ct_interval_us: Option<u64>,
    pub ct_count: Option<u64>,
    pub ct_p50_us: Option<f64>,
    pub ct_p90_us: Option<f64>,
    pub ct_p99_us: Option<f64>,
    pub ct_p999_us: Option<f64>,
    pub ct_max_us: Option<f64>,
    pub ct_late: Option<u64>,
    pub ct_overflows: Option<u64>,
    /// Why cyclictest figures are missing.
    pub ct_note: Option<String>,
    pub probe_policy: Option<String>,
    pub probe_count: Option<u64>,
    pub probe_p50_us: Option<f64>,
    pub probe_p90_us: Option<f64>,
    pub probe_p99_us: Option<f64>,
    pub probe_p999_us: Option<f64>,
    pub probe_max_us: Option<f64>,
    pub probe_late: Option<u64>,
    pub probe_late_pct: Option<f64>,
    /// Why the probe figures are missing.
    pub probe_note: Option<String>,
    /// The worst process's miss fraction <= 2 x the probe's late fraction + 0.002.
    pub host_explains_misses: Option<bool>,
    /// The host verdict sentence (the one `rig run` prints).
    pub host_verdict: Option<String>,
    pub stress_command: Option<String>,
}

/// The highest rate with fewer than 0.1 % misses, per scheduler and load.
#[derive(Debug, Clone, Serialize)]
pub struct Highest {
    pub scheduler: &'static str,
    pub load: &'static str,
    /// None: no rate measured met the limit.
    pub rate_hz: Option<f64>,
}

/// 1 kHz, SCHED_FIFO, idle: the rig beside cyclictest (reported, never a failure).
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub rig_worst_process_misses: Option<u64>,
    pub ct_late: Option<u64>,
    /// rig misses <= cyclictest's late wake-ups.
    pub misses_within_ct_late: Option<bool>,
    pub rig_wake_p99_us: Option<f64>,
    pub ct_p99_us: Option<f64>,
    /// rig p99 / cyclictest p99.
    pub p99_ratio: Option<f64>,
    /// rig wake p99 <= 1.5 x cyclictest p99.
    pub p99_within_1_5x: Option<bool>,
    /// The host probe's wake-ups later than T/3, beside cyclictest's.
    pub probe_late: Option<u64>,
    pub probe_p99_us: Option<f64>,
}

/// The whole bench: `bench.json`, and what the text report renders.
#[derive(Debug, Serialize)]
pub struct BenchReport {
    pub schema_version: u32,
    pub run_dir: String,
    pub machine: serde_json::Value,
    pub rates_hz: Vec<f64>,
    pub seconds: f64,
    pub schedulers: Vec<&'static str>,
    pub loads: Vec<&'static str>,
    pub prio: u8,
    pub cyclictest: Option<String>,
    pub stress_ng: Option<String>,
    pub rows: Vec<Row>,
    pub highest_rate_under_0_1pct_misses: Vec<Highest>,
    pub fifo_1khz_idle_vs_cyclictest: Option<Comparison>,
    pub bridges: Vec<BridgeRow>,
    pub notes: Vec<String>,
}

/// The highest rate under the miss limit, per load and scheduler measured.
pub fn highest(rows: &[Row], plan: &Plan) -> Vec<Highest> {
    let mut v = Vec::new();
    for &l in &plan.loads {
        for &s in &plan.schedulers {
            let measured: Vec<&Row> = rows
                .iter()
                .filter(|r| r.scheduler == s.name() && r.load == l.name())
                .collect();
            if measured.is_empty() {
                continue;
            }
            let rate = measured
                .iter()
                .filter(|r| r.rig_error.is_none() && r.miss_pct.is_some_and(|m| m < MISS_LIMIT_PCT))
                .map(|r| r.rate_hz)
                .fold(None, |acc: Option<f64>, x| {
                    Some(acc.map_or(x, |a| a.max(x)))
                });
            v.push(Highest {
                scheduler: s.name(),
                load: l.name(),
                rate_hz: rate,
            });
        }
    }
    v
}

/// The 1 kHz SCHED_FIFO idle point beside cyclictest, if the bench measured it.
pub fn comparison(rows: &[Row]) -> Option<Comparison> {
    let r = rows
        .iter()
        .find(|r| r.rate_hz == 1000.0 && r.scheduler == "fifo" && r.load == "idle")?;
    let within = match (r.worst_misses, r.ct_late) {
        (Some(m), Some(l)) => Some(m <= l),
        _ => None,
    };
    let (ratio, p99_ok) = match (r.wake_p99_us, r.ct_p99_us) {
        (Some(a), Some(b)) => ((b > 0.0).then(|| a / b), Some(a <= 1.5 * b)),
        _ => (None, None),
    };
    Some(Comparison {
        rig_worst_process_misses: r.worst_misses,
        ct_late: r.ct_late,
        misses_within_ct_late: within,
        rig_wake_p99_us: r.wake_p99_us,
        ct_p99_us: r.ct_p99_us,
        p99_ratio: ratio,
        p99_within_1_5x: p99_ok,
        probe_late: r.probe_late,
        probe_p99_us: r.probe_p99_us,
    })
}

/// Writes `bench.csv` (the rows) and `bench.json` (the whole report) into `dir`.
pub fn write(dir: &Path, rep: &BenchReport) -> anyhow::Result<()> {
    write_csv(&dir.join("bench.csv"), &rep.rows)?;
    output::write_atomic(
        &dir.join("bench.json"),
        serde_json::to_string_pretty(rep)?.as_bytes(),
    )
}

fn write_csv(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut w =
            csv::Writer::from_path(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        for r in rows {
            w.serialize(r)
                .with_context(|| format!("writing {}", tmp.display()))?;
        }
        w.flush()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::bench::{Load, Sched};

    /// A measured point at `rate` under `sched`, idle, with `miss` % misses.
    pub(in crate::bench) fn row(rate: f64, sched: &'static str, miss: f64) -> Row {
        Row {
            rate_hz: rate,
            scheduler: sched,
            load: "idle",
            miss_pct: Some(miss),
            deadline_misses: Some(1),
            worst_misses: Some(1),
            wake_p99_us: Some(30.0),
            ct_p99_us: Some(25.0),
            ct_late: Some(0),
            ..Row::default()
        }
    }

    /// The plan of [`sample`]: 500, 1000 and 2000 Hz under fifo and other, idle.
    fn plan() -> Plan {
        Plan {
            rates: vec![500.0, 1000.0, 2000.0],
            seconds: 1.0,
            schedulers: vec![Sched::Fifo, Sched::Other],
            loads: vec![Load::Idle],
            prio: 80,
            stress_cpus: 2,
            stress_load: 50,
        }
    }

    /// A bench of four points: fifo meets the limit up to 1 kHz, other never.
    pub(in crate::bench) fn sample() -> BenchReport {
        let plan = plan();
        let rows = vec![
            row(500.0, "fifo", 0.0),
            row(1000.0, "fifo", 0.05),
            row(2000.0, "fifo", 0.5),
            row(500.0, "other", 1.0),
        ];
        BenchReport {
            schema_version: 1,
            run_dir: "x".into(),
            machine: serde_json::Value::Null,
            rates_hz: plan.rates.clone(),
            seconds: 1.0,
            schedulers: vec!["fifo"],
            loads: vec!["idle"],
            prio: 80,
            cyclictest: None,
            stress_ng: None,
            highest_rate_under_0_1pct_misses: highest(&rows, &plan),
            fifo_1khz_idle_vs_cyclictest: comparison(&rows),
            rows,
            bridges: vec![],
            notes: vec![],
        }
    }

    #[test]
    fn summaries() {
        let rep = sample();
        let h = &rep.highest_rate_under_0_1pct_misses;
        assert_eq!(h.len(), 2);
        assert_eq!((h[0].scheduler, h[0].rate_hz), ("fifo", Some(1000.0)));
        assert_eq!((h[1].scheduler, h[1].rate_hz), ("other", None));
        let c = rep.fifo_1khz_idle_vs_cyclictest.as_ref().unwrap();
        assert_eq!(c.misses_within_ct_late, Some(false));
        assert_eq!(c.p99_within_1_5x, Some(true));
        assert_eq!(c.p99_ratio, Some(1.2));
        let mut rows = rep.rows.clone();
        rows.retain(|r| r.rate_hz != 1000.0);
        assert!(comparison(&rows).is_none());
    }

    #[test]
    fn the_rows_go_to_bench_csv_and_the_report_to_bench_json() {
        let d = std::env::temp_dir().join(format!("quadrig-bench-report-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let rep = sample();
        write(&d, &rep).unwrap();
        let csv = std::fs::read_to_string(d.join("bench.csv")).unwrap();
        let mut lines = csv.lines();
        assert!(lines
            .next()
            .unwrap()
            .starts_with("rate_hz,scheduler,load,seconds,cycles,"));
        assert_eq!(lines.count(), 4);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("bench.json")).unwrap()).unwrap();
        assert_eq!(json["rows"].as_array().unwrap().len(), 4);
        assert_eq!(
            json["highest_rate_under_0_1pct_misses"][0]["rate_hz"],
            1000.0
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
