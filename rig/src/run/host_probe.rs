//! The host probe around a flight ([`quadrig_runtime::probe`]): a window just before the
//! processes start, one beside the flight, one just after they stop, all under the same
//! keep-awake threads as the flight. What they measured goes to [`super::host::HostReport`].

use quadrig_runtime::probe::{self, ProbeConfig, ProbeResult, RunningProbe};
use quadrig_runtime::sched::{KeepAwake, Policy};
use quadrig_runtime::signals::termination_requested;

/// The three windows: before, beside (None if it could not run) and after the flight.
pub(super) type Windows = (ProbeResult, Option<ProbeResult>, ProbeResult);

/// The probe window of a run: on `cpu`, at the run's period (`schedule_ns`: period and
/// phases, ns), late after its shortest slot (T/3 with the default phases), with the
/// plant's policy and priority.
pub(super) fn window(
    rate_hz: f64,
    seconds: f64,
    cpu: Option<usize>,
    schedule_ns: [u64; 3],
    fifo: bool,
    priority: u8,
) -> ProbeConfig {
    let [period_ns, phase_c, phase_m] = schedule_ns;
    let mut p = ProbeConfig::for_rig(rate_hz, seconds, cpu);
    p.period_ns = period_ns;
    p.late_ns = phase_c.min(phase_m - phase_c).min(period_ns - phase_m);
    p.sched.policy = if fifo { Policy::Fifo } else { Policy::Other };
    p.sched.priority = priority;
    p
}

/// The probe of one run and the keep-awake threads on the rig's CPUs.
pub(super) struct HostProbes {
    /// The window (None: no probe).
    cfg: Option<ProbeConfig>,
    keep_awake: Option<KeepAwake>,
    /// The CPUs kept awake (empty when none are).
    pub keep_awake_cpus: Vec<usize>,
    before: Option<ProbeResult>,
    beside: Option<RunningProbe>,
    during: Option<ProbeResult>,
}

impl HostProbes {
    /// Keeps `cpus` awake (when `keep_awake`) from now to [`HostProbes::after`], and runs
    /// the window before the flight (before the processes start, so that nothing of the
    /// rig runs beside it and no process waits for START meanwhile).
    pub fn before(cfg: Option<ProbeConfig>, keep_awake: bool, cpus: &[usize]) -> Self {
        let keep_awake = if keep_awake {
            match KeepAwake::start(cpus) {
                Ok(k) => Some(k),
                Err(e) => {
                    eprintln!("rig run: warning: {e}; CPUs may halt between ticks");
                    None
                }
            }
        } else {
            None
        };
        let keep_awake_cpus = if keep_awake.is_some() {
            cpus.to_vec()
        } else {
            Vec::new()
        };
        let before = run(cfg.as_ref(), "before");
        HostProbes {
            cfg,
            keep_awake,
            keep_awake_cpus,
            before,
            beside: None,
            during: None,
        }
    }

    /// Starts the probe beside the flight: `cycles` wake-ups from `first_deadline_ns`, one
    /// priority above the rig's highest of `prio` (so it measures the host, not the rig's
    /// work).
    pub fn beside(&mut self, cycles: u64, first_deadline_ns: u64, prio: &[Option<u8>; 3]) {
        let Some(p) = &self.cfg else {
            return;
        };
        let mut d = *p;
        d.cycles = cycles;
        d.first_deadline_ns = Some(first_deadline_ns);
        d.sched.priority = prio
            .iter()
            .flatten()
            .copied()
            .max()
            .unwrap_or(80)
            .saturating_add(1)
            .min(99);
        self.beside = probe::spawn(&d)
            .map_err(|e| {
                eprintln!("rig run: warning: the host probe during the flight did not run: {e}")
            })
            .ok();
    }

    /// Stops the probe beside the flight, keeping what it measured.
    pub fn stop_beside(&mut self) {
        self.during = self.beside.take().and_then(|d| {
            d.finish()
                .map_err(|e| {
                    eprintln!("rig run: warning: the host probe during the flight failed: {e}")
                })
                .ok()
        });
    }

    /// Runs the window after the flight (unless the launcher was told to stop, or the
    /// window before did not run), then lets the CPUs idle again.
    pub fn after(self) -> Option<Windows> {
        let windows = match self.before {
            Some(b) if !termination_requested() => {
                run(self.cfg.as_ref(), "after").map(|after| (b, self.during, after))
            }
            _ => None,
        };
        drop(self.keep_awake);
        windows
    }
}

/// One probe window (None when off or when it could not run, with a warning).
fn run(cfg: Option<&ProbeConfig>, when: &str) -> Option<ProbeResult> {
    let cfg = cfg?;
    match probe::run(cfg) {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!("rig run: warning: the host probe {when} the flight did not run: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_is_late_after_the_shortest_slot() {
        let p = window(
            1000.0,
            1.0,
            Some(1),
            [1_000_000, 300_000, 800_000],
            true,
            80,
        );
        assert_eq!(p.period_ns, 1_000_000);
        assert_eq!(p.late_ns, 200_000);
        assert_eq!(p.sched.policy, Policy::Fifo);
        assert_eq!(p.sched.priority, 80);
        assert_eq!(p.sched.cpu, Some(1));
        let q = window(1000.0, 1.0, None, [1_000_000, 333_333, 666_667], false, 70);
        assert_eq!(q.late_ns, 333_333);
        assert_eq!(q.sched.policy, Policy::Other);
    }
}
