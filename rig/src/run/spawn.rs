//! Starting the rig's processes: where their binaries are, the command line of each role,
//! one process group for the run, the run's nonce in their environment, and [`Proc`], the
//! launcher's view of one process (a child, or with `--external` a hand-started one).

use anyhow::{bail, Context};
use quadrig_runtime::clock::{now_ns, sleep_for};
use quadrig_runtime::handshake::Status;
use quadrig_runtime::nonce::{self, RunNonce};
use quadrig_runtime::Role;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};

/// plant-proc, ctrl-proc and mixer-proc in `bin_dir` (default: next to this executable),
/// in [`Role::ALL`] order; an error naming the ones not there.
pub(super) fn find_binaries(bin_dir: Option<&Path>) -> anyhow::Result<[PathBuf; 3]> {
    let dir = match bin_dir {
        Some(d) => d.to_path_buf(),
        None => std::env::current_exe()
            .context("locating the rig executable")?
            .parent()
            .context("the rig executable has no parent directory")?
            .to_path_buf(),
    };
    let mut out: [PathBuf; 3] = Default::default();
    let mut missing = Vec::new();
    for (i, r) in Role::ALL.iter().enumerate() {
        let p = dir.join(r.binary());
        if !p.is_file() {
            missing.push(r.binary());
        }
        out[i] = p;
    }
    if !missing.is_empty() {
        bail!(
            "{} not found in {} (build them with `cargo build --release --workspace --bins`, or point --bin-dir at them)",
            missing.join(", "),
            dir.display()
        );
    }
    Ok(out)
}

/// What the launcher passes each process it starts, in [`Role::ALL`] order where it
/// differs by process.
#[derive(Debug, Clone, Default)]
pub(super) struct ProcArgs {
    /// The run's iceoryx2 service prefix.
    pub prefix: String,
    /// The resolved configuration file.
    pub config: PathBuf,
    /// The run directory, where each process writes its outputs.
    pub out_dir: PathBuf,
    /// SCHED_FIFO (else SCHED_OTHER).
    pub fifo: bool,
    /// Priorities (None: the process's default).
    pub prio: [Option<u8>; 3],
    /// CPUs to pin to (None: unpinned).
    pub cpus: [Option<usize>; 3],
    /// The plant's backend (`sim` or a bridge).
    pub backend: String,
    /// The bridge's far end.
    pub peer: Option<String>,
    /// The bridge's link timeout, ms.
    pub link_timeout_ms: Option<f64>,
    /// The bridge's step timeout, ms.
    pub step_timeout_ms: Option<f64>,
    /// The bridge's authentication (None: the backend's default).
    pub link_auth: Option<quadrig_bridge::LinkAuth>,
    /// The link key's file (else the plant reads the key from its environment).
    pub link_key_file: Option<PathBuf>,
    /// The bridge flies a far end whose round trip does not fit the plant's slot.
    pub accept_stale_steps: bool,
    /// The far end's command wait, ms.
    pub peer_wait_ms: Option<f64>,
    /// Diagnostic: the process that sleeps `.1` us in every `.2`-th cycle.
    pub inject: Option<(Role, u64, u64)>,
    /// Diagnostic: the process that exits after `.1` cycles.
    pub exit_after: Option<(Role, u64)>,
}

