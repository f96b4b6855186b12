//! The process shell shared by `plant-proc`, `ctrl-proc` and `mixer-proc`: open the
//! services, set up scheduling, take part in the [`super::handshake`], run the cycle loop of
//! the [`Mode`] the starter chose, call the node's `step`, publish zero-copy, record timing,
//! and write the process's own log, timing summary and histograms at exit.
//!
//! The hot loop does not allocate, log or lock: the cycle log and the histograms are
//! allocated before the handshake, the inputs are copied out of shared memory (they are
//! `Copy`), and errors are the only path that builds a string.

use super::clock::{now_ns, sleep_for, sleep_until, Wake};
use super::handshake::{command, state, Command, Status};
use super::ipc::{self as svc, IpcSetupError, Qos};
use super::log::{self as cyclelog, CycleRecord};
use super::sched::{self, SchedReport, SchedRequest};
use super::signals::{self, termination_requested};
use super::timing::{Hist, HistCreateError, Summary};
use super::wire::{Digest, Wire};
use super::{Mode, Role};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use quadrig::config::RunConfig;
use quadrig::msg::{flags, ControlCmd, MotorCmd, PlantState};
use quadrig::node::{BackendError, CtrlNode, MixerNode, PlantBackend};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Everything a process shell needs; the process's command line fills it.
#[derive(Debug, Clone)]
pub struct ShellOptions {
    /// Service-name prefix of the run (`quadrig/<prefix>/...`).
    pub prefix: String,
    /// The resolved configuration.
    pub config: RunConfig,
    /// Where the process writes its log, timing summary and histograms.
    pub out_dir: PathBuf,
    /// Scheduling to set up.
    pub sched: SchedRequest,
    /// How long to wait for START.
    pub start_timeout: Duration,
    /// Lockstep and event mode: how long an input may be missing before giving up.
    pub input_timeout: Duration,
    /// How long to wait for STOP after DONE.
    pub linger_timeout: Duration,
    /// Diagnostic: sleep this long inside the work of every `inject_every`-th cycle.
    pub inject_delay_us: u64,
    /// Diagnostic: period of the injected delay, cycles (0 = never).
    pub inject_every: u64,
    /// Diagnostic: write the logs and exit with status 3 after this many cycles.
    pub exit_after: Option<u64>,
}

impl ShellOptions {
    /// Defaults for a run: 30 s to START, 5 s input timeout, 10 s linger, no diagnostics.
    pub fn new(prefix: String, config: RunConfig, out_dir: PathBuf, sched: SchedRequest) -> Self {
        ShellOptions {
            prefix,
            config,
            out_dir,
            sched,
            start_timeout: Duration::from_secs(30),
            input_timeout: Duration::from_secs(5),
            linger_timeout: Duration::from_secs(10),
            inject_delay_us: 0,
            inject_every: 0,
            exit_after: None,
        }
    }
}

/// How a process's run ended (when it did not fail).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// All cycles flown.
    Done,
    /// SIGTERM/SIGINT or a STOP/ABORT command before the end (logs written, incomplete).
    Terminated,
    /// The diagnostic `--exit-after` fired (logs written, incomplete); exit status 3.
    ExitedEarly,
    /// The loop failed (logs written up to the failure); the error is returned.
    Failed,
}

impl Outcome {
    /// The process exit status for this outcome.
    pub fn exit_code(self) -> i32 {
        match self {
            Outcome::Done | Outcome::Terminated => 0,
            Outcome::ExitedEarly => 3,
            Outcome::Failed => 2,
        }
    }
}

