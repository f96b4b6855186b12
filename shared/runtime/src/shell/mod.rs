//! The process shell shared by `plant-proc`, `ctrl-proc` and `mixer-proc`: open the
//! services, set up scheduling, take part in the [`crate::handshake`], run the cycle loop
//! of the [`crate::Mode`] the starter chose, call the node's `step`, publish zero-copy,
//! record timing (each cycle's record into the process's memory-mapped cycle file,
//! [`crate::cycle_file`], which survives a kill), and write the process's own log, timing
//! summary and histograms at exit.
//!
//! The hot loop does not allocate, log or lock: the cycle file and the histograms are
//! made before the handshake, the inputs are copied out of shared memory (they are
//! `Copy`), and errors are the only path that builds a string.
//!
//! The parts: `error` ([`ShellError`]), `report` ([`ProcTiming`], [`DigestReport`]), `ports`
//! (the data ports and their drain), `handshake` (the process side of the handshake), `run`
//! (the cycle log, histograms and counters), `plant_loop` and `stage_loop` (the two cycle
//! loops), `output` (the files written at exit), `rebuild` (the timing summary rebuilt from
//! a cycle file, for a process that could not write one). The per-cycle decisions are
//! [`crate::cycle`]'s.

mod error;
mod handshake;
mod output;
mod plant_loop;
mod ports;
mod rebuild;
mod report;
mod run;
mod stage_loop;

pub use error::ShellError;
pub use ports::PREROLL_NS;
pub use rebuild::{rebuild_timing, Rebuilder, Rebuilt};
pub use report::LinkReport;
pub use report::{DigestReport, MissingTotal, ProcTiming};

use crate::clock::{now_ns, sleep_for};
use crate::cycle;
use crate::cycle_file::{self as cf, CycleFile, CycleFileSpec, Opened};
use crate::ipc as svc;
use crate::nonce::RunNonce;
use crate::sched::{self, SchedReport, SchedRequest};
use crate::signals;
use crate::{Mode, Role};
use handshake::Handshake;
use iceoryx2::prelude::*;
use output::finish;
use plant_loop::plant_loop;
use ports::Io;
use quadrig::config::RunConfig;
use quadrig::node::{CtrlNode, Flight, MixerNode, PlantBackend};
use quadrig_msg::Topic;
use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
use run::{Hists, Run};
use serde::{Deserialize, Serialize};
use stage_loop::stage_loop;
use std::path::PathBuf;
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
    /// The run's nonce ([`crate::nonce`]; none by default): commands carrying another are
    /// ignored.
    pub nonce: RunNonce,
}

