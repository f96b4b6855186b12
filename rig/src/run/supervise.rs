//! Supervision of a running flight: heartbeats, hang detection, what happens when a process
//! dies or hangs, and restarts.
//!
//! Each process publishes a heartbeat (`FLYING` with its cycle counter) at most every 10 ms,
//! from its cycle loop and from its waits. A process armed for the flight whose last
//! status is older than the hang bound is declared hung, named and killed (`SIGKILL`).
//! Whether it died or hung, its role's failsafe holds while the others fly on: the mixer's
//! for a lost controller, the plant's command age limit for a lost mixer. A lost plant ends
//! the run at once, as does any loss in lockstep (the others would wait for it).
//! With `--restart on-failure` a lost controller or mixer is started again (up to
//! `--max-restarts` times per role) and rejoins the running flight at the current slot.

use super::handshake::Starter;
use super::spawn::{describe_exit, Proc};
use crate::progress::Progress;
use anyhow::bail;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ipc, Node};
use quadrig::config::RunConfig;
use quadrig_msg::Topic;
use quadrig_msg::{ControlCmd, PlantState};
use quadrig_runtime::clock::{now_ns, sleep_for};
use quadrig_runtime::handshake::{state, Command};
use quadrig_runtime::ipc::{self as svc, Qos};
use quadrig_runtime::signals::termination_requested;
use quadrig_runtime::{Mode, Role};
use serde::{Deserialize, Serialize};

/// What the launcher does with a process that died or hung.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Never start it again: the failsafe holds to the end of the flight.
    #[default]
    Never,
    /// Start a lost controller or mixer again, up to the restart cap.
    OnFailure,
}

/// The supervision settings of a run.
#[derive(Debug, Clone, Copy)]
pub struct Policy {
    /// A process armed for the flight with no status for this long is hung, ns.
    pub hang_ns: u64,
    /// Restart policy.
    pub restart: Restart,
    /// Restarts allowed per role.
    pub max_restarts: u32,
    /// How long a restarted process may take to accept START, ns.
    pub rejoin_ns: u64,
}

/// One process lost during the flight, as the report lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    /// The binary, e.g. `ctrl-proc`.
    pub process: String,
    /// Its pid.
    pub pid: u32,
    /// `exited` (it died: a signal or an exit status) or `hung` (no heartbeat within the
    /// bound; the launcher killed it).
    pub kind: String,
    /// The exit status, or how long the heartbeat had been silent.
    pub detail: String,
    /// When the launcher noticed, seconds after the start epoch.
    pub at_s: f64,
    /// The process's cycle counter in its last heartbeat.
    pub cycles: u64,
    /// The pid of the process started in its place, if any.
    pub restarted_pid: Option<u32>,
    /// When the restarted process accepted START, seconds after the start epoch.
    pub rejoined_at_s: Option<f64>,
    /// Whether its loss ended the run (a lost plant, whose state nothing stands in for,
    /// or any loss in lockstep, where the others wait for it) rather than a failsafe
    /// holding.
    #[serde(default)]
    pub ended_run: bool,
}

impl Fault {
    /// What was seen, and when: `exited early with signal 9 at t = 2.200 s after 2200
    /// cycles`.
    pub fn what(&self) -> String {
        let seen = if self.kind == "exited" {
            format!("exited early with {}", self.detail)
        } else {
            format!("{} ({})", self.kind, self.detail)
        };
        format!(
            "{seen} at t = {:.3} s after {} cycles",
            self.at_s, self.cycles
        )
    }

    /// One line for the text report.
    pub fn line(&self) -> String {
        let mut s = format!("fault: {} (pid {}) {}", self.process, self.pid, self.what());
        match (self.restarted_pid, self.rejoined_at_s) {
            (Some(p), Some(t)) => s += &format!("; restarted as pid {p}, rejoined at t = {t:.3} s"),
            (Some(p), None) => s += &format!("; restarted as pid {p}, never rejoined"),
            _ if self.ended_run => s += "; the run ended (nothing stands in for it)",
            _ => s += "; not restarted, its failsafe held",
        }
        s
    }
}