/// Why a process shell failed.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// Signal handlers could not be installed.
    #[error(transparent)]
    Signals(#[from] signals::SignalInstallError),
    /// iceoryx2 setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcSetupError),
    /// A histogram could not be created.
    #[error(transparent)]
    Hist(#[from] HistCreateError),
    /// No START arrived in time.
    #[error("no START from the starter within {0} s (is `rig run` running with this --prefix?)")]
    StartTimeout(u64),
    /// The starter sent ABORT before the start.
    #[error("the starter aborted the run before the start")]
    Aborted,
    /// START carried another configuration hash.
    #[error(
        "START is for configuration {theirs:016x}, this process has {ours:016x}: refusing to fly"
    )]
    HashMismatch {
        /// Our hash.
        ours: u64,
        /// The starter's.
        theirs: u64,
    },
    /// An input stopped arriving (lockstep and event mode).
    #[error("no {topic} for {secs} s at cycle {cycle}: upstream process gone?")]
    InputTimeout {
        /// The topic.
        topic: &'static str,
        /// The cycle waited for.
        cycle: u64,
        /// Seconds waited.
        secs: u64,
    },
    /// An iceoryx2 operation failed in the loop.
    #[error("iceoryx2 {op} on {topic} failed: {reason}")]
    Io {
        /// Operation (receive, loan, send, notify, wait).
        op: &'static str,
        /// The topic.
        topic: &'static str,
        /// The error.
        reason: String,
    },
    /// The plant backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// Writing the outputs failed.
    #[error("writing {path}: {source}")]
    Write {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

fn io_err(op: &'static str, topic: &'static str, e: impl core::fmt::Debug) -> ShellError {
    ShellError::Io {
        op,
        topic,
        reason: format!("{e:?}"),
    }
}

/// A digest as reported.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DigestReport {
    /// The topic.
    pub topic: String,
    /// FNV-1a 64 over the bytes of every message, hex.
    pub fnv: String,
    /// Number of messages.
    pub count: u64,
}

impl DigestReport {
    fn new(topic: &str, d: &Digest) -> Self {
        DigestReport {
            topic: topic.into(),
            fnv: format!("{:016x}", d.value()),
            count: d.count(),
        }
    }
}

/// A process's own timing summary (`<role>.timing.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcTiming {
    /// Schema version.
    pub schema_version: u32,
    /// plant, ctrl or mixer.
    pub role: String,
    /// Process id.
    pub pid: u32,
    /// realtime, lockstep or event.
    pub mode: String,
    /// How the run ended for this process.
    pub outcome: Outcome,
    /// Hash of the configuration flown.
    pub config_hash: String,
    /// Start epoch, CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// Period, ns.
    pub period_ns: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles planned (N; the plant adds the final step to x_N).
    pub cycles_planned: u64,
    /// Cycle ranges `[first, last]` this process did not run.
    pub missing_cycles: Vec<[u64; 2]>,
    /// Cycles whose work ended after the next phase's start.
    pub deadline_misses: u64,
    /// Cycles whose work ended after the next period's start.
    pub overruns: u64,
    /// Cycles with no new input.
    pub stale_inputs: u64,
    /// Input samples never used (sequence gaps and superseded samples).
    pub lost_samples: u64,
    /// Wake-up latency: actual wake minus deadline (lockstep/event stages: minus the
    /// upstream publish stamp).
    pub wake_ns: Summary,
    /// Work time: wake to end of publish.
    pub exec_ns: Summary,
    /// Input age at read: read time minus the input's publish stamp.
    pub input_age_ns: Summary,
    /// iceoryx2 cost per cycle: receive plus publish.
    pub ipc_ns: Summary,
    /// iceoryx2 publish cost (loan, write, send).
    pub ipc_publish_ns: Summary,
    /// iceoryx2 receive cost (draining the subscriber).
    pub ipc_receive_ns: Summary,
    /// Event notify cost (lockstep and event mode).
    pub notify_ns: Summary,
    /// Scheduling obtained.
    pub scheduler: SchedReport,
    /// What this process sent.
    pub sent: DigestReport,
    /// What this process received.
    pub received: DigestReport,
    /// First wake, ns.
    pub first_wake_ns: u64,
    /// Last end of work, ns.
    pub last_end_ns: u64,
}

/// How long before its first slot a timer-driven process starts ticking on the cycle grid
/// (without work), ns; see `Io::warm_up`.
pub const PREROLL_NS: u64 = 20_000_000;

/// Everything one role needs: its input and output ports and their bookkeeping.
struct Io<I: Wire, O: Wire> {
    sub: Subscriber<ipc::Service, I, ()>,
    publ: Publisher<ipc::Service, O, ()>,
    listener: Listener<ipc::Service>,
    notifier: Notifier<ipc::Service>,
    received: Digest,
    sent: Digest,
    last_seq: Option<u64>,
    newest: Option<I>,
}

/// What a drain of the input found.
#[derive(Clone, Copy)]
struct Drained {
    fresh: bool,
    lost: u64,
    cost_ns: u64,
}

