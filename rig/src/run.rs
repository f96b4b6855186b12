//! `rig run`: the three-process rig. Starts plant-proc, ctrl-proc and mixer-proc (or waits
//! for hand-started ones with `--external`), runs the handshake
//! ([`quadrig_runtime::handshake`]), supervises, stops them in order, merges their own
//! logs into the run directory and prints one report.
//!
//! [`execute`] is the reusable core (`rig bench` calls it per rate and scheduler).

pub mod host;
pub mod logs;
mod machine;
mod merge;
pub mod supervise;

pub use host::{host_verdict, worst_misses, HostReport, NotRunReport, ProcMisses};
pub use logs::LogsReport;
pub use supervise::{Fault, Restart};

use crate::cli::{choice, named_choice, ControllerChoice, FlightOptions, OutputOptions};
use crate::output;
use anyhow::{bail, Context};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use machine::Machine;
use quadrig::config::RunConfig;
use quadrig::msg::{ControlCmd, MotorCmd, PlantState};
use quadrig::sim::{evaluate, MetricsReport};
use quadrig_runtime::bridge::BackendKind;
use quadrig_runtime::clock::{now_ns, sleep_for};
use quadrig_runtime::handshake::{command, state, Command, Status};
use quadrig_runtime::ipc::{self as svc, Qos};
use quadrig_runtime::nonce::{self, RunNonce};
use quadrig_runtime::probe::{self, ProbeConfig, ProbeResult};
use quadrig_runtime::shell::ProcTiming;
use quadrig_runtime::signals::{install_termination_handlers, termination_requested};
use quadrig_runtime::timing::Summary;
use quadrig_runtime::{Mode, Role};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};

/// Options of `rig run`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RunArgs {
    #[command(flatten)]
    /// The flight (same flags as `rig sim`).
    pub flight: FlightOptions,
    #[command(flatten)]
    /// The controller (same flags as `rig sim`).
    pub controller: ControllerChoice,
    /// realtime (time-triggered phases on the wall clock), lockstep (each process waits for
    /// its input; deterministic, bit-identical to `rig sim`) or event (plant on its timer,
    /// controller and mixer woken by events) [default: realtime].
    #[arg(long, value_name = "MODE", value_parser = choice(&MODES, Mode::name))]
    pub mode: Option<Mode>,
    /// Phases of the controller and the mixer inside the period, as fractions of T in
    /// (0, 1) (`0.333,0.667`) or in microseconds (`300us,600us`), 0 < C < M < T [default:
    /// T/3, 2T/3].
    #[arg(long, value_name = "C,M", value_parser = parse_phases)]
    pub phases: Option<Phases>,
    /// Pin plant, controller and mixer to these CPUs (`0,1,1`; `-` leaves one unpinned,
    /// `-,-,-` all). Default in every mode: all three on the last CPU the
    /// launcher may use, since their phases never overlap; one CPU kept busy at 3x the rate
    /// wakes faster than CPUs left idle between ticks, and the payloads stay in its caches
    /// (measured on a 2-vCPU VM at 4 kHz: 0.06 % misses pinned together, 0.6 % unpinned).
    /// In lockstep the same pinning makes each hand-over a same-CPU wake-up (measured:
    /// 50,000 closed-loop steps/s pinned, 23,500 unpinned) [default: N,N,N with N the last
    /// allowed CPU].
    #[arg(long, value_name = "P,C,M", allow_hyphen_values = true, value_parser = parse_cpus)]
    pub cpus: Option<[Option<usize>; 3]>,
    /// Do not keep the rig's CPUs awake. By default, in realtime and event mode with the
    /// processes pinned, the launcher runs one SCHED_IDLE spinning thread on each of their
    /// CPUs for the flight: it yields to everything, but stops the CPU from halting between
    /// ticks, which on a VM costs a host reschedule per wake-up (measured on a 2-vCPU VM at
    /// 1 kHz: wake-up p50 32 us -> 4 us, p99 150 us -> 10 us). It uses those CPUs' idle time.
    #[arg(long)]
    pub no_keep_awake: bool,
    /// SCHED_FIFO priorities of plant, controller and mixer, each in 1..=99 (`-` leaves
    /// a process at its own default) [default: 80,79,78].
    #[arg(long, value_name = "P,C,M", allow_hyphen_values = true, value_parser = parse_prio)]
    pub prio: Option<[Option<u8>; 3]>,
    /// Scheduling policy of the three processes [default: auto].
    #[arg(long, value_name = "POLICY", value_enum)]
    pub sched: Option<Scheduling>,
    #[command(flatten)]
    /// The run directory's root, `--json`, `--no-plots` (same flags as `rig sim`).
    pub output: OutputOptions,
    #[command(flatten)]
    pub rec: crate::cli::RecordingOptions,
    /// Where plant-proc, ctrl-proc and mixer-proc are [default: next to this executable].
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// iceoryx2 service prefix of the run [default: unique per run, from pid and time].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,
    /// Start no processes: wait for three hand-started ones on --prefix (each started with
    /// `--prefix PREFIX --config FILE --out-dir DIR`, FILE from `rig run --print-config`),
    /// check their configuration hashes, send the start epoch, and collect their outputs
    /// from --external-dir. The run's nonce is QUADRIG_RUN_NONCE (hex) or the file named by
    /// QUADRIG_RUN_NONCE_FILE (mode 0600), exported the same in each process's shell and in
    /// this one; with neither set on any side there is no nonce (every same-user process on
    /// the prefix is trusted). Without --external the launcher makes a fresh nonce per run
    /// and hands it to its children in their environment.
    #[arg(long, requires = "prefix")]
    pub external: bool,
    /// With --external: the --out-dir the hand-started processes write to [default: .].
    #[arg(long, value_name = "DIR")]
    pub external_dir: Option<PathBuf>,
    /// What the plant process flies: `sim` (the built-in simulator), or a bridge in its
    /// place to an external simulator or a vehicle: `px4-mavlink` (PX4's simulator MAVLink
    /// interface, e.g. jMAVSim, Gazebo Classic, RotorPy), `ardupilot-json` (ArduPilot's
    /// JSON physics interface) or `native` (the rig's own protocol; docs/bridges.md). The
    /// controller and the mixer are the same processes whichever it is [default: sim].
    #[arg(long, value_name = "PLANT",
          value_parser = named_choice(BackendKind::NAMES, BackendKind::parse))]
    pub plant: Option<BackendKind>,
    /// The bridge's far end: px4-mavlink `tcp:HOST:PORT` (default tcp:127.0.0.1:4560) or
    /// `udp:HOST:PORT`; ardupilot-json HOST:PORT (default 127.0.0.1:9002); native
    /// HOST:PORT (default 127.0.0.1:9100).
    #[arg(long, value_name = "ADDR")]
    pub plant_addr: Option<String>,
    /// Over a bridge: silence from the far end after which the link is lost, in ms, in
    /// (0, 60000]: the mixer's failsafe engages and the run ends with an error naming the
    /// link [default: 250].
    #[arg(long, value_name = "MS", value_parser = parse_bridge_ms, allow_negative_numbers = true)]
    pub link_timeout_ms: Option<f64>,
    /// Over a bridge: how long one step waits for a fresh state before the plant flies on
    /// with the newest one held, in ms, in (0, 60000]; in realtime at most half a period
    /// as well [default: 20].
    #[arg(long, value_name = "MS", value_parser = parse_bridge_ms, allow_negative_numbers = true)]
    pub step_timeout_ms: Option<f64>,
    /// Serve the flight live over the Foxglove WebSocket protocol on ADDR (open it in
    /// Foxglove with "Open connection", `ws://ADDR`): the pose, the state and the commands,
    /// 50 messages per second per channel, read through extra subscribers from a thread
    /// kept off the rig's CPUs [default ADDR: 127.0.0.1:8765].
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// Print the resolved configuration TOML (what the processes take with --config) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Seconds to wait for the three processes to report ready, in (0, 86400] [default: 20].
    #[arg(long, value_name = "SEC", value_parser = parse_ready_timeout, allow_negative_numbers = true)]
    pub ready_timeout: Option<f64>,
    /// Seconds of the host probe just before and again just after the flight, in 0..=60
    /// (0: off). A plain SCHED_FIFO loop at the run's rate on the plant's CPU, under the same
    /// keep-awake thread, counting wake-ups later than the slot T/3: the host's own lateness,
    /// reported beside the rig's misses (`host` in the report). Realtime and event mode only
    /// [default: 1].
    #[arg(long, value_name = "S", value_parser = parse_probe_seconds, allow_negative_numbers = true)]
    pub probe_seconds: Option<f64>,
    /// Exit non-zero (after writing every output) when the worst process missed more than
    /// --max-miss-fraction of its own deadlines.
    #[arg(long)]
    pub strict: bool,
    /// With --strict: the largest miss fraction of the worst process that still passes, in
    /// 0..=1 [default: 0.001].
    #[arg(long, value_name = "F", value_parser = parse_miss_fraction, requires = "strict", allow_negative_numbers = true)]
    pub max_miss_fraction: Option<f64>,
    /// A process armed for the flight that sends no heartbeat (each sends one at least
    /// every 10 ms) for this long is declared hung, named and killed; its role's failsafe
    /// holds [default: 100 in realtime and event mode, 1000 in lockstep].
    #[arg(long, value_name = "MS", value_parser = parse_hang_timeout)]
    pub hang_timeout_ms: Option<f64>,
    /// What to do with a controller or mixer that died or hung: `never` start it again
    /// (the failsafe holds to the end of the flight, and the run fails), or restart it
    /// `on-failure`, up to --max-restarts times; it rejoins the running flight. A lost
    /// plant always ends the run [default: never].
    #[arg(long, value_name = "POLICY", value_enum)]
    pub restart: Option<Restart>,
    /// With --restart on-failure: restarts allowed per process, in 0..=1000 [default: 3].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(0..=1000))]
    pub max_restarts: Option<u32>,
    /// Diagnostic: sleep N us (at most 1 s) inside the work of every K-th cycle of
    /// --inject-into.
    #[arg(long, value_name = "N", hide = true,
          value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    pub inject_delay_us: Option<u64>,
    /// Diagnostic: K for --inject-delay-us.
    #[arg(long, value_name = "K", hide = true)]
    pub inject_every: Option<u64>,
    /// Diagnostic: the process that gets the injected delay [default: ctrl].
    #[arg(long, value_name = "ROLE", hide = true, value_parser = choice(&Role::ALL, Role::name))]
    pub inject_into: Option<Role>,
    /// Diagnostic: ROLE:N makes that process exit (status 3) after N cycles.
    #[arg(long, value_name = "ROLE:N", hide = true, value_parser = parse_exit_after)]
    pub exit_after: Option<(Role, u64)>,
}

