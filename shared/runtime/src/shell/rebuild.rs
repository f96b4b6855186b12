//! A process's timing summary and histograms rebuilt from its cycle file, for a process
//! that never wrote them (killed mid-flight): the launcher's recovery.
//!
//! Every per-cycle figure of [`super::ProcTiming`] comes from the records, exactly as
//! `Run::record` counted it (wake-up, work, input age, iceoryx2 cost; misses, overruns,
//! stale inputs, lost samples). What a record does not hold is left out: the event notify
//! cost (`notify_ns` empty) and the digest of what was received (`received.fnv` is
//! `unknown`, its count 0); `sent` is rebuilt from the messages published. Skipped slots
//! of a realtime controller or mixer count as misses up to the last complete record only.

use super::report::{DigestReport, MissingTotal, ProcTiming};
use super::Outcome;
use crate::cycle::MissingCycles;
use crate::cycle_file::{CycleFileInfo, LogEnd, Recovered};
use crate::sched::SchedReport;
use crate::timing::{Hist, HistCreateError, Summary};
use crate::{Mode, Role};
use quadrig_msg::{flags, ControlCmd, CycleRecord, MotorCmd, PlantState};
use quadrig_msg::{Digest, Topic};

/// A rebuilt timing summary and its `.hgrm` files.
#[derive(Debug, Clone)]
pub struct Rebuilt {
    /// The summary (`outcome` is `failed`: the process did not end its run).
    pub timing: ProcTiming,
    /// `(file name, text)` of the wake, exec, input_age and ipc histograms, as the process
    /// writes them.
    pub hgrm: Vec<(String, String)>,
}

/// The topic a role receives.
fn input_topic(role: Role) -> &'static str {
    match role {
        Role::Plant => MotorCmd::TOPIC,
        Role::Ctrl => PlantState::TOPIC,
        Role::Mixer => ControlCmd::TOPIC,
    }
}

/// A timing summary rebuilt record by record, as a drainer reads a cycle ring: every
/// per-cycle figure exactly as `Run::record` counted it.
pub struct Rebuilder<M> {
    wake: Hist,
    catch_up: Hist,
    exec: Hist,
    age: Hist,
    ipc: Hist,
    publish: Hist,
    receive: Hist,
    sent: Digest,
    cycles: u64,
    misses: u64,
    overruns: u64,
    stale: u64,
    lost: u64,
    expired: u64,
    missing: MissingCycles,
    first_wake: Option<u64>,
    last_end: u64,
    _msg: std::marker::PhantomData<M>,
}

impl<M: Topic> Rebuilder<M> {
    /// Nothing counted yet.
    pub fn new() -> Result<Self, HistCreateError> {
        Ok(Rebuilder {
            wake: Hist::new()?,
            catch_up: Hist::new()?,
            exec: Hist::new()?,
            age: Hist::new()?,
            ipc: Hist::new()?,
            publish: Hist::new()?,
            receive: Hist::new()?,
            sent: Digest::default(),
            cycles: 0,
            misses: 0,
            overruns: 0,
            stale: 0,
            lost: 0,
            expired: 0,
            missing: MissingCycles::new(0),
            first_wake: None,
            last_end: 0,
            _msg: std::marker::PhantomData,
        })
    }

    /// Counts cycle `k`'s complete record.
    pub fn push(&mut self, k: u64, r: &CycleRecord<M>) {
        // As `Run::record`.
        let late_ns = r.wake_ns.saturating_sub(r.deadline_ns);
        if r.flags & flags::CATCH_UP != 0 {
            self.catch_up.record(late_ns);
        } else {
            self.wake.record(late_ns);
        }
        self.exec.record(r.end_ns.saturating_sub(r.wake_ns));
        if r.input.t_ns != 0 && r.flags & flags::STALE == 0 {
            self.age.record(r.wake_ns.saturating_sub(r.input.t_ns));
        }
        self.receive.record(u64::from(r.receive_ns));
        if r.is_published() {
            self.publish.record(u64::from(r.publish_ns));
            self.sent.add(&r.msg);
        }
        self.ipc
            .record(u64::from(r.receive_ns) + u64::from(r.publish_ns));
        self.cycles += 1;
        self.misses += u64::from(r.flags & flags::MISSED != 0);
        self.overruns += u64::from(r.is_overrun());
        self.stale += u64::from(r.flags & flags::STALE != 0);
        self.lost += u64::from(r.lost);
        self.expired += u64::from(r.flags & flags::CMD_EXPIRED != 0);
        self.missing.ran(k);
        self.first_wake.get_or_insert(r.wake_ns);
        self.last_end = r.end_ns;
    }