impl<I: Wire, O: Wire> Io<I, O> {
    fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<Self, ShellError> {
        Ok(Io {
            sub: svc::subscriber::<I>(node, prefix, I::TOPIC, Qos::Data)?,
            publ: svc::publisher::<O>(node, prefix, O::TOPIC, Qos::Data)?,
            listener: svc::listener(node, prefix, I::TOPIC)?,
            notifier: svc::notifier(node, prefix, O::TOPIC)?,
            received: Digest::default(),
            sent: Digest::default(),
            last_seq: None,
            newest: None,
        })
    }

    /// Receives everything queued; keeps the newest; counts gaps and superseded samples.
    /// `cost_ns` is the iceoryx2 part only: each `receive` (the last one finds the queue
    /// empty), the payload copy and the sample's release; the digest is left out.
    #[inline]
    fn drain(&mut self) -> Result<Drained, ShellError> {
        let mut n = 0u64;
        let mut lost = 0u64;
        let mut cost_ns = 0u64;
        loop {
            let t = now_ns();
            let got = self
                .sub
                .receive()
                .map_err(|e| io_err("receive", I::TOPIC, e))?
                .map(|s| *s.payload());
            cost_ns += now_ns() - t;
            let Some(m) = got else { break };
            self.received.add(&m);
            let seq = m.header().seq;
            if let Some(last) = self.last_seq {
                lost += seq.saturating_sub(last + 1);
            }
            self.last_seq = Some(seq);
            self.newest = Some(m);
            n += 1;
        }
        Ok(Drained {
            fresh: n > 0,
            lost: lost + n.saturating_sub(1),
            cost_ns,
        })
    }

    /// Stamps and publishes `msg` zero-copy; returns the publish cost (loan, write, send;
    /// the digest is left out).
    #[inline]
    fn publish(&mut self, msg: &mut O) -> Result<u64, ShellError> {
        let t = now_ns();
        msg.header_mut().t_ns = t;
        let sample = self
            .publ
            .loan_uninit()
            .map_err(|e| io_err("loan", O::TOPIC, e))?;
        let sample = sample.write_payload(*msg);
        sample.send().map_err(|e| io_err("send", O::TOPIC, e))?;
        let cost = now_ns() - t;
        self.sent.add(msg);
        Ok(cost)
    }

    /// Before the first cycle: connects the ports to their peers (the first `receive` and
    /// `send` would otherwise map the peers' segments inside cycle 0), then, if
    /// `first_slot` is given, ticks on the cycle grid for the last [`PREROLL_NS`] before
    /// it, doing nothing but an empty receive, so that the first real cycle neither wakes
    /// from a long sleep nor runs cold.
    fn warm_up(&mut self, first_slot: Option<(u64, u64)>) -> Result<(), ShellError> {
        self.sub
            .update_connections()
            .map_err(|e| io_err("connect", I::TOPIC, e))?;
        self.publ
            .update_connections()
            .map_err(|e| io_err("connect", O::TOPIC, e))?;
        let Some((first, period)) = first_slot else {
            return Ok(());
        };
        let ticks = PREROLL_NS.div_ceil(period.max(1));
        let mut t = first.saturating_sub(ticks * period);
        while t < first && now_ns() < first && !termination_requested() {
            if t > now_ns() && sleep_until(t) == Wake::Interrupted {
                continue;
            }
            let _ = self.sub.has_samples();
            t += period;
        }
        Ok(())
    }

    #[inline]
    fn notify(&self) -> Result<u64, ShellError> {
        let t = now_ns();
        self.notifier
            .notify()
            .map_err(|e| io_err("notify", O::TOPIC, e))?;
        Ok(now_ns() - t)
    }

    /// Blocks until an input event or `timeout`. A signal (EINTR) is a wake-up: the
    /// caller checks the termination flag.
    #[inline]
    fn wait(&self, timeout: Duration) -> Result<(), ShellError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(io_err("wait", I::TOPIC, e)),
        }
    }
}

struct Hists {
    wake: Hist,
    exec: Hist,
    age: Hist,
    ipc: Hist,
    publish: Hist,
    receive: Hist,
    notify: Hist,
}