impl ProcArgs {
    /// The command line of process `i` (of role `Role::ALL[i]`).
    pub fn of(&self, i: usize) -> Vec<String> {
        let role = Role::ALL[i];
        let mut args: Vec<String> = vec![
            "--prefix".into(),
            self.prefix.clone(),
            "--config".into(),
            self.config.display().to_string(),
            "--out-dir".into(),
            self.out_dir.display().to_string(),
            "--sched".into(),
            if self.fifo { "fifo" } else { "other" }.into(),
            "--input-timeout".into(),
            // Behind a bridge the first state may take the plant's connect timeout (30 s).
            if self.backend == "sim" { "5" } else { "35" }.into(),
        ];
        if let Some(pr) = self.prio[i] {
            args.extend(["--prio".into(), pr.to_string()]);
        }
        if role == Role::Plant {
            args.extend(["--backend".into(), self.backend.clone()]);
            if let Some(p) = &self.peer {
                args.extend(["--peer".into(), p.clone()]);
            }
            if let Some(t) = self.link_timeout_ms {
                args.extend(["--link-timeout-ms".into(), t.to_string()]);
            }
            if let Some(t) = self.step_timeout_ms {
                args.extend(["--step-timeout-ms".into(), t.to_string()]);
            }
            if let Some(a) = self.link_auth {
                args.extend(["--link-auth".into(), a.as_str().into()]);
            }
            if let Some(f) = &self.link_key_file {
                args.extend(["--link-key-file".into(), f.display().to_string()]);
            }
            if self.accept_stale_steps {
                args.push("--accept-stale-steps".into());
            }
            if let Some(t) = self.peer_wait_ms {
                args.extend(["--peer-wait-ms".into(), t.to_string()]);
            }
        }
        if let Some(c) = self.cpus[i] {
            args.extend(["--cpu".into(), c.to_string()]);
        }
        if let Some((r, d, k)) = self.inject {
            if r == role {
                args.extend([
                    "--inject-delay-us".into(),
                    d.to_string(),
                    "--inject-every".into(),
                    k.to_string(),
                ]);
            }
        }
        if let Some((r, n)) = self.exit_after {
            if r == role {
                args.extend(["--exit-after".into(), n.to_string()]);
            }
        }
        args
    }
}

/// A process of the run: a child, or (with --external) a hand-started one.
pub(super) struct Proc {
    pub role: Role,
    pub child: Option<Child>,
    pub pid: u32,
    /// The furthest handshake state it reported ([`quadrig_runtime::handshake::state`]).
    pub state: u32,
    /// Its newest status.
    pub status: Option<Status>,
    pub exit: Option<std::process::ExitStatus>,
    /// When the launcher last received a status from it, CLOCK_MONOTONIC ns.
    pub last_heard: u64,
    /// The binary and arguments it was started with (for a restart).
    pub cmdline: Option<(PathBuf, Vec<String>)>,
    /// Restarts so far.
    pub restarts: u32,
    /// Lost for good (died or hung, not restarted): its failsafe holds.
    pub lost: bool,
    /// Restarted and not armed yet: since when, ns.
    pub rejoining: Option<u64>,
    /// Its cycle loop is over and it is writing its outputs (not judged for hangs).
    pub writing: bool,
    /// A hand-started process (no `child`): a pidfd of it, opened at its first status, by
    /// which it is signalled and watched (never by its pid, which the kernel may reuse).
    pub pidfd: Option<std::os::fd::OwnedFd>,
}

impl Proc {
    /// The three processes of a run, none started yet, in [`Role::ALL`] order.
    pub fn all() -> Vec<Proc> {
        Role::ALL.iter().map(|r| Proc::new(*r)).collect()
    }

    /// The process's program name (its binary's file name: the role's own, or a
    /// controller of the user's own started with --ctrl-bin), with its pid once it has one.
    pub fn label(&self) -> String {
        let name = self
            .cmdline
            .as_ref()
            .and_then(|(bin, _)| bin.file_name())
            .map_or_else(|| self.role.binary().into(), |n| n.to_string_lossy());
        if self.pid != 0 {
            format!("{name} (pid {})", self.pid)
        } else {
            name.into_owned()
        }
    }

    pub fn new(role: Role) -> Self {
        Proc {
            role,
            child: None,
            pid: 0,
            state: 0,
            status: None,
            exit: None,
            last_heard: 0,
            cmdline: None,
            restarts: 0,
            lost: false,
            rejoining: None,
            writing: false,
            pidfd: None,
        }
    }

