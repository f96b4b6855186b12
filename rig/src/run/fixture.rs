//! Test fixtures for the launch's pure parts: a short flight flown by the three pure
//! nodes and logged cycle by cycle as the three processes log it (lockstep stamps), the
//! processes' timing summaries, a run directory in the temp dir, and a full report.

use super::host::{HostReport, NotRun, NotRunReport};
use super::logs::{LogsReport, ProcLog};
use super::machine::Machine;
use super::report::{Pids, RunReport};
use super::supervise::Fault;
use super::timing::{LoopTiming, TimingReport};
use quadrig::config::{Overrides, RunConfig};
use quadrig::node::{CtrlNode, MixerNode, PlantNode};
use quadrig::sim::evaluate;
use quadrig_msg::CycleRecord;
use quadrig_msg::{ControlCmd, Header, MotorCmd, PlantState};
use quadrig_runtime::cycle_file::LogEnd;
use quadrig_runtime::probe::{fraction, ProbeResult};
use quadrig_runtime::sched::SchedReport;
use quadrig_runtime::shell::{DigestReport, Outcome, ProcTiming};
use quadrig_runtime::timing::Summary;
use quadrig_runtime::Role;
use std::path::{Path, PathBuf};

/// The start epoch of the fixture's flight, ns.
pub const T0: u64 = 1_000_000_000;
/// When the plant publishes x_k, after the start of its period, ns.
pub const PLANT_PUBLISH: u64 = 35_000;
/// When the controller publishes u_k, after the plant's x_k, ns.
pub const CTRL_PUBLISH: u64 = 100_000;

/// The sensor-to-actuator latency of cycle `k` (plant publish of x_k to mixer publish of
/// m_k), ns.
pub fn s2a(k: usize) -> u64 {
    600_000 + (k as u64 % 10) * 1_000
}

/// The plant's wake-up lateness in cycle `k`, ns.
pub fn plant_wake(k: usize) -> u64 {
    2_000 + 100 * (k as u64 % 5)
}

/// A fixed-point FOBSMC flight of `duration_s` at 1 kHz.
pub fn config(duration_s: f64) -> RunConfig {
    let ov = Overrides {
        duration_s: Some(duration_s),
        ..Overrides::default()
    };
    RunConfig::resolve(None, &ov).expect("a valid configuration")
}

/// The three processes' logs of one flight.
pub struct Logs {
    /// plant-proc's: N + 1 records (x_N last).
    pub plant: Vec<CycleRecord<PlantState>>,
    /// ctrl-proc's: N records.
    pub ctrl: Vec<CycleRecord<ControlCmd>>,
    /// mixer-proc's: N records.
    pub mixer: Vec<CycleRecord<MotorCmd>>,
}

fn record<M>(deadline: u64, wake: u64, end: u64, input: Header, msg: M) -> CycleRecord<M> {
    CycleRecord {
        deadline_ns: deadline,
        wake_ns: wake,
        end_ns: end,
        input,
        input_fnv: 0,
        flags: 0,
        publish_ns: 800,
        receive_ns: 400,
        lost: 0,
        present: 1,
        published: 1,
        overrun: 0,
        _pad: [0; 5],
        msg,
    }
}

/// The logs of `cfg` flown in lockstep by the three nodes in the order of the processes
/// (the same steps as [`quadrig::sim::simulate`]), each message stamped as its shell
/// stamps it: the plant [`PLANT_PUBLISH`] into its period, the controller
/// [`CTRL_PUBLISH`] later, the mixer [`s2a`] after the plant.
pub fn logs(cfg: &RunConfig) -> Logs {
    let n = cfg.sim.cycles();
    let period = (cfg.sim.period() * 1e9).round() as u64;
    let (mut pn, mut cn, mut mn) = (PlantNode::new(cfg), CtrlNode::new(cfg), MixerNode::new(cfg));
    let mut logs = Logs {
        plant: Vec::with_capacity(n + 1),
        ctrl: Vec::with_capacity(n),
        mixer: Vec::with_capacity(n),
    };
    let mut last: Option<MotorCmd> = None;
    for k in 0..=n {
        let mut s = pn.step(last.as_ref());
        let deadline = T0 + k as u64 * period;
        s.header.t_ns = deadline + PLANT_PUBLISH;
        let input = last.map_or_else(Header::default, |m| m.header);
        logs.plant.push(record(
            deadline,
            deadline + plant_wake(k),
            s.header.t_ns + 1_000,
            input,
            s,
        ));
        if k == n {
            break;
        }
        let mut c = cn.step(&s).unwrap();
        c.header.t_ns = s.header.t_ns + CTRL_PUBLISH;
        logs.ctrl.push(record(
            s.header.t_ns,
            s.header.t_ns + 20_000,
            c.header.t_ns + 1_000,
            s.header,
            c,
        ));
        let mut m = mn.step(s.header.tick, Some(&c), Some(&s));
        m.header.t_ns = s.header.t_ns + s2a(k);
        logs.mixer.push(record(
            c.header.t_ns,
            c.header.t_ns + 20_000,
            m.header.t_ns + 1_000,
            c.header,
            m,
        ));
        last = Some(m);
    }
    logs
}