/// The modes `--mode` takes.
const MODES: [Mode; 3] = [Mode::Realtime, Mode::Lockstep, Mode::Event];

/// `--sched`: the scheduling policy of the three processes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Scheduling {
    /// SCHED_FIFO in realtime and event mode, SCHED_OTHER in lockstep.
    #[default]
    Auto,
    /// SCHED_FIFO at --prio (SCHED_OTHER, with a warning, where it is refused).
    Fifo,
    /// SCHED_OTHER with a 1 ns timer slack.
    Other,
}

impl Scheduling {
    /// Whether the processes ask for SCHED_FIFO in `mode`.
    pub fn fifo(self, mode: Mode) -> bool {
        match self {
            Scheduling::Auto => mode != Mode::Lockstep,
            Scheduling::Fifo => true,
            Scheduling::Other => false,
        }
    }
}

/// The priorities of plant, controller and mixer without `--prio`.
const DEFAULT_PRIO: [Option<u8>; 3] = [Some(80), Some(79), Some(78)];

/// `--prio P,C,M`: SCHED_FIFO priorities in 1..=99, or `-`.
fn parse_prio(s: &str) -> Result<[Option<u8>; 3], String> {
    crate::cli::per_process(s, "a priority in 1..=99", |p| {
        p.parse::<u8>()
            .ok()
            .filter(|p| (1..=99).contains(p))
            .ok_or_else(|| format!("`{p}` is not a priority in 1..=99"))
    })
}

/// `--cpus P,C,M`: CPUs this process may use (the children inherit its affinity), or `-`.
fn parse_cpus(s: &str) -> Result<[Option<usize>; 3], String> {
    crate::cli::per_process(s, "a CPU this process may use", crate::probe_cmd::parse_cpu)
}

/// One phase of `--phases`: a fraction of the period or a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// A fraction of the period T, in (0, 1).
    Fraction(f64),
    /// Microseconds after the period's start, > 0.
    Micros(f64),
}

impl Phase {
    /// Nanoseconds after the period's start, for a period of `period_ns`.
    fn ns(self, period_ns: u64) -> u64 {
        match self {
            Phase::Fraction(f) => (f * period_ns as f64).round() as u64,
            Phase::Micros(us) => (us * 1000.0).round() as u64,
        }
    }
}

/// `--phases C,M`: where the controller's and the mixer's slots start in the period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    /// The controller's.
    pub c: Phase,
    /// The mixer's.
    pub m: Phase,
}

