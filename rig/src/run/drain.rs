//! During the flight: the three processes' cycle rings read out on a thread of the
//! launcher (normal priority, off the rig's CPUs), merged by cycle as they complete, and
//! handed on at once: to the recording (`flight.mcap`, chunk by chunk), the metrics, the
//! sensor-to-actuator histogram, the timing summaries a killed process could not write,
//! the plots' rows (every `N / PLOT_ROWS`-th) and, with `--csv`, the CSV logs. Nothing it
//! holds grows with the flight's length: the rings' backlog, two recording blocks, the
//! closing chunk's summary.
//!
//! The processes never wait for it: a ring that wraps over cycles not yet read counts them
//! lost (the report names how many and where). `QUADRIG_DRAIN_STALL=AT_MS:FOR_MS` (a test
//! hook) stalls the thread once, `FOR_MS` after `AT_MS`.

use super::logs::{cycle_file_name, LogsReport, ProcLog};
use super::merge::{Merger, CYCLE_TIMING_HEADER};
use crate::cli::RecordingOptions;
use crate::report::plot::LogBins;
use anyhow::Context;
use quadrig::config::RunConfig;
use quadrig::sim::Evaluator;
use quadrig::telemetry::TelemetryRow;
use quadrig_msg::{ControlCmd, CycleRecord, MotorCmd, PlantState, Topic};
use quadrig_runtime::cycle_file::{run_id, Drained, RingReader};
use quadrig_runtime::log::LogWriter;
use quadrig_runtime::shell::{Rebuilder, Rebuilt};
use quadrig_runtime::Role;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often the thread reads the rings.
const PERIOD: Duration = Duration::from_millis(10);
/// Rows kept for the plots, about.
pub const PLOT_ROWS: u64 = 20_000;
/// The test hook's environment variable.
pub const STALL_ENV: &str = "QUADRIG_DRAIN_STALL";

/// What the drain thread did (`drain` in `timing.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DrainStats {
    /// Passes over the rings.
    pub passes: u64,
    /// CPU time of the thread (user + system), ns.
    pub cpu_ns: u64,
    /// Wall time from its start to its end, ns.
    pub wall_ns: u64,
    /// The most cycles one ring held unread at a pass (its backlog), and the ring's slots.
    pub max_backlog: u64,
    /// Slots of each ring.
    pub ring_slots: u64,
    /// Cycles lost from the record, all rings (overwritten before they were read).
    pub lost: u64,
    /// The stall injected (`QUADRIG_DRAIN_STALL`), ms (0: none).
    pub stalled_ms: u64,
    /// The launcher's peak resident set size when the drain ended, KiB.
    #[serde(default)]
    pub launcher_max_rss_kib: u64,
}

/// One process's ring as the thread reads it.
struct Lane<M> {
    role: Role,
    path: PathBuf,
    flight: (u64, u64),
    reader: Option<RingReader<M>>,
    /// Why it could not be opened (the last reason).
    why: Option<String>,
    /// The cycles read and not merged yet, from `base` on.
    queue: VecDeque<Drained<M>>,
    base: u64,
    rebuild: Rebuilder<M>,
    csv: Option<LogWriter<M>>,
    /// Wake-up latency (catch-ups apart) and work time, in the latency plot's bins.
    wake: LogBins,
    exec: LogBins,
}

impl<M: Topic> Lane<M> {
    fn new(
        cycles: &Path,
        dir: &Path,
        role: Role,
        flight: (u64, u64),
        csv: bool,
    ) -> anyhow::Result<Self> {
        let path = cycles.join(cycle_file_name(role));
        let csv = csv
            .then(|| LogWriter::create(&dir.join(format!("{}.csv", role.name()))))
            .transpose()?;
        Ok(Lane {
            role,
            path,
            flight,
            reader: None,
            why: None,
            queue: VecDeque::new(),
            base: 0,
            rebuild: Rebuilder::new()?,
            csv,
            wake: LogBins::default(),
            exec: LogBins::default(),
        })
    }

    /// The next cycle not read yet.
    fn frontier(&self) -> u64 {
        self.base + self.queue.len() as u64
    }

