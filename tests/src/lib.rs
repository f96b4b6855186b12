//! Helpers for the end-to-end tests: find the release binaries, run `rig` with a timeout,
//! read telemetry, check that no process outlives a test, and serialise the tests (they
//! share /dev/shm and real-time scheduling).

use quadrig::telemetry::TelemetryRow;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

/// Takes the global test lock (tests that use shared memory or RT scheduling run one at a
/// time). A test that panicked while holding it does not block the others.
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The directory holding `rig`, `plant-proc`, `ctrl-proc` and `mixer-proc`:
/// `$QUADRIG_BIN_DIR`, else the directory above the test executable (`target/release`).
pub fn bin_dir() -> PathBuf {
    let dir = match std::env::var_os("QUADRIG_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().expect("test executable path");
            exe.parent()
                .and_then(Path::parent)
                .expect("test executable in target/<profile>/deps")
                .to_path_buf()
        }
    };
    for b in [
        "rig",
        "plant-proc",
        "ctrl-proc",
        "mixer-proc",
        "plant-native-sim",
    ] {
        assert!(
            dir.join(b).is_file(),
            "{} missing: run `cargo build --release --workspace --bins` first (or set QUADRIG_BIN_DIR)",
            dir.join(b).display()
        );
    }
    dir
}

/// Path of one binary.
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// A scratch directory for one test, under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let d = bin_dir()
        .join("e2e-scratch")
        .join(format!("{name}-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&d).expect("create scratch dir");
    d
}

/// What a finished command gave.
#[derive(Debug)]
pub struct Output {
    /// Exit code (None when killed by a signal).
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Output {
    /// Expects exit status 0 (panics with `what` and both streams otherwise) and returns
    /// stdout parsed as JSON.
    pub fn ok_json(&self, what: &str) -> serde_json::Value {
        assert_eq!(
            self.code,
            Some(0),
            "{what} failed\nstdout:\n{}\nstderr:\n{}",
            self.stdout,
            self.stderr
        );
        self.json()
    }

    /// Stdout parsed as JSON (panics with both streams on failure).
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.stdout).unwrap_or_else(|e| {
            panic!(
                "stdout is not JSON ({e}); code {:?}\nstdout:\n{}\nstderr:\n{}",
                self.code, self.stdout, self.stderr
            )
        })
    }
}

/// Starts `rig` with `args` (stdout and stderr piped).
pub fn spawn_rig(args: &[&str]) -> Child {
    Command::new(bin("rig"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start rig")
}

/// Waits for a child with a timeout (SIGKILL and panic on timeout), collecting its output.
pub fn wait_output(mut child: Child, timeout: Duration) -> Output {
    let mut out = child.stdout.take().expect("piped stdout");
    let mut err = child.stderr.take().expect("piped stderr");
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("rig did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    Output {
        code: status.code(),
        stdout: t_out.join().unwrap_or_default(),
        stderr: t_err.join().unwrap_or_default(),
    }
}

/// Runs `rig` to completion with a timeout.
pub fn rig(args: &[&str], timeout: Duration) -> Output {
    wait_output(spawn_rig(args), timeout)
}

/// Runs `rig` and expects success and JSON on stdout.
pub fn rig_json(args: &[&str], timeout: Duration) -> serde_json::Value {
    rig(args, timeout).ok_json(&format!("rig {args:?}"))
}

/// Reads a telemetry CSV (`tick`, 36 floats, `flags`).
pub fn read_telemetry(path: &Path) -> Vec<TelemetryRow> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if i == 0 {
            assert_eq!(line, TelemetryRow::CSV_HEADER, "{}: header", path.display());
            continue;
        }
        let c: Vec<&str> = line.split(',').collect();
        assert_eq!(c.len(), 38, "{}:{}: columns", path.display(), i + 1);
        let mut f = [0.0; 36];
        for (j, v) in c[1..37].iter().enumerate() {
            f[j] = v.parse().expect("float");
        }
        rows.push(TelemetryRow::from_floats(
            c[0].parse().expect("tick"),
            &f,
            c[37].parse().expect("flags"),
        ));
    }
    rows
}

/// The telemetry of the run directory named in a report (`run_dir`): read from its
/// recording (`flight.mcap`) through `rig export --csv`, or from the `telemetry.csv` that
/// `--csv` wrote.
pub fn telemetry_of(report: &serde_json::Value) -> Vec<TelemetryRow> {
    let dir = Path::new(report["run_dir"].as_str().expect("run_dir in report"));
    let csv = dir.join("telemetry.csv");
    if !csv.exists() {
        let d = dir.to_str().expect("utf-8 run directory");
        let o = rig(&["export", d, "--csv"], Duration::from_secs(120));
        assert_eq!(
            o.code,
            Some(0),
            "rig export {d} --csv failed\nstdout:\n{}\nstderr:\n{}",
            o.stdout,
            o.stderr
        );
    }
    read_telemetry(&csv)
}

