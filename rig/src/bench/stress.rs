//! A background CPU load (`stress-ng`) started and stopped around one bench point.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Finds `stress-ng` on PATH (or in /usr/bin).
pub fn find() -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect())
        .unwrap_or_default();
    dirs.extend(["/usr/bin", "/usr/local/bin"].map(PathBuf::from));
    dirs.into_iter()
        .map(|d| d.join("stress-ng"))
        .find(|p| super::cyclictest::is_executable(p))
}

/// A running stress-ng (its own process group); stopped on drop.
pub struct Stress {
    child: Child,
    /// The command line, for the record.
    pub command_line: String,
}

/// The stress-ng arguments: `--cpu N --cpu-load L --timeout Ss --quiet`.
pub fn args(cpus: u32, load_pct: u32, timeout_s: u64) -> Vec<String> {
    vec![
        "--cpu".into(),
        cpus.to_string(),
        "--cpu-load".into(),
        load_pct.to_string(),
        "--timeout".into(),
        format!("{timeout_s}s"),
        "--quiet".into(),
    ]
}

impl Stress {
    /// Starts stress-ng (with a timeout of its own, so it never outlives the bench by
    /// much) and lets its workers spin up.
    pub fn start(exe: &Path, cpus: u32, load_pct: u32, timeout_s: u64) -> anyhow::Result<Stress> {
        let a = args(cpus, load_pct, timeout_s);
        let command_line = format!("{} {}", exe.display(), a.join(" "));
        let mut cmd = Command::new(exe);
        cmd.args(&a)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0);
        // SAFETY: the closure only calls async-signal-safe prctl(2).
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGTERM as libc::c_ulong,
                    0,
                    0,
                    0,
                );
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .map_err(|e| anyhow::anyhow!("cannot start {}: {e}", exe.display()))?;
        std::thread::sleep(Duration::from_millis(500));
        let mut s = Stress {
            child,
            command_line,
        };
        if let Ok(Some(st)) = s.child.try_wait() {
            anyhow::bail!("{} exited at once ({st})", s.command_line);
        }
        Ok(s)
    }

    fn signal_group(&self, sig: i32) {
        let pgid = self.child.id() as i32;
        if pgid > 0 {
            // SAFETY: kill(2) on the process group of our own child (its pid is its pgid).
            unsafe { libc::kill(-pgid, sig) };
        }
    }

    /// Stops stress-ng and its workers: SIGTERM, then SIGKILL after a grace period.
    pub fn stop(self) {
        drop(self);
    }

    fn stop_inner(&mut self) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            // The parent is gone; its workers, if any, still are in the group.
            self.signal_group(libc::SIGKILL);
            return;
        }
        self.signal_group(libc::SIGTERM);
        let end = Instant::now() + Duration::from_secs(3);
        while Instant::now() < end {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                self.signal_group(libc::SIGKILL);
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.signal_group(libc::SIGKILL);
        let _ = self.child.wait();
    }
}

impl Drop for Stress {
    fn drop(&mut self) {
        self.stop_inner();
    }
}