    /// Reads what the ring holds, opening it first if need be; returns the backlog read.
    fn poll(&mut self) -> anyhow::Result<u64> {
        if self.reader.is_none() {
            match RingReader::<M>::open(&self.path, 0) {
                Ok(r) => {
                    let i = r.info();
                    if (i.config_hash, i.run_id) == self.flight {
                        self.reader = Some(r);
                        self.why = None;
                    } else {
                        self.why = Some(format!(
                            "{} is of another flight (configuration {:016x}, run id {:016x})",
                            self.path.display(),
                            i.config_hash,
                            i.run_id
                        ));
                    }
                }
                Err(e) => self.why = Some(format!("{e:#}")),
            }
        }
        let Some(r) = self.reader.as_mut() else {
            return Ok(0);
        };
        let (queue, rebuild, csv) = (&mut self.queue, &mut self.rebuild, &mut self.csv);
        let (wake, exec) = (&mut self.wake, &mut self.exec);
        let mut failed = None;
        let n = r.drain(u64::MAX, &mut |k, d| {
            if let Drained::Record(rec) = &d {
                rebuild.push(k, rec);
                if rec.flags & quadrig_msg::flags::CATCH_UP == 0 {
                    wake.record(rec.wake_ns.saturating_sub(rec.deadline_ns));
                }
                exec.record(rec.end_ns.saturating_sub(rec.wake_ns));
            }
            if let Some(w) = csv.as_mut() {
                let rec = match &d {
                    Drained::Record(rec) => *rec,
                    _ => CycleRecord::default(),
                };
                if let Err(e) = w.record(k, &rec) {
                    failed.get_or_insert(e);
                }
            }
            queue.push_back(d);
        })?;
        if let Some(e) = failed {
            return Err(e).with_context(|| format!("writing {}.csv", self.role.name()));
        }
        Ok(n)
    }

    /// Cycle `k`'s record, if this ring gave one (cycles before `k` are dropped). With
    /// `force`, a cycle not read yet is given up (None), and dropped when it comes.
    fn take(&mut self, k: u64, force: bool) -> Option<Option<CycleRecord<M>>> {
        while self.base < k && !self.queue.is_empty() {
            self.queue.pop_front();
            self.base += 1;
        }
        if k < self.base {
            return Some(None);
        }
        match self.queue.pop_front() {
            Some(d) => {
                self.base += 1;
                Some(match d {
                    Drained::Record(r) => Some(r),
                    _ => None,
                })
            }
            None if force => {
                self.base = k + 1;
                Some(None)
            }
            None => None,
        }
    }

    /// Drops every cycle read.
    fn skip_all(&mut self) {
        self.base += self.queue.len() as u64;
        self.queue.clear();
    }

    /// Its latency plot's series: wake-up and work time.
    fn bins(&self) -> [(String, LogBins); 2] {
        let n = self.role.name();
        [
            (format!("{n} wake-up"), self.wake.clone()),
            (format!("{n} work"), self.exec.clone()),
        ]
    }

    /// Where its log ends, and its rebuilt timing summary.
    fn finish(self) -> anyhow::Result<(Option<ProcLog>, Option<Rebuilt>, Option<String>)> {
        if let Some(w) = self.csv {
            w.finish()
                .with_context(|| format!("writing {}.csv", self.role.name()))?;
        }
        Ok(match self.reader {
            Some(r) => {
                let end = r.end();
                let rebuilt = self.rebuild.finish(r.info(), &end);
                (
                    Some(ProcLog {
                        file: cycle_file_name(self.role),
                        recovered: false,
                        end,
                    }),
                    Some(rebuilt),
                    None,
                )
            }
            None => (None, None, self.why),
        })
    }
}

/// What the drain gives the report, the flight over.
pub(super) struct Recording {
    /// The recording, every row in it; [`quadrig_mcap::Streamer::finish_run`] closes it.
    pub streamer: quadrig_mcap::Streamer,
    /// The metrics of the rows.
    pub evaluator: Evaluator,
    /// x_N, or the state the flight stopped at.
    pub final_state: PlantState,
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator: quadrig_runtime::timing::Hist,
    /// Where each log ends.
    pub logs: LogsReport,
    /// Each process's timing summary rebuilt from its records (for one that wrote none).
    pub rebuilt: [Option<Rebuilt>; 3],
    /// Why a process's ring could not be read.
    pub unread: Vec<String>,
    /// The rows kept for the plots.
    pub plot_rows: Vec<TelemetryRow>,
    /// The failsafe's entries and exits (from the mixer's own records).
    pub failsafe: Vec<quadrig::failsafe::FailsafeEvent>,
    /// What the thread did.
    pub stats: DrainStats,
    /// The latency plot's series: each process's wake-up and work time, the loop's
    /// sensor-to-actuator latency.
    pub latency: Vec<(String, LogBins)>,
}

