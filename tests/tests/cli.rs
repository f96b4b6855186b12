//! End-to-end tests of the in-process commands (`rig sim`, `compare`, `sweep-alpha`,
//! `report`): outputs, JSON schema, bit-exact CSV, open-loop model check, and bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("QUADRIG_BIN_DIR") {
        return PathBuf::from(d);
    }
    // target/<profile>/deps/cli-xxxx -> target/<profile>
    let exe = std::env::current_exe().expect("current exe");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf()
}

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
    ]));
    check_schema(&m);
    assert_eq!(m["status"], "ok");
    assert_eq!(m["cycles"], 3000);
    assert_eq!(m["controller"], "fobsmc");
    assert_eq!(m["fo"]["method"], "oustaloup");
    let dir = PathBuf::from(m["run_dir"].as_str().expect("run_dir"));
    for f in ["config.toml", "telemetry.csv", "metrics.json"] {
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
    refused(&["--duration", "0"], None, &["sim.duration_s", "(0, 3600]"]);
    refused(&["--duration=-1"], None, &["sim.duration_s", "(0, 3600]"]);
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
