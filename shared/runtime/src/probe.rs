//! The host probe: a cyclictest-like measure of how late this machine wakes a plain
//! real-time loop, built from the workspace so it needs no system package.
//!
//! One thread, pinned where asked and in SCHED_FIFO where allowed (the same [`sched::apply`]
//! the rig's processes use), sleeps to absolute deadlines `t0 + i T` and records how late
//! each wake-up was in an HDR histogram. It does no work in its loop, so whatever lateness
//! it sees is the host's (hypervisor, other load, interrupts), not the rig's. The rig's
//! timing is judged against it: measured in the same run, on the same CPU. Beside a flight
//! ([`spawn`]) it runs above the rig's priorities with its grid between their phases, so
//! it sees the host's stalls as they happen and costs the rig one short preemption at most.

use crate::clock::{now_ns, sleep_until};
use crate::sched::{self, Policy, SchedRequest};
use crate::timing::{Hist, HistCreateError, Summary};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProbeConfig {
    /// Wake-up period, ns (the rig's period). 10 us ..= 1 s.
    pub period_ns: u64,
    /// Number of wake-ups. At least 1.
    pub cycles: u64,
    /// A wake-up this late or later counts as late, ns (the rig's slot, T/3).
    pub late_ns: u64,
    /// Scheduling of the probe thread (policy, priority, CPU).
    pub sched: SchedRequest,
    /// The first deadline, CLOCK_MONOTONIC ns (None: four periods after the start). A
    /// probe beside a flight puts its grid between the processes' phases.
    pub first_deadline_ns: Option<u64>,
}

impl ProbeConfig {
    /// A probe of `seconds` at `rate_hz` in SCHED_FIFO 80 on `cpu`, late after a third of
    /// the period: the rig's own defaults.
    pub fn for_rig(rate_hz: f64, seconds: f64, cpu: Option<usize>) -> Self {
        let period_ns = (1e9 / rate_hz).round() as u64;
        ProbeConfig {
            period_ns,
            cycles: ((seconds * rate_hz).round() as u64).max(1),
            late_ns: period_ns / 3,
            sched: SchedRequest {
                policy: Policy::Fifo,
                priority: 80,
                cpu,
                lock_memory: false,
            },
            first_deadline_ns: None,
        }
    }
}

/// Why the probe could not run.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// A field is outside its range.
    #[error("probe {field} = {value} is outside {range}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// Its value.
        value: u64,
        /// The allowed range.
        range: &'static str,
    },
    /// The histogram could not be created.
    #[error(transparent)]
    Hist(#[from] HistCreateError),
    /// The probe thread could not be started.
    #[error("probe thread could not be started: {0}")]
    Spawn(std::io::Error),
    /// The probe thread panicked.
    #[error("probe thread panicked")]
    Panicked,
}

/// What the probe measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    /// Wake-up latency (how late each wake-up was), ns.
    pub wake_ns: Summary,
    /// Wake-ups at least `late_ns` late.
    pub late: u64,
    /// `late / wake_ns.count` (0 when nothing was measured).
    pub late_fraction: f64,
    /// The lateness threshold, ns.
    pub late_ns: u64,
    /// The period, ns.
    pub period_ns: u64,
    /// The policy the probe thread really ran under (`SCHED_FIFO`, `SCHED_OTHER`).
    pub policy: String,
    /// The CPU it was pinned to, if pinned.
    pub cpu: Option<usize>,
}

impl ProbeResult {
    /// Pools two probes of the same period and threshold (before and after a flight):
    /// counts add, percentiles and max take the worse of the two.
    pub fn worse(&self, other: &ProbeResult) -> ProbeResult {
        let (a, b) = (&self.wake_ns, &other.wake_ns);
        let count = a.count + b.count;
        let late = self.late + other.late;
        let mean = if count == 0 {
            0.0
        } else {
            (a.mean * a.count as f64 + b.mean * b.count as f64) / count as f64
        };
        ProbeResult {
            wake_ns: Summary {
                p50: a.p50.max(b.p50),
                p90: a.p90.max(b.p90),
                p99: a.p99.max(b.p99),
                p999: a.p999.max(b.p999),
                max: a.max.max(b.max),
                mean,
                count,
            },
            late,
            late_fraction: fraction(late, count),
            late_ns: self.late_ns,
            period_ns: self.period_ns,
            policy: self.policy.clone(),
            cpu: self.cpu,
        }
    }
}

/// `n / of`, 0 when `of` is 0.
pub fn fraction(n: u64, of: u64) -> f64 {
    if of == 0 {
        0.0
    } else {
        n as f64 / of as f64
    }
}

/// A probe running on its own thread ([`spawn`]).
#[derive(Debug)]
pub struct RunningProbe {
    handle: std::thread::JoinHandle<Result<ProbeResult, ProbeError>>,
    stop: Arc<AtomicBool>,
}

