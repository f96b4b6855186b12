//! A process's timing summary and histograms rebuilt from its cycle file, for a process
//! that never wrote them (killed mid-flight): the launcher's recovery.
//!
//! Every per-cycle figure of [`super::ProcTiming`] comes from the records, exactly as
//! `Run::record` counted it (wake-up, work, input age, iceoryx2 cost; misses, overruns,
//! stale inputs, lost samples). What a record does not hold is left out: the event notify
//! cost (`notify_ns` empty) and the digest of what was received (`received.fnv` is
//! `unknown`, its count 0); `sent` is rebuilt from the messages published. Skipped slots
//! of a realtime controller or mixer count as misses up to the last complete record only.

use super::report::{DigestReport, ProcTiming};
use super::run::missing;
use super::Outcome;
use crate::cycle_file::Recovered;
use crate::sched::SchedReport;
use crate::timing::{Hist, HistCreateError, Summary};
use crate::{Mode, Role};
use quadrig_msg::{flags, ControlCmd, MotorCmd, PlantState};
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

/// Rebuilds the timing summary and histograms of the log `log`.
pub fn rebuild_timing<M: Topic>(log: &Recovered<M>) -> Result<Rebuilt, HistCreateError> {
    let info = &log.info;
    let role = info.role;
    let name = role.name();
    let (mut wake, mut exec, mut age, mut ipc) =
        (Hist::new()?, Hist::new()?, Hist::new()?, Hist::new()?);
    let (mut publish, mut receive) = (Hist::new()?, Hist::new()?);
    let mut sent = Digest::default();
    let (mut cycles, mut misses, mut overruns, mut stale, mut lost) = (0u64, 0, 0, 0, 0);
    let mut expired = 0u64;
    for r in log.records.iter().filter(|r| r.is_present()) {
        // As `Run::record`.
        wake.record(r.wake_ns.saturating_sub(r.deadline_ns));
        exec.record(r.end_ns.saturating_sub(r.wake_ns));
        if r.input.t_ns != 0 && r.flags & flags::STALE == 0 {
            age.record(r.wake_ns.saturating_sub(r.input.t_ns));
        }
        receive.record(u64::from(r.receive_ns));
        if r.is_published() {
            publish.record(u64::from(r.publish_ns));
            sent.add(&r.msg);
        }
        ipc.record(u64::from(r.receive_ns) + u64::from(r.publish_ns));
        cycles += 1;
        misses += u64::from(r.flags & flags::MISSED != 0);
        overruns += u64::from(r.is_overrun());
        stale += u64::from(r.flags & flags::STALE != 0);
        lost += u64::from(r.lost);
        expired += u64::from(r.flags & flags::CMD_EXPIRED != 0);
    }
    // A realtime stage's only holes are the slots it skipped, each counted as a miss.
    if role != Role::Plant && info.mode == Some(Mode::Realtime) {
        misses += log.end.unwritten_before_end;
    }
    let present = || log.records.iter().filter(|r| r.is_present());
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
        cycles_planned: info.capacity,
        missing_cycles: missing(&log.records),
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
        ipc_publish_ns: publish.summary(),
        ipc_receive_ns: receive.summary(),
        notify_ns: Summary::default(),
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
        first_wake_ns: present().next().map_or(0, |r| r.wake_ns),
        last_end_ns: present().last().map_or(0, |r| r.end_ns),
        loop_hygiene: None,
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
    Ok(Rebuilt { timing, hgrm })
}