    /// Holds the hand-started process `pid` by a pidfd (none if it is gone already, or the
    /// kernel has no pidfd_open: then it is neither signalled nor watched).
    pub fn hold(&mut self, pid: u32) {
        use std::os::fd::FromRawFd;
        // SAFETY: pidfd_open(2) takes a pid and flags and returns a new fd or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        self.pidfd = (fd >= 0).then(|| {
            // SAFETY: a fresh fd that nothing else owns.
            unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as i32) }
        });
    }

    /// Sends `sig` to the process: to our own child by its pid (it is not reaped until we
    /// wait for it, so the pid cannot be reused), to a hand-started one through its pidfd.
    pub fn signal(&self, sig: i32) {
        use std::os::fd::AsRawFd;
        if self.exit.is_some() {
            return;
        }
        if self.child.is_some() && self.pid != 0 {
            // SAFETY: plain kill(2) on our own, unreaped child.
            unsafe { libc::kill(self.pid as i32, sig) };
        } else if let Some(fd) = &self.pidfd {
            // SAFETY: pidfd_send_signal(2) on a pidfd we own; no siginfo, no flags.
            unsafe {
                libc::syscall(
                    libc::SYS_pidfd_send_signal,
                    fd.as_raw_fd(),
                    sig,
                    std::ptr::null::<libc::siginfo_t>(),
                    0,
                )
            };
        }
    }

    /// Kills a hung process (`SIGKILL`, which a stopped process cannot ignore either) and
    /// reaps it within a second.
    pub fn kill_hung(&mut self) {
        self.signal(libc::SIGKILL);
        let until = now_ns() + 1_000_000_000;
        while !self.gone() && now_ns() < until {
            sleep_for(2_000_000);
        }
    }

    /// Polls for exit; returns true if the process is gone.
    pub fn gone(&mut self) -> bool {
        if self.exit.is_some() {
            return true;
        }
        match &mut self.child {
            Some(c) => match c.try_wait() {
                Ok(Some(st)) => {
                    self.exit = Some(st);
                    true
                }
                _ => false,
            },
            // A hand-started process: its pidfd turns readable when it exits.
            None => self.pidfd.as_ref().is_some_and(|fd| {
                use std::os::fd::AsRawFd;
                let mut p = libc::pollfd {
                    fd: fd.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one pollfd we own, no wait.
                (unsafe { libc::poll(&mut p, 1, 0) }) == 1
            }),
        }
    }
}

