//! `rig bench --bridges`: the round trip over each plant bridge on loopback.
//!
//! Each row is one lockstep `rig run --plant KIND` of the fixed-point flight against a peer
//! started on 127.0.0.1: `plant-native-sim` (the rig's own simulator behind the native
//! protocol) for `native`, and RotorPy for `px4-mavlink` (its `PX4Multirotor`, through
//! `rotorpy_px4.py`) and `ardupilot-json` (`rotorpy_json.py`). The round trip is the
//! bridge's own: a command sent to the state that answers it (lockstep, where the next
//! state answers this command), so it includes the peer's step: microseconds for the
//! Rust simulator, about a millisecond for RotorPy's integrator.

use crate::cli::{ControllerChoice, FlightOptions, OutputOptions};
use crate::run::{self, RunArgs};
use anyhow::Context;
use quadrig::control::ControllerKind;
use quadrig_bridge::BackendKind;
use quadrig_runtime::Mode;
use serde::Serialize;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// One bridge's row.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BridgeRow {
    /// The bridge (`--plant`).
    pub bridge: &'static str,
    /// What answered at the far end.
    pub peer: String,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Steps the plant took.
    pub steps: u64,
    /// Steps with a fresh state / without.
    pub fresh: u64,
    /// Steps without a fresh state in time.
    pub missing: u64,
    /// Round trips timed.
    pub rtt_count: u64,
    /// Round trip percentiles, us.
    pub rtt_p50_us: u64,
    /// 99th percentile, us.
    pub rtt_p99_us: u64,
    /// Longest, us.
    pub rtt_max_us: u64,
    /// Why the row has no figures.
    pub error: Option<String>,
}

/// Where the peers are.
pub struct Peers {
    /// plant-native-sim's directory.
    pub bin_dir: PathBuf,
    /// A Python with RotorPy and pymavlink (`.venv-ci/bin/python` made by `.ci/run`).
    pub python: Option<PathBuf>,
    /// The directory holding `rotorpy_px4.py` and `rotorpy_json.py`.
    pub scripts: PathBuf,
}

/// A peer process, killed when dropped.
struct Peer(Child);

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The first line on the child's stdout, within `timeout`.
fn first_line(child: &mut Child, timeout: Duration) -> anyhow::Result<String> {
    let out = child.stdout.take().context("no stdout")?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::BufReader::new(out).read_line(&mut line);
        let _ = tx.send(line);
    });
    rx.recv_timeout(timeout)
        .context("the peer printed nothing in time")
}

/// Starts the peer of `kind` for a flight of `cfg`; returns it and the `--plant-addr`.
fn start_peer(
    kind: BackendKind,
    peers: &Peers,
    cfg_path: &Path,
    rate: f64,
    seconds: f64,
) -> anyhow::Result<(Peer, String, String)> {
    let python = || {
        peers.python.clone().context(
            "needs a Python with rotorpy and pymavlink (--peer-python; .ci/run makes .venv-ci)",
        )
    };
    let script = |name: &str| -> anyhow::Result<PathBuf> {
        let p = peers.scripts.join(name);
        anyhow::ensure!(p.is_file(), "{} not found (--peer-scripts)", p.display());
        Ok(p)
    };
    match kind {
        BackendKind::Native => {
            let exe = peers.bin_dir.join("plant-native-sim");
            let kf = key_file(cfg_path);
            let _ = std::fs::remove_file(&kf);
            quadrig_bridge::LinkKey::generate()?
                .write_file(&kf)
                .with_context(|| format!("writing {}", kf.display()))?;
            let mut c = Command::new(&exe)
                .args([
                    "--listen",
                    "127.0.0.1:0",
                    "--idle-timeout",
                    "10",
                    "--link-key-file",
                ])
                .arg(key_file(cfg_path))
                .arg("--config")
                .arg(cfg_path)
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .with_context(|| format!("starting {}", exe.display()))?;
            let line = first_line(&mut c, Duration::from_secs(10))?;
            let addr = line
                .trim()
                .strip_prefix("listening on ")
                .with_context(|| format!("plant-native-sim said `{}`", line.trim()))?
                .to_string();
            Ok((
                Peer(c),
                addr,
                "plant-native-sim (the rig's simulator)".into(),
            ))
        }
        BackendKind::Px4Mavlink => {
            let port = free_port()?;
            let c = Command::new(python()?)
                .arg(script("rotorpy_px4.py")?)
                .args(["--port", &port.to_string(), "--rate", &rate.to_string()])
                .args(["--seconds", &seconds.to_string()])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .context("starting rotorpy_px4.py")?;
            Ok((
                Peer(c),
                format!("tcp:127.0.0.1:{port}"),
                "RotorPy PX4Multirotor (hummingbird)".into(),
            ))
        }
        BackendKind::ArdupilotJson => {
            let port = free_port()?;
            let c = Command::new(python()?)
                .arg(script("rotorpy_json.py")?)
                .args(["--port", &port.to_string(), "--seconds"])
                .arg((seconds + 1.0).to_string())
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .context("starting rotorpy_json.py")?;
            Ok((
                Peer(c),
                format!("127.0.0.1:{port}"),
                "RotorPy Multirotor behind SIM_JSON (hummingbird)".into(),
            ))
        }
        BackendKind::Sim => anyhow::bail!("sim is no bridge"),
    }
}