/// Parses `--phases C,M`, each a fraction of T in (0, 1) or microseconds (`300us`); that
/// they fit the period (0 < C < M < T) is checked once the rate is known ([`phases`]).
fn parse_phases(s: &str) -> Result<Phases, String> {
    let bad = || {
        format!(
            "expected C,M: fractions of T in (0, 1) (`0.333,0.667`) or microseconds > 0 \
             (`300us,600us`), got `{s}`"
        )
    };
    let one = |p: &str| -> Result<Phase, String> {
        let (v, us) = match p.strip_suffix("us") {
            Some(us) => (us.trim().parse::<f64>(), true),
            None => (p.parse::<f64>(), false),
        };
        match v {
            Ok(v) if us && v.is_finite() && v > 0.0 => Ok(Phase::Micros(v)),
            Ok(v) if !us && v > 0.0 && v < 1.0 => Ok(Phase::Fraction(v)),
            _ => Err(bad()),
        }
    };
    match s.split(',').map(str::trim).collect::<Vec<_>>()[..] {
        [c, m] => Ok(Phases {
            c: one(c)?,
            m: one(m)?,
        }),
        _ => Err(bad()),
    }
}

/// Parses `--exit-after ROLE:N`.
fn parse_exit_after(s: &str) -> Result<(Role, u64), String> {
    let (r, n) = s
        .split_once(':')
        .ok_or_else(|| format!("expected ROLE:N, got `{s}`"))?;
    let n = n
        .parse::<u64>()
        .map_err(|_| format!("`{n}`: N is not a number of cycles"))?;
    Ok((parse_role(r)?, n))
}

fn parse_probe_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=60.0).contains(&v) => Ok(v),
        _ => Err(format!(
            "--probe-seconds {s} is outside 0..=60 (seconds per probe window; 0 turns the probe off)"
        )),
    }
}

fn parse_hang_timeout(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(10.0..=60_000.0).contains(&v) {
        return Err(format!("{v} is outside 10..=60000 ms"));
    }
    Ok(v)
}

fn parse_ready_timeout(s: &str) -> Result<f64, String> {
    crate::cli::seconds_arg("--ready-timeout", s, 0.0, 86_400.0)
}

/// A bridge's millisecond flag, in (0, 60000] (plant-proc checks the same range).
fn parse_bridge_ms(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && v <= 60_000.0 => Ok(v),
        _ => Err(format!("{s} is outside the allowed range (0, 60000] ms")),
    }
}

fn parse_miss_fraction(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!(
            "--max-miss-fraction {s} is outside 0..=1 (a fraction of the worst process's cycles)"
        )),
    }
}

fn parse_role(s: &str) -> Result<Role, String> {
    Role::ALL
        .into_iter()
        .find(|r| r.name() == s)
        .ok_or_else(|| format!("unknown process `{s}` (allowed: plant, ctrl, mixer)"))
}

/// The timing section of the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingReport {
    /// plant-proc's own summary (None if it wrote none).
    pub plant: Option<ProcTiming>,
    /// ctrl-proc's own summary.
    pub ctrl: Option<ProcTiming>,
    /// mixer-proc's own summary.
    pub mixer: Option<ProcTiming>,
    /// The loop as a whole.
    #[serde(rename = "loop")]
    pub loop_: LoopTiming,
}

/// Whole-loop timing.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    /// Plant publish of x_k to mixer publish of m_k, ns.
    pub sensor_to_actuator_ns: Summary,
}

/// Process ids.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pids {
    /// plant-proc.
    pub plant: u32,
    /// ctrl-proc.
    pub ctrl: u32,
    /// mixer-proc.
    pub mixer: u32,
}

/// The report of one `rig run` (`timing.json` in the run directory; `--json` prints it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// Schema version.
    pub schema_version: u32,
    /// Tracking metrics of the merged telemetry.
    pub metrics: MetricsReport,
    /// realtime, lockstep or event.
    pub mode: String,
    /// Whether the flight ran to its end: every process ran to DONE and wrote all its
    /// outputs. Deadline misses and cycles not run are reported beside it (`timing`,
    /// `not_run`, `host`), not folded into it.
    pub complete: bool,
    /// Why the run failed, if it did.
    pub failure: Option<String>,
    /// Outputs that are missing (a process wrote no log or no timing summary).
    pub missing: Vec<String>,
    /// What the live view did (`--live`), if it ran.
    #[serde(default)]
    pub live: Option<crate::live::LiveStats>,
    /// Processes that died or hung during the flight, and what became of them.
    #[serde(default)]
    pub faults: Vec<Fault>,
    /// The cycles each process did not run (all of them in `not_run.csv`).
    #[serde(default)]
    pub not_run: NotRunReport,
    /// Where each process's log ends, read from its cycle file (`<role>.cycles`), and
    /// whether the launcher recovered it (a process killed before it wrote its log).
    #[serde(default)]
    pub logs: LogsReport,
    /// The failsafe's entries and exits, from the mixer's own log (tick, time, action,
    /// reason).
    #[serde(default)]
    pub failsafe: Vec<quadrig::failsafe::FailsafeEvent>,
    /// The host probed just before and after the flight, judged against the rig's misses
    /// (null in lockstep, with --probe-seconds 0, or when the probe could not run).
    #[serde(default)]
    pub host: Option<HostReport>,
    /// Per-process and loop timing.
    pub timing: TimingReport,
    /// Process ids.
    pub pids: Pids,
    /// The machine.
    pub machine: Machine,
    /// iceoryx2 service prefix.
    pub prefix: String,
    /// Period, phases of ctrl and mixer, ns.
    pub schedule_ns: [u64; 3],
    /// Start epoch, CLOCK_MONOTONIC ns.
    pub t0_ns: u64,
    /// CPUs kept out of idle by a SCHED_IDLE spinner during the flight (see --no-keep-awake).
    #[serde(default)]
    pub keep_awake_cpus: Vec<usize>,
    /// The run directory.
    pub run_dir: String,
}

/// What [`execute`] returns.
pub struct RunOutcome {
    /// The run directory.
    pub dir: PathBuf,
    /// The report (also written to `timing.json`).
    pub report: RunReport,
}

/// The controller's and the mixer's phases in ns for a period of `period_ns` (`--phases`,
/// default T/3 and 2T/3), checked to fit: 0 < C < M < T.
fn phases(p: Option<Phases>, period_ns: u64) -> anyhow::Result<(u64, u64)> {
    let Some(p) = p else {
        return Ok((period_ns / 3, 2 * period_ns / 3));
    };
    let (c, m) = (p.c.ns(period_ns), p.m.ns(period_ns));
    if !(0 < c && c < m && m < period_ns) {
        bail!("--phases: need 0 < C < M < T (T = {period_ns} ns), got C = {c} ns, M = {m} ns");
    }
    Ok((c, m))
}