/// The state of the thread.
struct Drainer {
    cfg: RunConfig,
    plant: Lane<PlantState>,
    ctrl: Lane<ControlCmd>,
    mixer: Lane<MotorCmd>,
    merger: Merger,
    streamer: quadrig_mcap::Streamer,
    evaluator: Evaluator,
    plot_every: u64,
    plot_rows: Vec<TelemetryRow>,
    /// The mixer's own failsafe flags where they change.
    failsafe_flags: Vec<(u64, u32)>,
    telemetry_csv: Option<crate::output::TelemetryCsv>,
    timing_csv: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    stats: DrainStats,
}

/// A CSV being written beside its final name.
fn csv_file(
    dir: &Path,
    name: &str,
    header: &str,
) -> anyhow::Result<(PathBuf, std::io::BufWriter<std::fs::File>)> {
    let path = dir.join(name);
    let tmp = path.with_extension("csv.tmp");
    let f = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{header}")?;
    Ok((path, w))
}

fn csv_done(c: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>) -> anyhow::Result<()> {
    if let Some((path, mut w)) = c {
        w.flush()?;
        drop(w);
        std::fs::rename(path.with_extension("csv.tmp"), &path)
            .with_context(|| format!("renaming to {}", path.display()))?;
    }
    Ok(())
}

/// `wake - deadline` and `end - wake` of a record, or two empty cells.
fn wake_exec<M>(r: Option<&CycleRecord<M>>) -> (String, String) {
    match r.filter(|r| r.is_present()) {
        Some(r) => (
            (r.wake_ns as i64 - r.deadline_ns as i64).to_string(),
            r.end_ns.saturating_sub(r.wake_ns).to_string(),
        ),
        None => (String::new(), String::new()),
    }
}

impl Drainer {
    /// Merges every cycle the three rings allow: one that each has read (or, with
    /// `last`, the flight over, every cycle left; or one a ring's slots behind the plant,
    /// which that ring can no longer give).
    fn merge(&mut self, last: bool) -> anyhow::Result<()> {
        let cap = self.stats.ring_slots;
        while !self.merger.done() {
            let k = self.merger.next_cycle();
            if !last && self.plant.frontier() <= k {
                return Ok(());
            }
            // The stages' cycle k: wait for it until the flight is over or the plant is a
            // ring ahead (a stage that far behind can no longer give it).
            let behind = self.plant.frontier().saturating_sub(k) > cap;
            if !(last || behind) && (self.ctrl.frontier() <= k || self.mixer.frontier() <= k) {
                return Ok(());
            }
            let Some(p) = self.plant.take(k, last) else {
                return Ok(());
            };
            let c = self.ctrl.take(k, true).flatten();
            let m = self.mixer.take(k, true).flatten();
            if let Some(m) = m.as_ref().filter(|m| m.is_present()) {
                let f = m.msg.flags;
                if self.failsafe_flags.last().is_none_or(|l| l.1 != f)
                    && self.failsafe_flags.len() < 65_536
                {
                    self.failsafe_flags.push((k, f));
                }
            }
            let Some(row) = self.merger.cycle(p.as_ref(), c.as_ref(), m.as_ref()) else {
                continue;
            };
            let pr = p.unwrap_or_default();
            self.streamer
                .push_run(&row, &pr, &c.unwrap_or_default(), &m.unwrap_or_default());
            self.evaluator.push(&row);
            if row.tick.is_multiple_of(self.plot_every) {
                self.plot_rows.push(row);
            }
            if let Some(w) = self.telemetry_csv.as_mut() {
                w.row(&row)?;
            }
            if let Some((_, w)) = self.timing_csv.as_mut() {
                let (pw, pe) = wake_exec(Some(&pr));
                let (cw, ce) = wake_exec(c.as_ref());
                let (mw, me) = wake_exec(m.as_ref());
                writeln!(
                    w,
                    "{},{},{pw},{pe},{cw},{ce},{mw},{me}",
                    row.tick, row.flags
                )?;
            }
        }
        Ok(())
    }