/// Whether a process exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => s
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// Panics unless every pid is gone within `timeout`.
pub fn assert_gone(pids: &[u32], timeout: Duration) {
    let start = Instant::now();
    while pids.iter().any(|p| alive(*p)) {
        assert!(
            start.elapsed() < timeout,
            "processes still alive after {timeout:?}: {:?}",
            pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The pids of the three processes named in a report.
pub fn pids_of(report: &serde_json::Value) -> Vec<u32> {
    ["plant", "ctrl", "mixer"]
        .iter()
        .map(|r| report["pids"][r].as_u64().unwrap_or(0) as u32)
        .collect()
}

/// Children of `pid` as (pid, command name).
pub fn children(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let Some(p) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        let (Some(open), Some((head, rest))) = (stat.find('('), stat.rsplit_once(')')) else {
            continue;
        };
        let comm = head[open + 1..].to_string();
        let fields: Vec<&str> = rest.split_whitespace().collect();
        if fields.get(1).and_then(|s| s.parse::<u32>().ok()) == Some(pid) {
            out.push((p, comm));
        }
    }
    out
}

/// Waits until `pid` has children with all of `names` (returns their pids in that order).
pub fn wait_children(pid: u32, names: &[&str], timeout: Duration) -> Vec<u32> {
    let start = Instant::now();
    loop {
        let kids = children(pid);
        let found: Vec<Option<u32>> = names
            .iter()
            .map(|n| kids.iter().find(|(_, c)| c == n).map(|(p, _)| *p))
            .collect();
        if found.iter().all(Option::is_some) {
            return found.into_iter().flatten().collect();
        }
        assert!(
            start.elapsed() < timeout,
            "children {names:?} of {pid} not all started within {timeout:?}: {kids:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Index of the first row flagged STALE, LOST or MISSED.
pub fn first_flagged(rows: &[TelemetryRow]) -> Option<usize> {
    use quadrig_msg::flags;
    rows.iter()
        .position(|r| r.flags & (flags::STALE | flags::LOST | flags::MISSED) != 0)
}

/// Panics unless `a` and `b` agree bit for bit (compared fields) on the first `n` rows.
pub fn assert_bit_identical(a: &[TelemetryRow], b: &[TelemetryRow], n: usize, what: &str) {
    assert!(
        a.len() >= n && b.len() >= n,
        "{what}: fewer than {n} rows ({} / {})",
        a.len(),
        b.len()
    );
    for k in 0..n {
        assert_eq!(a[k].tick, b[k].tick, "{what}: tick of row {k}");
        let x: Vec<u64> = a[k].compared_bits().collect();
        let y: Vec<u64> = b[k].compared_bits().collect();
        assert!(x == y, "{what}: row {k} differs:\n{:?}\n{:?}", a[k], b[k]);
    }
}

/// A report field as u64.
pub fn u(v: &serde_json::Value) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("not an unsigned integer: {v}"))
}

/// The Python of `.venv-ci` (made by `.ci/run`: the official MCAP reader, RotorPy,
/// pymavlink and iceoryx2, binary wheels only), for tests that fly against or read with tools nobody
/// here wrote. Absent: the test is skipped with a note naming how to make it, unless
/// QUADRIG_REQUIRE_PEERS is set (`.ci/run` sets it), when a missing venv fails the test.
pub fn ci_python(what: &str) -> Option<PathBuf> {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-ci/bin/python");
    if py.exists() {
        return Some(py);
    }
    peer_missing(
        what,
        &py.display().to_string(),
        "create it with `python3 -m venv .venv-ci && .venv-ci/bin/pip install \
         --only-binary=:all: mcap mcap-ros2-support jsonschema rotorpy pymavlink iceoryx2==0.10.0`",
    )
}

/// A peer a test needs is absent: a failure under QUADRIG_REQUIRE_PEERS (`.ci/run` sets
/// it), else a skip with a note saying how to install it.
fn peer_missing<T>(what: &str, absent: &str, how: &str) -> Option<T> {
    assert!(
        std::env::var_os("QUADRIG_REQUIRE_PEERS").is_none(),
        "{what}: {absent} is absent but QUADRIG_REQUIRE_PEERS is set"
    );
    eprintln!("SKIPPED {what}: {absent} is absent; {how} (.ci/run does)");
    None
}

/// Node.js with `tests/node/node_modules` (made by `.ci/run`: `npm ci` of the libraries the
/// Foxglove app is built on, `@mcap/core`, `@mcap/support`, `@foxglove/rosmsg2-serialization`
/// and `@foxglove/ws-protocol`), for the checks that read a recording or the live view as
/// Foxglove does. Absent: skipped with a note, or a failure under QUADRIG_REQUIRE_PEERS.
pub fn ci_node(what: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("node");
    let node = std::process::Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if node && dir.join("node_modules/@mcap/core").is_dir() {
        return Some(dir);
    }
    peer_missing(
        what,
        &format!("node or {}/node_modules", dir.display()),
        "install Node.js and run `npm ci --prefix tests/node --ignore-scripts`",
    )
}

/// Runs `node SCRIPT ARGS...` from `tests/node` and returns its output, failing on a
/// non-zero exit with what it printed; `timeout` bounds the wait.
pub fn node_check(dir: &Path, script: &str, args: &[&str], timeout: Duration) -> String {
    let child = std::process::Command::new("node")
        .arg(dir.join(script))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn node");
    let o = wait_output(child, timeout);
    assert_eq!(
        o.code,
        Some(0),
        "{script} failed\nstdout:\n{}\nstderr:\n{}",
        o.stdout,
        o.stderr
    );
    o.stdout
}

/// A TCP port on 127.0.0.1 that was free a moment ago (for a peer that listens on it).
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free TCP port")
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free UDP port")
}

/// A run that lost its bridge's link: it failed, its error names `link` (e.g.
/// `native udp:`), the plant's counters say the link was lost once, and the mixer's
/// failsafe was engaged at the end: it entered with reason `link`, or, on a host starved
/// enough for the commands to go stale first, it had entered for another reason and never
/// left, so the link loss found it engaged (the action is the same). Returns the report,
/// the time of the entry in effect (s) and its reason.
pub fn assert_link_lost(o: &Output, link: &str) -> (serde_json::Value, f64, String) {
    assert_ne!(
        o.code,
        Some(0),
        "a lost link must fail the run:\n{}",
        o.stderr
    );
    assert!(
        o.stderr.contains(&format!("link lost: {link}")),
        "the error names the link `{link}`:\n{}",
        o.stderr
    );
    let r = o.json();
    let counters = &r["timing"]["plant"]["link"];
    assert_eq!(u(&counters["lost"]), 1, "{counters}");
    let fs = r["failsafe"].as_array().expect("failsafe events");
    let last = fs.iter().rposition(|e| e["kind"] == "enter");
    let enter = last
        .map(|i| &fs[i])
        .unwrap_or_else(|| panic!("the failsafe never engaged: {fs:?}"));
    assert!(
        fs[last.unwrap_or(0)..].iter().all(|e| e["kind"] != "leave"),
        "the failsafe left before the end: {fs:?}"
    );
    let t = enter["t_s"].as_f64().expect("t_s");
    let reason = enter["reason"].as_str().expect("reason").to_string();
    if reason != "link" {
        eprintln!(
            "note: the failsafe was already engaged ({reason}, t = {t} s) when the link was lost"
        );
    }
    (r, t, reason)
}

/// A fresh random link key in `dir/link.key` (mode 0600), for `--link-key-file` on both
/// ends of a native link.
pub fn link_key_file(dir: &Path) -> PathBuf {
    let p = dir.join("link.key");
    let _ = std::fs::remove_file(&p);
    quadrig_bridge::LinkKey::generate()
        .expect("random key")
        .write_file(&p)
        .expect("write link key");
    p
}

/// Every process's loop made no allocation, free or page fault of its own after its first
/// cycle, and its allocator did count (iceoryx2's allocations, one per publish, are seen).
pub fn assert_loops_clean(r: &serde_json::Value, what: &str) {
    assert_loops_clean_but_faults(r, what, |_| 0);
}

/// As [`assert_loops_clean`], but each role may take up to `faults(role)` minor page faults.
pub fn assert_loops_clean_but_faults(
    r: &serde_json::Value,
    what: &str,
    faults: impl Fn(&str) -> u64,
) {
    for role in ["plant", "ctrl", "mixer"] {
        let h = &r["timing"][role]["loop_hygiene"];
        assert!(
            h.is_object(),
            "{what}: {role} has no loop_hygiene: {}",
            r["timing"][role]
        );
        for field in ["allocations", "frees", "major_faults"] {
            assert_eq!(h[field], 0, "{what}: {role} {field}: {h}");
        }
        assert!(
            u(&h["minor_faults"]) <= faults(role),
            "{what}: {role} minor faults: {h}"
        );
        assert!(
            u(&h["ipc_allocations"]) > 0,
            "{what}: {role} counted nothing at all, not even iceoryx2's publishes: {h}"
        );
        assert!(
            u(&h["to_cycle"]) > u(&h["from_cycle"]) + 100,
            "{what}: {role}: {h}"
        );
    }
}

/// The address a vehicle `child` prints first on its stdout (`listening on ADDR`), read
/// within 30 s (a child that prints nothing fails the test naming `what`).
pub fn listening_address(child: &mut Child, what: &str) -> String {
    use std::io::BufRead;
    let out = child.stdout.take().expect("the child's stdout is piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::BufReader::new(out).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(Duration::from_secs(30))
        .unwrap_or_else(|_| panic!("{what} printed no address in 30 s"));
    line.trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("{what}: address line {line:?}"))
        .to_string()
}

/// Starts `plant-native-sim` on a free loopback port, flying the configuration `cfg` and
/// authenticating with the key in `key_file`; returns it and the address it listens on.
pub fn start_native_sim(cfg: &Path, key_file: &Path) -> (Child, String) {
    let mut vehicle = Command::new(bin("plant-native-sim"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--idle-timeout",
            "20",
            "--link-key-file",
        ])
        .arg(key_file)
        .arg("--config")
        .arg(cfg)
        .stdout(Stdio::piped())
        .spawn()
        .expect("start plant-native-sim");
    let addr = listening_address(&mut vehicle, "plant-native-sim");
    (vehicle, addr)
}