    /// The summary of the records counted, for the log whose header is `info` and whose
    /// reader got `end` out of it.
    pub fn finish(mut self, info: &CycleFileInfo, end: &LogEnd) -> Rebuilt {
        let role = info.role;
        let name = role.name();
        let mut misses = self.misses;
        // A realtime stage's only holes are the slots it skipped, each counted as a miss.
        if role != Role::Plant && info.mode == Some(Mode::Realtime) {
            misses += end.unwritten_before_end;
        }
        let last = end.last_cycle.map_or(0, |k| k + 1);
        self.missing.end(last.max(info.planned));
        let (wake, exec, age, ipc) = (&self.wake, &self.exec, &self.age, &self.ipc);
        let (cycles, overruns, stale, lost, expired) = (
            self.cycles,
            self.overruns,
            self.stale,
            self.lost,
            self.expired,
        );
        let sent = &self.sent;
        let missing = self.missing.clone();
        let scheduler = info.sched.clone().unwrap_or_else(|| SchedReport {
            policy: "unknown".into(),
            priority: 0,
            cpu: None,
            mlocked: false,
            timer_slack_ns: 0,
            warnings: vec!["not in the cycle file (the process never reported it)".into()],
        });
        let timing = ProcTiming {
            schema_version: quadrig::config::SCHEMA_VERSION,
            role: name.into(),
            pid: info.pid,
            mode: info.mode.map_or("unknown", Mode::name).into(),
            outcome: Outcome::Failed,
            config_hash: format!("{:016x}", info.config_hash),
            t0_ns: info.t0_ns,
            period_ns: info.period_ns,
            cycles,
            cycles_planned: info.planned,
            missing_total: Some(MissingTotal::of(&missing)),
            missing_cycles: missing.ranges,
            deadline_misses: misses,
            overruns,
            stale_inputs: stale,
            lost_samples: lost,
            // Not in the records: a restart's first cycle and the far end's clock.
            joined_at_cycle: 0,
            cmd_expired: expired,
            remote_time_backwards: 0,
            link: None,
            foreign_commands: 0,
            wake_ns: wake.summary(),
            exec_ns: exec.summary(),
            input_age_ns: age.summary(),
            ipc_ns: ipc.summary(),
            ipc_publish_ns: self.publish.summary(),
            ipc_receive_ns: self.receive.summary(),
            notify_ns: Summary::default(),
            catch_up_ns: self.catch_up.summary(),
            scheduler,
            sent: DigestReport {
                topic: M::TOPIC.into(),
                fnv: format!("{:016x}", sent.value()),
                count: sent.count(),
            },
            received: DigestReport {
                topic: input_topic(role).into(),
                fnv: "unknown".into(),
                count: 0,
            },
            first_wake_ns: self.first_wake.unwrap_or(0),
            last_end_ns: self.last_end,
            loop_hygiene: None,
            max_rss_kib: 0,
        };
        let hgrm = [
            ("wake", &wake),
            ("exec", &exec),
            ("input_age", &age),
            ("ipc", &ipc),
        ]
        .into_iter()
        .map(|(what, h)| {
            (
                format!("{name}.{what}.hgrm"),
                h.hgrm(&format!("{name} {what} latency")),
            )
        })
        .collect();
        Rebuilt { timing, hgrm }
    }
}

/// Rebuilds the timing summary and histograms of the log `log` (the cycles its ring holds).
pub fn rebuild_timing<M: Topic>(log: &Recovered<M>) -> Result<Rebuilt, HistCreateError> {
    let mut b = Rebuilder::<M>::new()?;
    for (k, r) in (log.first_cycle..).zip(&log.records) {
        if r.is_present() {
            b.push(k, r);
        }
    }
    Ok(b.finish(&log.info, &log.end))
}