/// The native link's key file beside the bridge's configuration (a fresh random key,
/// mode 0600, written by [`start_peer`]).
fn key_file(cfg_path: &Path) -> PathBuf {
    cfg_path.with_extension("key")
}

/// The lockstep flight over `kind` and its row.
fn measure(
    kind: BackendKind,
    peers: &Peers,
    dir: &Path,
    rate: f64,
    seconds: f64,
) -> anyhow::Result<BridgeRow> {
    let args = RunArgs {
        flight: FlightOptions {
            scenario: Some("fixed-point".into()),
            airframe: Some("rotorpy-hummingbird".into()),
            rate: Some(rate),
            duration: Some(seconds),
            ..FlightOptions::default()
        },
        controller: ControllerChoice::closed_loop(ControllerKind::Fobsmc),
        mode: Some(Mode::Lockstep),
        plant: Some(kind),
        output: OutputOptions {
            out: dir.to_path_buf(),
            json: true,
            no_plots: true,
        },
        bin_dir: Some(peers.bin_dir.clone()),
        probe_seconds: Some(0.0),
        ..RunArgs::default()
    };
    let cfg = run::resolve(&args)?;
    let cfg_path = dir.join(format!("bridge-{}.toml", kind.as_str()));
    std::fs::write(&cfg_path, cfg.to_toml())
        .with_context(|| format!("writing {}", cfg_path.display()))?;
    let (_peer, addr, peer) = start_peer(kind, peers, &cfg_path, rate, seconds)?;
    let out = run::execute(&RunArgs {
        plant_addr: Some(addr),
        link_key_file: (kind == BackendKind::Native).then(|| key_file(&cfg_path)),
        ..args
    })?;
    let plant = out
        .report
        .timing
        .plant
        .as_ref()
        .context("no plant timing")?;
    let link = plant.link.as_ref().context("no link counters")?;
    let s = &link.stats;
    Ok(BridgeRow {
        bridge: kind.as_str(),
        peer,
        rate_hz: rate,
        steps: plant.cycles,
        fresh: s.fresh,
        missing: s.missing,
        rtt_count: s.rtt_count,
        rtt_p50_us: s.rtt_p50_us,
        rtt_p99_us: s.rtt_p99_us,
        rtt_max_us: s.rtt_max_us,
        error: None,
    })
}

/// One row per bridge in `kinds`; a bridge that cannot be measured gets its reason.
pub fn rows(
    kinds: &[BackendKind],
    peers: &Peers,
    dir: &Path,
    rate: f64,
    seconds: f64,
) -> Vec<BridgeRow> {
    kinds
        .iter()
        .map(|&k| {
            measure(k, peers, dir, rate, seconds).unwrap_or_else(|e| BridgeRow {
                bridge: k.as_str(),
                rate_hz: rate,
                error: Some(format!("{e:#}")),
                ..BridgeRow::default()
            })
        })
        .collect()
}

/// The rows as a text table.
pub fn render(rows: &[BridgeRow]) -> String {
    let mut s = String::from(
        "\nbridge round trips on loopback (lockstep, command sent to the state answering it, us)\n",
    );
    s += &format!(
        "{:<16} {:>6} {:>7} {:>7} {:>8} {:>8} {:>8}  peer\n",
        "bridge", "Hz", "fresh", "missing", "p50", "p99", "max"
    );
    for r in rows {
        match &r.error {
            Some(e) => s += &format!("{:<16} not measured: {e}\n", r.bridge),
            None => {
                s += &format!(
                    "{:<16} {:>6} {:>7} {:>7} {:>8} {:>8} {:>8}  {}\n",
                    r.bridge,
                    r.rate_hz,
                    r.fresh,
                    r.missing,
                    r.rtt_p50_us,
                    r.rtt_p99_us,
                    r.rtt_max_us,
                    r.peer
                )
            }
        }
    }
    s
}