impl Hists {
    fn new() -> Result<Self, HistCreateError> {
        Ok(Hists {
            wake: Hist::new()?,
            exec: Hist::new()?,
            age: Hist::new()?,
            ipc: Hist::new()?,
            publish: Hist::new()?,
            receive: Hist::new()?,
            notify: Hist::new()?,
        })
    }
}

/// The handshake side of a process.
struct Handshake {
    status: Publisher<ipc::Service, Status, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    me: Status,
}

impl Handshake {
    fn open(
        node: &Node<ipc::Service>,
        prefix: &str,
        role: Role,
        cfg_hash: u64,
    ) -> Result<Self, ShellError> {
        Ok(Handshake {
            status: svc::publisher::<Status>(node, prefix, "status", Qos::Status)?,
            commands: svc::subscriber::<Command>(node, prefix, "command", Qos::Command)?,
            me: Status {
                role: role as u32,
                pid: std::process::id(),
                cpu: -1,
                config_hash: cfg_hash,
                ..Status::default()
            },
        })
    }

    fn send(&mut self, st: u32, cycles: u64) {
        self.me.state = st;
        self.me.cycles = cycles;
        self.me.seq += 1;
        let _ = self.status.send_copy(self.me);
    }

    /// The newest command, if any arrived.
    fn poll(&self) -> Option<Command> {
        let mut last = None;
        while let Ok(Some(c)) = self.commands.receive() {
            last = Some(*c.payload());
        }
        last
    }

    /// Announces READY until START (or ABORT, timeout, termination).
    fn wait_start(&mut self, timeout: Duration) -> Result<Option<Command>, ShellError> {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut next = 0;
        loop {
            if termination_requested() {
                return Ok(None);
            }
            if let Some(c) = self.poll() {
                match c.kind {
                    command::START => {
                        if c.config_hash != self.me.config_hash {
                            return Err(ShellError::HashMismatch {
                                ours: self.me.config_hash,
                                theirs: c.config_hash,
                            });
                        }
                        self.send(state::ARMED, 0);
                        return Ok(Some(c));
                    }
                    command::ABORT | command::STOP => return Err(ShellError::Aborted),
                    _ => {}
                }
            }
            let now = now_ns();
            if now > end {
                return Err(ShellError::StartTimeout(timeout.as_secs()));
            }
            if now >= next {
                self.send(state::READY, 0);
                next = now + 20_000_000;
            }
            sleep_for(2_000_000);
        }
    }

    /// After the flight: publish the final state until STOP, termination or the timeout.
    fn linger(&mut self, st: u32, cycles: u64, timeout: Duration) {
        let end = now_ns() + timeout.as_nanos() as u64;
        let mut next = 0;
        while !termination_requested() && now_ns() < end {
            if let Some(c) = self.poll() {
                if c.kind == command::STOP || c.kind == command::ABORT {
                    return;
                }
            }
            let now = now_ns();
            if now >= next {
                self.send(st, cycles);
                next = now + 50_000_000;
            }
            sleep_for(5_000_000);
        }
    }
}

/// Common per-process state of a run.
struct Run<O: Wire> {
    role: Role,
    mode: Mode,
    t0: u64,
    period: u64,
    phase_c: u64,
    phase_m: u64,
    log: Vec<CycleRecord<O>>,
    hists: Hists,
    misses: u64,
    overruns: u64,
    stale: u64,
    lost: u64,
    done_cycles: u64,
}

impl<O: Wire> Run<O> {
    fn new(role: Role, slots: usize, hists: Hists) -> Self {
        let mut log = Vec::with_capacity(slots);
        log.resize(slots, CycleRecord::default());
        Run {
            role,
            mode: Mode::Realtime,
            t0: 0,
            period: 0,
            phase_c: 0,
            phase_m: 0,
            log,
            hists,
            misses: 0,
            overruns: 0,
            stale: 0,
            lost: 0,
            done_cycles: 0,
        }
    }

    fn arm(&mut self, c: &Command, period: u64) {
        self.mode = Mode::from_u32(c.mode).unwrap_or(Mode::Realtime);
        self.t0 = c.t0_ns;
        self.period = period;
        self.phase_c = c.phase_c_ns;
        self.phase_m = c.phase_m_ns;
    }

    /// Start of cycle `k`'s slot for this role.
    #[inline]
    fn slot_start(&self, k: u64) -> u64 {
        let phase = match self.role {
            Role::Plant => 0,
            Role::Ctrl => self.phase_c,
            Role::Mixer => self.phase_m,
        };
        self.t0 + k * self.period + phase
    }

