//! `rig run`: the three-process rig. Starts plant-proc, ctrl-proc and mixer-proc (or waits
//! for hand-started ones with `--external`), runs the handshake
//! ([`quadrig_runtime::handshake`]), supervises, stops them in order, merges their own
//! logs into the run directory and prints one report.
//!
//! [`execute`] is the reusable core (`rig bench` calls it per rate and scheduler): a
//! sequence of steps, one module each: `spawn` the processes, `handshake` with them,
//! `supervise` the flight, `stop` them, `gather` their outputs into the report
//! (`report`, `timing`), `render` it as text; the host probe around the flight
//! (`host_probe`) and its verdict (`host`).

mod drain;
mod gather;
mod handshake;
pub mod host;
mod host_probe;
pub mod logs;
mod machine;
mod merge;
mod render;
mod report;
mod spawn;
mod stop;
pub mod supervise;
pub mod timing;

pub use host::{host_verdict, worst_misses, ProcMisses};
pub use render::render;
pub use report::{Pids, RunReport};
pub use supervise::Restart;

use crate::cli::{choice, named_choice, ControllerChoice, FlightOptions, OutputOptions};
use crate::output;
use anyhow::{bail, Context};
use handshake::Starter;
use host_probe::HostProbes;
use quadrig::config::RunConfig;
use quadrig_bridge::{BackendKind, LinkAuth};
use quadrig_runtime::clock::now_ns;
use quadrig_runtime::ipc as svc;
use quadrig_runtime::nonce::RunNonce;
use quadrig_runtime::probe::ProbeConfig;
use quadrig_runtime::signals::install_termination_handlers;
use quadrig_runtime::{Mode, Role};
use spawn::{Group, Proc, ProcArgs};
use std::path::{Path, PathBuf};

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
    #[command(flatten)]
    pub outside: crate::cli::OutsideController,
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
    #[arg(long, requires = "prefix", conflicts_with_all = ["ctrl_bin", "ctrl_cmd"])]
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
    /// Over a bridge: how long a realtime step waits for a fresh state at most before the
    /// plant flies on with the newest one held, in ms, in (0, 60000]; never past the
    /// plant's slot. In lockstep a step waits on to the link timeout (ArduPilot and native
    /// re-send after this long) [default: 20].
    #[arg(long, value_name = "MS", value_parser = parse_bridge_ms, allow_negative_numbers = true)]
    pub step_timeout_ms: Option<f64>,
    /// Over a bridge: the link's authentication, `key` (native: every frame's MAC;
    /// px4-mavlink: MAVLink 2 signing) or `none` (native: loopback only, with a warning).
    /// The key is QUADRIG_LINK_KEY (64 hex digits) or a file of it (mode 0600) named by
    /// --link-key-file or QUADRIG_LINK_KEY_FILE, never a flag's value [default: key for
    /// native, none for px4-mavlink and ardupilot-json].
    #[arg(long, value_name = "AUTH", value_parser = named_choice(LinkAuth::NAMES, LinkAuth::parse))]
    pub link_auth: Option<LinkAuth>,
    /// Over a bridge with --link-auth key: a file holding the link key, 64 hex digits,
    /// mode 0600 (handed to the plant process as a path).
    #[arg(long, value_name = "FILE")]
    pub link_key_file: Option<PathBuf>,
    /// Over a bridge in realtime: fly even when the far end's round trip, measured before
    /// cycle 0, does not fit the plant's slot (without it the run is refused, naming the
    /// round trip and the rates and phases that would fit); its states then come a period
    /// late.
    #[arg(long)]
    pub accept_stale_steps: bool,
    /// Over px4-mavlink in lockstep: how long the far end waits for a command before it
    /// flies the step without one, in ms, in (0, 60000] (RotorPy's PX4 vehicle: 10). A
    /// command the rig could not send within half of it is dropped and counted
    /// (`late_dropped`), never queued behind the far end's next state [default: unknown,
    /// only a command whose state a newer one already followed is dropped].
    #[arg(long, value_name = "MS", value_parser = parse_bridge_ms, allow_negative_numbers = true)]
    pub peer_wait_ms: Option<f64>,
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
    /// Exit non-zero (after writing every output) when a process's loop allocated or
    /// faulted a page in flight (after its first cycle; iceoryx2's own allocations are
    /// named, not counted against it), or when the worst process missed more than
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
    /// Diagnostic: sleep N us (at most 10 s) inside the work of every K-th cycle of
    /// --inject-into.
    #[arg(long, value_name = "N", hide = true,
          value_parser = clap::value_parser!(u64).range(0..=10_000_000))]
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
    let mut cfg = a.controller.resolve(&a.flight)?;
    a.outside
        .apply(&mut cfg, a.controller.kind.is_some(), a.external)?;
    Ok(cfg)
}

