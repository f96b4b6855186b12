//! Who may publish on a run's services, the per-run nonce, and `rig clean`, on the real
//! release binaries (docs/design.md, threat model).
//!
//! Every test takes the global lock, bounds every wait, and checks by PID that no process
//! outlives it.

use quadrig_e2e::*;
use quadrig_runtime::handshake::{command, state, Command, Status};
use quadrig_runtime::ipc::{self as svc, Qos};
use quadrig_runtime::nonce::RunNonce;
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(90);

/// `rig run --print-config` for `duration` seconds, written to `dir/name`.
fn config(dir: &Path, name: &str, duration: &str) -> String {
    let o = rig(&["run", "--duration", duration, "--print-config"], T);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let p = dir.join(name);
    std::fs::write(&p, &o.stdout).expect("write config");
    p.display().to_string()
}

/// Starts a rig process by hand (stdout closed, stderr piped), in `cwd`, with `env`.
fn start_proc(bin_name: &str, args: &[&str], cwd: &Path, env: &[(&str, &str)]) -> Child {
    let mut c = std::process::Command::new(bin(bin_name));
    c.args(args)
        .current_dir(cwd)
        .env_remove("QUADRIG_RUN_NONCE")
        .env_remove("QUADRIG_RUN_NONCE_FILE")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in env {
        c.env(k, v);
    }
    c.spawn().expect("start process")
}

/// Starts `rig` in `cwd` with `env` (stdout and stderr piped).
fn start_rig(args: &[&str], cwd: &Path, env: &[(&str, &str)]) -> Child {
    let mut c = std::process::Command::new(bin("rig"));
    c.args(args)
        .current_dir(cwd)
        .env_remove("QUADRIG_RUN_NONCE")
        .env_remove("QUADRIG_RUN_NONCE_FILE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        c.env(k, v);
    }
    c.spawn().expect("start rig")
}