    /// The deadline of cycle `k`: the start of the next phase in the chain.
    #[inline]
    fn deadline(&self, k: u64) -> u64 {
        let base = self.t0 + k * self.period;
        match (self.mode, self.role) {
            (Mode::Lockstep, _) => u64::MAX,
            (_, Role::Plant) => base + self.phase_c,
            (Mode::Realtime, Role::Ctrl) => base + self.phase_m,
            _ => base + self.period,
        }
    }

    /// Records cycle `k` and its timing (no allocation).
    #[inline]
    fn record(&mut self, k: usize, mut rec: CycleRecord<O>) {
        let ki = k as u64;
        let end = rec.end_ns;
        if self.mode != Mode::Lockstep {
            if end > self.deadline(ki) {
                rec.flags |= flags::MISSED;
                self.misses += 1;
            }
            let period_end = match (self.mode, self.role) {
                (Mode::Realtime, _) | (_, Role::Plant) => self.slot_start(ki) + self.period,
                _ => self.t0 + (ki + 2) * self.period,
            };
            if end > period_end {
                rec.overrun = true;
                self.overruns += 1;
            }
        }
        if rec.flags & flags::STALE != 0 {
            self.stale += 1;
        }
        let h = &mut self.hists;
        h.wake.record(rec.wake_ns.saturating_sub(rec.deadline_ns));
        h.exec.record(end.saturating_sub(rec.wake_ns));
        if rec.input.t_ns != 0 && rec.flags & flags::STALE == 0 {
            h.age.record(rec.wake_ns.saturating_sub(rec.input.t_ns));
        }
        h.receive.record(u64::from(rec.receive_ns));
        if rec.published {
            h.publish.record(u64::from(rec.publish_ns));
        }
        h.ipc
            .record(u64::from(rec.receive_ns) + u64::from(rec.publish_ns));
        rec.present = true;
        if let Some(slot) = self.log.get_mut(k) {
            *slot = rec;
        }
        self.done_cycles += 1;
    }

    fn missing(&self) -> Vec<[u64; 2]> {
        let mut out: Vec<[u64; 2]> = Vec::new();
        for (k, r) in self.log.iter().enumerate() {
            if !r.present {
                let k = k as u64;
                match out.last_mut() {
                    Some(last) if last[1] + 1 == k => last[1] = k,
                    _ => out.push([k, k]),
                }
            }
        }
        out
    }
}

fn cycles_as_u32(ns: u64) -> u32 {
    ns.min(u64::from(u32::MAX)) as u32
}

/// Shared setup of every role: signals, node, handshake ports.
fn setup(role: Role, opts: &ShellOptions) -> Result<(Node<ipc::Service>, Handshake), ShellError> {
    signals::install_termination_handlers()?;
    svc::quiet_logs();
    let node = svc::node(&format!("quadrig-{}-{}", role.name(), std::process::id()))?;
    let hs = Handshake::open(&node, &opts.prefix, role, opts.config.hash())?;
    Ok((node, hs))
}

fn apply_sched(opts: &ShellOptions, hs: &mut Handshake, role: Role) -> SchedReport {
    let rep = sched::apply(&opts.sched);
    for w in &rep.warnings {
        eprintln!("{}-proc: warning: {w}", role.name());
    }
    hs.me.fifo = u32::from(rep.policy == "SCHED_FIFO");
    hs.me.priority = rep.priority.max(0) as u32;
    hs.me.cpu = rep.cpu.map_or(-1, |c| c as i32);
    rep
}

/// After the loop: back to SCHED_OTHER before writing the outputs (see
/// [`sched::leave_realtime`]).
fn back_to_other(role: Role) {
    if let Err(e) = sched::leave_realtime() {
        eprintln!("{}-proc: warning: {e}", role.name());
    }
}

/// Whether the starter asked to stop (checked once per cycle; one empty receive).
#[inline]
fn stop_requested(hs: &Handshake) -> bool {
    if termination_requested() {
        return true;
    }
    matches!(hs.poll(), Some(c) if c.kind == command::STOP || c.kind == command::ABORT)
}