/// One run's launch, resolved from the options before anything starts.
struct Plan {
    /// The configuration flown.
    cfg: RunConfig,
    /// realtime, lockstep or event.
    mode: Mode,
    /// Period, phases of ctrl and mixer, ns.
    schedule_ns: [u64; 3],
    /// Priorities of plant, controller and mixer.
    prio: [Option<u8>; 3],
    /// The CPUs the processes are pinned to, each once, in order.
    pinned: Vec<usize>,
    /// The run's nonce (our own children get a fresh one; hand-started ones share the
    /// user's).
    nonce: RunNonce,
    /// iceoryx2 service prefix.
    prefix: String,
    /// Where the fresh run directory goes.
    out_root: PathBuf,
    /// The three binaries (None with --external).
    bins: Option<[PathBuf; 3]>,
    /// With --external: where the hand-started processes write.
    external_dir: Option<PathBuf>,
    /// Seconds to wait for READY.
    ready_timeout: f64,
    /// The host probe's window (None: no probe).
    probe: Option<ProbeConfig>,
    /// Keep the rig's CPUs out of idle.
    keep_awake: bool,
    /// The live view's address.
    live: Option<String>,
    /// Print nothing but the report (no progress, no live address).
    quiet: bool,
    /// Hang bound and restarts.
    supervision: supervise::Policy,
    /// The processes' command lines (their configuration and run directory set at start).
    procs: ProcArgs,
    /// What the run directory keeps.
    rec: crate::cli::RecordingOptions,
    /// Draw the plots.
    plots: bool,
}

/// Resolves the options of one run, and checks them, before anything starts.
fn plan(a: &RunArgs) -> anyhow::Result<Plan> {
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
        let mut b = spawn::find_binaries(a.bin_dir.as_deref())?;
        if let Some(c) = &a.outside.ctrl_bin {
            if !c.is_file() {
                bail!("--ctrl-bin {}: no such program", c.display());
            }
            b[1] = c.clone();
        }
        Some(b)
    };

    // The link key is checked here (and read again by the plant process, which inherits
    // the environment), so a missing or open key file fails before anything starts.
    a.plant
        .unwrap_or(BackendKind::Sim)
        .link_key(a.link_auth, a.link_key_file.as_deref())?;

    // Our own children get a fresh nonce; hand-started ones share the user's.
    let run_nonce = if a.external {
        RunNonce::from_env()?
    } else {
        RunNonce::generate()?
    };
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("r{}-{:x}", std::process::id(), now_ns()));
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
    let schedule_ns = [period_ns, phase_c, phase_m];
    // The host probe: the plant's CPU (else the first pinned one), its policy and priority.
    let probe = (mode != Mode::Lockstep && probe_s > 0.0).then(|| {
        let cpu = cpus[0].or(pinned.first().copied());
        let prio = prio[0].unwrap_or(80);
        host_probe::window(cfg.sim.rate_hz, probe_s, cpu, schedule_ns, fifo, prio)
    });
    let supervision = supervise::Policy {
        hang_ns: (a.hang_timeout_ms.unwrap_or(if mode == Mode::Lockstep {
            1000.0
        } else {
            100.0
        }) * 1e6) as u64,
        restart: a.restart.unwrap_or_default(),
        max_restarts: a.max_restarts.unwrap_or(3),
        rejoin_ns: (ready_timeout * 1e9) as u64,
    };
    let procs = ProcArgs {
        prefix: prefix.clone(),
        config: PathBuf::new(),
        out_dir: PathBuf::new(),
        fifo,
        prio,
        cpus,
        backend: a.plant.unwrap_or(BackendKind::Sim).as_str().into(),
        peer: a.plant_addr.clone(),
        link_timeout_ms: a.link_timeout_ms,
        step_timeout_ms: a.step_timeout_ms,
        link_auth: a.link_auth,
        link_key_file: a.link_key_file.clone(),
        accept_stale_steps: a.accept_stale_steps,
        peer_wait_ms: a.peer_wait_ms,
        inject: (a.inject_delay_us.zip(a.inject_every)).map(|(d, k)| (inject_role, d, k)),
        exit_after,
    };
    if mode == Mode::Lockstep
        && matches!(a.rec.compression, quadrig_mcap::Compression::Zstd(_))
        && cfg.sim.cycles() as u64 >= cfg.sim.ring_slots()
    {
        eprintln!(
            "rig run: warning: zstd compresses slower than a lockstep flight flies (about 7,000 \
             cycles/s against 18,000 on a 2-vCPU VM): past its rings of {} s the recording \
             loses cycles, counted in the report; LZ4 (the default) keeps up",
            cfg.sim.ring_s
        );
    }
    Ok(Plan {
        cfg,
        mode,
        schedule_ns,
        prio,
        pinned,
        nonce: run_nonce,
        prefix,
        out_root: a.output.out.clone(),
        bins,
        external_dir: a
            .external
            .then(|| a.external_dir.clone().unwrap_or_else(|| PathBuf::from("."))),
        ready_timeout,
        probe,
        keep_awake: mode != Mode::Lockstep && !a.no_keep_awake,
        live: a.live.clone(),
        quiet: a.output.json,
        supervision,
        procs,
        rec: a.rec.clone(),
        plots: a.output.plots(),
    })
}

