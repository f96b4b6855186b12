//! A process's outputs at exit: its timing summary and its histograms (its cycles are in
//! its cycle ring, which the launcher drains); then the final status to the starter.

use super::error::ShellError;
use super::handshake::Handshake;
use super::report::{DigestReport, MissingTotal, ProcTiming};
use super::run::Run;
use super::{Outcome, ShellOptions};
use crate::handshake::state;
use crate::sched::SchedReport;
use crate::Role;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
use quadrig_msg::{Digest, Topic};
use std::path::Path;

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ShellError> {
    std::fs::write(path, bytes).map_err(|source| ShellError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Writes the timing summary and the histograms; then tells the starter and
/// lingers until STOP (not after `--exit-after`, which exits at once).
pub(super) fn finish<O: Topic>(
    opts: &ShellOptions,
    hs: &mut Handshake,
    run: &Run<O>,
    scheduler: SchedReport,
    sent: &Digest,
    received: &Digest,
    outcome: Outcome,
) -> Result<Outcome, ShellError> {
    let name = run.role().name();
    let dir = &opts.out_dir;
    let h = &run.hists;
    let missing = run.missing_at_end();
    let in_topic = match run.role() {
        Role::Plant => MotorCmd::TOPIC,
        Role::Ctrl => PlantState::TOPIC,
        Role::Mixer => ControlCmd::TOPIC,
    };
    let t = ProcTiming {
        schema_version: quadrig::config::SCHEMA_VERSION,
        role: name.into(),
        pid: std::process::id(),
        mode: run.mode().name().into(),
        outcome,
        config_hash: format!("{:016x}", opts.config.hash()),
        t0_ns: run.sched.t0,
        period_ns: run.sched.period,
        cycles: run.tally.cycles,
        cycles_planned: run.planned,
        missing_total: Some(MissingTotal::of(&missing)),
        missing_cycles: missing.ranges,
        deadline_misses: run.tally.misses,
        overruns: run.tally.overruns,
        stale_inputs: run.tally.stale,
        lost_samples: run.tally.lost,
        joined_at_cycle: run.joined_at,
        cmd_expired: run.tally.expired,
        remote_time_backwards: run.tally.remote_time_backwards,
        link: run.link.clone(),
        wake_ns: h.wake.summary(),
        exec_ns: h.exec.summary(),
        input_age_ns: h.age.summary(),
        ipc_ns: h.ipc.summary(),
        ipc_publish_ns: h.publish.summary(),
        ipc_receive_ns: h.receive.summary(),
        notify_ns: h.notify.summary(),
        catch_up_ns: h.catch_up.summary(),
        scheduler,
        foreign_commands: hs.foreign_commands(),
        sent: DigestReport::new(O::TOPIC, sent),
        received: DigestReport::new(in_topic, received),
        first_wake_ns: run.first_wake,
        last_end_ns: run.last_end,
        loop_hygiene: run.hygiene,
        max_rss_kib: crate::hygiene::max_rss_kib(),
    };
    let json = serde_json::to_string_pretty(&t).unwrap_or_default();
    write_file(&dir.join(format!("{name}.timing.json")), json.as_bytes())?;
    for (what, hist) in [
        ("wake", &h.wake),
        ("exec", &h.exec),
        ("input_age", &h.age),
        ("ipc", &h.ipc),
    ] {
        let text = hist.hgrm(&format!("{name} {what} latency"));
        write_file(&dir.join(format!("{name}.{what}.hgrm")), text.as_bytes())?;
    }
    hs.warn_foreign();
    // Into the run directory, unless a restart may still write into it (the launcher
    // moves those after the flight).
    let cycles = dir.join(format!("{name}.cycles"));
    if matches!(outcome, Outcome::Done | Outcome::Terminated) {
        if let Err(e) = crate::cycle_file::settle(&cycles) {
            eprintln!(
                "{name}-proc: warning: moving {} out of memory: {e}",
                cycles.display()
            );
        }
    }
    let st = if outcome == Outcome::Done {
        state::DONE
    } else {
        state::FAILED
    };
    match outcome {
        Outcome::Done | Outcome::Terminated => hs.linger(st, run.tally.cycles, opts.linger_timeout),
        Outcome::ExitedEarly | Outcome::Failed => hs.send(st, run.tally.cycles),
    }
    Ok(outcome)
}