/// Watches the flight until every process is DONE or lost. Returns the faults seen, and
/// an error when the run must be reported as failed: a process lost and not brought back,
/// a lost plant, a lost process in lockstep, a signal, or the time budget exceeded.
/// `respawn` starts a lost process's binary again with its arguments. The progress of
/// the flight (run `prefix`) shows on a terminal unless `quiet`.
#[allow(clippy::too_many_arguments)]
pub(super) fn supervise(
    st: &mut Starter,
    procs: &mut [Proc],
    cfg: &RunConfig,
    mode: Mode,
    start: Command,
    policy: Policy,
    quiet: bool,
    prefix: &str,
    mut respawn: impl FnMut(&mut Proc) -> anyhow::Result<()>,
) -> (Vec<Fault>, anyhow::Result<()>) {
    // Progress on a terminal (nothing with --json or off a terminal).
    let mut progress =
        FlightProgress::new(Progress::new(cfg.sim.cycles() as u64 + 1, quiet), prefix);
    let mut faults: Vec<Fault> = Vec::new();
    let res = watch(
        st,
        procs,
        cfg,
        mode,
        start,
        policy,
        &mut progress,
        &mut respawn,
        &mut faults,
    );
    progress.bar.finish();
    (faults, res)
}

#[allow(clippy::too_many_arguments)]
fn watch(
    st: &mut Starter,
    procs: &mut [Proc],
    cfg: &RunConfig,
    mode: Mode,
    start: Command,
    policy: Policy,
    progress: &mut FlightProgress,
    respawn: &mut impl FnMut(&mut Proc) -> anyhow::Result<()>,
    faults: &mut Vec<Fault>,
) -> anyhow::Result<()> {
    let t0 = start.t0_ns;
    let dur = cfg.sim.duration_s;
    let budget = if mode == Mode::Lockstep {
        30.0 + dur * 2.0
    } else {
        30.0 + dur * 1.5
    };
    let end = now_ns() + (budget * 1e9) as u64;
    let since_t0 = |t: u64| t.saturating_sub(t0) as f64 * 1e-9;
    loop {
        st.drain(procs);
        let now = now_ns();
        for p in procs.iter_mut() {
            if p.lost || p.state == state::DONE {
                continue;
            }
            // A restarted process: START again (the running ones ignore it) until it arms.
            if let Some(since) = p.rejoining {
                if p.state >= state::ARMED {
                    p.rejoining = None;
                    if let Some(f) = faults
                        .iter_mut()
                        .rev()
                        .find(|f| f.restarted_pid == Some(p.pid))
                    {
                        f.rejoined_at_s = Some(since_t0(now));
                    }
                } else if !p.gone() {
                    st.send(start);
                    if now > since + policy.rejoin_ns {
                        bail!(
                            "{} was restarted but did not rejoin within {:.1} s",
                            p.label(),
                            policy.rejoin_ns as f64 * 1e-9
                        );
                    }
                    continue;
                }
            }
            let (kind, detail) = if p.gone() || p.state == state::FAILED {
                // Give a FAILED process a moment to exit, for its status.
                let until = now_ns() + 1_000_000_000;
                while !p.gone() && now_ns() < until {
                    sleep_for(5_000_000);
                }
                let how = p
                    .exit
                    .as_ref()
                    .map_or_else(|| "stopped".to_string(), describe_exit);
                ("exited", how)
            } else if p.state == state::ARMED
                && !p.writing
                && now > p.last_heard.max(t0) + policy.hang_ns
            {
                let silent = now - p.last_heard.max(t0);
                p.kill_hung();
                (
                    "hung",
                    format!(
                        "no heartbeat for {:.0} ms, bound {:.0} ms; killed",
                        silent as f64 * 1e-6,
                        policy.hang_ns as f64 * 1e-6
                    ),
                )
            } else {
                continue;
            };
            let fault = Fault {
                process: p.role.binary().into(),
                pid: p.pid,
                kind: kind.into(),
                detail,
                at_s: since_t0(now),
                cycles: p.status.map_or(0, |s| s.cycles),
                restarted_pid: None,
                rejoined_at_s: None,
                ended_run: p.role == Role::Plant || mode == Mode::Lockstep,
            };
            let summary = fault.line();
            faults.push(fault);
            let can_restart = policy.restart == Restart::OnFailure
                && p.role != Role::Plant
                && p.restarts < policy.max_restarts
                && p.child.is_some();
            if can_restart {
                p.restarts += 1;
                respawn(p)?;
                p.rejoining = Some(now_ns());
                if let Some(f) = faults.last_mut() {
                    f.restarted_pid = Some(p.pid);
                }
                continue;
            }
            p.lost = true;
            if p.role == Role::Plant || mode == Mode::Lockstep {
                bail!("{}", summary.trim_start_matches("fault: "));
            }
        }
        if procs.iter().all(|p| p.lost || p.state == state::DONE) {
            return match procs.iter().find(|p| p.lost) {
                Some(p) => {
                    let what = faults
                        .iter()
                        .rev()
                        .find(|f| f.process == p.role.binary())
                        .map_or_else(String::new, |f| format!(": {}", f.what()));
                    bail!(
                        "{} (pid {}) was lost during the flight and not brought back{what}; the flight went on under its failsafe",
                        p.role.binary(),
                        p.pid
                    )
                }
                None => Ok(()),
            };
        }
        // On a terminal: the plant's cycle count and every process's misses from their
        // heartbeats, the position error, the faults so far.
        if let Some(s) = procs
            .iter()
            .find(|p| p.role == Role::Plant)
            .and_then(|p| p.status)
        {
            let misses: u64 = procs
                .iter()
                .filter_map(|p| p.status)
                .map(|s| s.misses)
                .sum();
            let err = progress
                .position_error()
                .map_or_else(|| "-".into(), |e| format!("{e:.3} m"));
            progress.bar.set_position(s.cycles);
            progress.bar.set_message(format!(
                "t {:.1}/{dur:.1} s · cycles {} · misses {misses} · |e| {err} · faults {}",
                s.cycles as f64 * cfg.sim.period(),
                s.cycles,
                faults.len()
            ));
        }
        if termination_requested() {
            bail!("interrupted by a signal during the run");
        }
        if now_ns() > end {
            bail!("the run did not finish within {budget:.0} s");
        }
        sleep_for(10_000_000);
    }
}