pub(crate) fn resolve(a: &RunArgs) -> anyhow::Result<RunConfig> {
    a.controller.resolve(&a.flight)
}

fn find_binaries(a: &RunArgs) -> anyhow::Result<[PathBuf; 3]> {
    let dir = match &a.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()
            .context("locating the rig executable")?
            .parent()
            .context("the rig executable has no parent directory")?
            .to_path_buf(),
    };
    let mut out: [PathBuf; 3] = Default::default();
    let mut missing = Vec::new();
    for (i, r) in Role::ALL.iter().enumerate() {
        let p = dir.join(r.binary());
        if !p.is_file() {
            missing.push(r.binary());
        }
        out[i] = p;
    }
    if !missing.is_empty() {
        bail!(
            "{} not found in {} (build them with `cargo build --release --workspace --bins`, or point --bin-dir at them)",
            missing.join(", "),
            dir.display()
        );
    }
    Ok(out)
}

/// The launcher's side of the handshake.
struct Starter {
    status: Subscriber<ipc::Service, Status, ()>,
    commands: Publisher<ipc::Service, Command, ()>,
    seq: u64,
    /// The run's nonce, put into every command.
    nonce: RunNonce,
    /// Statuses ignored for carrying another run's tag.
    foreign: u64,
}

impl Starter {
    fn send(&mut self, mut c: Command) {
        self.seq += 1;
        c.seq = self.seq;
        c.nonce = self.nonce.wire();
        let _ = self.commands.send_copy(c);
    }

    /// What a timeout says about statuses of other runs that were ignored.
    fn foreign_note(&self) -> String {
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
}

/// A process of the run: a child, or (with --external) a hand-started one.
struct Proc {
    role: Role,
    child: Option<Child>,
    pid: u32,
    state: u32,
    status: Option<Status>,
    exit: Option<std::process::ExitStatus>,
    /// When the launcher last received a status from it, CLOCK_MONOTONIC ns.
    last_heard: u64,
    /// The binary and arguments it was started with (for a restart).
    cmdline: Option<(PathBuf, Vec<String>)>,
    /// Restarts so far.
    restarts: u32,
    /// Lost for good (died or hung, not restarted): its failsafe holds.
    lost: bool,
    /// Restarted and not armed yet: since when, ns.
    rejoining: Option<u64>,
    /// Its cycle loop is over and it is writing its outputs (not judged for hangs).
    writing: bool,
}

impl Proc {
    fn label(&self) -> String {
        if self.pid != 0 {
            format!("{} (pid {})", self.role.binary(), self.pid)
        } else {
            self.role.binary().to_string()
        }
    }

    fn new(role: Role) -> Self {
        Proc {
            role,
            child: None,
            pid: 0,
            state: 0,
            status: None,
            exit: None,
            last_heard: 0,
            cmdline: None,
            restarts: 0,
            lost: false,
            rejoining: None,
            writing: false,
        }
    }

    /// Kills a hung process (`SIGKILL`, which a stopped process cannot ignore either) and
    /// reaps it within a second.
    fn kill_hung(&mut self) {
        if self.pid != 0 && self.exit.is_none() {
            // SAFETY: plain kill(2) on a process of this run.
            unsafe { libc::kill(self.pid as i32, libc::SIGKILL) };
        }
        let until = now_ns() + 1_000_000_000;
        while !self.gone() && now_ns() < until {
            sleep_for(2_000_000);
        }
    }

