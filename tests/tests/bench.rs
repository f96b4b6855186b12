//! Smoke test of `rig bench`: one short point (500 Hz, SCHED_OTHER, idle) through the real
//! release binaries; the JSON has one row with the expected keys and finite numbers, and
//! bench.csv / bench.json land in the fresh bench directory. Bad flags are refused.

use quadrig_e2e::{rig, rig_json, scratch, serial};
use std::path::Path;
use std::time::Duration;

const RIG_NUMBERS: [&str; 13] = [
    "rate_hz",
    "seconds",
    "cycles",
    "wake_p50_us",
    "wake_p90_us",
    "wake_p99_us",
    "wake_p999_us",
    "wake_max_us",
    "deadline_misses",
    "miss_pct",
    "overruns",
    "s2a_p50_us",
    "s2a_p99_us",
];

const CT_NUMBERS: [&str; 6] = [
    "ct_p50_us",
    "ct_p90_us",
    "ct_p99_us",
    "ct_p999_us",
    "ct_max_us",
    "ct_late",
];

fn finite(row: &serde_json::Value, k: &str) -> f64 {
    let v = row
        .get(k)
        .unwrap_or_else(|| panic!("row lacks `{k}`: {row}"))
        .as_f64()
        .unwrap_or_else(|| panic!("`{k}` is not a number: {row}"));
    assert!(v.is_finite(), "`{k}` = {v} is not finite");
    v
}

#[test]
fn bench_one_point_json() {
    let _g = serial();
    let out = scratch("bench");
    let out_s = out.display().to_string();
    let args = [
        "bench",
        "--rates",
        "500",
        "--seconds",
        "1",
        "--schedulers",
        "other",
        "--load",
        "idle",
        "--out",
        &out_s,
        "--json",
    ];
    let rep = rig_json(&args, Duration::from_secs(120));
    let rows = rep["rows"].as_array().expect("rows array");
    assert_eq!(rows.len(), 1, "one row expected: {rep}");
    let row = &rows[0];
    for k in RIG_NUMBERS {
        finite(row, k);
    }
    assert_eq!(finite(row, "rate_hz"), 500.0);
    assert_eq!(finite(row, "cycles"), 500.0);
    assert_eq!(row["scheduler"], "other");
    assert_eq!(row["load"], "idle");
    assert!(row["rig_error"].is_null(), "rig failed: {row}");
    assert!(finite(row, "wake_p50_us") <= finite(row, "wake_p99_us"));
    assert!(finite(row, "wake_p99_us") <= finite(row, "wake_max_us"));
    // cyclictest: numbers where installed, else a note saying why not.
    for k in CT_NUMBERS {
        assert!(row.get(k).is_some(), "row lacks `{k}`");
    }
    if row["ct_p99_us"].is_null() {
        assert!(
            row["ct_note"].is_string(),
            "no cyclictest figures and no note: {row}"
        );
    } else {
        for k in CT_NUMBERS {
            finite(row, k);
        }
    }
    for k in [
        "highest_rate_under_0_1pct_misses",
        "fifo_1khz_idle_vs_cyclictest",
        "machine",
        "notes",
    ] {
        assert!(rep.get(k).is_some(), "report lacks `{k}`");
    }
    let dir = Path::new(rep["run_dir"].as_str().expect("run_dir"));
    assert!(
        dir.starts_with(&out),
        "{} is not under --out",
        dir.display()
    );
    let csv = std::fs::read_to_string(dir.join("bench.csv")).expect("bench.csv");
    assert_eq!(csv.lines().count(), 2, "header and one row: {csv}");
    assert!(csv
        .lines()
        .next()
        .is_some_and(|h| h.starts_with("rate_hz,scheduler,load")));
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("bench.json")).expect("bench.json"))
            .expect("bench.json parses");
    assert_eq!(file["rows"].as_array().map(Vec::len), Some(1));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bench_refuses_bad_flags() {
    for (args, flag, allowed) in [
        (&["bench", "--rates", "0"][..], "--rates", "0 < rate"),
        (
            &["bench", "--schedulers", "rr"][..],
            "--schedulers",
            "other, fifo",
        ),
        (&["bench", "--load", "busy"][..], "--load", "idle, stress"),
        (&["bench", "--seconds", "0"][..], "--seconds", "(0, 604800]"),
    ] {
        let o = rig(args, Duration::from_secs(20));
        assert_ne!(o.code, Some(0), "{args:?} was accepted");
        assert!(
            o.stderr.contains(flag) && o.stderr.contains(allowed),
            "{args:?}: unclear error: {}",
            o.stderr
        );
    }
}