impl ShellOptions {
    /// Defaults for a run: 30 s to START, 5 s input timeout, 10 s linger, no diagnostics,
    /// no nonce.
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
            nonce: RunNonce::NONE,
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

/// Shared setup of every role: signals and the node. Dead nodes are cleaned first, so the
/// ports of a killed process of this role (its publisher above all, one per topic) are
/// free again before this one opens its own.
fn setup(role: Role) -> Result<Node<ipc::Service>, ShellError> {
    signals::install_termination_handlers()?;
    svc::quiet_logs();
    svc::cleanup_dead_nodes();
    Ok(svc::node(&format!(
        "quadrig-{}-{}",
        role.name(),
        std::process::id()
    ))?)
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

/// How long a lockstep or event wait blocks at a time before it checks for STOP and sends
/// its heartbeat: the heartbeat interval, so that a waiting process never looks hung.
pub(super) const WAIT_SLICE: Duration = Duration::from_nanos(crate::handshake::HEARTBEAT_NS);

/// Diagnostic: sleeps `inject_delay_us` inside the work of every `inject_every`-th cycle.
#[inline]
pub(super) fn inject(opts: &ShellOptions, k: u64) {
    if opts.inject_every > 0
        && opts.inject_delay_us > 0
        && k % opts.inject_every == opts.inject_every - 1
    {
        sleep_for(opts.inject_delay_us * 1000);
    }
}

/// Opens the role's cycle file `<role>.cycles` in the output directory: the one of this
/// flight if it is there (a restarted process goes on writing into it), else a new one in
/// memory, linked from there ([`cf::open_in_memory`]; moved in at exit, [`cf::settle`]).
fn open_log<O: Topic>(
    opts: &ShellOptions,
    role: Role,
    slots: usize,
) -> Result<CycleFile<O>, ShellError> {
    let path = opts.out_dir.join(format!("{}.cycles", role.name()));
    let spec = CycleFileSpec {
        role,
        capacity: opts.config.sim.ring_slots(),
        planned: slots as u64,
        config_hash: opts.config.hash(),
        period_ns: (opts.config.sim.period() * 1e9).round() as u64,
        run_id: cf::run_id(&opts.prefix),
    };
    let mem = cf::memory_dir();
    if mem.as_ref().is_some_and(|m| !m.tmpfs) {
        eprintln!(
            "{}-proc: warning: {} is not a tmpfs: writeback may fault the loop on its cycle file",
            role.name(),
            cf::CYCLE_DIR_ENV
        );
    } else if mem.is_none() {
        eprintln!(
            "{}-proc: warning: no tmpfs for the cycle file (/dev/shm, or {}): it stays in {}, where writeback may fault the loop",
            role.name(),
            cf::CYCLE_DIR_ENV,
            opts.out_dir.display()
        );
    }
    let (log, how) = cf::open_in_memory(&path, mem.as_ref(), &spec)?;
    match how {
        Opened::Created => {}
        Opened::Reopened { generation } => eprintln!(
            "{}-proc: reopened {} as its writer no. {generation}",
            role.name(),
            path.display()
        ),
        Opened::Replaced { reason } => eprintln!(
            "{}-proc: warning: replaced {} ({reason})",
            role.name(),
            path.display()
        ),
    }
    Ok(log)
}

/// The life of one process around its cycle loop, shared by the three roles: open the
/// node, the ports and the handshake; apply the scheduling; wait for START; get ready
/// (`ready`, in the lead before the start epoch, with the handshake for its heartbeat);
/// warm up on the cycle grid if this role wakes on a timer in that mode
/// ([`cycle::timer_driven`]); fly (`fly`); drop back to SCHED_OTHER; write the outputs.
fn run_role<I: Topic, O: Topic, A: Topic>(
    opts: &ShellOptions,
    role: Role,
    log_cycles: usize,
    aux: bool,
    ready: impl FnOnce(&mut Handshake, &mut Run<O>) -> Result<(), ShellError>,
    fly: impl FnOnce(&mut Handshake, &mut Io<I, O, A>, &mut Run<O>) -> Result<Outcome, ShellError>,
) -> Result<Outcome, ShellError> {
    let node = setup(role)?;
    // The data ports first: a process of another run on this prefix fails here, naming
    // the topic whose publisher is taken, before it joins the handshake.
    let mut io = Io::<I, O, A>::open(&node, &opts.prefix, aux)?;
    let mut hs = Handshake::open(&node, &opts.prefix, role, opts.config.hash(), opts.nonce)?;
    let mut run = Run::<O>::new(
        role,
        open_log(opts, role, log_cycles)?,
        Hists::new()?,
        log_cycles as u64,
    );
    let rep = apply_sched(opts, &mut hs, role);
    run.log.set_sched(&rep);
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
    let timed = cycle::timer_driven(run.mode(), role);
    let res = ready(&mut hs, &mut run)
        .and_then(|()| io.warm_up(timed.then(|| (run.sched.slot_start(0), run.sched.period))))
        .and_then(|()| fly(&mut hs, &mut io, &mut run));
    hs.send(crate::handshake::state::WRITING, run.tally.cycles);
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
    // The plant logs x_0 .. x_N: one row more than the cycles. Both hooks use the
    // backend, one after the other.
    let backend = std::cell::RefCell::new(backend);
    run_role::<MotorCmd, PlantState, MotorCmd>(
        opts,
        Role::Plant,
        opts.config.sim.cycles() + 1,
        false,
        |hs, run| {
            let s = &run.sched;
            let flight = Flight {
                lockstep: run.mode() == Mode::Lockstep,
                t0_ns: s.t0,
                period_ns: s.period,
                phase_c_ns: s.phase_c,
                phase_m_ns: s.phase_m,
            };
            // The far end's first state may take seconds: the heartbeat goes on meanwhile.
            let mut keepalive = || {
                hs.keepalive(now_ns());
                !hs.stop_requested()
            };
            let mut b = backend.borrow_mut();
            let res = b.begin(&flight, &mut keepalive);
            if res.is_err() {
                b.end();
                run.link = link_report(&**b);
            }
            res.map_err(ShellError::from)
        },
        |hs, io, run| {
            let mut b = backend.borrow_mut();
            let res = plant_loop(opts, hs, io, run, &mut **b);
            b.end();
            run.link = link_report(&**b);
            res
        },
    )
}

/// The bridge's link counters for the timing summary (`None` for the simulator).
fn link_report(backend: &dyn PlantBackend) -> Option<report::LinkReport> {
    backend.link().map(|stats| report::LinkReport {
        backend: backend.describe(),
        stats,
    })
}

/// A stage between two topics: the controller or the mixer.
pub trait Stage {
    /// The role.
    const ROLE: Role;
    /// Input topic.
    type In: Topic;
    /// Output topic.
    type Out: Topic;
    /// A second input, read without waiting for it; the stage sees its newest sample
    /// (the mixer: the plant state).
    type Aux: Topic;
    /// Whether the stage reads [`Stage::Aux`] at all (opens its subscriber).
    const READS_AUX: bool;
    /// Whether the stage steps every period, with or without a fresh input (the mixer).
    /// In realtime every stage wakes on every slot; such a stage also publishes on every
    /// slot. In lockstep and event mode it is still woken by its input, but once the
    /// plant state of cycle `k` has waited [`crate::cycle::stand_in_grace_ns`] for the
    /// input of cycle `k`, it runs cycle `k` without it (and drops an input that arrives
    /// for a cycle it already ran).
    const EVERY_PERIOD: bool;
    /// The pure step of cycle `tick`: `input` is `Some` only when a new input arrived
    /// (this cycle's, or in realtime whatever came since the last slot), `aux` the newest
    /// second input. `None`: nothing to publish this cycle.
    fn step(
        &mut self,
        tick: u64,
        input: Option<&Self::In>,
        aux: Option<&Self::Aux>,
    ) -> Option<Self::Out>;
    /// Called once after START, before cycle 0, with the flight's mode and this role's
    /// schedule (a stage that waits on something outside sizes its waits from them).
    fn armed(&mut self, mode: Mode, schedule: &cycle::Schedule) {
        let _ = (mode, schedule);
    }
    /// Called after every step: an error ends the flight (the outputs are still written),
    /// for a stage whose outside part died or hung.
    fn check(&mut self) -> Result<(), ShellError> {
        Ok(())
    }
}

impl Stage for MixerNode {
    const ROLE: Role = Role::Mixer;
    type In = ControlCmd;
    type Out = MotorCmd;
    type Aux = PlantState;
    const READS_AUX: bool = true;
    const EVERY_PERIOD: bool = true;
    fn step(
        &mut self,
        tick: u64,
        input: Option<&ControlCmd>,
        aux: Option<&PlantState>,
    ) -> Option<MotorCmd> {
        Some(MixerNode::step(self, tick, input, aux))
    }
}

/// Runs the controller or the mixer process.
pub fn run_stage<S: Stage>(opts: &ShellOptions, stage: &mut S) -> Result<Outcome, ShellError> {
    run_role::<S::In, S::Out, S::Aux>(
        opts,
        S::ROLE,
        opts.config.sim.cycles(),
        S::READS_AUX,
        |_, _| Ok(()),
        |hs, io, run| {
            stage.armed(run.mode(), &run.sched);
            stage_loop(opts, hs, io, run, stage)
        },
    )
}

/// The controller stage: the node, and the relay's shared state when its law is an
/// outside program ([`crate::foreign::ForeignLaw`]).
pub struct CtrlStage {
    /// The node around the law (time-true stepping and the safety rules).
    pub node: CtrlNode,
    /// The relay, if the law is one.
    pub relay: Option<std::sync::Arc<crate::foreign::RelayHandle>>,
}

impl Stage for CtrlStage {
    const ROLE: Role = Role::Ctrl;
    type In = PlantState;
    type Out = ControlCmd;
    /// Never read (`READS_AUX` is false).
    type Aux = PlantState;
    const READS_AUX: bool = false;
    const EVERY_PERIOD: bool = false;
    fn step(
        &mut self,
        _tick: u64,
        input: Option<&PlantState>,
        _aux: Option<&PlantState>,
    ) -> Option<ControlCmd> {
        input.and_then(|s| self.node.step(s))
    }
    fn armed(&mut self, mode: Mode, s: &cycle::Schedule) {
        if let Some(r) = &self.relay {
            r.arm(mode, s.period, s.phase_c, s.phase_m);
        }
    }
    fn check(&mut self) -> Result<(), ShellError> {
        match self.relay.as_ref().and_then(|r| r.failure()) {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }
}

/// The whole of a controller process (`ctrl-proc`, or a controller of the user's own that
/// registered its laws first, [`quadrig::control::law::register`]): parses the process
/// flags ([`crate::args::ShellArgs`]; `name` is the program's name in `--help` and in
/// errors), builds the configured law (a built-in, a registered plug-in, or the relay to an
/// outside program), flies it, and exits with the outcome's status.
pub fn controller_main(name: &'static str, about: &'static str) -> ! {
    use clap::{CommandFactory, FromArgMatches};
    #[derive(clap::Parser, Debug)]
    struct Args {
        #[command(flatten)]
        shell: crate::args::ShellArgs,
    }
    let cmd = Args::command().name(name).bin_name(name).about(about);
    let args = match Args::from_arg_matches(&cmd.get_matches()) {
        Ok(a) => a,
        Err(e) => e.exit(),
    };
    type BoxError = Box<dyn std::error::Error>;
    let result = args
        .shell
        .options()
        .map_err(BoxError::from)
        .and_then(|o| fly_controller(&o).map_err(BoxError::from));
    crate::args::exit(name, result);
}

/// Flies the configured controller in this process (see [`controller_main`]).
pub fn fly_controller(o: &ShellOptions) -> Result<Outcome, ShellError> {
    let cfg = &o.config;
    match cfg
        .controller
        .plugin
        .as_ref()
        .filter(|p| !p.command.is_empty())
    {
        Some(p) => {
            let (law, relay) = crate::foreign::ForeignLaw::start(
                &o.prefix,
                &p.command,
                CtrlNode::model(cfg),
                cfg.sim.period(),
            )?;
            let mut stage = CtrlStage {
                node: CtrlNode::with_law(cfg, Box::new(law)),
                relay: Some(relay.clone()),
            };
            let res = run_stage(o, &mut stage);
            relay.stop();
            let path = o.out_dir.join("foreign.timing.json");
            let text = serde_json::to_string_pretty(&relay.timing()).unwrap_or_default();
            std::fs::write(&path, text).map_err(|source| ShellError::Write {
                path: path.display().to_string(),
                source,
            })?;
            res
        }
        None => run_stage(
            o,
            &mut CtrlStage {
                node: CtrlNode::try_new(cfg)?,
                relay: None,
            },
        ),
    }
}