    /// One pass: every ring read, then merged.
    fn pass(&mut self, last: bool) -> anyhow::Result<()> {
        let before = [
            self.plant.frontier(),
            self.ctrl.frontier(),
            self.mixer.frontier(),
        ];
        self.plant.poll()?;
        self.ctrl.poll()?;
        self.mixer.poll()?;
        let after = [
            self.plant.frontier(),
            self.ctrl.frontier(),
            self.mixer.frontier(),
        ];
        let backlog = before
            .iter()
            .zip(after)
            .map(|(a, b)| b - a)
            .max()
            .unwrap_or(0);
        self.stats.max_backlog = self.stats.max_backlog.max(backlog);
        self.stats.passes += 1;
        self.merge(last)?;
        // Past the rows, what the rings still give only feeds the logs and the rebuilt
        // summaries: nothing is kept for merging.
        if self.merger.done() {
            self.plant.skip_all();
            self.ctrl.skip_all();
            self.mixer.skip_all();
        }
        Ok(())
    }
}

/// The drain thread, running.
pub(super) struct Drain {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<Recording>>>,
}

/// `AT_MS:FOR_MS` of the test hook.
fn stall_hook() -> Option<(Duration, Duration)> {
    let v = std::env::var(STALL_ENV).ok()?;
    let (a, b) = v.split_once(':')?;
    Some((
        Duration::from_millis(a.trim().parse().ok()?),
        Duration::from_millis(b.trim().parse().ok()?),
    ))
}

/// The drain's nice value: a tenth of a normal process's CPU share when they contend
/// (CFS weight 110 against 1024), ample for its 1 % of a core at 1 kHz.
const DRAIN_NICE: i32 = 10;

/// Sets the calling thread's nice value (Linux: per thread, inherited by the threads it
/// starts); a failure leaves it as it was.
fn lower_priority(nice: i32) {
    // SAFETY: gettid and setpriority on the calling thread only.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice);
    }
}