/// Waits for a hand-started process (stdout closed) with a timeout; its exit code and
/// stderr.
fn wait_proc(mut c: Child, timeout: Duration) -> (Option<i32>, String) {
    use std::io::Read;
    let mut err = c.stderr.take().expect("piped stderr");
    let t = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let st = loop {
        if let Some(st) = c.try_wait().expect("wait") {
            break st;
        }
        if start.elapsed() > timeout {
            let _ = c.kill();
            let _ = c.wait();
            panic!("process {} did not exit within {timeout:?}", c.id());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    (st.code(), t.join().unwrap_or_default())
}

/// SIGTERM, then the exit code and stderr (bounded).
fn terminate(c: Child) -> (Option<i32>, String) {
    // SAFETY: plain kill(2) on our own child.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    wait_proc(c, Duration::from_secs(10))
}

/// The test's own view of a prefix's handshake services: reads statuses, sends commands.
struct Watch {
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    status: iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, Status, ()>,
    commands:
        Option<iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, Command, ()>>,
}

impl Watch {
    fn open(prefix: &str, starter: bool) -> Watch {
        svc::quiet_logs();
        let node = svc::node(&format!("quadrig-test-{}", std::process::id())).expect("node");
        Watch::with_node(node, prefix, starter)
    }

    /// A watcher in the iceoryx2 domain of the config file `toml` (not this process's).
    fn open_in(prefix: &str, toml: &Path) -> Watch {
        use iceoryx2::prelude::*;
        svc::quiet_logs();
        let path = FilePath::new(toml.display().to_string().as_bytes()).expect("config path");
        let cfg = Config::from_file(&path).expect("iceoryx2 config");
        let name: NodeName = "quadrig-test-watch".try_into().expect("node name");
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .expect("node");
        Watch::with_node(node, prefix, false)
    }

    fn with_node(
        node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        prefix: &str,
        starter: bool,
    ) -> Watch {
        let status = svc::subscriber::<Status>(&node, prefix, "status", Qos::Status)
            .expect("status subscriber");
        let commands = starter.then(|| {
            svc::publisher::<Command>(&node, prefix, "command", Qos::Command)
                .expect("command publisher")
        });
        Watch {
            _node: node,
            status,
            commands,
        }
    }

    /// Every status received since the last call.
    fn statuses(&self) -> Vec<Status> {
        let mut v = Vec::new();
        while let Ok(Some(s)) = self.status.receive() {
            v.push(*s.payload());
        }
        v
    }

    fn send(&self, c: Command) {
        let _ = self.commands.as_ref().expect("a starter").send_copy(c);
    }

    /// Waits until every pid in `pids` has published a status in `state` or later; returns
    /// the last status of each.
    fn wait_state(&self, pids: &[u32], st: u32, timeout: Duration) -> Vec<Status> {
        let start = Instant::now();
        let mut last: Vec<Option<Status>> = vec![None; pids.len()];
        loop {
            for s in self.statuses() {
                if let Some(i) = pids.iter().position(|p| *p == s.pid) {
                    last[i] = Some(s);
                }
            }
            if last.iter().all(|s| s.is_some_and(|s| s.state >= st)) {
                return last.into_iter().flatten().collect();
            }
            assert!(
                start.elapsed() < timeout,
                "pids {pids:?} not all in state {st} within {timeout:?}: {last:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// The environment variable `name` of process `pid`.
fn environ_var(pid: u32, name: &str) -> Option<String> {
    let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
    env.split(|b| *b == 0).find_map(|kv| {
        let kv = String::from_utf8_lossy(kv);
        kv.strip_prefix(&format!("{name}="))
            .map(std::string::ToString::to_string)
    })
}

#[test]
fn a_second_run_on_a_busy_prefix_cannot_publish_into_it() {
    let _g = serial();
    let dir = scratch("busy-prefix");
    let d = dir.display().to_string();
    let cfg = config(&dir, "cfg.toml", "1");
    let prefix = format!("sec-busy-{}", std::process::id());
    // The first run: realtime, so that it flies for a known time while the second tries.
    let first = start_rig(
        &[
            "run",
            "--prefix",
            &prefix,
            "--duration",
            "6",
            "--probe-seconds",
            "0",
            "--no-plots",
            "--json",
            "--out",
            &d,
        ],
        &dir,
        &[],
    );
    let kids = wait_children(
        first.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    // Its children got the run's nonce in their environment, and not on their command line.
    let nonces: Vec<String> = kids
        .iter()
        .map(|p| environ_var(*p, "QUADRIG_RUN_NONCE").expect("QUADRIG_RUN_NONCE in environ"))
        .collect();
    assert_eq!(nonces[0].len(), 16, "16 hex digits");
    assert!(RunNonce::parse(&nonces[0], "nonce").is_ok());
    assert!(nonces.iter().all(|n| *n == nonces[0]), "one nonce per run");
    for p in &kids {
        let cmdline = std::fs::read(format!("/proc/{p}/cmdline")).expect("cmdline");
        let cmdline = String::from_utf8_lossy(&cmdline);
        assert!(
            !cmdline.contains(&nonces[0]) && !cmdline.contains("QUADRIG_RUN_NONCE"),
            "the nonce is on the command line of {p}: {cmdline}"
        );
    }

    // Wait until the first run flies: whoever opens a topic's publisher first holds it.
    let watch = Watch::open(&prefix, false);
    watch.wait_state(&kids, state::ARMED, Duration::from_secs(20));
    drop(watch);

    // Hand-started processes of a second run on the same prefix: each fails to open its
    // publisher and says which topic is taken.
    let intruders: Vec<(&str, &str, Child)> = [
        ("plant-proc", "plant_state"),
        ("ctrl-proc", "control_cmd"),
        ("mixer-proc", "motor_cmd"),
    ]
    .into_iter()
    .map(|(b, topic)| {
        let c = start_proc(
            b,
            &[
                "--prefix",
                &prefix,
                "--config",
                &cfg,
                "--out-dir",
                &d,
                "--start-timeout",
                "5",
            ],
            &dir,
            &[],
        );
        (b, topic, c)
    })
    .collect();
    for (b, topic, c) in intruders {
        let (code, err) = wait_proc(c, Duration::from_secs(10));
        assert_eq!(code, Some(2), "{b} of the second run: {err}");
        let want = format!(
            "another process already publishes `{}`",
            quadrig_runtime::ipc::data_service_name(&prefix, topic)
        );
        assert!(err.contains(&want), "{b}: stderr: {err}");
    }
    // A second launcher on the prefix refuses before it starts anything.
    let second = rig(
        &[
            "run",
            "--prefix",
            &prefix,
            "--duration",
            "1",
            "--no-plots",
            "--json",
            "--out",
            &d,
        ],
        T,
    );
    assert_ne!(second.code, Some(0), "second run: {}", second.stdout);
    assert!(
        second.stderr.contains(&format!(
            "another process already publishes `quadrig/{prefix}/command`"
        )) && second.stderr.contains("refusing to start"),
        "second run's stderr: {}",
        second.stderr
    );
    assert!(
        kids.iter().any(|p| alive(*p)),
        "the first run ended before the second was tried: the test proves nothing"
    );

    // The first run flies on to its end, unaffected: nothing of the second run reached it
    // (each process received exactly what its upstream sent), and its telemetry is the
    // simulator's, bit for bit, up to the first cycle the host delayed (all of it, and the
    // metrics too, when none was).
    let o = wait_output(first, T);
    assert_eq!(o.code, Some(0), "first run: {}", o.stderr);
    let run = o.json();
    assert_gone(&kids, Duration::from_secs(2));
    assert_eq!(run["complete"], true, "{run}");
    for (w, r) in [("plant", "ctrl"), ("ctrl", "mixer"), ("mixer", "plant")] {
        let (sent, got) = (&run["timing"][w]["sent"], &run["timing"][r]["received"]);
        let (n_sent, n_got) = (u(&sent["count"]), u(&got["count"]));
        if n_got == n_sent {
            assert_eq!(sent, got, "digest {w} -> {r}");
        } else {
            // A receiver the host held back past its queue missed samples: fewer came,
            // never more (nothing of the second run).
            eprintln!(
                "{w} -> {r}: {} of {n_sent} samples not received (the host delayed {r})",
                n_sent.saturating_sub(n_got)
            );
            assert!(
                n_got < n_sent,
                "digest {w} -> {r}: {sent} sent, {got} received"
            );
        }
    }
    assert!(
        !o.stdout.contains(&nonces[0]) && !o.stderr.contains(&nonces[0]),
        "the nonce was printed"
    );
    let sim = rig_json(
        &[
            "sim",
            "--duration",
            "6",
            "--no-plots",
            "--json",
            "--out",
            &d,
        ],
        T,
    );
    let (a, b) = (telemetry_of(&run), telemetry_of(&sim));
    assert_eq!(a.len(), b.len(), "rows");
    let n = first_flagged(&a).unwrap_or(a.len());
    eprintln!("first run: bit-identical to the simulator for {n} of {} cycles (up to the first cycle the host delayed)", a.len());
    assert!(n > 0, "cycle 0 flagged");
    assert_bit_identical(&a, &b, n, "first run vs its sim");
    if n == a.len() {
        assert_eq!(run["metrics"]["channels"], sim["channels"], "metrics");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn commands_with_another_nonce_are_ignored() {
    let _g = serial();
    let dir = scratch("nonce");
    let d = dir.display().to_string();
    let cfg = config(&dir, "cfg.toml", "1");
    let prefix = format!("sec-nonce-{}", std::process::id());
    let ours = RunNonce::generate().expect("nonce");
    let theirs = RunNonce::generate().expect("nonce");
    let (a, b) = (ours.to_hex(), theirs.to_hex());
    let procs: Vec<Child> = ["plant-proc", "ctrl-proc", "mixer-proc"]
        .into_iter()
        .map(|name| {
            start_proc(
                name,
                &[
                    "--prefix",
                    &prefix,
                    "--config",
                    &cfg,
                    "--out-dir",
                    &d,
                    "--start-timeout",
                    "30",
                ],
                &dir,
                &[("QUADRIG_RUN_NONCE", &a)],
            )
        })
        .collect();
    let pids: Vec<u32> = procs.iter().map(Child::id).collect();

    // `rig run --external` with another nonce: it hears no READY of its own and does not fly.
    let o = wait_output(
        start_rig(
            &[
                "run",
                "--external",
                "--prefix",
                &prefix,
                "--duration",
                "1",
                "--ready-timeout",
                "3",
                "--no-plots",
                "--out",
                &d,
                "--external-dir",
                &d,
            ],
            &dir,
            &[("QUADRIG_RUN_NONCE", &b)],
        ),
        T,
    );
    assert_ne!(o.code, Some(0), "{}", o.stdout);
    assert!(
        o.stderr.contains("no READY within 3 s") && o.stderr.contains("another nonce"),
        "stderr: {}",
        o.stderr
    );
    // Its ABORT carried its nonce too: the processes ignored it and still wait.
    for p in &pids {
        assert!(alive(*p), "process {p} obeyed another run's ABORT");
    }

    // A START with the right hash and the wrong nonce, straight on the command service:
    // nobody arms. Then an ABORT with their own nonce: all three obey.
    let w = Watch::open(&prefix, true);
    let ready = w.wait_state(&pids, state::READY, Duration::from_secs(10));
    let hash = ready[0].config_hash;
    assert!(ready.iter().all(|s| s.config_hash == hash));
    assert!(
        ready
            .iter()
            .all(|s| s.run_tag == ours.status_tag() && s.run_tag != ours.wire()),
        "statuses carry the tag of the nonce, not the nonce"
    );
    let start = Command {
        kind: command::START,
        mode: quadrig_runtime::Mode::Lockstep as u32,
        t0_ns: quadrig_runtime::clock::now_ns() + 200_000_000,
        config_hash: hash,
        phase_c_ns: 333_333,
        phase_m_ns: 666_667,
        seq: 0,
        nonce: theirs.wire(),
    };
    let until = Instant::now() + Duration::from_millis(800);
    let mut seq = 0;
    while Instant::now() < until {
        seq += 1;
        w.send(Command { seq, ..start });
        for s in w.statuses() {
            assert!(s.state < state::ARMED, "armed on a foreign START: {s:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let abort = Command {
        kind: command::ABORT,
        seq: seq + 1,
        nonce: ours.wire(),
        ..Command::default()
    };
    w.send(abort);
    for (name, c) in ["plant-proc", "ctrl-proc", "mixer-proc"].iter().zip(procs) {
        let (code, err) = wait_proc(c, Duration::from_secs(10));
        assert_eq!(code, Some(2), "{name}: {err}");
        assert!(err.contains("aborted"), "{name}: {err}");
        assert!(
            err.contains("carry another run's nonce"),
            "{name} did not mention the ignored commands: {err}"
        );
        assert!(
            !err.contains(&a) && !err.contains(&b),
            "{name} printed a nonce: {err}"
        );
    }
    assert!(!o.stderr.contains(&a) && !o.stderr.contains(&b));
    assert_gone(&pids, Duration::from_secs(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_nonce_file_is_read_and_must_be_private() {
    use std::os::unix::fs::PermissionsExt;
    let _g = serial();
    let dir = scratch("nonce-file");
    let d = dir.display().to_string();
    let cfg = config(&dir, "cfg.toml", "1");
    let prefix = format!("sec-file-{}", std::process::id());
    let file = dir.join("nonce");
    std::fs::write(
        &file,
        format!("{}\n", RunNonce::generate().unwrap().to_hex()),
    )
    .unwrap();
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o644)).unwrap();
    let f = file.display().to_string();
    let args = [
        "--prefix",
        &prefix,
        "--config",
        &cfg,
        "--out-dir",
        &d,
        "--start-timeout",
        "20",
    ];
    let env = [("QUADRIG_RUN_NONCE_FILE", f.as_str())];
    // Open to others: refused, naming the file and the fix.
    let (code, err) = wait_proc(
        start_proc("plant-proc", &args, &dir, &env),
        Duration::from_secs(10),
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("mode 0644") && err.contains("chmod 600"),
        "{err}"
    );
    // Mode 0600: the three processes and `rig run --external` share it and fly.
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let procs: Vec<Child> = ["plant-proc", "ctrl-proc", "mixer-proc"]
        .into_iter()
        .map(|name| start_proc(name, &args, &dir, &env))
        .collect();
    let pids: Vec<u32> = procs.iter().map(Child::id).collect();
    let o = wait_output(
        start_rig(
            &[
                "run",
                "--external",
                "--prefix",
                &prefix,
                "--duration",
                "1",
                "--mode",
                "lockstep",
                "--ready-timeout",
                "10",
                "--no-plots",
                "--json",
                "--out",
                &d,
                "--external-dir",
                &d,
            ],
            &dir,
            &env,
        ),
        T,
    );
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    assert_eq!(o.json()["complete"], true);
    for c in procs {
        let (code, err) = wait_proc(c, Duration::from_secs(10));
        assert_eq!(code, Some(0), "{err}");
    }
    assert_gone(&pids, Duration::from_secs(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_restarted_process_gets_its_publisher_back_after_kill_9() {
    let _g = serial();
    let dir = scratch("restart");
    let d = dir.display().to_string();
    let cfg = config(&dir, "cfg.toml", "1");
    let prefix = format!("sec-restart-{}", std::process::id());
    let args = [
        "--prefix",
        &prefix,
        "--config",
        &cfg,
        "--out-dir",
        &d,
        "--start-timeout",
        "20",
    ];
    let w = Watch::open(&prefix, false);
    let mut old = start_proc("plant-proc", &args, &dir, &[]);
    w.wait_state(&[old.id()], state::READY, Duration::from_secs(10));
    old.kill().expect("kill -9");
    let _ = old.wait();
    // Its publisher is still registered until its dead node is cleaned: the new process
    // cleans first, then opens the port.
    let new = start_proc("plant-proc", &args, &dir, &[]);
    w.wait_state(&[new.id()], state::READY, Duration::from_secs(10));
    let pid = new.id();
    let (code, err) = terminate(new);
    assert_eq!(code, Some(0), "{err}");
    assert_gone(&[pid], Duration::from_secs(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rig_clean_removes_a_killed_node_and_leaves_a_flight_alone() {
    let _g = serial();
    let dir = scratch("clean");
    let d = dir.display().to_string();
    // An iceoryx2 domain of this test's own (a project-local iceoryx2 config in the working
    // directory), so that nothing else on the machine cleans the dead node first.
    let domain = format!("qsec{}_", std::process::id());
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!("[global]\nprefix = \"{domain}\"\n"),
    )
    .unwrap();
    let cfg = config(&dir, "cfg.toml", "1");
    let clean = || {
        let o = wait_output(start_rig(&["clean", "--json"], &dir, &[]), T);
        assert_eq!(o.code, Some(0), "rig clean: {}\n{}", o.stderr, o.stdout);
        o.json()
    };
    let names = |v: &serde_json::Value, key: &str| -> Vec<String> {
        v[key]
            .as_array()
            .expect("array")
            .iter()
            .map(|n| n["name"].as_str().unwrap_or_default().to_string())
            .collect()
    };

    // A live flight in the domain.
    let live = start_rig(
        &[
            "run",
            "--duration",
            "8",
            "--probe-seconds",
            "0",
            "--no-plots",
            "--json",
            "--out",
            &d,
        ],
        &dir,
        &[],
    );
    let kids = wait_children(
        live.id(),
        &["plant-proc", "ctrl-proc", "mixer-proc"],
        Duration::from_secs(20),
    );
    // A process that opens a node and its ports (READY), then dies by kill -9.
    let victim_prefix = format!("sec-victim-{}", std::process::id());
    let watch = Watch::open_in(&victim_prefix, &dir.join("config/iceoryx2.toml"));
    let mut victim = start_proc(
        "plant-proc",
        &[
            "--prefix",
            &victim_prefix,
            "--config",
            &cfg,
            "--out-dir",
            &d,
            "--start-timeout",
            "20",
        ],
        &dir,
        &[],
    );
    let victim_name = format!("quadrig-plant-{}", victim.id());
    watch.wait_state(&[victim.id()], state::READY, Duration::from_secs(10));
    let v = clean();
    assert_eq!(v["dead_nodes_removed"], 0, "{v}");
    assert!(names(&v, "alive").contains(&victim_name), "{v}");
    victim.kill().expect("kill -9");
    let _ = victim.wait();

    let v = clean();
    assert_eq!(v["dead_nodes_removed"], 1, "{v}");
    assert_eq!(names(&v, "removed"), vec![victim_name.clone()], "{v}");
    assert_eq!(v["failed"].as_array().map(Vec::len), Some(0), "{v}");
    let live_nodes = names(&v, "alive");
    let mut want = vec![format!("quadrig-rig-{}", live.id())];
    for (role, p) in ["plant", "ctrl", "mixer"].iter().zip(&kids) {
        want.push(format!("quadrig-{role}-{p}"));
    }
    for n in &want {
        assert!(
            live_nodes.contains(n),
            "live node {n} not listed as alive: {v}"
        );
    }
    assert!(
        kids.iter().all(|p| alive(*p)),
        "the flight ended before rig clean ran: the test proves nothing"
    );
    // Nothing dead is left; the flight goes on to its end.
    assert_eq!(clean()["dead_nodes_removed"], 0);
    drop(watch);
    let o = wait_output(live, T);
    assert_eq!(o.code, Some(0), "live run: {}", o.stderr);
    let r = o.json();
    assert_eq!(r["complete"], true, "{r}");
    assert_gone(&kids, Duration::from_secs(2));
    let v = clean();
    assert_eq!(v["alive"].as_array().map(Vec::len), Some(0), "{v}");
    // Nothing of the domain is left in shared memory but iceoryx2's node counter.
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&domain))
                .collect()
        })
        .unwrap_or_default();
    for n in &left {
        assert!(n.ends_with(".global_mgmt"), "left in /dev/shm: {left:?}");
        let _ = std::fs::remove_file(Path::new("/dev/shm").join(n));
    }
    let _ = std::fs::remove_dir_all(&dir);
}
