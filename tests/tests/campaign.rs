//! Checks of the seeded campaigns through the `rig` binary: `rig tune` and `rig montecarlo`
//! give byte-identical results on 1 and 2 threads, merged shards equal the unsharded run,
//! tuned gains are no worse than the tuning rule's on held-out flights of the realistic
//! airframe, and crashed flights are counted as crashed, never averaged in.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("QUADRIG_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("current exe");
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .to_path_buf()
}

fn rig(args: &[&str], threads: Option<&str>) -> Output {
    let path = bin_dir().join("rig");
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --release --workspace --bins` first",
        path.display()
    );
    let mut c = Command::new(path);
    c.args(args);
    if let Some(t) = threads {
        c.env("RAYON_NUM_THREADS", t);
    }
    let out = c.output().expect("run rig");
    assert!(
        out.status.success(),
        "rig {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadrig-campaign-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

const FLIGHT: [&str; 6] = [
    "--airframe",
    "hummingbird",
    "--scenario",
    "spiral-feasible",
    "--duration",
    "2",
];

fn tune_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["tune"];
    v.extend(FLIGHT);
    v.extend([
        "--controllers",
        "bc,fobsmc",
        "--budget",
        "24",
        "--train",
        "2",
        "--holdout",
        "4",
        "--seed",
        "7",
        "--json",
        "--out",
        out,
    ]);
    v.extend(extra);
    v
}

#[test]
fn tune_is_byte_identical_on_1_and_2_threads_and_merged_shards() {
    let d = tmp("tune");
    let p = |s: &str| d.join(s).display().to_string();
    let (one, two, sh, merged) = (p("one"), p("two"), p("shards"), p("merged"));
    rig(&tune_args(&one, &[]), Some("1"));
    rig(&tune_args(&two, &["--threads", "2"]), None);
    for f in ["tuned.toml", "tune.json"] {
        assert_eq!(
            read(&d.join("one").join(f)),
            read(&d.join("two").join(f)),
            "{f} differs between 1 and 2 threads"
        );
    }
    rig(&tune_args(&sh, &["--shard", "1/2"]), Some("2"));
    rig(&tune_args(&sh, &["--shard", "2/2"]), Some("1"));
    rig(&["merge", &sh, "--out", &merged, "--json"], None);
    for f in ["tuned.toml", "tune.json"] {
        assert_eq!(
            read(&d.join("one").join(f)),
            read(&d.join("merged").join(f)),
            "merged {f} differs from the unsharded run"
        );
    }
    // The tuned file is accepted by rig sim.
    let out = rig(
        &[
            "sim",
            "--config",
            &format!("{one}/tuned.toml"),
            "--controller",
            "fobsmc",
            "--duration",
            "1",
            "--no-plots",
            "--json",
            "--out",
            &p("sim"),
        ],
        None,
    );
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let t: serde_json::Value =
        serde_json::from_slice(&read(&d.join("one").join("tune.json"))).expect("json");
    let alpha = t["controllers"][1]["gains"]["alpha"]
        .as_f64()
        .expect("alpha");
    assert_eq!(m["fo"]["alpha"].as_f64(), Some(alpha));
    assert_eq!(m["gains"]["x"], t["controllers"][1]["gains"]["x"]);
    let _ = std::fs::remove_dir_all(&d);
}

fn mc_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["montecarlo"];
    v.extend(FLIGHT);
    v.extend([
        "-n",
        "12",
        "--seed",
        "3",
        "--no-plots",
        "--json",
        "--out",
        out,
    ]);
    v.extend(extra);
    v
}

#[test]
fn montecarlo_is_byte_identical_on_1_and_2_threads_and_merged_shards() {
    let d = tmp("mc");
    let p = |s: &str| d.join(s).display().to_string();
    let (one, two, sh, merged) = (p("one"), p("two"), p("shards"), p("merged"));
    rig(&mc_args(&one, &[]), Some("1"));
    rig(&mc_args(&two, &[]), Some("2"));
    rig(&mc_args(&sh, &["--shard", "1/2"]), Some("2"));
    rig(&mc_args(&sh, &["--shard", "2/2"]), Some("1"));
    rig(
        &["merge", &sh, "--out", &merged, "--no-plots", "--json"],
        None,
    );
    for f in ["montecarlo.json", "montecarlo.txt"] {
        let a = read(&d.join("one").join(f));
        assert_eq!(a, read(&d.join("two").join(f)), "{f}: 1 vs 2 threads");
        assert_eq!(
            a,
            read(&d.join("merged").join(f)),
            "{f}: merged vs unsharded"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn tuned_gains_are_no_worse_than_the_rule_on_held_out_flights_of_the_realistic_airframe() {
    let d = tmp("holdout");
    let out = d.display().to_string();
    let o = rig(
        &[
            "tune",
            "--airframe",
            "hummingbird",
            "--scenario",
            "spiral-feasible",
            "--duration",
            "3",
            "--budget",
            "24",
            "--train",
            "2",
            "--holdout",
            "8",
            "--json",
            "--out",
            &out,
        ],
        None,
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let ctrls = r["controllers"].as_array().expect("controllers");
    assert_eq!(ctrls.len(), 5);
    for c in ctrls {
        let name = c["controller"].as_str().unwrap_or("?");
        let rule = c["holdout_rule"]["mean"].as_f64().expect("rule");
        let tuned = c["holdout_tuned"]["mean"].as_f64().expect("tuned");
        assert!(
            tuned <= rule,
            "{name}: held-out tuned cost {tuned} > rule cost {rule}"
        );
        assert!(c["train_tuned"].as_f64() <= c["train_rule"].as_f64());
        assert_eq!(c["evaluations"].as_u64(), Some(24), "{name}: budget");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn crashed_flights_are_reported_as_crashed_and_left_out_of_the_statistics() {
    let d = tmp("crash");
    std::fs::create_dir_all(&d).expect("dir");
    // A downward force of 60 N (about 8.5 g on the 0.716 kg airframe) at 0.5 Hz slams the
    // vehicle into the ground from its drawn initial height.
    let cfg = d.join("crash.toml");
    std::fs::write(
        &cfg,
        "[disturbance.force]\nkind = \"sine\"\namplitude = [0.0, 0.0, -60.0]\nfrequency_hz = 0.5\n",
    )
    .expect("write");
    let out = d.join("out").display().to_string();
    let o = rig(
        &[
            "montecarlo",
            "--config",
            &cfg.display().to_string(),
            "--airframe",
            "hummingbird",
            "--controllers",
            "pid,fobsmc",
            "-n",
            "6",
            "--duration",
            "3",
            "--no-plots",
            "--json",
            "--out",
            &out,
        ],
        None,
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let mut crashed_total = 0;
    for (c, stats) in r["controllers"]
        .as_array()
        .expect("controllers")
        .iter()
        .enumerate()
    {
        let (ok, crashed, diverged) = (
            stats["ok"].as_u64().expect("ok"),
            stats["crashed"].as_u64().expect("crashed"),
            stats["diverged"].as_u64().expect("diverged"),
        );
        assert_eq!(ok + crashed + diverged, 6);
        crashed_total += crashed;
        for m in stats["metrics"].as_array().expect("metrics") {
            assert_eq!(
                m["stats"]["n"].as_u64(),
                Some(ok),
                "only ok flights in statistics"
            );
        }
        let flights = &r["flights"].as_array().expect("flights")[c * 6..(c + 1) * 6];
        let listed = flights.iter().filter(|f| f["status"] == "crashed").count() as u64;
        assert_eq!(listed, crashed);
    }
    assert!(crashed_total > 0, "the forced flights should crash");
    let _ = std::fs::remove_dir_all(&d);
}