    /// Polls for exit; returns true if the process is gone.
    fn gone(&mut self) -> bool {
        if self.exit.is_some() {
            return true;
        }
        match &mut self.child {
            Some(c) => match c.try_wait() {
                Ok(Some(st)) => {
                    self.exit = Some(st);
                    true
                }
                _ => false,
            },
            // SAFETY: kill with signal 0 only checks that the pid exists.
            None => self.pid != 0 && unsafe { libc::kill(self.pid as i32, 0) } != 0,
        }
    }
}

fn describe_exit(st: &std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (_, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

fn spawn(bin: &Path, args: &[String], pgid: i32, run_nonce: RunNonce) -> anyhow::Result<Child> {
    let mut cmd = std::process::Command::new(bin);
    // The nonce goes in the environment (readable by the same user and root only), never
    // on the command line (readable by every local user).
    cmd.args(args)
        .env(nonce::ENV, run_nonce.to_hex())
        .env_remove(nonce::ENV_FILE)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .process_group(pgid);
    // SAFETY: the closure only calls async-signal-safe functions (prctl, getppid, _exit).
    unsafe {
        let parent = libc::getpid();
        cmd.pre_exec(move || {
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGKILL as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher may have died between fork and prctl.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    cmd.spawn()
        .with_context(|| format!("starting {}", bin.display()))
}

fn signal_all(procs: &[Proc], sig: i32) {
    for p in procs {
        if p.child.is_some() && p.exit.is_none() && p.pid != 0 {
            // SAFETY: plain kill(2) on our own child.
            unsafe { libc::kill(p.pid as i32, sig) };
        }
    }
}

/// Stops the processes in order: STOP command, grace, SIGTERM, grace, SIGKILL; reaps them.
fn stop_all(st: &mut Starter, procs: &mut [Proc], kind: u32) {
    let stop = Command {
        kind,
        ..Command::default()
    };
    let wait = |procs: &mut [Proc], ms: u64| {
        let end = now_ns() + ms * 1_000_000;
        while now_ns() < end {
            if procs.iter_mut().all(|p| p.gone() || p.child.is_none()) {
                return true;
            }
            sleep_for(5_000_000);
        }
        false
    };
    // Repeat the command for at least 500 ms (a process that subscribes late only gets the
    // command service's history on a later send), then until everyone is gone (3 s max).
    let start = now_ns();
    let min_ns = if procs.iter().any(|p| p.child.is_none() || p.state == 0) {
        500_000_000
    } else {
        0
    };
    loop {
        st.send(stop);
        sleep_for(20_000_000);
        drain_status(st, procs);
        let elapsed = now_ns() - start;
        let all_gone = procs
            .iter_mut()
            .all(|p| p.gone() || (p.child.is_none() && p.pid == 0));
        if (all_gone && elapsed >= min_ns) || elapsed > 3_000_000_000 {
            break;
        }
    }
    if !wait(procs, 0) {
        signal_all(procs, libc::SIGTERM);
        if !wait(procs, 2000) {
            signal_all(procs, libc::SIGKILL);
            wait(procs, 2000);
        }
    }
    for p in procs.iter_mut() {
        if let Some(c) = &mut p.child {
            if p.exit.is_none() {
                if let Ok(s) = c.wait() {
                    p.exit = Some(s);
                }
            }
        }
    }
}

/// Runs the rig once: the reusable core of `rig run` (and of `rig bench`).
pub fn execute(a: &RunArgs) -> anyhow::Result<RunOutcome> {
    let cfg = resolve(a)?;
    let mode = a.mode.unwrap_or_default();
    let period_ns = (cfg.sim.period() * 1e9).round() as u64;
    let (phase_c, phase_m) = phases(a.phases, period_ns)?;
    let fifo = a.sched.unwrap_or_default().fifo(mode);
    let prio = a.prio.unwrap_or(DEFAULT_PRIO);
    let cpus = a
        .cpus
        .unwrap_or([quadrig_runtime::sched::last_allowed_cpu(); 3]);
    let exit_after = a.exit_after;
    let inject_role = a.inject_into.unwrap_or(Role::Ctrl);
    let ready_timeout = a.ready_timeout.unwrap_or(20.0);
    let bins = if a.external {
        None
    } else {
        Some(find_binaries(a)?)
    };

    // Our own children get a fresh nonce; hand-started ones share the user's.
    let run_nonce = if a.external {
        RunNonce::from_env()?
    } else {
        RunNonce::generate()?
    };

    install_termination_handlers()?;
    svc::quiet_logs();
    svc::cleanup_dead_nodes();
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("r{}-{:x}", std::process::id(), now_ns()));
    // Claim the prefix before anything else runs: the command service takes one publisher,
    // so a second launcher on a prefix in use stops here, before its probe or processes.
    let node = svc::node(&format!("quadrig-rig-{}", std::process::id()))?;
    let commands = svc::publisher::<Command>(&node, &prefix, "command", Qos::Command)
        .with_context(|| format!("refusing to start on prefix `{prefix}`"))?;
    let mut st = Starter {
        status: svc::subscriber::<Status>(&node, &prefix, "status", Qos::Status)?,
        commands,
        seq: 0,
        nonce: run_nonce,
        foreign: 0,
    };
    let mut pinned: Vec<usize> = cpus.iter().flatten().copied().collect();
    pinned.sort_unstable();
    pinned.dedup();
    let probe_s = a.probe_seconds.unwrap_or(1.0);
    if !(0.0..=60.0).contains(&probe_s) {
        bail!("--probe-seconds {probe_s} is outside 0..=60");
    }
    let max_miss = a.max_miss_fraction.unwrap_or(0.001);
    if !(0.0..=1.0).contains(&max_miss) {
        bail!("--max-miss-fraction {max_miss} is outside 0..=1");
    }
    // The host probe: the plant's CPU (else the first pinned one), its policy and priority,
    // the run's period, late after the shortest slot (T/3 with the default phases).
    let probe_cfg = (mode != Mode::Lockstep && probe_s > 0.0).then(|| {
        let mut p = ProbeConfig::for_rig(
            cfg.sim.rate_hz,
            probe_s,
            cpus[0].or(pinned.first().copied()),
        );
        p.period_ns = period_ns;
        p.late_ns = phase_c.min(phase_m - phase_c).min(period_ns - phase_m);
        p.sched.policy = if fifo {
            quadrig_runtime::sched::Policy::Fifo
        } else {
            quadrig_runtime::sched::Policy::Other
        };
        p.sched.priority = prio[0].unwrap_or(80);
        p
    });
    let dir = output::fresh_run_dir(
        &a.output.out,
        &format!(
            "run-{}-{}-{}",
            cfg.scenario.name,
            cfg.controller.kind.as_str(),
            mode.name()
        ),
    )?;
    let cfg_path = dir.join("config.toml");
    output::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
    let hash = cfg.hash();

    // Keep the rig's CPUs awake from the first probe window to the last: the probe is
    // measured under the same conditions as the flight.
    let keep_awake = if mode != Mode::Lockstep && !a.no_keep_awake {
        match quadrig_runtime::sched::KeepAwake::start(&pinned) {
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
        pinned.clone()
    } else {
        Vec::new()
    };
    // The host, just before the flight (before the processes start, so that nothing of
    // the rig runs beside it and no process waits for START meanwhile).
    let before = host_probe(probe_cfg.as_ref(), "before");

    let mut procs: Vec<Proc> = Role::ALL.iter().map(|r| Proc::new(*r)).collect();
    let mut failure: Option<String> = None;
    let mut pgid = 0;
    if let Some(bins) = &bins {
        for (i, p) in procs.iter_mut().enumerate() {
            let role = p.role;
            let mut args: Vec<String> = vec![
                "--prefix".into(),
                prefix.clone(),
                "--config".into(),
                cfg_path.display().to_string(),
                "--out-dir".into(),
                dir.display().to_string(),
                "--sched".into(),
                if fifo { "fifo" } else { "other" }.into(),
                "--input-timeout".into(),
                "5".into(),
            ];
            if let Some(pr) = prio[i] {
                args.extend(["--prio".into(), pr.to_string()]);
            }
            if role == Role::Plant {
                args.extend([
                    "--backend".into(),
                    a.plant.unwrap_or(BackendKind::Sim).as_str().into(),
                ]);
                if let Some(p) = &a.plant_addr {
                    args.extend(["--peer".into(), p.clone()]);
                }
                if let Some(t) = a.link_timeout_ms {
                    args.extend(["--link-timeout-ms".into(), t.to_string()]);
                }
                if let Some(t) = a.step_timeout_ms {
                    args.extend(["--step-timeout-ms".into(), t.to_string()]);
                }
            }
            if let Some(c) = cpus[i] {
                args.extend(["--cpu".into(), c.to_string()]);
            }
            if role == inject_role {
                if let (Some(d), Some(k)) = (a.inject_delay_us, a.inject_every) {
                    args.extend([
                        "--inject-delay-us".into(),
                        d.to_string(),
                        "--inject-every".into(),
                        k.to_string(),
                    ]);
                }
            }
            if let Some((r, n)) = exit_after {
                if r == role {
                    args.extend(["--exit-after".into(), n.to_string()]);
                }
            }
            match spawn(&bins[i], &args, pgid, run_nonce) {
                Ok(c) => {
                    p.pid = c.id();
                    if pgid == 0 {
                        pgid = c.id() as i32;
                    }
                    p.child = Some(c);
                    p.cmdline = Some((bins[i].clone(), args));
                }
                Err(e) => {
                    failure = Some(format!("{e:#}"));
                    break;
                }
            }
        }
    }

    // Handshake: READY from all three with matching hashes.
    if failure.is_none() {
        failure = handshake(&mut st, &mut procs, hash, ready_timeout)
            .err()
            .map(|e| format!("{e:#}"));
    }
    // The live view reads the topics the processes have opened by now.
    let live = match (&a.live, &failure) {
        (Some(addr), None) => {
            match crate::live::Live::start(addr, &prefix, &dir, period_ns, &pinned) {
                Ok(l) => {
                    if !a.output.json {
                        eprintln!(
                            "rig run: live on ws://{} (Foxglove: Open connection)",
                            l.addr()
                        );
                    }
                    Some(l)
                }
                Err(e) => {
                    failure = Some(format!("{e:#}"));
                    None
                }
            }
        }
        _ => None,
    };
    let lead = (200_000_000u64).max(20 * period_ns);
    let t0 = if failure.is_none() {
        now_ns() + lead
    } else {
        0
    };
    let start = Command {
        kind: command::START,
        mode: mode as u32,
        t0_ns: t0,
        config_hash: hash,
        phase_c_ns: phase_c,
        phase_m_ns: phase_m,
        seq: 0,
        nonce: 0,
    };
    if failure.is_none() {
        failure = arm(&mut st, &mut procs, start, t0)
            .err()
            .map(|e| format!("{e:#}"));
    }
    // The host beside the flight: from t0 to the end, above the rig's priorities (so it
    // measures the host, not the rig's work), its grid halfway between the plant's and the
    // controller's phases (so it seldom preempts either).
    let during = match (&probe_cfg, &failure) {
        (Some(p), None) => {
            let mut d = *p;
            d.cycles = cfg.sim.cycles() as u64 + 1;
            d.first_deadline_ns = Some(t0 + phase_c / 2);
            d.sched.priority = prio
                .iter()
                .flatten()
                .copied()
                .max()
                .unwrap_or(80)
                .saturating_add(1)
                .min(99);
            probe::spawn(&d)
                .map_err(|e| {
                    eprintln!("rig run: warning: the host probe during the flight did not run: {e}")
                })
                .ok()
        }
        _ => None,
    };
    let mut faults = Vec::new();
    if failure.is_none() {
        let policy = supervise::Policy {
            hang_ns: (a.hang_timeout_ms.unwrap_or(if mode == Mode::Lockstep {
                1000.0
            } else {
                100.0
            }) * 1e6) as u64,
            restart: a.restart.unwrap_or_default(),
            max_restarts: a.max_restarts.unwrap_or(3),
            rejoin_ns: (ready_timeout * 1e9) as u64,
        };
        // Progress on a terminal (nothing with --json or off a terminal).
        let mut progress = supervise::FlightProgress::new(
            crate::progress::Progress::new(cfg.sim.cycles() as u64 + 1, a.output.json),
            &prefix,
        );
        let (f, res) = supervise::supervise(
            &mut st,
            &mut procs,
            &cfg,
            mode,
            start,
            policy,
            &mut progress,
            |p: &mut Proc| {
                let (bin, args) = p.cmdline.clone().context("no command line to restart")?;
                let c = spawn(&bin, &args, pgid, run_nonce)?;
                p.pid = c.id();
                p.child = Some(c);
                p.state = 0;
                p.writing = false;
                p.status = None;
                p.exit = None;
                p.last_heard = now_ns();
                Ok(())
            },
        );
        progress.bar.finish();
        faults = f;
        failure = res.err().map(|e| format!("{e:#}"));
    }
    let live = live.map(crate::live::Live::stop);
    let during = during.and_then(|d| {
        d.finish()
            .map_err(|e| {
                eprintln!("rig run: warning: the host probe during the flight failed: {e}")
            })
            .ok()
    });
    stop_all(
        &mut st,
        &mut procs,
        if failure.is_none() {
            command::STOP
        } else {
            command::ABORT
        },
    );
    drop(st);
    drop(node);
    // The host again, just after the flight, under the same keep-awake thread.
    let probes = match before {
        Some(b) if !termination_requested() => {
            host_probe(probe_cfg.as_ref(), "after").map(|after| (b, during, after))
        }
        _ => None,
    };
    drop(keep_awake);

    let src_dir = if a.external {
        a.external_dir.clone().unwrap_or_else(|| PathBuf::from("."))
    } else {
        dir.clone()
    };
    if a.external {
        for r in Role::ALL {
            for f in proc_files(r) {
                let from = src_dir.join(&f);
                if from.exists() {
                    let _ = std::fs::copy(&from, dir.join(&f));
                }
            }
        }
    }
    gather(
        a,
        &cfg,
        mode,
        &dir,
        &procs,
        failure,
        faults,
        live,
        &prefix,
        [period_ns, phase_c, phase_m],
        t0,
        keep_awake_cpus,
        probes,
    )
}

/// One probe window (None when off or when it could not run, with a warning).
fn host_probe(cfg: Option<&ProbeConfig>, when: &str) -> Option<ProbeResult> {
    let cfg = cfg?;
    match probe::run(cfg) {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!("rig run: warning: the host probe {when} the flight did not run: {e}");
            None
        }
    }
}

fn proc_files(r: Role) -> Vec<String> {
    let n = r.name();
    let mut v = vec![
        format!("{n}.csv"),
        format!("{n}.timing.json"),
        logs::cycle_file_name(r),
    ];
    for h in ["wake", "exec", "input_age", "ipc"] {
        v.push(format!("{n}.{h}.hgrm"));
    }
    v
}

fn drain_status(st: &mut Starter, procs: &mut [Proc]) {
    let tag = st.nonce.status_tag();
    while let Ok(Some(s)) = st.status.receive() {
        let s = *s.payload();
        if s.run_tag != tag {
            st.foreign += 1; // a process of another run (another nonce)
            continue;
        }
        if let Some(p) = Role::from_u32(s.role).and_then(|r| procs.iter_mut().find(|p| p.role == r))
        {
            if p.child.is_some() && s.pid != p.pid {
                continue; // a stranger on our prefix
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

fn handshake(
    st: &mut Starter,
    procs: &mut [Proc],
    hash: u64,
    timeout_s: f64,
) -> anyhow::Result<()> {
    let end = now_ns() + (timeout_s * 1e9) as u64;
    loop {
        drain_status(st, procs);
        for p in procs.iter() {
            if let Some(s) = p.status {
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

fn arm(st: &mut Starter, procs: &mut [Proc], start: Command, t0: u64) -> anyhow::Result<()> {
    loop {
        st.send(start);
        sleep_for(5_000_000);
        drain_status(st, procs);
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

fn read_timing(dir: &Path, r: Role) -> Option<ProcTiming> {
    let text = std::fs::read_to_string(dir.join(format!("{}.timing.json", r.name()))).ok()?;
    serde_json::from_str(&text).ok()
}

#[allow(clippy::too_many_arguments)]
fn gather(
    a: &RunArgs,
    cfg: &RunConfig,
    mode: Mode,
    dir: &Path,
    procs: &[Proc],
    mut failure: Option<String>,
    faults: Vec<Fault>,
    live: Option<crate::live::LiveStats>,
    prefix: &str,
    schedule_ns: [u64; 3],
    t0: u64,
    keep_awake_cpus: Vec<usize>,
    probes: Option<(ProbeResult, Option<ProbeResult>, ProbeResult)>,
) -> anyhow::Result<RunOutcome> {
    let mut missing = Vec::new();
    // Each log from its CSV, or recovered from its cycle file (a killed process).
    let flight = (cfg.hash(), quadrig_runtime::cycle_file::run_id(prefix));
    let plant = logs::load::<PlantState>(dir, Role::Plant, flight, &mut missing)?;
    let ctrl = logs::load::<ControlCmd>(dir, Role::Ctrl, flight, &mut missing)?;
    let mixer = logs::load::<MotorCmd>(dir, Role::Mixer, flight, &mut missing)?;
    let logs = LogsReport {
        plant: plant.log,
        ctrl: ctrl.log,
        mixer: mixer.log,
    };
    let (plant, ctrl, mixer) = (plant.records, ctrl.records, mixer.records);
    let timing = TimingReport {
        plant: read_timing(dir, Role::Plant),
        ctrl: read_timing(dir, Role::Ctrl),
        mixer: read_timing(dir, Role::Mixer),
        loop_: LoopTiming::default(),
    };
    for (r, t) in [
        (Role::Plant, &timing.plant),
        (Role::Ctrl, &timing.ctrl),
        (Role::Mixer, &timing.mixer),
    ] {
        if t.is_none() {
            missing.push(format!("{}: no timing summary", r.binary()));
        }
    }
    let not_run = NotRunReport::of(&timing);
    output::write_atomic(
        &dir.join("not_run.csv"),
        host::not_run_csv(&timing).as_bytes(),
    )?;
    let host = probes.and_then(|(b, d, a)| HostReport::new(b, d, a, &timing));
    let merged = merge::merge(cfg, &plant, &ctrl, &mixer)?;
    let metrics = evaluate(cfg, &merged.rows, &merged.final_state);
    output::write_atomic(
        &dir.join("cycle_timing.csv"),
        merge::cycle_timing_csv(&merged.rows, &plant, &ctrl, &mixer).as_bytes(),
    )?;
    let mut timing = timing;
    timing.loop_.sensor_to_actuator_ns = merged.sensor_to_actuator.summary();
    output::write_atomic(
        &dir.join("loop.sensor_to_actuator.hgrm"),
        merged
            .sensor_to_actuator
            .hgrm("loop sensor-to-actuator latency (plant publish x_k to mixer publish m_k)")
            .as_bytes(),
    )?;
    if failure.is_none() {
        for (r, t) in [
            (Role::Plant, &timing.plant),
            (Role::Ctrl, &timing.ctrl),
            (Role::Mixer, &timing.mixer),
        ] {
            if let Some(t) = t {
                if t.outcome != quadrig_runtime::shell::Outcome::Done {
                    failure = Some(format!("{} ended {:?}", r.binary(), t.outcome));
                }
            }
        }
    }
    // Complete: the flight ran to its end (every process ran to DONE, which `failure`
    // covers, and every output is there). Misses and cycles not run are reported beside.
    let complete = failure.is_none() && missing.is_empty();
    let pid = |r: Role| procs.iter().find(|p| p.role == r).map_or(0, |p| p.pid);
    let report = RunReport {
        schema_version: quadrig::config::SCHEMA_VERSION,
        metrics,
        mode: mode.name().into(),
        complete,
        failure,
        missing,
        live,
        faults,
        not_run,
        logs,
        failsafe: crate::recording::failsafe_events(cfg, &mixer),
        host,
        timing,
        pids: Pids {
            plant: pid(Role::Plant),
            ctrl: pid(Role::Ctrl),
            mixer: pid(Role::Mixer),
        },
        machine: machine::machine(),
        prefix: prefix.into(),
        schedule_ns,
        t0_ns: t0,
        keep_awake_cpus,
        run_dir: dir.display().to_string(),
    };
    // The recording, after the flight, from the processes' own logs.
    crate::recording::write(
        dir,
        cfg,
        &merged.rows,
        Some(&crate::recording::ProcLogs {
            plant: &plant,
            ctrl: &ctrl,
            mixer: &mixer,
            verdict: report.host.as_ref().map(|h| h.verdict.clone()),
        }),
        a.rec.compression,
    )?;
    if a.rec.csv {
        output::write_telemetry(&dir.join("telemetry.csv"), &merged.rows)?;
    }
    output::write_atomic(
        &dir.join("metrics.json"),
        serde_json::to_string_pretty(&report.metrics)?.as_bytes(),
    )?;
    output::write_atomic(
        &dir.join("timing.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    if a.output.plots() && !merged.rows.is_empty() {
        let title = format!(
            "{} / {} / rig {}",
            cfg.scenario.name,
            cfg.airframe.preset,
            mode.name()
        );
        if let Err(e) = crate::plot::flight_plots(
            dir,
            &title,
            &[crate::plot::Series {
                label: cfg.controller.kind.as_str(),
                rows: &merged.rows,
            }],
        ) {
            eprintln!("warning: plots failed: {e:#}");
        }
    }
    Ok(RunOutcome {
        dir: dir.to_path_buf(),
        report,
    })
}

fn fmt_us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The human-readable report of a run.
pub fn render(r: &RunReport) -> String {
    let mut s = output::metrics_table(&r.metrics);
    let _ = writeln!(
        s,
        "\nrig mode {}, {} flagged cycles; timing in us:",
        r.mode, r.metrics.flagged_cycles
    );
    let _ = writeln!(
        s,
        "{:<8}{:<11}{:>9}{:>9}{:>9}{:>9}{:>10}{:>8}",
        "process", "what", "p50", "p90", "p99", "p99.9", "max", "count"
    );
    let line = |s: &mut String, who: &str, what: &str, m: &Summary| {
        let _ = writeln!(
            s,
            "{:<8}{:<11}{:>9}{:>9}{:>9}{:>9}{:>10}{:>8}",
            who,
            what,
            fmt_us(m.p50),
            fmt_us(m.p90),
            fmt_us(m.p99),
            fmt_us(m.p999),
            fmt_us(m.max),
            m.count
        );
    };
    let mut counts = String::new();
    for (name, t) in [
        ("plant", &r.timing.plant),
        ("ctrl", &r.timing.ctrl),
        ("mixer", &r.timing.mixer),
    ] {
        let Some(t) = t else {
            let _ = writeln!(s, "{name:<8}(no timing summary)");
            continue;
        };
        line(&mut s, name, "wake", &t.wake_ns);
        line(&mut s, name, "exec", &t.exec_ns);
        line(&mut s, name, "input age", &t.input_age_ns);
        line(&mut s, name, "ipc", &t.ipc_ns);
        let sc = &t.scheduler;
        let _ = writeln!(
            counts,
            "{name:<8}cycles {:>6}/{:<6} misses {:>5} overruns {:>5} stale {:>5} lost {:>5}   {} prio {} cpu {} mlock {}",
            t.cycles,
            t.cycles_planned,
            t.deadline_misses,
            t.overruns,
            t.stale_inputs,
            t.lost_samples,
            sc.policy,
            sc.priority,
            sc.cpu.map_or("-".to_string(), |c| c.to_string()),
            if sc.mlocked { "yes" } else { "no" }
        );
    }
    line(
        &mut s,
        "loop",
        "sens->act",
        &r.timing.loop_.sensor_to_actuator_ns,
    );
    s.push_str(&counts);
    let m = &r.machine;
    let _ = writeln!(
        s,
        "machine: {}, {} cores, Linux {} ({}), preemption {}",
        m.cpu_model, m.cores, m.kernel, m.kernel_version, m.preemption
    );
    if !r.keep_awake_cpus.is_empty() {
        let _ = writeln!(
            s,
            "keep-awake: SCHED_IDLE spinner on CPU {:?} during the flight and the probe windows (--no-keep-awake to turn off)",
            r.keep_awake_cpus
        );
    }
    let _ = writeln!(
        s,
        "pids: plant {}, ctrl {}, mixer {}",
        r.pids.plant, r.pids.ctrl, r.pids.mixer
    );
    for (name, l) in r.logs.each() {
        if let Some(l) = l.as_ref().filter(|l| l.notable()) {
            let _ = write!(s, "{name} log ends: {}", l.end.line());
            if l.recovered {
                let _ = write!(
                    s,
                    "; rebuilt by the launcher from {} (the process wrote no log of its own)",
                    l.file
                );
            }
            s.push('\n');
        }
    }
    for (name, n) in [
        ("plant-proc", &r.not_run.plant),
        ("ctrl-proc", &r.not_run.ctrl),
        ("mixer-proc", &r.not_run.mixer),
    ] {
        if let Some(n) = n.as_ref().filter(|n| n.count > 0) {
            let _ = writeln!(s, "{name}: {}", n.line());
        }
    }
    if let Some(h) = &r.host {
        let w = |p: &ProbeResult| {
            format!(
                "p50 {} p99 {} max {}, {}/{} late",
                fmt_us(p.wake_ns.p50),
                fmt_us(p.wake_ns.p99),
                fmt_us(p.wake_ns.max),
                p.late,
                p.wake_ns.count
            )
        };
        let _ = writeln!(
            s,
            "host probe (plain {} loop, CPU {}, late = {} us or more), us: before {}; during {}; after {}",
            h.policy,
            h.cpu.map_or("-".to_string(), |c| c.to_string()),
            fmt_us(h.late_ns),
            w(&h.before),
            h.during.as_ref().map_or_else(|| "-".to_string(), w),
            w(&h.after)
        );
        let _ = writeln!(s, "host: {}", h.verdict);
    }
    for e in &r.failsafe {
        let _ = writeln!(
            s,
            "failsafe: {} at tick {} ({:.3} s): {}, {}",
            e.kind, e.tick, e.t_s, e.action, e.reason
        );
    }
    if let Some(l) = &r.live {
        let _ = writeln!(
            s,
            "live: {} client(s), {} messages sent, {} samples read",
            l.clients, l.messages, l.samples
        );
    }
    for f in &r.faults {
        let _ = writeln!(s, "{}", f.line());
    }
    for miss in &r.missing {
        let _ = writeln!(s, "missing: {miss}");
    }
    const COMPLETE: &str =
        "complete = every process ran to its end and wrote all its outputs; misses and cycles not run are reported above, not folded in";
    if r.complete {
        let _ = writeln!(s, "flight complete ({COMPLETE})");
    } else {
        let why = match (&r.failure, r.missing.is_empty()) {
            (Some(f), _) => f.clone(),
            (None, false) => "outputs missing".into(),
            (None, true) => "not every process ran to its end".into(),
        };
        let _ = writeln!(s, "INCOMPLETE run: {why} ({COMPLETE})");
    }
    let _ = writeln!(s, "run directory: {}", r.run_dir);
    s
}

/// Entry point of `rig run`.
pub fn main(a: RunArgs) -> anyhow::Result<()> {
    if a.print_config {
        print!("{}", resolve(&a)?.to_toml());
        return Ok(());
    }
    let out = execute(&a)?;
    if a.output.json {
        println!("{}", serde_json::to_string_pretty(&out.report)?);
    } else {
        print!("{}", render(&out.report));
    }
    if let Some(f) = &out.report.failure {
        bail!("{f} (partial results in {})", out.dir.display());
    }
    if a.strict {
        let max = a.max_miss_fraction.unwrap_or(0.001);
        if let Some(w) = worst_misses(&out.report.timing) {
            if w.fraction > max {
                bail!(
                    "--strict: the worst process ({}) missed {} of its {} deadlines ({}), more than --max-miss-fraction {max} (outputs in {})",
                    w.process,
                    w.misses,
                    w.cycles,
                    host::fmt_pct(w.fraction),
                    out.dir.display()
                );
            }
        }
    }
    Ok(())
}

/// `rig report` for a `rig run` directory.
pub fn report(dir: &Path, json: bool, no_plots: bool) -> anyhow::Result<()> {
    let path = dir.join("timing.json");
    let r: RunReport = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    if !no_plots {
        let rows = output::read_flight_rows(dir)?;
        if !rows.is_empty() {
            let title = format!(
                "{} / {} / rig {}",
                r.metrics.scenario, r.metrics.airframe, r.mode
            );
            crate::plot::flight_plots(
                dir,
                &title,
                &[crate::plot::Series {
                    label: &r.metrics.controller,
                    rows: &rows,
                }],
            )?;
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", render(&r));
    }
    Ok(())
}