/// The progress line of a flight: the bar, and the launcher's own read of the newest plant
/// state and reference (one more subscriber on each topic) for the position error, only
/// when the bar draws.
struct FlightProgress {
    /// The bar (silent off a terminal and with --json).
    bar: Progress,
    view: Option<FlightView>,
}

struct FlightView {
    _node: Node<ipc::Service>,
    state: Subscriber<ipc::Service, PlantState, ()>,
    cmd: Subscriber<ipc::Service, ControlCmd, ()>,
    pos: Option<[f64; 3]>,
    pos_ref: Option<[f64; 3]>,
}

impl FlightProgress {
    /// The bar for run `prefix`.
    fn new(bar: Progress, prefix: &str) -> Self {
        let view = bar.visible().then(|| FlightView::open(prefix)).flatten();
        FlightProgress { bar, view }
    }

    /// |position - reference| of the newest samples, m.
    fn position_error(&mut self) -> Option<f64> {
        let v = self.view.as_mut()?;
        while let Ok(Some(s)) = v.state.receive() {
            v.pos = Some(s.payload().pos);
        }
        while let Ok(Some(c)) = v.cmd.receive() {
            v.pos_ref = Some(c.payload().pos_ref);
        }
        let (p, r) = (v.pos?, v.pos_ref?);
        Some((0..3).map(|i| (p[i] - r[i]).powi(2)).sum::<f64>().sqrt())
    }
}

impl FlightView {
    fn open(prefix: &str) -> Option<Self> {
        let node = svc::node(&format!("quadrig-progress-{}", std::process::id())).ok()?;
        let state =
            svc::subscriber::<PlantState>(&node, prefix, PlantState::TOPIC, Qos::Data).ok()?;
        let cmd =
            svc::subscriber::<ControlCmd>(&node, prefix, ControlCmd::TOPIC, Qos::Data).ok()?;
        Some(FlightView {
            _node: node,
            state,
            cmd,
            pos: None,
            pos_ref: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lost_plant_ends_the_run_and_says_so() {
        let mut f = Fault {
            process: "plant-proc".into(),
            pid: 7,
            kind: "hung".into(),
            detail: "no heartbeat for 120 ms, bound 100 ms; killed".into(),
            at_s: 0.5,
            cycles: 3,
            restarted_pid: None,
            rejoined_at_s: None,
            ended_run: true,
        };
        let l = f.line();
        assert!(
            l.ends_with("; the run ended (nothing stands in for it)"),
            "{l}"
        );
        assert!(!l.contains("failsafe"), "{l}");
        f.ended_run = false;
        assert!(f.line().ends_with("its failsafe held"));
    }
}
