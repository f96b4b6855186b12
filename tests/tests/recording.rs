//! The flight recording (`flight.mcap`): written by default instead of the CSV, exported
//! back to the same CSV bytes, deterministic, and read by the official Python reader.

use quadrig_e2e::{ci_node, ci_python, node_check, rig, rig_json, scratch, serial};
use std::path::{Path, PathBuf};
use std::time::Duration;

const T: Duration = Duration::from_secs(120);

fn run_dir(v: &serde_json::Value) -> PathBuf {
    PathBuf::from(v["run_dir"].as_str().expect("run_dir"))
}

fn sim(out: &Path, extra: &[&str]) -> PathBuf {
    let mut args = vec![
        "sim",
        "--scenario",
        "spiral",
        "--duration",
        "3",
        "--no-plots",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    run_dir(&rig_json(&args, T))
}

/// The recordings the readers are checked on, in `out`: `rig sim` with LZ4 and with zstd,
/// and `rig run --mode lockstep` with zstd level 3 (it has the `/timing/*` channels).
fn recordings(out: &Path) -> [PathBuf; 3] {
    let r = rig_json(
        &[
            "run",
            "--compression",
            "zstd-3",
            "--mode",
            "lockstep",
            "--scenario",
            "spiral",
            "--duration",
            "2",
            "--no-plots",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ],
        T,
    );
    assert_eq!(r["complete"], true, "{r}");
    [
        sim(out, &[]),
        sim(out, &["--compression", "zstd"]),
        run_dir(&r),
    ]
}

/// What each reader must say of [`recordings`]' chunks, in order.
const CODECS: [&str; 3] = ["(lz4 chunks)", "(zstd chunks)", "(zstd chunks)"];

#[test]
fn sim_records_mcap_and_no_csv_by_default() {
    let out = scratch("rec-default");
    let d = sim(&out, &[]);
    assert!(d.join("flight.mcap").is_file());
    assert!(
        !d.join("telemetry.csv").exists(),
        "CSV written without --csv"
    );
    let bytes = std::fs::read(d.join("flight.mcap")).unwrap();
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n", "MCAP magic");
}

#[test]
fn export_csv_is_byte_identical_to_sim_csv() {
    let out = scratch("rec-export");
    let with_csv = sim(&out, &["--csv"]);
    let plain = sim(&out, &[]);
    let o = rig(&["export", plain.to_str().unwrap(), "--csv"], T);
    assert_eq!(o.code, Some(0), "rig export failed: {}", o.stderr);
    let a = std::fs::read(with_csv.join("telemetry.csv")).unwrap();
    let b = std::fs::read(plain.join("telemetry.csv")).unwrap();
    assert!(a.len() > 1000);
    assert!(a == b, "rig export --csv differs from rig sim --csv");
    // And the recordings themselves are byte-identical (no wall clock in them).
    let ma = std::fs::read(with_csv.join("flight.mcap")).unwrap();
    let mb = std::fs::read(plain.join("flight.mcap")).unwrap();
    assert!(
        ma == mb,
        "two identical flights gave different flight.mcap bytes"
    );
}

#[test]
fn report_rebuilds_from_the_recording_alone() {
    let out = scratch("rec-report");
    let d = sim(&out, &[]);
    let path = d.join("metrics.json");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    // metrics.json tampered with: the report must come from the recording, not from it.
    let mut wrong = m.clone();
    wrong["channels"]["x"]["iae"] = serde_json::json!(999.0);
    std::fs::write(&path, serde_json::to_string(&wrong).unwrap()).unwrap();
    let o = rig(&["report", d.to_str().unwrap(), "--json"], T);
    assert_eq!(o.code, Some(0), "rig report failed: {}", o.stderr);
    for f in ["position.png", "attitude.png", "motors.png", "path3d.png"] {
        assert!(d.join(f).is_file(), "{f} not rebuilt from flight.mcap");
    }
    let r: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
    assert_eq!(r[0]["channels"], m["channels"], "the flight's own metrics");
    assert!(
        o.stderr.contains("disagrees with the recording"),
        "the tampered metrics.json is named: {}",
        o.stderr
    );
}

/// The official Python MCAP reader (PyPI `mcap`) in `.venv-ci` (made by .ci/run) reads
/// every message of a `rig sim` recording in each compression and of a `rig run --mode
/// lockstep` one (zstd) and decodes each against its embedded schema (CDR from ros2msg
/// with PyPI `mcap-ros2-support`, JSON with its JSON Schema), and recomputes IAE equal to
/// metrics.json.
#[test]
fn official_python_reader_reads_sim_and_run_recordings() {
    let Some(py) = ci_python("official_python_reader") else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let _g = serial();
    let out = scratch("rec-python");
    let o = std::process::Command::new(&py)
        .arg(root.join("tests/python/check_flight.py"))
        .args(recordings(&out))
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "check_flight.py failed\nstdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    for (line, codec) in lines.iter().zip(CODECS) {
        assert!(line.contains(codec), "{line}: not {codec}");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

/// Foxglove's own libraries (`@mcap/core`, `@mcap/support`, `@foxglove/rosmsg2-serialization`,
/// in `tests/node`) read a `rig sim` recording in each compression and a `rig run` one as
/// the app loads a file: the indexed reader finds no chunk index (so the app takes its
/// unindexed loader), the stream reader reads every record with chunk CRCs checked, every
/// message decodes against its schema, and every path the shipped layout plots gives
/// numbers (the wake-up latency only in `rig run`'s).
#[test]
fn foxglove_readers_load_the_recordings_and_the_shipped_layout_plots_them() {
    let Some(node) = ci_node("foxglove_readers") else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let _g = serial();
    let out = scratch("rec-foxglove");
    let dirs = recordings(&out);
    let layout = root.join("assets/foxglove/quadrig-layout.json");
    let mut args = vec![layout.to_str().unwrap()];
    args.extend(dirs.iter().map(|d| d.to_str().unwrap()));
    let stdout = node_check(&node, "check_recording.mjs", &args, T);
    let files: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains("flight.mcap"))
        .collect();
    assert_eq!(files.len(), 3, "{stdout}");
    for (line, codec) in files.iter().zip(CODECS) {
        assert!(line.contains(codec), "{line}");
        assert!(line.contains("0 chunk indexes"), "{line}");
    }
    let wake = stdout
        .lines()
        .filter(|l| l.contains("wake_latency_ns"))
        .collect::<Vec<_>>();
    assert_eq!(wake.len(), 9, "{stdout}");
    assert!(
        wake[6..].iter().all(|l| l.contains("2000 of 2000 numbers")),
        "{stdout}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// The size goal of the recording, on its own flight (sizes are deterministic): the 100 s
/// spiral at 1 kHz with `--compression zstd` is at most a third of the CSV that `--csv`
/// writes beside it, and `rig export --csv` gives that CSV back byte for byte.
#[test]
fn zstd_recording_of_100_s_is_at_most_a_third_of_the_csv_and_exports_it_exactly() {
    let out = scratch("rec-zstd-size");
    let args = [
        "sim",
        "--scenario",
        "spiral",
        "--duration",
        "100",
        "--no-plots",
        "--json",
    ];
    let extra = [
        "--compression",
        "zstd",
        "--csv",
        "--out",
        out.to_str().unwrap(),
    ];
    let d = run_dir(&rig_json(&[&args[..], &extra[..]].concat(), T));
    let mcap = std::fs::metadata(d.join("flight.mcap")).unwrap().len();
    let csv_path = d.join("telemetry.csv");
    let csv = std::fs::read(&csv_path).unwrap();
    assert!(csv.len() > 60_000_000, "{} bytes of CSV", csv.len());
    assert!(
        3 * mcap <= csv.len() as u64,
        "flight.mcap is {mcap} bytes, {:.4} of the CSV's {}",
        mcap as f64 / csv.len() as f64,
        csv.len()
    );
    std::fs::remove_file(&csv_path).unwrap();
    let o = rig(&["export", d.to_str().unwrap(), "--csv"], T);
    assert_eq!(o.code, Some(0), "rig export failed: {}", o.stderr);
    assert!(
        std::fs::read(&csv_path).unwrap() == csv,
        "export differs from --csv"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// A compression the rig does not write is refused before anything flies, naming the
/// flag and what it allows.
#[test]
fn an_unknown_compression_is_refused_naming_the_flag() {
    let out = scratch("rec-bad-codec");
    for bad in ["zstd-0", "zstd-23", "gzip", "zstd-x"] {
        let o = rig(
            &["sim", "--compression", bad, "--out", out.to_str().unwrap()],
            T,
        );
        assert_eq!(o.code, Some(2), "{bad}: {}", o.stderr);
        assert!(o.stderr.contains("--compression"), "{bad}: {}", o.stderr);
        assert!(o.stderr.contains("1..=22"), "{bad}: {}", o.stderr);
    }
    assert_eq!(
        std::fs::read_dir(&out).unwrap().count(),
        0,
        "a run directory was made"
    );
}
