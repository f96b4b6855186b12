//! The launcher's side of the handshake ([`quadrig_runtime::handshake`]): it claims the
//! run's prefix (the one publisher of its command service), waits for READY from the
//! three processes with matching configuration hashes (within `--ready-timeout`), then
//! sends START until all three are ARMED (by the start epoch plus 2 s). Every command
//! carries the run's nonce; statuses tagged for another nonce are counted and named on a
//! timeout.

use super::spawn::{describe_exit, Proc};
use anyhow::{bail, Context};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ipc, Node};
use quadrig_runtime::clock::{now_ns, sleep_for};
use quadrig_runtime::handshake::{command, state, Command, Status};
use quadrig_runtime::ipc::{self as svc, Qos};
use quadrig_runtime::nonce::{self, RunNonce};
use quadrig_runtime::signals::termination_requested;
use quadrig_runtime::{Mode, Role};

/// The launcher's side of the handshake: the command publisher it claimed and the status
/// subscriber.
pub(super) struct Starter {
    status: Subscriber<ipc::Service, Status, ()>,
    commands: Publisher<ipc::Service, Command, ()>,
    seq: u64,
    /// The run's nonce, put into every command.
    nonce: RunNonce,
    /// Statuses ignored for carrying another run's tag.
    foreign: u64,
    /// The launcher's node, dropped after its ports (fields drop in order).
    _node: Node<ipc::Service>,
}

impl Starter {
    /// Claims `prefix` for this run before anything else runs: the command service takes
    /// one publisher, so a second launcher on a prefix in use stops here, before its probe
    /// or processes.
    pub fn claim(prefix: &str, nonce: RunNonce) -> anyhow::Result<Self> {
        let node = svc::node(&format!("quadrig-rig-{}", std::process::id()))?;
        let commands = svc::publisher::<Command>(&node, prefix, "command", Qos::Command)
            .with_context(|| format!("refusing to start on prefix `{prefix}`"))?;
        Ok(Starter {
            status: svc::subscriber::<Status>(&node, prefix, "status", Qos::Status)?,
            commands,
            seq: 0,
            nonce,
            foreign: 0,
            _node: node,
        })
    }

    /// Sends `c` with the next sequence number and the run's nonce.
    pub fn send(&mut self, mut c: Command) {
        self.seq += 1;
        c.seq = self.seq;
        c.nonce = self.nonce.wire();
        let _ = self.commands.send_copy(c);
    }

    /// What a timeout says about statuses of other runs that were ignored.
    pub fn foreign_note(&self) -> String {
        if self.foreign == 0 {
            return String::new();
        }
        format!(
            "; ignored {} status message(s) from processes of another run on this prefix (another nonce: export the same {} or {} for the processes and for `rig run --external`, or none on every side)",
            self.foreign,
            nonce::ENV,
            nonce::ENV_FILE
        )
    }

    /// Reads every status waiting into `procs`: the newest status, when it was heard,
    /// how far it got in the handshake, and whether it is writing its outputs.
    pub fn drain(&mut self, procs: &mut [Proc]) {
        let tag = self.nonce.status_tag();
        while let Ok(Some(s)) = self.status.receive() {
            let s = *s.payload();
            if s.run_tag != tag {
                self.foreign += 1; // a process of another run (another nonce)
                continue;
            }
            if let Some(p) =
                Role::from_u32(s.role).and_then(|r| procs.iter_mut().find(|p| p.role == r))
            {
                if p.child.is_some() && s.pid != p.pid {
                    continue; // a stranger on our prefix
                }
                if p.child.is_none() && s.pid != p.pid {
                    // A hand-started process (--external): held by a pidfd from its first
                    // status on, so that a pid reused later is never signalled.
                    p.hold(s.pid);
                }
                p.pid = s.pid;
                p.last_heard = now_ns();
                // The heartbeat (FLYING) says the process is alive, not where it is in the
                // handshake; WRITING that its loop is over (no more heartbeats).
                match s.state {
                    state::FLYING => {}
                    state::WRITING => p.writing = true,
                    st => p.state = p.state.max(st),
                }
                p.status = Some(s);
            }
        }
    }
}

