//! Controllers of one's own, flown as a user flies them (docs/controllers.md): the Lee SE(3)
//! example crate in process (`lee-rig sim`) and as a controller process (`rig run
//! --ctrl-bin lee-ctrl`), and the Python example over the relay (`rig run --ctrl-cmd`),
//! including when it misbehaves or speaks another ABI version.
//!
//! Every test takes the global lock, bounds every wait and checks that no process outlives it.

use quadrig_e2e::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

const T: Duration = Duration::from_secs(120);

/// A binary of the example crate, built by the README's build step into the same target
/// directory.
fn example_bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} missing: build the example with `cargo build --release --manifest-path \
         examples/lee-controller/Cargo.toml --target-dir target` (the README's build step does)",
        p.display()
    );
    p
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run_prog(prog: &Path, args: &[&str]) -> Output {
    let child = std::process::Command::new(prog)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start");
    wait_output(child, T)
}

fn out(dir: &Path) -> Vec<String> {
    vec![
        "--no-plots".into(),
        "--json".into(),
        "--out".into(),
        dir.display().to_string(),
    ]
}

fn with(args: &[&str], extra: &[String]) -> Vec<String> {
    args.iter()
        .map(|s| s.to_string())
        .chain(extra.iter().cloned())
        .collect()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn final_error(r: &serde_json::Value, target: [f64; 3]) -> f64 {
    let p = &r["metrics"]["final_state"]["pos"];
    let p = if p.is_array() {
        p
    } else {
        &r["final_state"]["pos"]
    };
    (0..3)
        .map(|i| (p[i].as_f64().expect("pos") - target[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn lee_in_process_equals_lee_as_a_process(scenario: &str) {
    let _g = serial();
    let dir = scratch(&format!("lee-{scenario}"));
    let flight = [
        "--controller",
        "lee",
        "--airframe",
        "hummingbird",
        "--scenario",
        scenario,
    ];
    let sim = run_prog(
        &example_bin("lee-rig"),
        &strs(&with(
            &["sim"],
            &[flight.map(String::from).to_vec(), out(&dir)].concat(),
        )),
    )
    .ok_json("lee-rig sim");
    let ctrl = example_bin("lee-ctrl");
    let run_args = with(
        &[
            "run",
            "--mode",
            "lockstep",
            "--ctrl-bin",
            ctrl.to_str().unwrap(),
        ],
        &[flight.map(String::from).to_vec(), out(&dir)].concat(),
    );
    let run = rig_json(&strs(&run_args), T);
    assert_gone(&pids_of(&run), Duration::from_secs(2));
    assert_eq!(run["complete"], true, "{run}");
    assert_eq!(run["metrics"]["controller"], "lee");
    let (a, b) = (telemetry_of(&run), telemetry_of(&sim));
    assert_eq!(a.len(), b.len(), "row count");
    assert_bit_identical(
        &a,
        &b,
        a.len(),
        &format!("lee as a process vs in process, {scenario}"),
    );
    // It tracks: the fixed point's target reached, the feasible spiral followed closely.
    match scenario {
        "fixed-point" => {
            let e = final_error(&run, [10.0, 5.0, 3.0]);
            assert!(e < 0.05, "lee ends {e} m from the target");
        }
        _ => {
            let iae = run["metrics"]["channels"]["x"]["iae"].as_f64().unwrap();
            assert!(iae < 3.0, "lee spiral IAE x = {iae}");
        }
    }
    // The process that flew it is named in the report by its own binary.
    assert!(run["pids"]["ctrl"].as_u64().unwrap() > 0);
}

#[test]
fn lee_flies_the_fixed_point_bit_identical_in_process_and_as_a_process() {
    lee_in_process_equals_lee_as_a_process("fixed-point");
}

#[test]
fn lee_flies_the_feasible_spiral_bit_identical_in_process_and_as_a_process() {
    lee_in_process_equals_lee_as_a_process("spiral-feasible");
}

#[test]
fn a_plugin_law_stands_beside_the_built_in_ones_in_compare() {
    let _g = serial();
    let dir = scratch("lee-compare");
    let args = with(
        &[
            "compare",
            "--controllers",
            "fobsmc,bsmc,lee",
            "--airframe",
            "hummingbird",
            "--duration",
            "4",
        ],
        &out(&dir),
    );
    let v = run_prog(&example_bin("lee-rig"), &strs(&args)).ok_json("lee-rig compare");
    let names: Vec<&str> = v
        .as_array()
        .expect("array")
        .iter()
        .map(|m| m["controller"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["fobsmc", "bsmc", "lee"]);
    let run_dir = Path::new(v[0]["run_dir"].as_str().unwrap());
    let table = std::fs::read_to_string(run_dir.join("compare.txt")).expect("compare.txt");
    assert!(table.contains("lee"), "{table}");
    // The stock rig does not know it, and says where it would fly.
    let o = rig(&strs(&with(&["sim", "--controller", "lee"], &out(&dir))), T);
    assert_eq!(o.code, Some(2));
    assert!(o.stderr.contains("no controller `lee`"), "{}", o.stderr);
    let o = rig(&strs(&with(&["run", "--controller", "lee"], &out(&dir))), T);
    assert_eq!(o.code, Some(2));
    assert!(o.stderr.contains("--ctrl-bin"), "{}", o.stderr);
}

/// The Python of `.venv-ci` with the `iceoryx2` package.
fn python(what: &str) -> Option<PathBuf> {
    ci_python(what)
}

fn py_cmd(py: &Path, script: &Path, args: &[&str]) -> String {
    let mut parts = vec![py.display().to_string(), script.display().to_string()];
    parts.extend(args.iter().map(|s| s.to_string()));
    parts.join(" ")
}

fn pd_script() -> PathBuf {
    repo().join("examples/python/pd_controller.py")
}

fn fly_python(cmd: &str, mode: &str, dir: &Path, extra: &[&str]) -> (Output, serde_json::Value) {
    let mut args = with(
        &[
            "run",
            "--mode",
            mode,
            "--airframe",
            "hummingbird",
            "--ctrl-cmd",
            cmd,
        ],
        &out(dir),
    );
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = rig(&strs(&args), T);
    let v = o.json();
    assert_gone(&pids_of(&v), Duration::from_secs(3));
    (o, v)
}

fn foreign(r: &serde_json::Value) -> &serde_json::Value {
    let f = &r["foreign"];
    assert!(
        f.is_object(),
        "no outside-controller timing in the report: {r}"
    );
    f
}

#[test]
fn the_python_controller_flies_the_fixed_point_in_lockstep_and_realtime() {
    let Some(py) = python("the Python controller example") else {
        return;
    };
    let _g = serial();
    let dir = scratch("python-pd");
    let cmd = py_cmd(&py, &pd_script(), &[]);
    // Lockstep: every request answered, the target reached.
    let (o, r) = fly_python(&cmd, "lockstep", &dir, &[]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert_eq!(r["complete"], true);
    let f = foreign(&r);
    assert_eq!(u(&f["requests"]), 10_000);
    assert_eq!(u(&f["answered"]), 10_000, "{f}");
    assert_eq!(u(&f["exec_ns"]["count"]), 10_000);
    let e = final_error(&r, [10.0, 5.0, 3.0]);
    assert!(e < 0.05, "ends {e} m from the target");
    assert!(
        r["metrics"]["channels"]["x"]["settling_s"]
            .as_f64()
            .unwrap()
            < 6.0
    );
    // Realtime: it is timed from its stamps; what it missed is counted, never flown late.
    let (o, r) = fly_python(&cmd, "realtime", &dir, &[]);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert_eq!(r["complete"], true);
    let f = foreign(&r);
    let (req, ans, unans) = (u(&f["requests"]), u(&f["answered"]), u(&f["unanswered"]));
    assert_eq!(req, ans + unans, "{f}");
    // One request per state the controller took (a realtime cycle without a fresh state
    // asks nothing).
    assert!(
        req <= u(&r["timing"]["ctrl"]["cycles"]) && req > 9_000,
        "{f}"
    );
    assert_eq!(u(&f["round_trip_ns"]["count"]), ans);
    assert!(u(&f["round_trip_ns"]["p50"]) > 0);
    let text = rig(&["report", r["run_dir"].as_str().unwrap()], T);
    assert!(
        text.stdout.contains("outside controller"),
        "{}",
        text.stdout
    );
    // The tracking bound holds when the program kept up: judged against its own record in
    // the same run (a host too slow for Python in 250 us is reported, not judged).
    if (unans as f64) < 0.05 * req as f64 {
        let e = final_error(&r, [10.0, 5.0, 3.0]);
        assert!(
            e < 0.1,
            "ends {e} m from the target ({unans} of {req} unanswered)"
        );
    } else {
        eprintln!("NOTE: the Python controller missed {unans} of {req} requests on this host; tracking not judged");
    }
}

fn faulty(py: &Path, fault: &str, from: u64) -> String {
    py_cmd(
        py,
        &repo().join("tests/python/faulty_controller.py"),
        &[fault, &from.to_string()],
    )
}

/// The mixer's log of a run: every motor speed finite; the failsafe entered.
fn no_nan_reached_a_motor(r: &serde_json::Value) {
    let rows = telemetry_of(r);
    assert!(!rows.is_empty());
    for row in &rows {
        assert!(
            row.omega_cmd.iter().all(|w| w.is_finite()),
            "tick {}: {:?}",
            row.tick,
            row.omega_cmd
        );
    }
}

#[test]
fn a_python_controller_that_answers_nan_engages_the_failsafe_and_no_nan_reaches_a_motor() {
    let Some(py) = python("the Python controller example") else {
        return;
    };
    let _g = serial();
    let dir = scratch("python-nan");
    let (_o, r) = fly_python(&faulty(&py, "nan", 2000), "lockstep", &dir, &[]);
    let fs = r["failsafe"].as_array().expect("failsafe events");
    let enter = fs
        .iter()
        .find(|e| e["kind"] == "enter")
        .expect("the failsafe engaged");
    assert_eq!(enter["reason"], "invalid", "{enter}");
    let tick = u(&enter["tick"]);
    assert!((2000..=2003).contains(&tick), "engaged at tick {tick}");
    no_nan_reached_a_motor(&r);
}

fn dies_or_hangs(fault: &str, mode: &str, name: &str) {
    let Some(py) = python("the Python controller example") else {
        return;
    };
    let _g = serial();
    let dir = scratch(&format!("python-{fault}-{mode}"));
    let (o, r) = fly_python(&faulty(&py, fault, 2000), mode, &dir, &[]);
    assert_ne!(o.code, Some(0), "a lost controller fails the run");
    assert_eq!(r["complete"], false);
    assert!(
        o.stderr.contains(name),
        "the outside controller is named: {}",
        o.stderr
    );
    assert!(o.stderr.contains("faulty_controller.py"), "{}", o.stderr);
    // The failsafe's last entry is for good: once it stopped answering request 2000 (at
    // tick 2000 or a little later: a realtime cycle without a fresh state asks nothing),
    // after the mixer's 3 stale periods. In realtime a Python program may miss a few
    // periods on the way, each seen by the mixer like this and recovered from after
    // `recover_periods` (10) fresh ones; an entry in the last 10 periods before the
    // silence has no time to recover, and is the one that holds (CI saw tick 1996).
    let fs = r["failsafe"].as_array().expect("failsafe events");
    let last = fs.last().expect("the failsafe engaged");
    assert_eq!(last["kind"], "enter", "{last}");
    assert_eq!(last["reason"], "stale", "{last}");
    let tick = u(&last["tick"]);
    let recover = u64::from(quadrig::failsafe::FailsafeConfig::default().recover_periods);
    assert!(
        (2000 - recover - 3..=2100).contains(&tick),
        "engaged for good at tick {tick}"
    );
    no_nan_reached_a_motor(&r);
}

#[test]
fn a_python_controller_that_exits_is_named_and_the_failsafe_holds() {
    dies_or_hangs("exit", "lockstep", "exited");
}

#[test]
fn a_python_controller_that_stops_answering_is_named_hung_and_the_failsafe_holds() {
    dies_or_hangs("silent", "realtime", "hung");
}

#[test]
fn a_controller_of_another_abi_version_is_refused_at_the_handshake() {
    let Some(py) = python("the Python controller example") else {
        return;
    };
    let _g = serial();
    let dir = scratch("python-abi");
    let script = dir.join("pd_controller_v2.py");
    let text = std::fs::read_to_string(pd_script()).unwrap();
    assert!(text.contains("\nABI_VERSION = 1\n"));
    std::fs::write(
        &script,
        text.replace("\nABI_VERSION = 1\n", "\nABI_VERSION = 2\n"),
    )
    .unwrap();
    let (o, r) = fly_python(&py_cmd(&py, &script, &[]), "lockstep", &dir, &[]);
    assert_eq!(o.code, Some(2));
    assert!(
        o.stderr
            .contains("speaks quadrig ABI v2; this rig speaks v1"),
        "{}",
        o.stderr
    );
    assert_eq!(r["metrics"]["cycles"], 0, "nothing flew");
}

/// A rig process built against another ABI version announces it in its READY, and the
/// launcher refuses it there, naming both versions. (A status stands in for the process:
/// no binary of another version exists to start; the status's own layout is frozen, so
/// this is exactly what such a process sends.)
#[test]
fn a_rig_process_of_another_abi_version_is_refused_at_ready() {
    use quadrig_runtime::handshake::{state, Status};
    use quadrig_runtime::ipc::{self as svc, Qos};
    let _g = serial();
    let dir = scratch("abi-ready");
    let prefix = format!("abi-{}", std::process::id());
    let child = std::process::Command::new(bin("rig"))
        .args([
            "run",
            "--external",
            "--prefix",
            &prefix,
            "--ready-timeout",
            "20",
            "--json",
        ])
        .args(["--no-plots", "--out", dir.to_str().unwrap()])
        .env_remove(quadrig_runtime::nonce::ENV)
        .env_remove(quadrig_runtime::nonce::ENV_FILE)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start rig");
    svc::quiet_logs();
    let node = svc::node(&format!("quadrig-test-abi-{}", std::process::id())).expect("node");
    let status = svc::publisher::<Status>(&node, &prefix, "status", Qos::Status).expect("status");
    let waiter = std::thread::spawn(move || wait_output(child, T));
    let mut seq = 0;
    while !waiter.is_finished() {
        seq += 1;
        let _ = status.send_copy(Status {
            role: quadrig_runtime::Role::Ctrl as u32,
            state: state::READY,
            pid: 999_999,
            seq,
            abi: quadrig_msg::ABI_VERSION + 1,
            ..Status::default()
        });
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = waiter.join().expect("waiter");
    assert_eq!(o.code, Some(2), "{}", o.stderr);
    let want = format!(
        "speaks quadrig ABI v{}; this rig speaks v{}",
        quadrig_msg::ABI_VERSION + 1,
        quadrig_msg::ABI_VERSION
    );
    assert!(o.stderr.contains(&want), "{}", o.stderr);
}

/// `tune` and `montecarlo` take a plug-in law beside a built-in one: the same budget and
/// the same draws for both, and the tuned file flies it.
#[test]
fn a_plugin_law_is_tuned_and_drawn_like_the_built_in_ones() {
    let _g = serial();
    let dir = scratch("lee-campaigns");
    let lee_rig = example_bin("lee-rig");
    let tune_dir = dir.join("tune");
    let o = run_prog(
        &lee_rig,
        &[
            "tune",
            "--controllers",
            "fobsmc,lee",
            "--airframe",
            "hummingbird",
            "--duration",
            "2",
            "--budget",
            "24",
            "--population",
            "12",
            "--train",
            "1",
            "--holdout",
            "4",
            "--json",
            "--no-plots",
            "--out",
            tune_dir.to_str().unwrap(),
        ],
    );
    let v = o.ok_json("lee-rig tune");
    let units = v["controllers"].as_array().expect("units");
    assert_eq!(units.len(), 2);
    let (fobsmc, lee) = (&units[0], &units[1]);
    assert_eq!(
        (fobsmc["controller"].as_str(), lee["controller"].as_str()),
        (Some("fobsmc"), Some("lee"))
    );
    assert_eq!(fobsmc["evaluations"], lee["evaluations"], "the same budget");
    let names: Vec<&str> = lee["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(names, ["kp_xy", "kp_z", "kd_xy", "kd_z", "k_att", "k_rate"]);
    assert!(lee["gains"]["k_att"].as_f64().unwrap() > 0.0, "{lee}");
    assert!(lee["train_tuned"].as_f64() <= lee["train_rule"].as_f64());
    let tuned = std::fs::read_to_string(tune_dir.join("tuned.toml")).unwrap();
    assert!(
        tuned.contains("[controller.plugin]") && tuned.contains("name = \"lee\""),
        "{tuned}"
    );
    // The tuned file flies it.
    let sim = run_prog(
        &lee_rig,
        &strs(&with(
            &[
                "sim",
                "--controller",
                "lee",
                "--airframe",
                "hummingbird",
                "--duration",
                "2",
                "--config",
                tune_dir.join("tuned.toml").to_str().unwrap(),
            ],
            &out(&dir),
        )),
    )
    .ok_json("lee-rig sim --config tuned.toml");
    assert_eq!(sim["controller"], "lee");
    // Monte Carlo: both fly the same N draws, and FOBSMC is paired against it.
    let mc_dir = dir.join("mc");
    let v = run_prog(
        &lee_rig,
        &[
            "montecarlo",
            "--controllers",
            "fobsmc,lee",
            "--airframe",
            "hummingbird",
            "--duration",
            "2",
            "-n",
            "6",
            "--json",
            "--no-plots",
            "--out",
            mc_dir.to_str().unwrap(),
        ],
    )
    .ok_json("lee-rig montecarlo");
    let c = v["controllers"].as_array().unwrap();
    assert_eq!(c[1]["controller"], "lee");
    assert_eq!((u(&c[0]["flights"]), u(&c[1]["flights"])), (6, 6));
    assert_eq!(v["paired"][0]["other"], "lee");
    let fl = v["flights"].as_array().unwrap();
    assert_eq!(fl.len(), 12);
}

/// Monte Carlo over lockstep `rig run`s of a controller process gives the outcomes of the
/// same law in process, draw for draw, and shards and merges like any campaign.
#[test]
fn montecarlo_over_rig_runs_equals_in_process_and_shards() {
    let _g = serial();
    let dir = scratch("lee-mc-runs");
    let lee_rig = example_bin("lee-rig");
    let ctrl = example_bin("lee-ctrl");
    let common = [
        "montecarlo",
        "--controllers",
        "lee",
        "--airframe",
        "hummingbird",
        "--duration",
        "2",
        "-n",
        "4",
        "--json",
        "--no-plots",
    ];
    let inproc = dir.join("in-process");
    let v = run_prog(
        &lee_rig,
        &strs(&with(
            &common,
            &["--out".into(), inproc.display().to_string()],
        )),
    )
    .ok_json("in process");
    let shards = dir.join("runs");
    for s in ["1/2", "2/2"] {
        let o = run_prog(
            &lee_rig,
            &strs(&with(
                &common,
                &[
                    "--ctrl-bin".into(),
                    ctrl.display().to_string(),
                    "--shard".into(),
                    s.into(),
                    "--out".into(),
                    shards.display().to_string(),
                ],
            )),
        );
        assert_eq!(o.code, Some(0), "shard {s}: {}", o.stderr);
    }
    let files: Vec<String> = std::fs::read_dir(&shards)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().contains(".shard-"))
        .map(|p| p.display().to_string())
        .collect();
    assert_eq!(files.len(), 2, "{files:?}");
    let merged_dir = dir.join("merged");
    let mut args = vec![
        "merge".to_string(),
        "--json".into(),
        "--no-plots".into(),
        "--out".into(),
        merged_dir.display().to_string(),
    ];
    args.extend(files);
    let m = rig_json(&strs(&args), T);
    assert_eq!(
        m["flights"], v["flights"],
        "the same outcomes, draw for draw"
    );
    assert_eq!(u(&m["controllers"][0]["ok"]), 4);
    // Only the outcomes are kept, and each draw's configuration.
    assert!(
        !shards.join("runs").exists()
            || std::fs::read_dir(shards.join("runs"))
                .unwrap()
                .next()
                .is_none()
    );
    assert_eq!(
        std::fs::read_dir(shards.join("flights")).unwrap().count(),
        4
    );
}