/// A histogram summary from its median: p90, p99, p99.9 and max at 2, 3, 4 and 5 times it.
pub fn summary(p50: u64, count: u64) -> Summary {
    Summary {
        p50,
        p90: 2 * p50,
        p99: 3 * p50,
        p999: 4 * p50,
        max: 5 * p50,
        mean: 1.5 * p50 as f64,
        count,
    }
}

/// A process's timing summary as it writes it (`<role>.timing.json`).
pub fn timing(role: Role, cycles: u64, misses: u64, missing: Vec<[u64; 2]>) -> ProcTiming {
    let planned = if role == Role::Plant { 201 } else { 200 };
    let scale = match role {
        Role::Plant => 1,
        Role::Ctrl => 2,
        Role::Mixer => 3,
    };
    ProcTiming {
        schema_version: quadrig::config::SCHEMA_VERSION,
        role: role.name().into(),
        pid: 4000 + scale as u32,
        mode: "lockstep".into(),
        outcome: Outcome::Done,
        config_hash: "0123456789abcdef".into(),
        t0_ns: T0,
        period_ns: 1_000_000,
        cycles,
        cycles_planned: planned,
        missing_cycles: missing,
        missing_total: None,
        deadline_misses: misses,
        overruns: scale - 1,
        stale_inputs: 2 * scale,
        lost_samples: 3 * scale,
        joined_at_cycle: 0,
        cmd_expired: 0,
        remote_time_backwards: 0,
        link: None,
        foreign_commands: 0,
        wake_ns: summary(2_000 * scale, cycles),
        exec_ns: summary(30_000 * scale, cycles),
        input_age_ns: summary(10_000 * scale, cycles),
        ipc_ns: summary(1_200 * scale, cycles),
        ipc_publish_ns: summary(800, cycles),
        ipc_receive_ns: summary(400, cycles),
        notify_ns: Summary::default(),
        catch_up_ns: Summary::default(),
        scheduler: SchedReport {
            policy: "SCHED_OTHER".into(),
            priority: 0,
            cpu: Some(1),
            mlocked: scale != 2,
            timer_slack_ns: 1,
            warnings: Vec::new(),
        },
        sent: DigestReport {
            topic: "sent".into(),
            fnv: "00000000000000aa".into(),
            count: cycles,
        },
        received: DigestReport {
            topic: "received".into(),
            fnv: "00000000000000bb".into(),
            count: cycles,
        },
        first_wake_ns: T0,
        last_end_ns: T0 + cycles * 1_000_000,
        loop_hygiene: None,
        max_rss_kib: 0,
    }
}

/// A host probe window: `late` of `count` wake-ups later than the 333 us slot.
pub fn probe(late: u64, count: u64, p99: u64, max: u64) -> ProbeResult {
    ProbeResult {
        wake_ns: Summary {
            p50: 4_000,
            p90: 6_000,
            p99,
            p999: p99,
            max,
            mean: 4_500.0,
            count,
        },
        late,
        late_fraction: fraction(late, count),
        late_ns: 333_333,
        period_ns: 1_000_000,
        policy: "SCHED_FIFO".into(),
        cpu: Some(1),
    }
}