/// `exit status 3`, `signal 9`.
pub(super) fn describe_exit(st: &std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (_, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

/// The run's children: one process group (the first child's), each started with the
/// run's nonce in its environment and killed if the launcher dies.
pub(super) struct Group {
    pgid: i32,
    nonce: RunNonce,
}

impl Group {
    /// No child yet; `nonce` goes to every child.
    pub fn new(nonce: RunNonce) -> Self {
        Group { pgid: 0, nonce }
    }

    /// Starts the three binaries `bins` (in [`Role::ALL`] order, as `procs`) with their
    /// command lines from `args`; stops at the first that cannot start (its error).
    pub fn start_all(
        &mut self,
        procs: &mut [Proc],
        bins: &[PathBuf; 3],
        args: &ProcArgs,
    ) -> anyhow::Result<()> {
        for (i, p) in procs.iter_mut().enumerate() {
            let args = args.of(i);
            let c = self.spawn(&bins[i], &args)?;
            p.pid = c.id();
            if self.pgid == 0 {
                self.pgid = c.id() as i32;
            }
            p.child = Some(c);
            p.cmdline = Some((bins[i].clone(), args));
        }
        Ok(())
    }

    /// Starts a lost process again with the binary and arguments it had, as a fresh
    /// process of the handshake.
    pub fn respawn(&self, p: &mut Proc) -> anyhow::Result<()> {
        let (bin, args) = p.cmdline.clone().context("no command line to restart")?;
        let c = self.spawn(&bin, &args)?;
        p.pid = c.id();
        p.child = Some(c);
        p.state = 0;
        p.writing = false;
        p.status = None;
        p.exit = None;
        p.last_heard = now_ns();
        Ok(())
    }

    fn spawn(&self, bin: &Path, args: &[String]) -> anyhow::Result<Child> {
        let mut cmd = std::process::Command::new(bin);
        // The nonce goes in the environment (readable by the same user and root only),
        // never on the command line (readable by every local user).
        cmd.args(args)
            .env(nonce::ENV, self.nonce.to_hex())
            .env_remove(nonce::ENV_FILE)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .process_group(self.pgid);
        // SAFETY: the closure only calls async-signal-safe functions (prctl, getppid, _exit).
        unsafe {
            let parent = libc::getpid();
            cmd.pre_exec(move || {
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                ) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher may have died between fork and prctl.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        cmd.spawn()
            .with_context(|| format!("starting {}", bin.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> ProcArgs {
        ProcArgs {
            prefix: "r1-ab".into(),
            config: "runs/x/config.toml".into(),
            out_dir: "runs/x".into(),
            fifo: true,
            prio: [Some(80), None, Some(78)],
            cpus: [Some(1), Some(1), None],
            backend: "native".into(),
            peer: Some("127.0.0.1:9100".into()),
            link_timeout_ms: Some(250.0),
            step_timeout_ms: None,
            link_auth: None,
            link_key_file: None,
            accept_stale_steps: false,
            peer_wait_ms: None,
            inject: Some((Role::Ctrl, 500, 7)),
            exit_after: Some((Role::Mixer, 300)),
        }
    }

    #[test]
    fn each_process_gets_its_own_command_line() {
        let a = args();
        // Behind a bridge the input timeout covers the plant's wait for the first state.
        let common = "--prefix r1-ab --config runs/x/config.toml --out-dir runs/x --sched fifo --input-timeout 35";
        assert_eq!(
            a.of(0).join(" "),
            format!("{common} --prio 80 --backend native --peer 127.0.0.1:9100 --link-timeout-ms 250 --cpu 1")
        );
        assert_eq!(
            a.of(1).join(" "),
            format!("{common} --cpu 1 --inject-delay-us 500 --inject-every 7")
        );
        assert_eq!(
            a.of(2).join(" "),
            format!("{common} --prio 78 --exit-after 300")
        );
        let other = ProcArgs {
            fifo: false,
            ..ProcArgs::default()
        };
        assert!(other.of(1).join(" ").contains("--sched other"));
    }

    #[test]
    fn missing_binaries_are_named() {
        let d = super::super::fixture::TempDir::new("binaries");
        std::fs::write(d.path().join("ctrl-proc"), "").unwrap();
        let e = find_binaries(Some(d.path())).unwrap_err().to_string();
        assert!(e.starts_with("plant-proc, mixer-proc not found in "), "{e}");
        std::fs::write(d.path().join("plant-proc"), "").unwrap();
        std::fs::write(d.path().join("mixer-proc"), "").unwrap();
        let b = find_binaries(Some(d.path())).unwrap();
        assert_eq!(b[1], d.path().join("ctrl-proc"));
    }

    #[test]
    fn a_hand_started_process_is_signalled_by_its_pidfd_and_a_dead_pid_never() {
        let mut c = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = c.id();
        // As `--external` holds it: not our child, known by its status's pid.
        let mut p = Proc::new(Role::Ctrl);
        p.pid = pid;
        p.hold(pid);
        assert!(p.pidfd.is_some());
        assert!(!p.gone());
        p.signal(libc::SIGKILL);
        let until = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while !p.gone() {
            assert!(std::time::Instant::now() < until, "still alive");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        c.wait().unwrap();
        // Reaped: the pid may belong to anyone now. A process held after that has no pidfd
        // and is never signalled.
        let mut late = Proc::new(Role::Mixer);
        late.pid = pid;
        late.hold(pid);
        assert!(late.pidfd.is_none());
        late.signal(libc::SIGKILL);
    }
}