fn check_alive(procs: &mut [Proc], until: &str) -> anyhow::Result<()> {
    for p in procs.iter_mut() {
        if p.gone() {
            let how = p.exit.as_ref().map_or_else(
                || "is gone".to_string(),
                |s| format!("exited with {}", describe_exit(s)),
            );
            bail!("{} {how} {until}", p.label());
        }
    }
    if termination_requested() {
        bail!("interrupted by a signal {until}");
    }
    Ok(())
}

/// Waits for READY from all three with the launcher's configuration hash `hash`, for
/// `timeout_s`; a process with another hash gets ABORT and fails the run.
pub(super) fn ready(
    st: &mut Starter,
    procs: &mut [Proc],
    hash: u64,
    timeout_s: f64,
) -> anyhow::Result<()> {
    let end = now_ns() + (timeout_s * 1e9) as u64;
    loop {
        st.drain(procs);
        for p in procs.iter() {
            if let Some(s) = p.status {
                if s.abi != quadrig_msg::ABI_VERSION {
                    st.send(Command {
                        kind: command::ABORT,
                        ..Command::default()
                    });
                    bail!(
                        "{} speaks quadrig ABI v{}; this rig speaks v{}: refusing to fly (rebuild it against this rig's crates)",
                        p.label(),
                        s.abi,
                        quadrig_msg::ABI_VERSION
                    );
                }
                if s.config_hash != hash {
                    let abort = Command {
                        kind: command::ABORT,
                        ..Command::default()
                    };
                    st.send(abort);
                    bail!(
                        "{} has configuration hash {:016x}, the launcher has {hash:016x}: refusing to fly (start it with --config from `rig run --print-config` and the same flight flags)",
                        p.label(),
                        s.config_hash
                    );
                }
            }
        }
        if procs.iter().all(|p| p.state >= state::READY) {
            return Ok(());
        }
        check_alive(procs, "before it was ready")?;
        if now_ns() > end {
            let waiting: Vec<String> = procs
                .iter()
                .filter(|p| p.state < state::READY)
                .map(Proc::label)
                .collect();
            bail!(
                "no READY within {timeout_s} s from {}{}",
                waiting.join(", "),
                st.foreign_note()
            );
        }
        sleep_for(5_000_000);
    }
}

/// The START command of a run: `mode`, the configuration hash, the schedule (period,
/// phases of the controller and the mixer, ns) and the start epoch `t0_ns` (0 for a run
/// that failed before it).
pub(super) fn start_command(mode: Mode, hash: u64, schedule_ns: [u64; 3], t0_ns: u64) -> Command {
    Command {
        kind: command::START,
        mode: mode as u32,
        t0_ns,
        config_hash: hash,
        phase_c_ns: schedule_ns[1],
        phase_m_ns: schedule_ns[2],
        seq: 0,
        nonce: 0,
    }
}

/// The start epoch: now plus a lead of 200 ms or 20 periods, whichever is longer, for
/// START to reach every process.
pub(super) fn start_epoch(period_ns: u64) -> u64 {
    now_ns() + (200_000_000u64).max(20 * period_ns)
}

/// Sends `start` until every process is ARMED; fails when one is gone, on a signal, or
/// 2 s after the start epoch.
pub(super) fn arm(st: &mut Starter, procs: &mut [Proc], start: Command) -> anyhow::Result<()> {
    let t0 = start.t0_ns;
    loop {
        st.send(start);
        sleep_for(5_000_000);
        st.drain(procs);
        if procs.iter().all(|p| p.state >= state::ARMED) {
            return Ok(());
        }
        check_alive(procs, "before the start")?;
        if now_ns() > t0 + 2_000_000_000 {
            let waiting: Vec<String> = procs
                .iter()
                .filter(|p| p.state < state::ARMED)
                .map(Proc::label)
                .collect();
            bail!(
                "{} did not accept START{}",
                waiting.join(", "),
                st.foreign_note()
            );
        }
    }
}