/// A fresh, empty directory in the temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A directory named after the test and the process.
    pub fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("rig-run-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("creating the test directory");
        TempDir(p)
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The service prefix of the fixture's flight (its run id in the cycle files).
pub const PREFIX: &str = "r4000-test";

/// Writes the cycle ring of `role` with the first `n` records of `log` (the whole ring
/// the flight's configuration asks for) into `dir`, with the flight's `run_id`.
pub fn write_ring<M: quadrig_msg::Topic>(
    dir: &Path,
    cfg: &RunConfig,
    role: Role,
    log: &[CycleRecord<M>],
    run_id: u64,
) {
    use quadrig_runtime::cycle_file::{CycleFile, CycleFileSpec};
    let planned = cfg.sim.cycles() as u64 + u64::from(role == Role::Plant);
    let spec = CycleFileSpec {
        role,
        capacity: cfg.sim.ring_slots(),
        planned,
        config_hash: cfg.hash(),
        period_ns: 1_000_000,
        run_id,
    };
    let path = dir.join(format!("{}.cycles", role.name()));
    let mut f = CycleFile::<M>::create(&path, &spec).expect("a cycle file");
    f.arm(T0, quadrig_runtime::Mode::Lockstep);
    for (k, r) in log.iter().enumerate() {
        if r.is_present() {
            f.write(k, r);
        }
    }
}

/// Writes what the three processes leave in their run directory: each ring with its log
/// (`rings`: which ones) and each timing summary as JSON (None: that process wrote none).
pub fn write_run_dir(dir: &Path, logs: &Logs, timings: [Option<&ProcTiming>; 3], rings: [bool; 3]) {
    let cfg = config(logs.ctrl.len() as f64 / 1000.0);
    let id = quadrig_runtime::cycle_file::run_id(PREFIX);
    if rings[0] {
        write_ring(dir, &cfg, Role::Plant, &logs.plant, id);
    }
    if rings[1] {
        write_ring(dir, &cfg, Role::Ctrl, &logs.ctrl, id);
    }
    if rings[2] {
        write_ring(dir, &cfg, Role::Mixer, &logs.mixer, id);
    }
    for (r, t) in Role::ALL.into_iter().zip(timings) {
        if let Some(t) = t {
            let text = serde_json::to_string_pretty(t).expect("timing JSON");
            std::fs::write(dir.join(format!("{}.timing.json", r.name())), text)
                .expect("writing a timing summary");
        }
    }
}

/// The machine of the fixture's report.
pub fn machine() -> Machine {
    Machine {
        cpu_model: "Test CPU @ 2.0GHz".into(),
        cores: 2,
        kernel: "6.8.0-test".into(),
        kernel_version: "#1 SMP PREEMPT_DYNAMIC".into(),
        preemption: "PREEMPT_DYNAMIC".into(),
        hostname: "rig-test".into(),
    }
}

/// A report with every section filled: a realtime flight in which ctrl-proc was killed
/// (its log rebuilt, its cycles not run), the mixer wrote no timing summary, the host
/// probe ran, the failsafe engaged and the live view ran.
pub fn report() -> RunReport {
    let cfg = config(0.2);
    let flight = quadrig::sim::simulate(&cfg);
    let metrics = evaluate(&cfg, &flight.rows, &flight.final_state);
    let timing = TimingReport {
        plant: Some(timing(Role::Plant, 201, 4, Vec::new())),
        ctrl: Some(timing(Role::Ctrl, 190, 7, vec![[120, 125], [150, 153]])),
        mixer: None,
        loop_: LoopTiming {
            sensor_to_actuator_ns: summary(600_000, 200),
        },
    };
    let host = HostReport::new(
        probe(0, 1000, 12_000, 40_000),
        Some(probe(3, 200, 25_000, 400_000)),
        probe(1, 1000, 14_000, 350_000),
        &timing,
    );
    RunReport {
        schema_version: quadrig::config::SCHEMA_VERSION,
        metrics,
        mode: "realtime".into(),
        complete: false,
        failure: Some("ctrl-proc (pid 4002) was lost during the flight".into()),
        missing: vec!["mixer-proc: no timing summary".into()],
        live: Some(crate::live::LiveStats {
            clients: 1,
            messages: 960,
            samples: 800,
        }),
        faults: vec![Fault {
            process: "ctrl-proc".into(),
            pid: 4002,
            kind: "exited".into(),
            detail: "signal 9".into(),
            at_s: 0.12,
            cycles: 120,
            restarted_pid: None,
            rejoined_at_s: None,
            ended_run: false,
        }],
        not_run: NotRunReport {
            plant: Some(NotRun::default()),
            ctrl: Some(NotRun {
                count: 10,
                gaps: 2,
                longest: 6,
                first_ranges: vec![[120, 125], [150, 153]],
            }),
            mixer: None,
        },
        logs: LogsReport {
            plant: None,
            ctrl: Some(ProcLog {
                file: "ctrl.cycles".into(),
                recovered: true,
                end: LogEnd {
                    capacity: 200,
                    planned: 200,
                    lost: 0,
                    lost_ranges: Vec::new(),
                    completed: 120,
                    last_cycle: Some(119),
                    torn: 0,
                    torn_cycles: Vec::new(),
                    unwritten: 80,
                    unwritten_before_end: 0,
                    generations: 1,
                },
            }),
            mixer: None,
        },
        drain: Default::default(),
        failsafe: vec![quadrig::failsafe::FailsafeEvent {
            kind: "enter".into(),
            tick: 125,
            t_s: 0.125,
            action: "hold".into(),
            reason: "stale".into(),
        }],
        host,
        timing,
        foreign: None,
        pids: Pids {
            plant: 4001,
            ctrl: 4002,
            mixer: 4003,
        },
        machine: machine(),
        prefix: "r4000-test".into(),
        schedule_ns: [1_000_000, 333_333, 666_667],
        t0_ns: T0,
        keep_awake_cpus: vec![1],
        run_dir: "runs/run-fixed-point-fobsmc-realtime".into(),
    }
}