impl RunningProbe {
    /// Waits until the probe has measured all its cycles.
    pub fn wait(self) -> Result<ProbeResult, ProbeError> {
        self.handle.join().map_err(|_| ProbeError::Panicked)?
    }

    /// Stops the probe at its next wake-up and returns what it measured so far.
    pub fn finish(self) -> Result<ProbeResult, ProbeError> {
        self.stop.store(true, Ordering::Relaxed);
        self.wait()
    }
}

/// Runs the probe on its own thread and waits for it (about `cycles x period`). The caller's
/// thread keeps its own scheduling.
pub fn run(cfg: &ProbeConfig) -> Result<ProbeResult, ProbeError> {
    spawn(cfg)?.wait()
}

/// Starts the probe on its own thread: it measures up to `cycles` wake-ups, or until
/// [`RunningProbe::finish`]. The caller's thread keeps its own scheduling.
pub fn spawn(cfg: &ProbeConfig) -> Result<RunningProbe, ProbeError> {
    if !(10_000..=1_000_000_000).contains(&cfg.period_ns) {
        return Err(ProbeError::Invalid {
            field: "period_ns",
            value: cfg.period_ns,
            range: "10000..=1000000000 (100 kHz .. 1 Hz)",
        });
    }
    if !(1..=100_000_000).contains(&cfg.cycles) {
        return Err(ProbeError::Invalid {
            field: "cycles",
            value: cfg.cycles,
            range: "1..=100000000",
        });
    }
    let mut hist = Hist::new()?;
    let cfg = *cfg;
    let stop = Arc::new(AtomicBool::new(false));
    let stopped = Arc::clone(&stop);
    let handle = std::thread::Builder::new()
        .name("host-probe".into())
        .spawn(move || {
            let report = sched::apply(&cfg.sched);
            let mut late = 0u64;
            // Start a few periods out, so the first deadline is not already past.
            let t0 = cfg
                .first_deadline_ns
                .unwrap_or_else(|| now_ns() + 4 * cfg.period_ns);
            let mut i = 0u64;
            while i < cfg.cycles && !stopped.load(Ordering::Relaxed) {
                let deadline = t0 + i * cfg.period_ns;
                sleep_until(deadline);
                let now = now_ns();
                if now < deadline {
                    // EINTR before the deadline: sleep again, this is no wake-up.
                    continue;
                }
                let lateness = now - deadline;
                hist.record(lateness.max(1));
                if lateness >= cfg.late_ns {
                    late += 1;
                }
                i += 1;
            }
            let wake_ns = hist.summary();
            Ok(ProbeResult {
                late_fraction: fraction(late, wake_ns.count),
                wake_ns,
                late,
                late_ns: cfg.late_ns,
                period_ns: cfg.period_ns,
                policy: report.policy,
                cpu: report.cpu,
            })
        })
        .map_err(ProbeError::Spawn)?;
    Ok(RunningProbe { handle, stop })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_every_wakeup_and_refuses_bad_periods() {
        let cfg = ProbeConfig::for_rig(1000.0, 0.05, None);
        let r = run(&cfg).expect("probe");
        assert_eq!(r.wake_ns.count, 50);
        assert!(r.late <= 50);
        assert!(r.wake_ns.p50 <= r.wake_ns.max);
        let bad = ProbeConfig {
            period_ns: 5,
            ..cfg
        };
        let e = run(&bad).unwrap_err().to_string();
        assert!(e.contains("period_ns") && e.contains("10000"), "{e}");
    }

    #[test]
    fn a_spawned_probe_stops_when_asked() {
        let mut cfg = ProbeConfig::for_rig(1000.0, 100.0, None);
        cfg.first_deadline_ns = Some(now_ns() + 1_000_000);
        let p = spawn(&cfg).expect("probe");
        std::thread::sleep(std::time::Duration::from_millis(30));
        let r = p.finish().expect("finish");
        assert!(r.wake_ns.count >= 5 && r.wake_ns.count < 100_000, "{r:?}");
    }

    #[test]
    fn pooling_adds_counts_and_keeps_the_worse_tail() {
        let mk = |p99, late, count| ProbeResult {
            wake_ns: Summary {
                p99,
                max: p99 * 2,
                count,
                ..Summary::default()
            },
            late,
            late_fraction: fraction(late, count),
            late_ns: 333_333,
            period_ns: 1_000_000,
            policy: "SCHED_FIFO".into(),
            cpu: Some(1),
        };
        let p = mk(10, 1, 100).worse(&mk(50, 3, 300));
        assert_eq!(p.wake_ns.count, 400);
        assert_eq!(p.late, 4);
        assert_eq!(p.wake_ns.p99, 50);
        assert_eq!(p.wake_ns.max, 100);
        assert!((p.late_fraction - 0.01).abs() < 1e-12);
    }
}
