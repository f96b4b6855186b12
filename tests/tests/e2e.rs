//! End-to-end tests of the three-process rig, on the real release binaries.
//!
//! Every test takes the global lock (shared memory, real-time scheduling), bounds every
//! wait, and checks by PID that no process outlives it.

use quadrig_e2e::*;
use quadrig_msg::flags;
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(90);

fn out_args(dir: &std::path::Path) -> Vec<String> {
    vec![
        "--no-plots".into(),
        "--csv".into(),
        "--json".into(),
        "--out".into(),
        dir.display().to_string(),
    ]
}

fn run_json(sub: &str, extra: &[&str], dir: &std::path::Path) -> serde_json::Value {
    let mut args: Vec<String> = vec![sub.into()];
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(out_args(dir));
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let v = rig_json(&a, T);
    if sub == "run" {
        assert_gone(&pids_of(&v), Duration::from_secs(2));
    }
    v
}

fn proc_timing<'a>(r: &'a serde_json::Value, role: &str) -> &'a serde_json::Value {
    let t = &r["timing"][role];
    assert!(t.is_object(), "no timing for {role}: {r}");
    t
}

/// Each process's own summary (read from its own file, not the launcher's report).
fn own_timing(r: &serde_json::Value, role: &str) -> serde_json::Value {
    let dir = r["run_dir"].as_str().expect("run_dir");
    let p = std::path::Path::new(dir).join(format!("{role}.timing.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).expect("process timing.json")).expect("json")
}

fn lockstep_vs_sim(scenario: &str) {
    let _g = serial();
    let dir = scratch(&format!("lockstep-{scenario}"));
    let run = run_json("run", &["--mode", "lockstep", "--scenario", scenario], &dir);
    let sim = run_json("sim", &["--scenario", scenario], &dir);
    assert_eq!(run["complete"], true, "{run}");
    let a = telemetry_of(&run);
    let b = telemetry_of(&sim);
    assert_eq!(a.len(), b.len(), "row count");
    assert!(!a.is_empty());
    assert_bit_identical(&a, &b, a.len(), &format!("lockstep vs sim, {scenario}"));
    assert_eq!(
        run["metrics"]["final_state"], sim["final_state"],
        "final state"
    );
    assert_eq!(run["metrics"]["channels"], sim["channels"], "metrics");
    // The data really crossed iceoryx2 between three processes: each process's own
    // digests of what it sent and what its reader got agree, over every message.
    let n = a.len() as u64;
    let own: Vec<serde_json::Value> = ["plant", "ctrl", "mixer"]
        .iter()
        .map(|r| own_timing(&run, r))
        .collect();
    let pids: Vec<u64> = own.iter().map(|t| u(&t["pid"])).collect();
    assert!(
        pids[0] != pids[1] && pids[1] != pids[2] && pids[0] != pids[2],
        "three processes: {pids:?}"
    );
    for (w, r) in [(0, 1), (1, 2), (2, 0)] {
        assert_eq!(
            own[w]["sent"], own[r]["received"],
            "digest {} -> {}",
            own[w]["role"], own[r]["role"]
        );
        assert_eq!(
            u(&own[w]["sent"]["count"]),
            n,
            "messages sent by {}",
            own[w]["role"]
        );
    }
    // Speed: closed-loop steps per second across the three processes.
    let p = &own[0];
    let secs = (u(&p["last_end_ns"]) - u(&p["first_wake_ns"])) as f64 / 1e9;
    let rate = n as f64 / secs;
    eprintln!(
        "lockstep {scenario}: {n} steps in {secs:.3} s = {rate:.0} steps/s; ipc p99 plant/ctrl/mixer = {}/{}/{} ns",
        own[0]["ipc_ns"]["p99"], own[1]["ipc_ns"]["p99"], own[2]["ipc_ns"]["p99"]
    );
    assert!(rate > 5_000.0, "lockstep only {rate:.0} steps/s");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn lockstep_is_bit_identical_to_sim_fixed_point() {
    lockstep_vs_sim("fixed-point");
}

#[test]
fn lockstep_is_bit_identical_to_sim_spiral() {
    lockstep_vs_sim("spiral");
}

fn iae(r: &serde_json::Value, ch: &str) -> f64 {
    r["channels"][ch]["iae"].as_f64().expect("iae")
}

const ROLES: [&str; 3] = ["plant", "ctrl", "mixer"];

/// A process's wake-up p99 may be at most this multiple of the host probe's p99 ...
const WAKE_P99_FACTOR: u64 = 4;
/// ... plus this much, ns: three processes share one CPU, so each may wait behind the
/// others' work, which the probe (alone on its CPU) never does.
const WAKE_P99_SLACK_NS: u64 = 100_000;

/// Misses (deadlines missed, skipped slots included) as a fraction of a process's own
/// planned cycles.
fn miss_fraction(t: &serde_json::Value) -> f64 {
    u(&t["deadline_misses"]) as f64 / u(&t["cycles_planned"]) as f64
}

/// Judges a realtime or event flight against the host probe that `rig run` measured on the
/// processes' CPU just before, during and just after it: the worst process misses at most twice the
/// probe's late fraction plus 0.2 %, and wakes with a p99 within a stated multiple of the
/// probe's. Prints the probe's figures beside the rig's.
fn judge_against_host(r: &serde_json::Value, what: &str) {
    let host = &r["host"];
    assert!(host.is_object(), "{what}: no host probe in the report: {r}");
    let late = host["late_fraction"].as_f64().expect("late_fraction");
    let p99 = u(&host["p99_ns"]);
    let probed = u(&host["before"]["wake_ns"]["count"]) + u(&host["after"]["wake_ns"]["count"]);
    assert!(
        probed >= 1000,
        "{what}: the probe measured only {probed} wake-ups"
    );
    // The probe beside the flight ran from t0 to the end of the flight.
    let beside = u(&host["during"]["wake_ns"]["count"]);
    let cycles = u(&own_timing(r, "plant")["cycles_planned"]);
    assert!(
        beside + 50 >= cycles && beside <= cycles,
        "{what}: the probe beside the flight woke {beside} times in {cycles} cycles"
    );
    eprintln!(
        "{what}: host probe on CPU {} ({}), {probed} wake-ups: p50/p99/max {}/{p99}/{} ns, {:.3} % later than {} ns",
        host["cpu"], host["policy"], host["p50_ns"], host["max_ns"], 100.0 * late, host["late_ns"]
    );
    eprintln!(
        "{what}: verdict: {}",
        host["verdict"].as_str().unwrap_or("?")
    );
    let mut worst = 0.0f64;
    for role in ROLES {
        let t = own_timing(r, role);
        let miss = miss_fraction(&t);
        worst = worst.max(miss);
        let wake99 = u(&t["wake_ns"]["p99"]);
        eprintln!(
            "{what} {role}: {:.3} % of its {} cycles missed or not run (bound {:.3} %), wake p50/p99 {}/{wake99} ns (bound {} ns), {}",
            100.0 * miss,
            t["cycles_planned"],
            100.0 * (2.0 * late + 0.002),
            t["wake_ns"]["p50"],
            (WAKE_P99_FACTOR * p99 + WAKE_P99_SLACK_NS).min(u(&host["late_ns"])),
            t["scheduler"]["policy"]
        );
        assert!(
            miss <= 2.0 * late + 0.002,
            "{what} {role}: missed {:.3} % of its cycles; the host probe was late in {:.3} %",
            100.0 * miss,
            100.0 * late
        );
        // The bound means something only below the slot (a p99 past the slot is a miss
        // rate, which the fraction above judges): it is capped at the slot. A host whose
        // own p99 is past the slot cannot bound the rig's below it; not judged then.
        let slot = u(&host["late_ns"]);
        if p99 < slot {
            let bound = (WAKE_P99_FACTOR * p99 + WAKE_P99_SLACK_NS).min(slot);
            assert!(
                wake99 <= bound,
                "{what} {role}: wake-up p99 {wake99} ns against the probe's {p99} ns (bound {bound} ns, the slot {slot} ns)"
            );
        } else {
            eprintln!(
                "{what} {role}: wake-up p99 not judged: the host probe's own p99 {p99} ns is past the {slot} ns slot"
            );
        }
        assert_eq!(
            &t,
            proc_timing(r, role),
            "report embeds the process's own summary"
        );
    }
    assert!(
        host["worst_miss_fraction"].as_f64().is_some(),
        "{what}: host carries the worst process's miss fraction"
    );
}

/// Checks the merged telemetry's flags against the three processes' own cycle logs: a row
/// carries every flag its cycle has in any process's log, a cycle a process did not run is
/// flagged MISSED and STALE, and a row with no such cause carries none of STALE, LOST or
/// MISSED. Returns the number of flagged rows.
fn flags_are_counted(r: &serde_json::Value, rows: &[quadrig::telemetry::TelemetryRow]) -> usize {
    use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
    use quadrig_runtime::log::read;
    let dir = std::path::Path::new(r["run_dir"].as_str().expect("run_dir"));
    let plant = read::<PlantState>(&dir.join("plant.csv")).expect("plant.csv");
    let ctrl = read::<ControlCmd>(&dir.join("ctrl.csv")).expect("ctrl.csv");
    let mixer = read::<MotorCmd>(&dir.join("mixer.csv")).expect("mixer.csv");
    let shell = flags::STALE | flags::LOST | flags::MISSED;
    let own = |present: bool, f: u32| {
        if present {
            f & shell
        } else {
            flags::MISSED | flags::STALE
        }
    };
    let mut flagged = 0;
    for (k, row) in rows.iter().enumerate() {
        let expect = own(plant[k].is_present(), plant[k].flags)
            | own(ctrl[k].is_present(), ctrl[k].flags)
            | own(mixer[k].is_present(), mixer[k].flags);
        // A held message may carry its own older flags, so a flagged row may show more.
        if expect == 0 {
            assert_eq!(
                row.flags & shell,
                0,
                "row {k}: flagged, but no process flagged it"
            );
        } else {
            assert_eq!(
                row.flags & expect,
                expect,
                "row {k}: a process's flags are lost"
            );
        }
        flagged += usize::from(expect != 0);
    }
    // A process counts as missed every cycle it ran late and every slot it skipped.
    fn misses<M>(log: &[quadrig_msg::CycleRecord<M>]) -> u64 {
        log.iter()
            .filter(|c| !c.is_present() || c.flags & flags::MISSED != 0)
            .count() as u64
    }
    for (role, n) in [
        ("plant", misses(&plant)),
        ("ctrl", misses(&ctrl)),
        ("mixer", misses(&mixer)),
    ] {
        assert_eq!(
            u(&own_timing(r, role)["deadline_misses"]),
            n,
            "{role}: deadline misses reported against its log (MISSED or skipped cycles)"
        );
    }
    flagged
}

#[test]
fn realtime_5s_matches_lockstep_and_is_judged_against_the_host() {
    let _g = serial();
    let dir = scratch("realtime");
    let ls = run_json("run", &["--duration", "5", "--mode", "lockstep"], &dir);
    let b = telemetry_of(&ls);
    assert_eq!(b.len(), 5000);
    // Bit-identical up to the first flagged cycle; the whole run when none is flagged. A
    // flight flagged in its first cycles compares next to nothing: it is flown again, up to
    // three times, and the longest unflagged start is kept. Unless the host probe itself
    // was late in over 1 % of its wake-ups, that start must reach 100 cycles.
    let mut best: Option<(usize, serde_json::Value)> = None;
    for attempt in 1..=3 {
        let rt = run_json("run", &["--duration", "5"], &dir);
        assert_eq!(rt["complete"], true, "the flight ran to its end");
        let a = telemetry_of(&rt);
        assert_eq!(a.len(), 5000);
        let upto = first_flagged(&a).unwrap_or(a.len());
        eprintln!("realtime flight {attempt}: first flagged cycle {upto}");
        if best.as_ref().is_none_or(|(b, _)| upto > *b) {
            best = Some((upto, rt));
        }
        if upto >= 100 {
            break;
        }
    }
    let (upto, rt) = best.expect("a flight");
    let a = telemetry_of(&rt);
    let host_late = rt["host"]["late_fraction"].as_f64().unwrap_or(0.0);
    assert!(
        upto >= 100 || host_late > 0.01,
        "every realtime flight was flagged by cycle {upto}, with the host probe late in only {:.2} %",
        100.0 * host_late
    );
    assert_bit_identical(&a, &b, upto, "realtime vs lockstep");
    let flagged = flags_are_counted(&rt, &a);
    eprintln!(
        "realtime: {flagged} of {} rows flagged, the first at {:?}",
        a.len(),
        first_flagged(&a)
    );
    if flagged == 0 {
        assert_eq!(
            rt["metrics"]["channels"], ls["metrics"]["channels"],
            "metrics"
        );
    } else {
        // A flagged cycle flew a command one or more periods old. What must still hold:
        // every value is finite, and each channel's IAE stays within 5 % plus 20 times the
        // flagged fraction of lockstep's (a 1 % flagged flight may be 25 % worse).
        for row in &a {
            assert!(
                row.compared_bits().all(|x| f64::from_bits(x).is_finite()),
                "non-finite value in {row:?}"
            );
        }
        let f = flagged as f64 / a.len() as f64;
        for ch in ["x", "y", "z", "psi"] {
            let (x, y) = (iae(&rt["metrics"], ch), iae(&ls["metrics"], ch));
            assert!(
                (x - y).abs() <= (0.05 + 20.0 * f) * y.abs() + 1e-9,
                "IAE {ch}: realtime {x} vs lockstep {y} with {:.2} % of rows flagged",
                100.0 * f
            );
        }
    }
    judge_against_host(&rt, "realtime");
    assert!(ls["host"].is_null(), "lockstep has no deadlines to judge");
    // Per-cycle wake-up and execution times of every process sit beside the telemetry.
    let run_dir = std::path::PathBuf::from(rt["run_dir"].as_str().expect("run_dir"));
    let ct = std::fs::read_to_string(run_dir.join("cycle_timing.csv")).expect("cycle_timing.csv");
    let lines: Vec<&str> = ct.lines().collect();
    assert_eq!(
        lines.len(),
        5001,
        "cycle_timing.csv: header + one line per cycle"
    );
    assert!(lines[0].starts_with("tick,flags,plant_wake_ns,plant_exec_ns"));
    let first: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(first.len(), 8);
    assert!(
        first[3].parse::<u64>().is_ok_and(|e| e > 0),
        "plant exec of cycle 0: {}",
        lines[1]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Compares every sample a receiver used with the sender's sample of the same sequence
/// number, by the hash each side took of the bytes. Loss is allowed (it is counted); a
/// changed sample is not. Returns the number of samples compared.
/// `S` is the sender's output type, `R` the receiver's (each log holds its own output).
fn samples_match_sender<S: quadrig_msg::Topic, R: quadrig_msg::Topic>(
    r: &serde_json::Value,
    sender: &str,
    receiver: &str,
) -> usize {
    use quadrig_msg::fnv;
    use quadrig_runtime::log::read;
    let dir = std::path::Path::new(r["run_dir"].as_str().expect("run_dir"));
    let sent = read::<S>(&dir.join(format!("{sender}.csv"))).expect("sender log");
    let got = read::<R>(&dir.join(format!("{receiver}.csv"))).expect("receiver log");
    let by_seq: std::collections::HashMap<u64, u64> = sent
        .iter()
        .filter(|c| c.is_present() && c.is_published())
        .map(|c| (c.msg.header().seq, fnv(&c.msg)))
        .collect();
    let mut compared = 0;
    for (k, c) in got.iter().enumerate() {
        if !c.is_present() || c.input_fnv == 0 {
            continue;
        }
        let want = by_seq.get(&c.input.seq).unwrap_or_else(|| {
            panic!(
                "{receiver} cycle {k} used seq {} that {sender} never sent",
                c.input.seq
            )
        });
        assert_eq!(
            c.input_fnv, *want,
            "{receiver} cycle {k}: sample {} differs from {sender}'s",
            c.input.seq
        );
        compared += 1;
    }
    let (ts, tr) = (own_timing(r, sender), own_timing(r, receiver));
    let (ns, nr) = (u(&ts["sent"]["count"]), u(&tr["received"]["count"]));
    assert!(nr <= ns, "{receiver} received {nr} of {ns}");
    if nr == ns {
        assert_eq!(
            ts["sent"], tr["received"],
            "nothing lost, so the stream digests agree"
        );
    }
    eprintln!("{sender} -> {receiver}: {ns} sent, {nr} received, {compared} used and compared");
    compared
}

#[test]
fn event_mode_sensor_to_actuator_is_fast() {
    use quadrig_msg::{ControlCmd, MotorCmd, PlantState};
    let _g = serial();
    let dir = scratch("event");
    let ev = run_json("run", &["--duration", "3", "--mode", "event"], &dir);
    assert_eq!(ev["complete"], true, "the flight ran to its end");
    assert_eq!(telemetry_of(&ev).len(), 3000);
    let s2a = &ev["timing"]["loop"]["sensor_to_actuator_ns"];
    let host_p50 = u(&ev["host"]["p50_ns"]);
    eprintln!("event: sensor-to-actuator {s2a}; host probe p50 {host_p50} ns");
    // Half the cycles at least: fewer means a broken link, not a noisy host.
    assert!(u(&s2a["count"]) >= 1500, "{s2a}");
    assert!(
        u(&s2a["p50"]) <= 200_000 + host_p50,
        "sensor-to-actuator p50 {}",
        s2a["p50"]
    );
    assert!(samples_match_sender::<PlantState, ControlCmd>(&ev, "plant", "ctrl") >= 1500);
    assert!(samples_match_sender::<ControlCmd, MotorCmd>(&ev, "ctrl", "mixer") >= 1500);
    judge_against_host(&ev, "event");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn plant_keeps_cadence_while_ctrl_is_stopped() {
    let _g = serial();
    let dir = scratch("sigstop");
    let d = dir.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--duration",
        "3",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let rig_pid = child.id();
    let kids = wait_children(
        rig_pid,
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(10),
    );
    let ctrl = kids[1];
    std::thread::sleep(Duration::from_millis(1200));
    // SAFETY: signals to our grandchild.
    unsafe { libc::kill(ctrl as i32, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(50));
    // SAFETY: as above.
    unsafe { libc::kill(ctrl as i32, libc::SIGCONT) };
    let o = wait_output(child, T);
    assert_eq!(o.code, Some(0), "{}\n{}", o.stdout, o.stderr);
    let r = o.json();
    assert_gone(&kids, Duration::from_secs(2));
    let p = own_timing(&r, "plant");
    let n = 3000u64;
    assert_eq!(u(&p["cycles"]), n + 1, "the plant ran every cycle");
    // Its last cycle (x_N) ended within a few ms of t0 + N T: it kept pace with the clock
    // (a plant that waited for the stopped controller would be 50 ms behind). The host's
    // worst stall, as the probe saw it, is allowed on top.
    let lag = u(&p["last_end_ns"]) as i64 - (u(&p["t0_ns"]) + n * u(&p["period_ns"])) as i64;
    let host_max = u(&r["host"]["max_ns"]) as i64;
    assert!(
        (0..20_000_000 + host_max).contains(&lag),
        "plant lag at the end {lag} ns (host probe max {host_max} ns)"
    );
    // The mixer runs every period: while the controller is stopped it sends the
    // failsafe's commands, so the stall shows as the mixer's stale inputs (the plant's
    // motor commands keep coming).
    let stale = u(&own_timing(&r, "mixer")["stale_inputs"]);
    assert!(stale >= 35, "mixer stale inputs {stale}");
    let rows = telemetry_of(&r);
    let flagged = rows.iter().filter(|r| r.flags & flags::STALE != 0).count() as u64;
    assert!(
        flagged >= stale,
        "stale rows {flagged} < stale inputs {stale}"
    );
    // The failsafe engaged for staleness and let go again before the end.
    let fs = r["failsafe"].as_array().expect("failsafe events");
    let enters = fs.iter().filter(|e| e["kind"] == "enter").count();
    assert!(enters >= 1, "{r}");
    assert!(fs.iter().any(|e| e["reason"] == "stale"), "{r}");
    assert_eq!(
        fs.iter().filter(|e| e["kind"] == "leave").count(),
        enters,
        "{r}"
    );
    let c = own_timing(&r, "ctrl");
    eprintln!(
        "sigstop: plant stale {}, mixer stale {stale}, rows flagged stale {flagged}, failsafe {fs:?}, ctrl missing {}",
        p["stale_inputs"],
        c["missing_cycles"]
    );
    let gaps = c["missing_cycles"].as_array().expect("array");
    assert!(!gaps.is_empty(), "ctrl skipped cycles are listed");
    // The flight ran to its end: complete, with the skipped cycles reported beside it, one
    // summary per process in the report and every gap in not_run.csv.
    assert_eq!(r["complete"], true, "{r}");
    assert!(r["failure"].is_null(), "{r}");
    assert_eq!(r["missing"].as_array().map(Vec::len), Some(0), "{r}");
    let nr = &r["not_run"]["ctrl"];
    assert_eq!(u(&nr["gaps"]), gaps.len() as u64, "{nr}");
    let count: u64 = gaps.iter().map(|g| u(&g[1]) - u(&g[0]) + 1).sum();
    assert_eq!(u(&nr["count"]), count, "{nr}");
    assert!(u(&nr["longest"]) >= 1 && u(&nr["longest"]) <= count, "{nr}");
    assert_eq!(
        nr["first_ranges"].as_array().map(Vec::len),
        Some(gaps.len().min(3)),
        "{nr}"
    );
    let csv = std::fs::read_to_string(
        std::path::Path::new(r["run_dir"].as_str().expect("run_dir")).join("not_run.csv"),
    )
    .expect("not_run.csv");
    assert_eq!(csv.lines().next(), Some("process,first,last"));
    assert!(
        csv.lines().filter(|l| l.starts_with("ctrl,")).count() == gaps.len(),
        "not_run.csv: {csv}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn injected_delays_are_counted_as_misses() {
    let _g = serial();
    let dir = scratch("misses");
    let r = run_json(
        "run",
        &[
            "--duration",
            "1",
            "--inject-delay-us",
            "500",
            "--inject-every",
            "10",
        ],
        &dir,
    );
    let c = own_timing(&r, "ctrl");
    let misses = u(&c["deadline_misses"]);
    // The host may add misses of its own: as many as the timing tests allow it.
    let late = r["host"]["late_fraction"].as_f64().expect("host probe");
    let noise = ((2.0 * late + 0.002) * 1000.0).ceil() as u64;
    eprintln!("inject: ctrl misses {misses}, host allowance {noise}");
    assert!(
        (90..=200 + noise).contains(&misses),
        "ctrl deadline misses {misses} (100 injected, host allowance {noise})"
    );
    let rows = telemetry_of(&r);
    let missed = rows.iter().filter(|r| r.flags & flags::MISSED != 0).count() as u64;
    assert!(missed >= 90, "rows flagged MISSED: {missed}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn early_exit_ends_the_run_naming_the_process() {
    let _g = serial();
    let dir = scratch("exit-after");
    let d = dir.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--mode",
        "lockstep",
        "--exit-after",
        "ctrl:500",
        "--no-plots",
        "--csv",
        "--out",
        &d,
    ]);
    let rig_pid = child.id();
    let o = wait_output(child, T);
    assert_ne!(o.code, Some(0), "{}", o.stdout);
    assert!(
        o.stderr.contains("ctrl-proc") && o.stderr.contains("exited early"),
        "stderr: {}",
        o.stderr
    );
    // Not complete (a process did not run to its end), said once; the cycles the others
    // did not run are one summary line per process, not one line per gap.
    assert!(
        o.stdout.contains("INCOMPLETE run: "),
        "stdout: {}",
        o.stdout
    );
    assert_eq!(
        o.stdout.matches("INCOMPLETE").count(),
        1,
        "stdout: {}",
        o.stdout
    );
    assert!(
        o.stdout
            .lines()
            .any(|l| l.starts_with("ctrl-proc: ") && l.contains("not run in")),
        "stdout: {}",
        o.stdout
    );
    assert!(
        !o.stdout.lines().any(|l| l.starts_with("missing:")),
        "every output was written: {}",
        o.stdout
    );
    assert!(children(rig_pid).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kill9_of_launcher_leaves_no_process_and_next_run_is_clean() {
    let _g = serial();
    let dir = scratch("kill9");
    let d = dir.display().to_string();
    let mut child = spawn_rig(&[
        "run",
        "--duration",
        "20",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let kids = wait_children(
        child.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(10),
    );
    std::thread::sleep(Duration::from_millis(500));
    child.kill().expect("kill -9 rig");
    let _ = child.wait();
    assert_gone(&kids, Duration::from_secs(3));
    let r = run_json("run", &["--duration", "1", "--mode", "lockstep"], &dir);
    assert_eq!(r["complete"], true, "{r}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_rigs_at_once_each_equal_their_own_sim() {
    let _g = serial();
    let dir = scratch("two-rigs");
    let d = dir.display().to_string();
    let a = spawn_rig(&[
        "run",
        "--mode",
        "lockstep",
        "--duration",
        "4",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let b = spawn_rig(&[
        "run",
        "--mode",
        "lockstep",
        "--duration",
        "4",
        "--scenario",
        "spiral",
        "--controller",
        "smc",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let start = Instant::now();
    let (oa, ob) = (wait_output(a, T), wait_output(b, T));
    assert_eq!(oa.code, Some(0), "{}", oa.stderr);
    assert_eq!(ob.code, Some(0), "{}", ob.stderr);
    let (ra, rb) = (oa.json(), ob.json());
    eprintln!("two rigs in {:?}", start.elapsed());
    assert_gone(&pids_of(&ra), Duration::from_secs(2));
    assert_gone(&pids_of(&rb), Duration::from_secs(2));
    assert_ne!(ra["prefix"], rb["prefix"]);
    let sa = run_json("sim", &["--duration", "4"], &dir);
    let sb = run_json(
        "sim",
        &[
            "--duration",
            "4",
            "--scenario",
            "spiral",
            "--controller",
            "smc",
        ],
        &dir,
    );
    let (ta, tb) = (telemetry_of(&ra), telemetry_of(&rb));
    assert_bit_identical(&ta, &telemetry_of(&sa), ta.len(), "rig A vs its sim");
    assert_bit_identical(&tb, &telemetry_of(&sb), tb.len(), "rig B vs its sim");
    assert_eq!(ta.len(), 4000);
    assert_eq!(tb.len(), 4000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hand_started_processes_with_another_config_are_refused() {
    let _g = serial();
    let dir = scratch("external");
    let d = dir.display().to_string();
    let good = dir.join("good.toml");
    let bad = dir.join("bad.toml");
    let o = rig(&["run", "--duration", "1", "--print-config"], T);
    std::fs::write(&good, &o.stdout).expect("write config");
    let o = rig(&["run", "--duration", "2", "--print-config"], T);
    std::fs::write(&bad, &o.stdout).expect("write config");
    let prefix = format!("e2e-ext-{}", std::process::id());
    let mut procs = Vec::new();
    for (b, cfg) in [
        ("plant-proc", &good),
        ("ctrl-proc", &bad),
        ("mixer-proc", &good),
    ] {
        procs.push(
            std::process::Command::new(bin(b))
                .args([
                    "--prefix",
                    &prefix,
                    "--config",
                    &cfg.display().to_string(),
                    "--out-dir",
                    &d,
                ])
                .args(["--start-timeout", "20"])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .expect("start process"),
        );
    }
    let pids: Vec<u32> = procs.iter().map(|c| c.id()).collect();
    let o = rig(
        &[
            "run",
            "--external",
            "--prefix",
            &prefix,
            "--duration",
            "1",
            "--no-plots",
            "--csv",
            "--out",
            &d,
            "--external-dir",
            &d,
        ],
        T,
    );
    assert_ne!(o.code, Some(0));
    assert!(
        o.stderr.contains("ctrl-proc") && o.stderr.contains("refusing to fly"),
        "stderr: {}",
        o.stderr
    );
    // The processes were told to abort; they exit on their own.
    let start = Instant::now();
    for mut c in procs {
        loop {
            if c.try_wait().expect("wait").is_some() {
                break;
            }
            if start.elapsed() > Duration::from_secs(10) {
                let _ = c.kill();
                let _ = c.wait();
                panic!("hand-started process did not exit after ABORT");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    assert_gone(&pids, Duration::from_secs(1));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_of_launcher_writes_an_incomplete_run() {
    let _g = serial();
    let dir = scratch("sigint");
    let d = dir.display().to_string();
    let child = spawn_rig(&[
        "run",
        "--duration",
        "10",
        "--no-plots",
        "--csv",
        "--json",
        "--out",
        &d,
    ]);
    let rig_pid = child.id();
    let kids = wait_children(
        rig_pid,
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(10),
    );
    std::thread::sleep(Duration::from_millis(1000));
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(rig_pid as i32, libc::SIGINT) };
    let o = wait_output(child, Duration::from_secs(30));
    assert_ne!(o.code, Some(0));
    let r = o.json();
    assert_gone(&kids, Duration::from_secs(2));
    assert_eq!(r["complete"], false);
    assert!(
        r["failure"]
            .as_str()
            .is_some_and(|f| f.contains("interrupted")),
        "{}",
        r["failure"]
    );
    let p = own_timing(&r, "plant");
    assert_eq!(p["outcome"], "terminated");
    let rows = telemetry_of(&r);
    assert!(
        rows.len() > 500 && rows.len() < 10_000,
        "{} rows",
        rows.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn udp_bridge_backend_flies_bit_identical_to_sim() {
    let _g = serial();
    let dir = scratch("udp-bridge");
    let cfg = dir.join("cfg.toml");
    let o = rig(&["run", "--duration", "2", "--print-config"], T);
    std::fs::write(&cfg, &o.stdout).expect("write config");
    let key_file = quadrig_e2e::link_key_file(&dir);
    let key = key_file.display().to_string();
    let (mut server, addr) = start_native_sim(&cfg, &key_file);
    let run = run_json(
        "run",
        &[
            "--mode",
            "lockstep",
            "--duration",
            "2",
            "--plant",
            "native",
            "--plant-addr",
            &addr,
            "--link-key-file",
            &key,
        ],
        &dir,
    );
    let sim = run_json("sim", &["--duration", "2"], &dir);
    let (a, b) = (telemetry_of(&run), telemetry_of(&sim));
    assert_eq!(a.len(), 2000);
    assert_bit_identical(&a, &b, a.len(), "lockstep over the UDP bridge vs sim");
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(server.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    while server.try_wait().expect("wait").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "plant-native-sim ignored SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_report_carries_the_host_probe_and_cycles_not_run() {
    let _g = serial();
    let dir = scratch("host-probe");
    let r = run_json("run", &["--duration", "1"], &dir);
    assert_eq!(r["complete"], true, "{r}");
    let h = &r["host"];
    assert!(h.is_object(), "no host: {r}");
    // --probe-seconds defaults to 1: one window of 1 s at the run's 1 kHz, before and after;
    // a third window beside the flight itself.
    for w in ["before", "after"] {
        assert_eq!(u(&h[w]["wake_ns"]["count"]), 1000, "{w}: {h}");
        assert_eq!(u(&h[w]["period_ns"]), 1_000_000, "{w}: {h}");
        assert_eq!(u(&h[w]["late_ns"]), 333_333, "{w}: {h}");
    }
    for k in ["p50_ns", "p99_ns", "max_ns", "late_ns"] {
        assert!(h[k].is_u64(), "host.{k}: {h}");
    }
    let late = h["late_fraction"].as_f64().expect("late_fraction");
    let worse = ["before", "during", "after"]
        .iter()
        .map(|w| h[w]["late_fraction"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(late, worse, "late_fraction is the largest window's: {h}");
    let worst = h["worst_process"].as_str().expect("worst_process");
    assert!(["plant", "ctrl", "mixer"].contains(&worst), "{h}");
    let t = proc_timing(&r, worst);
    let frac = u(&t["deadline_misses"]) as f64 / u(&t["cycles_planned"]) as f64;
    assert!(
        (h["worst_miss_fraction"].as_f64().unwrap() - frac).abs() < 1e-12,
        "{h}"
    );
    assert_eq!(
        h["host_explains_misses"].as_bool(),
        Some(frac <= 2.0 * late + 0.002),
        "{h}"
    );
    let verdict = h["verdict"].as_str().expect("verdict");
    assert!(!verdict.is_empty() && verdict.contains(worst), "{verdict}");
    eprintln!("host: {verdict}");
    for p in ["plant", "ctrl", "mixer"] {
        let n = &r["not_run"][p];
        for k in ["count", "gaps", "longest"] {
            assert!(n[k].is_u64(), "not_run.{p}.{k}: {r}");
        }
        assert!(n["first_ranges"].is_array(), "not_run.{p}: {r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Peak RSS of each process and of the launcher in a lockstep flight of `secs` seconds,
/// KiB: plant, ctrl, mixer, launcher.
fn peak_rss(secs: &str, dir: &std::path::Path) -> [u64; 4] {
    let r = run_json("run", &["--duration", secs, "--mode", "lockstep"], dir);
    assert_eq!(r["complete"], true, "{secs} s: {}", r["failure"]);
    assert_eq!(
        u(&r["drain"]["lost"]),
        0,
        "{secs} s: lost cycles: {}",
        r["drain"]
    );
    let kib = |v: &serde_json::Value| {
        let k = u(v);
        assert!(
            k > 1000,
            "{secs} s: a peak RSS of {k} KiB is not a measurement"
        );
        k
    };
    [
        kib(&own_timing(&r, "plant")["max_rss_kib"]),
        kib(&own_timing(&r, "ctrl")["max_rss_kib"]),
        kib(&own_timing(&r, "mixer")["max_rss_kib"]),
        kib(&r["drain"]["launcher_max_rss_kib"]),
    ]
}

/// Memory does not grow with a flight's length: the peak RSS of a 200 s lockstep flight is
/// within 10 % of a 20 s one's, for every process and for the launcher (the cycle rings
/// hold 10 s each, the launcher streams the recording).
#[test]
fn memory_does_not_grow_with_the_flights_length() {
    let _g = serial();
    let dir = scratch("rss");
    let short = peak_rss("20", &dir);
    let long = peak_rss("200", &dir);
    for (who, (a, b)) in ["plant-proc", "ctrl-proc", "mixer-proc", "rig"]
        .iter()
        .zip(short.iter().zip(&long))
    {
        eprintln!("{who}: peak RSS {a} KiB in 20 s, {b} KiB in 200 s");
        assert!(
            (*b as f64) <= 1.10 * *a as f64,
            "{who}: peak RSS {b} KiB in 200 s against {a} KiB in 20 s"
        );
    }
}

/// Rings of 1 s in a 60 s realtime flight: each wraps 60 times, the drain keeps up, the
/// recording is complete, and it equals lockstep bit for bit up to its first flagged cycle.
#[test]
fn a_60s_realtime_flight_through_1s_rings_is_recorded_whole() {
    let _g = serial();
    let dir = scratch("ring60");
    let cfg = dir.join("ring.toml");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(&cfg, "[sim]\nring_s = 1\n").unwrap();
    let c = cfg.to_str().unwrap();
    let ls = run_json(
        "run",
        &["--config", c, "--duration", "60", "--mode", "lockstep"],
        &dir,
    );
    let rt = run_json("run", &["--config", c, "--duration", "60"], &dir);
    assert_eq!(rt["complete"], true, "{}", rt["failure"]);
    assert_eq!(u(&rt["drain"]["ring_slots"]), 1000);
    assert_eq!(u(&rt["drain"]["lost"]), 0, "{}", rt["drain"]);
    for role in ROLES {
        let l = &rt["logs"][role];
        assert_eq!(u(&l["lost"]), 0, "{role}: {l}");
        assert_eq!(u(&l["capacity"]), 1000, "{role}: {l}");
    }
    let (a, b) = (telemetry_of(&rt), telemetry_of(&ls));
    assert_eq!((a.len(), b.len()), (60_000, 60_000));
    let upto = first_flagged(&a).unwrap_or(a.len());
    eprintln!(
        "60 s realtime through 1 s rings: first flagged cycle {upto}; drain {}",
        rt["drain"]
    );
    assert_bit_identical(&a, &b, upto, "realtime through 1 s rings vs lockstep");
    judge_against_host(&rt, "60 s realtime, 1 s rings");
}

/// A drain stalled on purpose (3 s, past its rings of 1 s) loses cycles from the record,
/// counts them and says where; the loops do not wait for it and miss no more than the host
/// explains.
#[test]
fn a_stalled_drain_counts_the_cycles_lost_and_the_loops_do_not_wait() {
    let _g = serial();
    let dir = scratch("stall");
    let cfg = dir.join("ring.toml");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(&cfg, "[sim]\nring_s = 1\n").unwrap();
    let out = dir.display().to_string();
    let child = std::process::Command::new(bin("rig"))
        .args([
            "run",
            "--no-plots",
            "--csv",
            "--json",
            "--out",
            &out,
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "8",
        ])
        .env("QUADRIG_DRAIN_STALL", "1000:3000")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("rig run");
    let o = wait_output(child, Duration::from_secs(120));
    let r = o.json();
    let d = &r["drain"];
    assert_eq!(u(&d["stalled_ms"]), 3000, "{d}");
    // 3 s stalled against 1 s rings: about 2 s of each ring overwritten unread, in one
    // range that starts after the flight did (the stall begins 1 s after the drain
    // started, a little before the first cycle), and nothing else.
    for role in ROLES {
        let l = &r["logs"][role];
        let lost = u(&l["lost"]);
        assert!((1500..=2600).contains(&lost), "{role}: lost {lost}: {l}");
        let ranges = l["lost_ranges"].as_array().expect("ranges");
        assert_eq!(ranges.len(), 1, "{role}: {l}");
        assert!(u(&ranges[0][0]) > 0, "{role}: {l}");
        assert_eq!(u(&ranges[0][1]) - u(&ranges[0][0]) + 1, lost, "{role}: {l}");
        let skipped = u(&l["unwritten_before_end"]);
        assert_eq!(
            u(&l["completed"]) + lost + skipped,
            u(&l["planned"]),
            "{role}: {l}"
        );
    }
    assert_eq!(
        u(&d["lost"]),
        ROLES
            .iter()
            .map(|role| u(&r["logs"][role]["lost"]))
            .sum::<u64>(),
        "{d}"
    );
    // The flight itself ran to its end, each process its every cycle.
    for role in ROLES {
        let t = own_timing(&r, role);
        assert_eq!(t["outcome"], "done", "{role}");
    }
    judge_against_host(&r, "a stalled drain");
}

/// `rig run` draws its latency histogram on log axes (latency.svg and .png): each
/// process's wake-ups and work, and the loop's sensor-to-actuator latency, with their
/// counts.
#[test]
fn rig_run_draws_its_latency_histogram_on_log_axes() {
    let _g = serial();
    let dir = scratch("latency-plot");
    let d = dir.display().to_string();
    let o = rig(
        &[
            "run",
            "--duration",
            "2",
            "--probe-seconds",
            "0",
            "--json",
            "--out",
            &d,
        ],
        T,
    );
    let r = o.ok_json("rig run");
    let run = std::path::PathBuf::from(r["run_dir"].as_str().expect("run_dir"));
    assert!(run.join("latency.png").is_file());
    let svg = std::fs::read_to_string(run.join("latency.svg")).expect("latency.svg");
    for label in [
        "plant wake-up (",
        "ctrl work (2000 cycles)",
        "plant work (2001 cycles)",
        "mixer wake-up",
        "sensor to actuator",
        "cycles per bin",
        "latency (µs)",
    ] {
        assert!(svg.contains(label), "latency.svg lacks `{label}`");
    }
}