#[inline]
fn inject(opts: &ShellOptions, k: u64) {
    if opts.inject_every > 0
        && opts.inject_delay_us > 0
        && k % opts.inject_every == opts.inject_every - 1
    {
        sleep_for(opts.inject_delay_us * 1000);
    }
}

/// The life of one process around its cycle loop, shared by the three roles: open the
/// node, the handshake and the ports; apply the scheduling; wait for START; warm up on the
/// cycle grid (`timed(mode)`: whether this role wakes on a timer in that mode); fly
/// (`fly`); drop back to SCHED_OTHER; write the outputs.
fn run_role<I: Wire, O: Wire>(
    opts: &ShellOptions,
    role: Role,
    log_cycles: usize,
    timed: fn(Mode) -> bool,
    fly: impl FnOnce(&Handshake, &mut Io<I, O>, &mut Run<O>) -> Result<Outcome, ShellError>,
) -> Result<Outcome, ShellError> {
    let (node, mut hs) = setup(role, opts)?;
    let mut io = Io::<I, O>::open(&node, &opts.prefix)?;
    let mut run = Run::<O>::new(role, log_cycles, Hists::new()?);
    let rep = apply_sched(opts, &mut hs, role);
    let Some(cmd) = hs.wait_start(opts.start_timeout)? else {
        return finish(
            opts,
            &mut hs,
            &run,
            rep,
            &io.sent,
            &io.received,
            Outcome::Terminated,
        );
    };
    run.arm(&cmd, (opts.config.sim.period() * 1e9).round() as u64);
    io.warm_up(timed(run.mode).then(|| (run.slot_start(0), run.period)))?;
    let res = fly(&hs, &mut io, &mut run);
    back_to_other(role);
    let outcome = *res.as_ref().unwrap_or(&Outcome::Failed);
    finish(opts, &mut hs, &run, rep, &io.sent, &io.received, outcome)?;
    res
}

/// Runs the plant process: `backend` produces the states (the simulator, or a bridge).
pub fn run_plant(
    opts: &ShellOptions,
    backend: &mut dyn PlantBackend,
) -> Result<Outcome, ShellError> {
    // The plant logs x_0 .. x_N: one row more than the cycles.
    run_role::<MotorCmd, PlantState>(
        opts,
        Role::Plant,
        opts.config.sim.cycles() + 1,
        |mode| mode != Mode::Lockstep,
        |hs, io, run| plant_loop(opts, hs, io, run, backend),
    )
}