/// CPU time of the calling thread, ns.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec for the kernel to fill.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Drain {
    /// Starts draining the rings of the flight of `cfg` (service prefix `prefix`) in
    /// `cycles`, off the CPUs in `avoid`, into the run directory `dir`; the recording is
    /// made as `rec` says.
    pub fn start(
        cycles: &Path,
        dir: &Path,
        cfg: &RunConfig,
        prefix: &str,
        rec: &RecordingOptions,
        avoid: &[usize],
    ) -> anyhow::Result<Self> {
        let (cycles, dir, cfg, prefix, rec) = (
            cycles.to_path_buf(),
            dir.to_path_buf(),
            cfg.clone(),
            prefix.to_string(),
            rec.clone(),
        );
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let avoid = avoid.to_vec();
        let stall = stall_hook();
        let (ready_tx, ready) = std::sync::mpsc::channel::<Result<(), String>>();
        let thread = std::thread::Builder::new().name("drain".into()).spawn(
            move || -> anyhow::Result<Recording> {
                // Off the rig's CPUs, and below every normal process in CPU share (nice
                // +10), first: the recording's threads, started below, inherit both. A far
                // end on the same CPUs (a simulator of SCHED_OTHER) then runs before the
                // recording, which has seconds of slack in the rings.
                crate::live::keep_off(&avoid);
                lower_priority(DRAIN_NICE);
                let flight = (cfg.hash(), run_id(&prefix));
                let n = cfg.sim.cycles() as u64;
                let csv = rec.csv;
                let (cycles, dir) = (cycles.as_path(), dir.as_path());
                let made = (|| -> anyhow::Result<Drainer> {
                    Ok(Drainer {
                        cfg: cfg.clone(),
                        plant: Lane::new(cycles, dir, Role::Plant, flight, csv)?,
                        ctrl: Lane::new(cycles, dir, Role::Ctrl, flight, csv)?,
                        mixer: Lane::new(cycles, dir, Role::Mixer, flight, csv)?,
                        merger: Merger::new(&cfg)?,
                        streamer: quadrig_mcap::Streamer::start_run(dir, &cfg, rec.compression)?,
                        evaluator: Evaluator::new(&cfg),
                        plot_every: n.div_ceil(PLOT_ROWS).max(1),
                        plot_rows: Vec::with_capacity(PLOT_ROWS as usize + 1),
                        failsafe_flags: Vec::new(),
                        telemetry_csv: csv
                            .then(|| {
                                crate::output::TelemetryCsv::create(&dir.join("telemetry.csv"))
                            })
                            .transpose()?,
                        timing_csv: csv
                            .then(|| csv_file(dir, "cycle_timing.csv", CYCLE_TIMING_HEADER))
                            .transpose()?,
                        stats: DrainStats {
                            ring_slots: cfg.sim.ring_slots(),
                            ..DrainStats::default()
                        },
                    })
                })();
                // The launch waits for this: a recording that cannot start fails it at once.
                let mut d = match made {
                    Ok(d) => {
                        let _ = ready_tx.send(Ok(()));
                        d
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return Err(e);
                    }
                };
                let (t0, cpu0) = (Instant::now(), thread_cpu_ns());
                let mut stall = stall;
                loop {
                    let stopping = flag.load(Ordering::Acquire);
                    if let Some((_, dur)) = stall.filter(|(at, _)| t0.elapsed() >= *at) {
                        std::thread::sleep(dur);
                        d.stats.stalled_ms = dur.as_millis() as u64;
                        stall = None;
                    }
                    d.pass(stopping)?;
                    if stopping {
                        break;
                    }
                    std::thread::sleep(PERIOD);
                }
                d.stats.cpu_ns = thread_cpu_ns().saturating_sub(cpu0);
                d.stats.wall_ns = t0.elapsed().as_nanos() as u64;
                d.stats.launcher_max_rss_kib = quadrig_runtime::hygiene::max_rss_kib();
                d.finish()
            },
        )?;
        let drain = Drain {
            stop,
            thread: Some(thread),
        };
        match ready.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => Ok(drain),
            Ok(Err(e)) => anyhow::bail!("starting the recording: {e}"),
            Err(_) => anyhow::bail!("starting the recording: no answer from its thread in 10 s"),
        }
    }

    /// The flight is over (every process has ended): a last pass reads what the rings
    /// still hold and merges every cycle left.
    pub fn finish(mut self) -> anyhow::Result<Recording> {
        self.stop.store(true, Ordering::Release);
        self.thread
            .take()
            .expect("joined once")
            .join()
            .map_err(|_| anyhow::anyhow!("the drain thread panicked"))?
    }
}

impl Drop for Drain {
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            self.stop.store(true, Ordering::Release);
            let _ = t.join();
        }
    }
}

impl Drainer {
    fn finish(self) -> anyhow::Result<Recording> {
        let mut latency: Vec<(String, LogBins)> = Vec::new();
        latency.extend(self.plant.bins());
        latency.extend(self.ctrl.bins());
        latency.extend(self.mixer.bins());
        latency.push((
            "sensor to actuator".into(),
            self.merger.sensor_to_actuator_bins.clone(),
        ));
        if let Some(w) = self.telemetry_csv {
            w.finish()?;
        }
        csv_done(self.timing_csv)?;
        let (pl, pr, pw) = self.plant.finish()?;
        let (cl, cr, cw) = self.ctrl.finish()?;
        let (ml, mr, mw) = self.mixer.finish()?;
        let mut stats = self.stats;
        stats.lost = [&pl, &cl, &ml]
            .iter()
            .map(|l| l.as_ref().map_or(0, |l| l.end.lost))
            .sum();
        let failsafe = quadrig::failsafe::events(
            self.failsafe_flags,
            self.cfg.failsafe.action,
            self.cfg.sim.period(),
        );
        Ok(Recording {
            streamer: self.streamer,
            evaluator: self.evaluator,
            final_state: self.merger.final_state(),
            sensor_to_actuator: self.merger.sensor_to_actuator,
            logs: LogsReport {
                plant: pl,
                ctrl: cl,
                mixer: ml,
            },
            rebuilt: [pr, cr, mr],
            unread: [(Role::Plant, pw), (Role::Ctrl, cw), (Role::Mixer, mw)]
                .into_iter()
                .filter_map(|(r, w)| w.map(|w| format!("{}: no log ({w})", r.binary())))
                .collect(),
            plot_rows: self.plot_rows,
            failsafe,
            stats,
            latency,
        })
    }
}