/// Runs the rig once: the reusable core of `rig run` (and of `rig bench`).
pub fn execute(a: &RunArgs) -> anyhow::Result<RunOutcome> {
    let launch = plan(a)?;
    let (cfg, mode, [period_ns, phase_c, _]) = (&launch.cfg, launch.mode, launch.schedule_ns);
    install_termination_handlers()?;
    svc::quiet_logs();
    svc::cleanup_dead_nodes();
    // Claim the prefix before anything else runs.
    let mut st = Starter::claim(&launch.prefix, launch.nonce)?;
    let (dir, cfg_path) = run_dir(&launch.out_root, cfg, mode)?;
    let hash = cfg.hash();
    // Keep the rig's CPUs awake from the first probe window to the last: the probe is
    // measured under the same conditions as the flight.
    let mut host = HostProbes::before(launch.probe, launch.keep_awake, &launch.pinned);

    // The drain reads the processes' rings from their first cycle on, off the rig's CPUs.
    let cycles_dir = launch.external_dir.clone().unwrap_or_else(|| dir.clone());
    let drain = drain::Drain::start(
        &cycles_dir,
        &dir,
        cfg,
        &launch.prefix,
        &launch.rec,
        &launch.pinned,
    )?;

    // Start, handshake (READY from all three with matching hashes), live view, START.
    let mut procs = Proc::all();
    let mut group = Group::new(launch.nonce);
    let mut failure: Option<String> = None;
    if let Some(bins) = &launch.bins {
        let args = ProcArgs {
            config: cfg_path,
            out_dir: dir.clone(),
            ..launch.procs.clone()
        };
        attempt(&mut failure, || group.start_all(&mut procs, bins, &args));
    }
    attempt(&mut failure, || {
        handshake::ready(&mut st, &mut procs, hash, launch.ready_timeout)
    });
    // The live view reads the topics the processes have opened by now.
    let live = launch.live.as_deref().and_then(|addr| {
        attempt(&mut failure, || {
            start_live(
                addr,
                &launch.prefix,
                &dir,
                period_ns,
                &launch.pinned,
                launch.quiet,
            )
        })
    });
    let t0 = if failure.is_none() {
        handshake::start_epoch(period_ns)
    } else {
        0
    };
    let start = handshake::start_command(mode, hash, launch.schedule_ns, t0);
    attempt(&mut failure, || handshake::arm(&mut st, &mut procs, start));

    // The flight, with the host probe beside it: from t0 to the end, above the rig's
    // priorities, its grid halfway between the plant's and the controller's phases (so it
    // seldom preempts either).
    let mut faults = Vec::new();
    if failure.is_none() {
        host.beside(cfg.sim.cycles() as u64 + 1, t0 + phase_c / 2, &launch.prio);
        let respawn = |proc: &mut Proc| group.respawn(proc);
        let (f, res) = supervise::supervise(
            &mut st,
            &mut procs,
            cfg,
            mode,
            start,
            launch.supervision,
            launch.quiet,
            &launch.prefix,
            respawn,
        );
        faults = f;
        failure = res.err().map(|e| format!("{e:#}"));
    }

    // Stop: the live view, the probe beside the flight, the processes; then the host
    // again, just after the flight, under the same keep-awake threads.
    let live = live.map(crate::live::Live::stop);
    host.stop_beside();
    stop::stop_all(&mut st, &mut procs, stop::command_for(failure.is_some()));
    drop(st);
    let keep_awake_cpus = host.keep_awake_cpus.clone();
    let probes = host.after();

    // Gather the outputs into the report: the rings read out to their end, then the cycle
    // files out of memory.
    let recording = drain.finish()?;
    if let Some(from) = &launch.external_dir {
        logs::settle_all(from);
        gather::collect_external(from, &dir);
    }
    logs::settle_all(&dir);
    let flown = gather::Flown {
        cfg,
        mode,
        dir: &dir,
        prefix: &launch.prefix,
        schedule_ns: launch.schedule_ns,
        t0_ns: t0,
        pids: Pids::of(|r| procs.iter().find(|p| p.role == r).map_or(0, |p| p.pid)),
        failure,
        faults,
        live,
        keep_awake_cpus,
        probes,
    };
    let report = gather::gather(flown, recording, launch.plots)?;
    Ok(RunOutcome { dir, report })
}

