//! End-to-end tests of the in-process commands (`rig sim`, `compare`, `sweep-alpha`,
//! `report`, `doctor`, `probe`): outputs, JSON schema, bit-exact CSV, open-loop model
//! check, and bad input.

use quadrig_e2e::{bin_dir, serial};
use std::path::PathBuf;
use std::process::{Command, Output};

fn rig(args: &[&str]) -> Output {
    let path = bin_dir().join("rig");
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --release --workspace --bins` first",
        path.display()
    );
    Command::new(path).args(args).output().expect("run rig")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadrig-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "rig failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

const KEYS: [&str; 15] = [
    "schema_version",
    "status",
    "scenario",
    "controller",
    "airframe",
    "rate_hz",
    "duration_s",
    "cycles",
    "gains",
    "fo",
    "channels",
    "effort",
    "saturation_fraction",
    "final_state",
    "config_hash",
];

fn check_schema(m: &serde_json::Value) {
    for k in KEYS {
        assert!(m.get(k).is_some(), "metrics JSON lacks `{k}`: {m}");
    }
    for k in ["method", "alpha", "window", "band", "n"] {
        assert!(m["fo"].get(k).is_some(), "fo lacks `{k}`");
    }
    for ch in ["x", "y", "z", "psi"] {
        for k in ["iae", "ise", "settling_s", "band"] {
            assert!(
                m["channels"][ch].get(k).is_some(),
                "channel {ch} lacks `{k}`"
            );
        }
    }
    for k in ["u1_peak", "u1_rms", "torque_peak", "torque_rms"] {
        assert!(m["effort"].get(k).is_some(), "effort lacks `{k}`");
    }
    assert_eq!(m["effort"]["torque_peak"].as_array().map(Vec::len), Some(3));
    for k in ["pos", "vel", "euler", "rates"] {
        assert_eq!(
            m["final_state"][k].as_array().map(Vec::len),
            Some(3),
            "final_state.{k}"
        );
    }
}

#[test]
fn sim_writes_a_run_directory_and_schema_complete_json() {
    let out = tmp("sim");
    let m = json(&rig(&[
        "sim",
        "--scenario",
        "spiral",
        "--duration",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--csv",
    ]));
    check_schema(&m);
    assert_eq!(m["status"], "ok");
    assert_eq!(m["cycles"], 3000);
    assert_eq!(m["controller"], "fobsmc");
    assert_eq!(m["fo"]["method"], "oustaloup");
    let dir = PathBuf::from(m["run_dir"].as_str().expect("run_dir"));
    for f in [
        "config.toml",
        "telemetry.csv",
        "flight.mcap",
        "metrics.json",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing in {}", dir.display());
    }
    // Telemetry reads back bit-exact: the metrics recomputed from the CSV equal metrics.json.
    let cfg = quadrig::config::RunConfig::from_toml(
        "config.toml",
        &std::fs::read_to_string(dir.join("config.toml")).unwrap(),
    )
    .expect("resolved config parses");
    let text = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let rows: Vec<quadrig::telemetry::TelemetryRow> = text
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let mut f = [0.0; 36];
            for i in 0..36 {
                f[i] = c[i + 1].parse().unwrap();
            }
            quadrig::telemetry::TelemetryRow::from_floats(
                c[0].parse().unwrap(),
                &f,
                c[37].parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(rows.len(), 3000);
    let sim = quadrig::sim::simulate(&cfg);
    for (a, b) in rows.iter().zip(&sim.rows) {
        assert!(
            a.compared_bits().eq(b.compared_bits()),
            "CSV row {} differs from the simulator",
            a.tick
        );
    }
    let again = quadrig::sim::evaluate(&cfg, &rows, &sim.final_state);
    assert_eq!(
        again.channels.x.iae.to_bits(),
        m["channels"]["x"]["iae"].as_f64().unwrap().to_bits()
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn compare_runs_five_controllers_and_report_rereads_them() {
    let out = tmp("compare");
    let arr = json(&rig(&[
        "compare",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--no-plots",
    ]));
    let arr = arr.as_array().expect("array");
    let names: Vec<&str> = arr
        .iter()
        .map(|m| m["controller"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["bc", "smc", "bsmc", "fobsmc", "pid"]);
    arr.iter().for_each(check_schema);
    let dir = arr[0]["run_dir"].as_str().unwrap();
    let rep = rig(&["report", dir, "--json", "--no-plots"]);
    let again = json(&rep);
    assert_eq!(again.as_array().map(Vec::len), Some(5));
    assert_eq!(
        again[3]["channels"]["psi"]["iae"],
        arr[3]["channels"]["psi"]["iae"]
    );
    let table = rig(&[
        "compare",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
    ]);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(
        text.contains("paper IAE") && text.contains("0.4321"),
        "fixed point on `paper` shows Table 2 beside ours:\n{text}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn sweep_alpha_gives_one_flight_per_alpha() {
    let out = tmp("sweep");
    let arr = json(&rig(&[
        "sweep-alpha",
        "--scenario",
        "spiral",
        "--alphas",
        "0.01,0.2",
        "--duration",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--no-plots",
    ]));
    let alphas: Vec<f64> = arr
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["fo"]["alpha"].as_f64().unwrap())
        .collect();
    assert_eq!(alphas, [0.01, 0.2]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn open_loop_climb_matches_constant_acceleration() {
    // Paper airframe, ideal actuator: w^2 = 1.1 x hover gives a = 0.1 g straight up.
    let hover_sq: f64 = 2.0 * 9.8 / (4.0 * 5.0);
    let w = (1.1 * hover_sq).sqrt();
    let speeds = format!("{w},{w},{w},{w}");
    let out = tmp("open");
    let m = json(&rig(&[
        "sim",
        "--motor-speeds",
        &speeds,
        "--duration",
        "4",
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--no-plots",
    ]));
    assert_eq!(m["controller"], "open-loop");
    let z = m["final_state"]["pos"][2].as_f64().unwrap();
    let expect = 0.5 * (0.1 * 9.8) * 4.0 * 4.0;
    assert!(
        (z - expect).abs() < 1e-6 * expect,
        "z = {z}, expected {expect}"
    );
    assert!(m["final_state"]["pos"][0].as_f64().unwrap().abs() < 1e-9);
    let _ = std::fs::remove_dir_all(&out);
}

/// Runs `rig sim` with bad input: non-zero exit, a message naming the field and its
/// allowed range, and nothing written.
fn refused(args: &[&str], config: Option<&str>, must_say: &[&str]) {
    let out = tmp("bad");
    let cfg_path =
        std::env::temp_dir().join(format!("quadrig-cli-{}-bad.toml", std::process::id()));
    let mut all: Vec<String> = vec!["sim".into(), "--out".into(), out.display().to_string()];
    if let Some(text) = config {
        std::fs::write(&cfg_path, text).unwrap();
        all.push("--config".into());
        all.push(cfg_path.display().to_string());
    }
    all.extend(args.iter().map(|s| s.to_string()));
    let argv: Vec<&str> = all.iter().map(String::as_str).collect();
    let o = rig(&argv);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} {config:?} was accepted");
    for s in must_say {
        assert!(
            err.contains(s),
            "{args:?} {config:?}: error does not say `{s}`:\n{err}"
        );
    }
    assert!(
        !out.exists(),
        "{args:?}: something was written to {}",
        out.display()
    );
    let _ = std::fs::remove_file(&cfg_path);
}

#[test]
fn bad_input_is_refused_with_field_and_range() {
    refused(&[], Some("[airframe]\nbogus = 1\n"), &["bogus"]);
    refused(
        &[],
        Some("[controller.fo]\nalpha = nan\n"),
        &["controller.fo.alpha", "(0, 1)"],
    );
    refused(
        &["--alpha", "NaN"],
        None,
        &["controller.fo.alpha", "(0, 1)"],
    );
    refused(
        &[],
        Some("[airframe]\nmass = -2.0\n"),
        &["airframe.mass", "(0, inf)"],
    );
    refused(
        &[],
        Some("[airframe]\ninertia = [1.22, -1.0, 2.2]\n"),
        &["airframe.inertia[1]", "(0, inf)"],
    );
    for a in ["0", "1", "1.5", "-0.2"] {
        refused(
            &[&format!("--alpha={a}")],
            None,
            &["controller.fo.alpha", "(0, 1)"],
        );
    }
    refused(&["--rate", "0"], None, &["sim.rate_hz", "(0, 100000]"]);
    refused(
        &["--duration", "0"],
        None,
        &["sim.duration_s", "(0, 604800]"],
    );
    refused(&["--duration=-1"], None, &["sim.duration_s", "(0, 604800]"]);
    refused(
        &["--motor-speeds", "1,2,x,4"],
        None,
        &["motor-speeds[2]", "not a number"],
    );
    refused(
        &["--motor-speeds", "1,2,3"],
        None,
        &["motor-speeds", "expected 4"],
    );
    refused(
        &["--airframe", "jumbo"],
        None,
        &["airframe", "paper, hummingbird"],
    );
    refused(
        &["--scenario", "loop-the-loop"],
        None,
        &["scenario", "fixed-point"],
    );
}

/// A bare `rig` prints the short usage (the subcommands, one line each, and the command
/// of a first flight) on stderr and exits 2, like any usage error: it starts no flight and
/// writes nothing.
#[test]
fn a_bare_rig_prints_its_usage_and_starts_nothing() {
    let d = tmp("bare");
    std::fs::create_dir_all(&d).expect("tmp");
    let start = std::time::Instant::now();
    let o = Command::new(bin_dir().join("rig"))
        .current_dir(&d)
        .output()
        .expect("run rig");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    for s in [
        "Usage: rig <COMMAND>",
        "\n  sim ",
        "\n  run ",
        "\n  bench ",
        "First flight: `rig run`",
        "`rig sim`",
    ] {
        assert!(err.contains(s), "usage lacks `{s}`:\n{err}");
    }
    assert!(
        start.elapsed() < std::time::Duration::from_secs(5),
        "a bare rig took {:?}: did it fly?",
        start.elapsed()
    );
    let left: Vec<_> = std::fs::read_dir(&d).expect("tmp").collect();
    assert!(left.is_empty(), "a bare rig wrote {left:?}");
    let _ = std::fs::remove_dir_all(&d);
}

/// A choice or list flag with a wrong value is refused by the parser (exit 2), naming
/// the flag and the allowed values, before anything is resolved or written.
#[test]
fn choice_and_list_flags_are_refused_at_parse_time() {
    for (args, must_say) in [
        (
            &["run", "--sched", "rr"][..],
            &["--sched", "auto, fifo, other"][..],
        ),
        (
            &["run", "--mode", "fast"],
            &["--mode", "realtime, lockstep, event"],
        ),
        (&["run", "--prio", "0,79,78"], &["--prio", "1..=99"]),
        (&["run", "--cpus", "-,100000,-"], &["--cpus", "`100000`"]),
        (&["run", "--phases", "0.3"], &["--phases", "C,M"]),
        (&["run", "--plant", "gazebo"], &["--plant", "px4-mavlink"]),
        (
            &["sim", "--controller", "lqr"],
            &["--controller", "open-loop"],
        ),
        (
            &["sim", "--fo-method", "caputo"],
            &["--fo-method", "gl-full"],
        ),
    ] {
        let out = tmp("parse-refused");
        let out_s = out.display().to_string();
        // --print-config: were the value let through, nothing would fly.
        let mut argv = args.to_vec();
        argv.extend(["--out", &out_s]);
        if args[0] == "run" {
            argv.push("--print-config");
        }
        let o = rig(&argv);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        for s in must_say {
            assert!(
                err.contains(s),
                "{args:?}: error does not say `{s}`:\n{err}"
            );
        }
        assert!(!out.exists(), "{args:?}: {} was written", out.display());
    }
}

/// `rig run` flags out of range are refused, naming the flag and its range, before any
/// process starts or anything is written.
#[test]
fn run_refuses_probe_seconds_and_miss_fraction_out_of_range() {
    for (args, must_say) in [
        (
            &["--probe-seconds", "99"][..],
            &["--probe-seconds", "0..=60"][..],
        ),
        (
            &["--probe-seconds=-1"][..],
            &["--probe-seconds", "0..=60"][..],
        ),
        (
            &["--strict", "--max-miss-fraction", "2"][..],
            &["--max-miss-fraction", "0..=1"][..],
        ),
    ] {
        let out = tmp("run-bad");
        let out_s = out.display().to_string();
        let mut argv = vec!["run", "--no-plots", "--out", &out_s];
        argv.extend_from_slice(args);
        let o = rig(&argv);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        for s in must_say {
            assert!(
                err.contains(s),
                "{args:?}: error does not say `{s}`:\n{err}"
            );
        }
        assert!(
            !out.exists(),
            "{args:?}: something was written to {}",
            out.display()
        );
    }
}

/// The findings of a `rig doctor --json` report, checked: each has a name, a status in
/// {ok, warn, info}, a value and a non-empty advice.
fn doctor_findings(report: &serde_json::Value) -> Vec<String> {
    let list = report["findings"].as_array().expect("findings array");
    assert!(list.len() >= 10, "too few findings: {report}");
    list.iter()
        .map(|f| {
            let name = f["name"].as_str().expect("name").to_string();
            assert!(!name.is_empty());
            let status = f["status"].as_str().expect("status");
            assert!(
                ["ok", "warn", "info"].contains(&status),
                "{name}: status `{status}`"
            );
            assert!(
                f["value"].as_str().is_some_and(|v| !v.is_empty()),
                "{name}: value"
            );
            assert!(
                f["advice"].as_str().is_some_and(|a| !a.trim().is_empty()),
                "{name}: empty advice"
            );
            name
        })
        .collect()
}

#[test]
fn doctor_reports_findings_with_advice_and_a_probe_of_the_asked_length() {
    let _g = serial(); // the SCHED_FIFO test thread and the probe
    let out = rig(&["doctor", "--probe-seconds", "1", "--json"]);
    let r = json(&out);
    let names = doctor_findings(&r);
    for n in [
        "scheduler",
        "sched_fifo",
        "rlimit_rtprio",
        "privilege",
        "rt_throttling",
        "isolated_cpus",
        "nohz_full",
        "cpufreq_governor",
        "cpuidle",
        "preemption",
        "virtualization",
        "cpus_allowed",
        "rig_cpu",
        "host_probe",
    ] {
        assert!(
            names.iter().any(|x| x == n),
            "finding `{n}` missing: {names:?}"
        );
    }
    let p = &r["probe"];
    let period = p["period_ns"].as_u64().expect("period_ns");
    assert_eq!(period, 1_000_000, "the default probe rate is 1 kHz");
    let rate = 1e9 / period as f64;
    assert_eq!(p["wake_ns"]["count"].as_u64(), Some((1.0 * rate) as u64));
    assert_eq!(p["late_ns"].as_u64(), Some(period / 3));
    let f = p["late_fraction"].as_f64().expect("late_fraction");
    assert!((0.0..=1.0).contains(&f));
    assert!(p["policy"]
        .as_str()
        .is_some_and(|s| s.starts_with("SCHED_")));
}

#[test]
fn doctor_text_names_every_finding_and_skipping_the_probe_gives_null() {
    let _g = serial();
    let r = json(&rig(&["doctor", "--probe-seconds", "0", "--json"]));
    assert!(
        r["probe"].is_null(),
        "--probe-seconds 0 skips the probe: {r}"
    );
    let names = doctor_findings(&r);
    let out = rig(&["doctor", "--probe-seconds", "0"]);
    assert!(out.status.success(), "rig doctor exits 0 whatever it finds");
    let text = String::from_utf8_lossy(&out.stdout);
    for n in &names {
        assert!(
            text.contains(n.as_str()),
            "text output does not name `{n}`:\n{text}"
        );
    }
    for s in ["[ok", "->"] {
        assert!(text.contains(s), "text output lacks `{s}`:\n{text}");
    }
}

#[test]
fn probe_measures_rate_times_seconds_wakeups() {
    let _g = serial();
    let p = json(&rig(&["probe", "--seconds", "0.5", "--json"]));
    assert_eq!(p["wake_ns"]["count"].as_u64(), Some(500), "{p}");
    assert_eq!(p["period_ns"].as_u64(), Some(1_000_000));
    assert_eq!(p["late_ns"].as_u64(), Some(333_333));
    assert!(p["wake_ns"]["p50"].as_u64() <= p["wake_ns"]["max"].as_u64());
    assert!(p["cpu"].as_u64().is_some(), "pinned by default: {p}");
    let human = rig(&[
        "probe",
        "--seconds",
        "0.2",
        "--policy",
        "other",
        "--no-keep-awake",
    ]);
    assert!(human.status.success());
    let text = String::from_utf8_lossy(&human.stdout);
    for s in [
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max",
        "late",
        "SCHED_OTHER",
        "CPU",
    ] {
        assert!(text.contains(s), "probe output lacks `{s}`:\n{text}");
    }
}

#[test]
fn probe_refuses_bad_flags_naming_the_flag_and_range() {
    for (args, must_say) in [
        (&["--rate", "0"][..], &["--rate", "1..=100000"][..]),
        (&["--rate", "100001"], &["--rate", "1..=100000"]),
        (&["--seconds", "0"], &["--seconds", "(0, 3600]"]),
        (&["--priority", "100"], &["--priority", "1..=99"]),
        (&["--priority", "0"], &["--priority", "1..=99"]),
        (&["--cpu", "999"], &["--cpu", "allowed"]),
        (&["--policy", "rr"], &["--policy", "fifo, other"]),
    ] {
        let mut all = vec!["probe"];
        all.extend_from_slice(args);
        let o = rig(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(o.stdout.is_empty(), "{args:?}: printed a result");
        for s in must_say {
            assert!(
                err.contains(s),
                "{args:?}: error does not say `{s}`:\n{err}"
            );
        }
    }
    let o = rig(&["doctor", "--probe-seconds", "-1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--probe-seconds"));
}

/// Timeout flags of the process binaries that would overflow a `Duration` (they used to
/// panic) are refused, naming the flag and its range, before anything starts.
#[test]
fn process_timeouts_out_of_range_are_refused_not_a_panic() {
    let cases: [(&str, &[&str], &str); 4] = [
        (
            "plant-proc",
            &["--start-timeout", "1e30"],
            "--start-timeout",
        ),
        ("ctrl-proc", &["--input-timeout", "inf"], "--input-timeout"),
        ("mixer-proc", &["--linger-timeout", "0"], "--linger-timeout"),
        (
            "plant-native-sim",
            &["--idle-timeout", "inf"],
            "--idle-timeout",
        ),
    ];
    let d = tmp("timeouts");
    std::fs::create_dir_all(&d).expect("tmp");
    let cfg = d.join("c.toml");
    let printed = rig(&["run", "--print-config"]);
    assert!(printed.status.success());
    std::fs::write(&cfg, &printed.stdout).expect("config");
    let cfg = cfg.display().to_string();
    let out = d.display().to_string();
    for (bin, args, flag) in cases {
        let mut all: Vec<&str> = vec!["--config", &cfg];
        if bin != "plant-native-sim" {
            all.extend(["--prefix", "quadrig-timeout-test", "--out-dir", &out]);
        }
        all.extend_from_slice(args);
        let o = Command::new(bin_dir().join(bin))
            .args(&all)
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bin} {args:?} was accepted");
        assert!(!err.contains("panicked"), "{bin} {args:?} panicked:\n{err}");
        assert!(
            err.contains(flag) && err.contains("86400"),
            "{bin} {args:?}: error does not name {flag} and its range:\n{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A flight whose preallocations (cycle logs, telemetry, histograms) exceed the memory
/// budget is refused before anything is allocated or written, giving the needed and the
/// allowed size; an out-of-range budget is refused naming the field and its range.
#[test]
fn memory_budget_refuses_a_flight_too_large_before_allocating() {
    refused(
        &["--rate", "100000", "--duration", "3600"],
        None,
        &["needs", "MiB", "2048 MiB", "sim.memory_budget_mb"],
    );
    refused(
        &["--duration", "3600"],
        Some("[sim]\nmemory_budget_mb = 64\n"),
        &["needs", "64 MiB", "sim.memory_budget_mb"],
    );
    refused(
        &[],
        Some("[sim]\nmemory_budget_mb = 0\n"),
        &["sim.memory_budget_mb", "[1, 1048576]"],
    );
    // rig run refuses rings too large for it, before it starts a process or makes its
    // run directory (its rings hold sim.ring_s each, whatever the flight's length).
    let out = tmp("run-budget");
    let out_s = out.display().to_string();
    let ring = std::env::temp_dir().join(format!("quadrig-cli-{}-ring.toml", std::process::id()));
    std::fs::write(&ring, "[sim]\nring_s = 3600\n").unwrap();
    let ring_s = ring.display().to_string();
    let o = rig(&[
        "run",
        "--no-plots",
        "--out",
        &out_s,
        "--config",
        &ring_s,
        "--rate",
        "100000",
        "--duration",
        "3600",
    ]);
    let _ = std::fs::remove_file(&ring);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted");
    assert!(
        err.contains("sim.memory_budget_mb") && err.contains("MiB"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "{} was written", out.display());
}

/// Duration and size flags out of range are refused naming the flag and its range: exit
/// non-zero, no panic, nothing written.
#[test]
fn duration_and_size_flags_out_of_range_are_refused() {
    for (args, must_say) in [
        (
            &["--ready-timeout", "inf"][..],
            &["--ready-timeout", "(0, 86400]"][..],
        ),
        (
            &["--ready-timeout", "1e30"],
            &["--ready-timeout", "(0, 86400]"],
        ),
        (&["--ready-timeout=-1"], &["--ready-timeout", "(0, 86400]"]),
        (
            &["--inject-delay-us", "50000000"],
            &["--inject-delay-us", "0..=10000000"],
        ),
    ] {
        let out = tmp("run-flags");
        let out_s = out.display().to_string();
        let mut argv = vec!["run", "--no-plots", "--out", &out_s];
        argv.extend_from_slice(args);
        let o = rig(&argv);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(!err.contains("panicked"), "{args:?} panicked:\n{err}");
        for s in must_say {
            assert!(
                err.contains(s),
                "{args:?}: error does not say `{s}`:\n{err}"
            );
        }
        assert!(!out.exists(), "{args:?}: {} was written", out.display());
    }
    for (args, must_say) in [
        (
            &["montecarlo", "--threads", "0", "-n", "1"][..],
            &["--threads", "[1, 1024]"][..],
        ),
        (&["montecarlo", "-n", "0"], &["--flights", "[1, 1000000]"]),
        (&["tune", "--train", "100000"], &["--train", "[1, 10000]"]),
        (&["probe", "--seconds", "inf"], &["--seconds", "(0, 3600]"]),
    ] {
        let out = tmp("campaign-flags");
        let out_s = out.display().to_string();
        let mut argv = args.to_vec();
        argv.extend(["--out", &out_s]);
        if args[0] == "probe" {
            argv.truncate(args.len());
        }
        let o = rig(&argv);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(!err.contains("panicked"), "{args:?} panicked:\n{err}");
        for s in must_say {
            assert!(
                err.contains(s),
                "{args:?}: error does not say `{s}`:\n{err}"
            );
        }
        assert!(!out.exists(), "{args:?}: {} was written", out.display());
    }
    // The process binaries: their own flags, checked before anything is opened or created.
    let d = tmp("proc-flags");
    std::fs::create_dir_all(&d).expect("tmp");
    let cfg = d.join("c.toml");
    let printed = rig(&["run", "--print-config"]);
    assert!(printed.status.success());
    std::fs::write(&cfg, &printed.stdout).expect("config");
    let cfg = cfg.display().to_string();
    let out = d.join("out");
    let out_s = out.display().to_string();
    for (bin, args, must_say) in [
        (
            "plant-proc",
            &["--link-timeout-ms", "0"][..],
            &["--link-timeout-ms", "(0, 60000] ms"][..],
        ),
        (
            "ctrl-proc",
            &["--inject-delay-us", "18446744073709551615"],
            &["--inject-delay-us", "0..=10000000"],
        ),
        (
            "mixer-proc",
            &["--start-timeout", "nan"],
            &["--start-timeout", "(0, 86400]"],
        ),
        (
            "plant-proc",
            &["--linger-timeout=-5"],
            &["--linger-timeout", "(0, 86400]"],
        ),
    ] {
        let mut all: Vec<&str> = vec![
            "--config",
            &cfg,
            "--prefix",
            "quadrig-flag-test",
            "--out-dir",
            &out_s,
        ];
        all.extend_from_slice(args);
        let o = Command::new(bin_dir().join(bin))
            .args(&all)
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bin} {args:?} was accepted");
        assert!(!err.contains("panicked"), "{bin} {args:?} panicked:\n{err}");
        for s in must_say {
            assert!(
                err.contains(s),
                "{bin} {args:?}: error does not say `{s}`:\n{err}"
            );
        }
        assert!(
            !out.exists(),
            "{bin} {args:?}: {} was created",
            out.display()
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The bridge example (`examples/px4-sih-quadx.toml`: a custom quad X in PX4's motor
/// order with `[bridge] motor_order = "quad-x"`) resolves, keeps its section in the
/// resolved configuration the processes take, and its vehicle flies the fixed point in
/// the rig's own simulator; a motor order that does not fit the rotors is refused by the
/// bridge, naming the field.
#[test]
fn the_bridge_example_resolves_and_flies() {
    let example =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/px4-sih-quadx.toml");
    let ex = example.to_str().expect("utf-8 path");
    let printed = rig(&["run", "--print-config", "--config", ex]);
    assert!(
        printed.status.success(),
        "{}",
        String::from_utf8_lossy(&printed.stderr)
    );
    let text = String::from_utf8_lossy(&printed.stdout);
    assert!(text.contains("motor_order = \"quad-x\""), "{text}");
    assert!(text.contains("geometry = \"custom\""), "{text}");
    let d = tmp("bridge-example");
    let out = d.display().to_string();
    let r = json(&rig(&[
        "sim",
        "--config",
        ex,
        "--rate",
        "250",
        "--json",
        "--no-plots",
        "--out",
        &out,
    ]));
    let p = &r["final_state"]["pos"];
    let err = (0..3)
        .map(|i| (p[i].as_f64().expect("pos") - [10.0, 5.0, 3.0][i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 0.1, "final position error {err} m: {r}");
    // quad-plus cannot place rotors at 45 degrees: the plant's bridge refuses it at setup.
    let bad = d.join("plus.toml");
    std::fs::write(
        &bad,
        std::fs::read_to_string(&example)
            .expect("example")
            .replace("motor_order = \"quad-x\"", "motor_order = \"quad-plus\""),
    )
    .expect("write");
    let printed = rig(&[
        "run",
        "--print-config",
        "--config",
        &bad.display().to_string(),
    ]);
    let cfg = d.join("resolved.toml");
    std::fs::write(&cfg, &printed.stdout).expect("write");
    let o = Command::new(bin_dir().join("plant-proc"))
        .args([
            "--backend",
            "ardupilot-json",
            "--peer",
            "127.0.0.1:9",
            "--prefix",
            "quadrig-bad-order",
        ])
        .args([
            "--connect-timeout",
            "0.5",
            "--config",
            &cfg.display().to_string(),
        ])
        .args(["--out-dir", &d.join("o").display().to_string()])
        .output()
        .expect("run plant-proc");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("bridge.motor_order = \"quad-plus\""), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