fn plant_loop(
    opts: &ShellOptions,
    hs: &Handshake,
    io: &mut Io<MotorCmd, PlantState>,
    run: &mut Run<PlantState>,
    backend: &mut dyn PlantBackend,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles();
    let zero = MotorCmd::default();
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mut outcome = Outcome::Done;
    let mut k: u64 = 0;
    while k <= n as u64 {
        if stop_requested(hs) {
            outcome = Outcome::Terminated;
            break;
        }
        let mut rec = CycleRecord::<PlantState>::default();
        let d;
        if run.mode == Mode::Lockstep && k > 0 {
            // Wait for m_{k-1}.
            let since = now_ns();
            let mut got = None;
            loop {
                let dr = io.drain()?;
                if dr.fresh {
                    got = Some(dr);
                    break;
                }
                if termination_requested() || now_ns() - since > input_timeout {
                    break;
                }
                io.wait(Duration::from_millis(50))?;
            }
            let Some(dr) = got else {
                if termination_requested() {
                    outcome = Outcome::Terminated;
                    break;
                }
                return Err(ShellError::InputTimeout {
                    topic: MotorCmd::TOPIC,
                    cycle: k,
                    secs: opts.input_timeout.as_secs(),
                });
            };
            rec.wake_ns = now_ns();
            rec.receive_ns = cycles_as_u32(dr.cost_ns);
            if dr.lost > 0 {
                rec.flags |= flags::LOST;
                run.lost += dr.lost;
            }
            d = io.newest.map_or(rec.wake_ns, |m| m.header.t_ns);
        } else {
            d = if run.mode == Mode::Lockstep {
                now_ns()
            } else {
                run.slot_start(k)
            };
            if sleep_until(d) == Wake::Interrupted {
                continue;
            }
            rec.wake_ns = now_ns();
            if k > 0 {
                let dr = io.drain()?;
                rec.receive_ns = cycles_as_u32(dr.cost_ns);
                if dr.lost > 0 {
                    rec.flags |= flags::LOST;
                    run.lost += dr.lost;
                }
                let fresh = dr.fresh && io.newest.is_some_and(|m| m.header.tick + 1 == k);
                if !fresh {
                    rec.flags |= flags::STALE;
                }
            }
        }
        rec.deadline_ns = d;
        let input = if k == 0 {
            None
        } else {
            Some(io.newest.as_ref().unwrap_or(&zero))
        };
        rec.input = input.map_or_else(Default::default, |m| m.header);
        let mut x = backend.step(input)?;
        x.flags |= rec.flags & (flags::STALE | flags::LOST);
        if k < n as u64 {
            inject(opts, k);
            rec.publish_ns = cycles_as_u32(io.publish(&mut x)?);
            rec.published = true;
            if run.mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
        }
        rec.msg = x;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        k += 1;
        if opts.exit_after.is_some_and(|e| k >= e) && k <= n as u64 {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    Ok(outcome)
}

/// A stage between two topics: the controller or the mixer.
pub trait Stage {
    /// The role.
    const ROLE: Role;
    /// Input topic.
    type In: Wire;
    /// Output topic.
    type Out: Wire;
    /// The pure step.
    fn step(&mut self, input: &Self::In) -> Self::Out;
}

impl Stage for CtrlNode {
    const ROLE: Role = Role::Ctrl;
    type In = PlantState;
    type Out = ControlCmd;
    fn step(&mut self, input: &PlantState) -> ControlCmd {
        CtrlNode::step(self, input)
    }
}

impl Stage for MixerNode {
    const ROLE: Role = Role::Mixer;
    type In = ControlCmd;
    type Out = MotorCmd;
    fn step(&mut self, input: &ControlCmd) -> MotorCmd {
        MixerNode::step(self, input)
    }
}

/// Runs the controller or the mixer process.
pub fn run_stage<S: Stage>(opts: &ShellOptions, stage: &mut S) -> Result<Outcome, ShellError> {
    run_role::<S::In, S::Out>(
        opts,
        S::ROLE,
        opts.config.sim.cycles(),
        |mode| mode == Mode::Realtime,
        |hs, io, run| stage_loop(opts, hs, io, run, stage),
    )
}

fn stage_loop<S: Stage>(
    opts: &ShellOptions,
    hs: &Handshake,
    io: &mut Io<S::In, S::Out>,
    run: &mut Run<S::Out>,
    stage: &mut S,
) -> Result<Outcome, ShellError> {
    let n = opts.config.sim.cycles() as u64;
    let input_timeout = opts.input_timeout.as_nanos() as u64;
    let mut held = S::Out::default();
    let mut outcome = Outcome::Done;
    let mut k: u64 = 0;
    let mut last_input = now_ns();
    while k < n {
        if stop_requested(hs) {
            outcome = Outcome::Terminated;
            break;
        }
        let mut rec = CycleRecord::<S::Out>::default();
        let dr;
        if run.mode == Mode::Realtime {
            let d = run.slot_start(k);
            let now = now_ns();
            if now >= d + run.period {
                // Woken too late for this slot (stopped, preempted): skip to the current
                // one. The skipped cycles stay absent from the log and count as misses.
                let phase = d - run.t0 - k * run.period;
                let j = ((now - run.t0 - phase) / run.period).min(n);
                run.misses += j - k;
                k = j;
                continue;
            }
            if sleep_until(d) == Wake::Interrupted {
                continue;
            }
            rec.wake_ns = now_ns();
            rec.deadline_ns = d;
            dr = io.drain()?;
            let fresh = dr.fresh && io.newest.is_some_and(|m| m.header().tick == k);
            if !fresh {
                rec.flags |= flags::STALE;
            }
        } else {
            // Lockstep and event: woken by the upstream event.
            let d = loop {
                let d = io.drain()?;
                if d.fresh {
                    break Some(d);
                }
                let now = now_ns();
                if termination_requested() || now - last_input > input_timeout {
                    break None;
                }
                if stop_requested(hs) {
                    break None;
                }
                io.wait(Duration::from_millis(50))?;
            };
            let Some(d) = d else {
                if termination_requested() {
                    outcome = Outcome::Terminated;
                    break;
                }
                if now_ns() - last_input > input_timeout {
                    return Err(ShellError::InputTimeout {
                        topic: S::In::TOPIC,
                        cycle: k,
                        secs: opts.input_timeout.as_secs(),
                    });
                }
                outcome = Outcome::Terminated;
                break;
            };
            rec.wake_ns = now_ns();
            last_input = rec.wake_ns;
            dr = d;
            let tick = io.newest.map_or(k, |m| m.header().tick);
            if tick >= n {
                continue;
            }
            k = tick;
            rec.deadline_ns = io.newest.map_or(rec.wake_ns, |m| m.header().t_ns);
        }
        rec.receive_ns = cycles_as_u32(dr.cost_ns);
        if dr.lost > 0 {
            rec.flags |= flags::LOST;
            run.lost += dr.lost;
        }
        if let (true, Some(input)) = (dr.fresh, io.newest) {
            rec.input = *input.header();
            let mut out = stage.step(&input);
            *out.flags_mut() |= input.flags() & (flags::STALE | flags::LOST)
                | rec.flags & (flags::STALE | flags::LOST);
            inject(opts, k);
            rec.publish_ns = cycles_as_u32(io.publish(&mut out)?);
            rec.published = true;
            if run.mode != Mode::Realtime {
                let c = io.notify()?;
                run.hists.notify.record(c);
            }
            held = out;
        }
        rec.msg = held;
        rec.end_ns = now_ns();
        run.record(k as usize, rec);
        k += 1;
        if opts.exit_after.is_some_and(|e| run.done_cycles >= e) && k < n {
            outcome = Outcome::ExitedEarly;
            break;
        }
    }
    Ok(outcome)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ShellError> {
    std::fs::write(path, bytes).map_err(|source| ShellError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Writes the log, the timing summary and the histograms; then tells the starter and
/// lingers until STOP (not after `--exit-after`, which exits at once).
fn finish<O: Wire>(
    opts: &ShellOptions,
    hs: &mut Handshake,
    run: &Run<O>,
    scheduler: SchedReport,
    sent: &Digest,
    received: &Digest,
    outcome: Outcome,
) -> Result<Outcome, ShellError> {
    let name = run.role.name();
    let dir = &opts.out_dir;
    let log_path = dir.join(format!("{name}.csv"));
    cyclelog::write(&log_path, &run.log).map_err(|source| ShellError::Write {
        path: log_path.display().to_string(),
        source,
    })?;
    let h = &run.hists;
    let first_wake = run.log.iter().find(|r| r.present).map_or(0, |r| r.wake_ns);
    let last_end = run
        .log
        .iter()
        .rev()
        .find(|r| r.present)
        .map_or(0, |r| r.end_ns);
    let in_topic = match run.role {
        Role::Plant => MotorCmd::TOPIC,
        Role::Ctrl => PlantState::TOPIC,
        Role::Mixer => ControlCmd::TOPIC,
    };
    let t = ProcTiming {
        schema_version: quadrig::config::SCHEMA_VERSION,
        role: name.into(),
        pid: std::process::id(),
        mode: run.mode.name().into(),
        outcome,
        config_hash: format!("{:016x}", opts.config.hash()),
        t0_ns: run.t0,
        period_ns: run.period,
        cycles: run.done_cycles,
        cycles_planned: run.log.len() as u64,
        missing_cycles: run.missing(),
        deadline_misses: run.misses,
        overruns: run.overruns,
        stale_inputs: run.stale,
        lost_samples: run.lost,
        wake_ns: h.wake.summary(),
        exec_ns: h.exec.summary(),
        input_age_ns: h.age.summary(),
        ipc_ns: h.ipc.summary(),
        ipc_publish_ns: h.publish.summary(),
        ipc_receive_ns: h.receive.summary(),
        notify_ns: h.notify.summary(),
        scheduler,
        sent: DigestReport::new(O::TOPIC, sent),
        received: DigestReport::new(in_topic, received),
        first_wake_ns: first_wake,
        last_end_ns: last_end,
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
    let st = if outcome == Outcome::Done {
        state::DONE
    } else {
        state::FAILED
    };
    match outcome {
        Outcome::Done | Outcome::Terminated => hs.linger(st, run.done_cycles, opts.linger_timeout),
        Outcome::ExitedEarly | Outcome::Failed => hs.send(st, run.done_cycles),
    }
    Ok(outcome)
}