/// Runs `step` unless the launch has failed already; its error becomes the failure.
fn attempt<T>(failure: &mut Option<String>, step: impl FnOnce() -> anyhow::Result<T>) -> Option<T> {
    if failure.is_some() {
        return None;
    }
    match step() {
        Ok(v) => Some(v),
        Err(e) => {
            *failure = Some(format!("{e:#}"));
            None
        }
    }
}

/// A fresh run directory under `root`, named after the flight, with the resolved
/// configuration the processes take (`config.toml`, its path second).
fn run_dir(root: &Path, cfg: &RunConfig, mode: Mode) -> anyhow::Result<(PathBuf, PathBuf)> {
    let dir = output::fresh_run_dir(
        root,
        &format!(
            "run-{}-{}-{}",
            cfg.scenario.name,
            cfg.controller.label(),
            mode.name()
        ),
    )?;
    let cfg_path = dir.join("config.toml");
    output::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
    Ok((dir, cfg_path))
}

/// The live view on `addr`, reading the run's topics from a thread on none of the rig's
/// CPUs (`pinned`); says where it listens unless `quiet`.
fn start_live(
    addr: &str,
    prefix: &str,
    dir: &Path,
    period_ns: u64,
    pinned: &[usize],
    quiet: bool,
) -> anyhow::Result<crate::live::Live> {
    let l = crate::live::Live::start(addr, prefix, dir, period_ns, pinned)?;
    if !quiet {
        eprintln!(
            "rig run: live on ws://{} (Foxglove: Open connection)",
            l.addr()
        );
    }
    Ok(l)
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
        let unclean = out.report.timing.unclean();
        if !unclean.is_empty() {
            bail!(
                "--strict: a loop allocated or faulted a page in flight: {} (outputs in {})",
                unclean.join("; "),
                out.dir.display()
            );
        }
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

/// `rig report` for a `rig run` directory: its timing as the run wrote it, its metrics
/// recomputed from the recording ([`crate::report_cmd::recompute`]).
pub fn report(dir: &Path, json: bool, no_plots: bool) -> anyhow::Result<()> {
    let path = dir.join("timing.json");
    let mut r: RunReport = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    let rows = output::read_flight_rows(dir)?;
    r.metrics = crate::report_cmd::recompute(dir, &rows, &r.metrics)?;
    if !no_plots && !rows.is_empty() {
        let title = format!(
            "{} / {} / rig {}",
            r.metrics.scenario, r.metrics.airframe, r.mode
        );
        crate::report::plot::flight_plots(
            dir,
            &title,
            &[crate::report::plot::Series {
                label: &r.metrics.controller,
                rows: &rows,
            }],
        )?;
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", render(&r));
    }
    Ok(())
}

#[cfg(test)]
mod fixture;
