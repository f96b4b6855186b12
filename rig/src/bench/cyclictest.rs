//! Running `cyclictest` (Debian's rt-tests) beside the rig and reading its histogram.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What one cyclictest run measured (latencies in microseconds, 1 us buckets).
#[derive(Debug, Clone, PartialEq)]
pub struct CtResult {
    /// Wake-ups measured (histogram plus overflows).
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest latency.
    pub max_us: f64,
    /// Wake-ups at least `late_us` late (the rig's slot; histogram overflows included).
    pub late: u64,
    /// Wake-ups beyond the histogram range (counted as late).
    pub overflows: u64,
    /// The distribution as (percentile 0..100, latency ns), for the plot.
    pub curve: Vec<(f64, f64)>,
}

/// How to run cyclictest.
#[derive(Debug, Clone)]
pub struct CtRun {
    /// The executable.
    pub exe: PathBuf,
    /// SCHED_FIFO priority, or None for SCHED_OTHER.
    pub prio: Option<u8>,
    /// Interval, us.
    pub interval_us: u64,
    /// A wake-up this late or later counts as late, us (the rig's slot, T/3).
    pub late_us: u64,
    /// Loops.
    pub loops: u64,
    /// Histogram range, us.
    pub max_us: u64,
    /// Pin the measuring thread to this CPU (`-a CPU`).
    pub cpu: Option<usize>,
}

impl CtRun {
    /// The command-line arguments.
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["-m".to_string()];
        if let Some(p) = self.prio {
            a.extend(["-p".into(), p.to_string()]);
        }
        if let Some(c) = self.cpu {
            a.extend(["-a".into(), c.to_string()]);
        }
        a.extend([
            "-i".into(),
            self.interval_us.to_string(),
            "-l".into(),
            self.loops.to_string(),
            "-q".into(),
            "-h".into(),
            self.max_us.to_string(),
        ]);
        a
    }

    /// The command line as text (for the record).
    pub fn command_line(&self) -> String {
        format!("{} {}", self.exe.display(), self.args().join(" "))
    }
}

/// Finds `cyclictest` on PATH (or in /usr/sbin, /usr/bin, where Debian puts it).
pub fn find() -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect())
        .unwrap_or_default();
    dirs.extend(["/usr/sbin", "/usr/bin", "/usr/local/bin"].map(PathBuf::from));
    dirs.into_iter()
        .map(|d| d.join("cyclictest"))
        .find(|p| is_executable(p))
}

/// Whether `p` is an executable regular file.
pub fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// Runs cyclictest to completion (killing it after `timeout`, or when `stop()` says so)
/// and parses its output. The error is a one-line reason for the table.
pub fn run(r: &CtRun, timeout: Duration, stop: impl Fn() -> bool) -> Result<CtResult, String> {
    let mut cmd = Command::new(&r.exe);
    cmd.args(r.args())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: the closure only calls async-signal-safe prctl(2); PDEATHSIG stops cyclictest
    // with the launcher.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGKILL as libc::c_ulong,
                0,
                0,
                0,
            );
            Ok(())
        });
    }
    // The rig's SCHED_OTHER processes run with a 1 ns timer slack; give cyclictest the same
    // (SCHED_FIFO ignores it). Its threads take the slack their creator was forked with (it
    // resets to that "default" value), so set it on this thread around the spawn.
    // SAFETY: prctl with integer arguments, on the calling thread only.
    let old_slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    // SAFETY: as above.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    let spawned = cmd.spawn();
    if old_slack > 0 {
        // SAFETY: as above.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, old_slack as libc::c_ulong, 0, 0, 0) };
    }
    let mut child = spawned.map_err(|e| format!("cannot start {}: {e}", r.exe.display()))?;
    let mut out = child.stdout.take().ok_or("cyclictest: no stdout pipe")?;
    let mut err = child.stderr.take().ok_or("cyclictest: no stderr pipe")?;
    // Read both pipes while it runs: the histogram is larger than a pipe buffer.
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
    let mut killed = None;
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break Some(st),
            Ok(None) => {}
            Err(e) => {
                killed = Some(format!("waiting for cyclictest: {e}"));
                break None;
            }
        }
        if start.elapsed() > timeout || stop() {
            killed = Some(if stop() {
                "cyclictest interrupted".to_string()
            } else {
                format!("cyclictest did not finish within {} s", timeout.as_secs())
            });
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stdout = t_out.join().unwrap_or_default();
    let stderr = t_err.join().unwrap_or_default();
    if let Some(k) = killed {
        return Err(k);
    }
    if let Some(st) = status {
        if !st.success() {
            let last = stderr
                .lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("")
                .trim();
            return Err(format!(
                "cyclictest failed ({st}){}",
                if last.is_empty() {
                    String::new()
                } else {
                    format!(": {last}")
                }
            ));
        }
    }
    parse(&stdout, r.late_us)
}

fn hash_field(line: &str, key: &str) -> Option<Vec<u64>> {
    let rest = line.strip_prefix('#')?.trim_start().strip_prefix(key)?;
    rest.split_whitespace().map(|w| w.parse().ok()).collect()
}

/// Parses the output of `cyclictest -q -h MAXUS` (one or more threads; columns summed).
/// Latencies of at least `late_us` count as late.
pub fn parse(text: &str, late_us: u64) -> Result<CtResult, String> {
    let mut buckets: Vec<(u64, u64)> = Vec::new();
    let mut max = None;
    let mut overflows = None;
    let mut seen_hist = false;
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with("# Histogram") && !line.contains("Overflow") {
            seen_hist = true;
            continue;
        }
        if let Some(v) = hash_field(line, "Max Latencies:") {
            max = v.into_iter().max();
            continue;
        }
        if let Some(v) = hash_field(line, "Histogram Overflows:") {
            overflows = Some(v.into_iter().sum::<u64>());
            continue;
        }
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        let mut it = line.split_whitespace();
        let (Some(b), rest) = (it.next().and_then(|w| w.parse::<u64>().ok()), it) else {
            continue;
        };
        let counts: Option<Vec<u64>> = rest.map(|w| w.parse().ok()).collect();
        match counts {
            Some(c) if !c.is_empty() => buckets.push((b, c.iter().sum())),
            _ => {}
        }
    }
    if !seen_hist || buckets.is_empty() {
        return Err("cyclictest output has no histogram (unparseable)".into());
    }
    let max = max.ok_or("cyclictest output has no `# Max Latencies` line (unparseable)")?;
    let overflows = overflows.unwrap_or(0);
    buckets.sort_unstable();
    let in_hist: u64 = buckets.iter().map(|b| b.1).sum();
    let count = in_hist + overflows;
    if count == 0 {
        return Err("cyclictest measured no wake-ups".into());
    }
    let q = |p: f64| -> f64 {
        let need = ((p * count as f64).ceil() as u64).max(1);
        let mut cum = 0;
        for &(b, c) in &buckets {
            cum += c;
            if cum >= need {
                return b as f64;
            }
        }
        max as f64 // in the overflow: above the histogram range
    };
    let late = buckets
        .iter()
        .filter(|b| b.0 >= late_us)
        .map(|b| b.1)
        .sum::<u64>()
        + overflows;
    let mut curve = Vec::new();
    let mut cum = 0;
    for &(b, c) in &buckets {
        if c == 0 {
            continue;
        }
        cum += c;
        curve.push((100.0 * cum as f64 / count as f64, b as f64 * 1000.0));
    }
    curve.push((100.0, max as f64 * 1000.0));
    Ok(CtResult {
        count,
        p50_us: q(0.50),
        p90_us: q(0.90),
        p99_us: q(0.99),
        p999_us: q(0.999),
        max_us: max as f64,
        late,
        overflows,
        curve,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000000 000000\n000001 000010\n000002 000080\n000003 000005\n000004 000002\n000005 000001\n# Total: 000000098\n# Min Latencies: 00001\n# Avg Latencies: 00002\n# Max Latencies: 00731\n# Histogram Overflows: 00002\n# Histogram Overflow at cycle number:\n# Thread 0: 00012 00013\n";

    #[test]
    fn parses_a_histogram() {
        let r = parse(SAMPLE, 5).unwrap();
        assert_eq!(r.count, 100);
        assert_eq!(r.p50_us, 2.0);
        assert_eq!(r.p90_us, 2.0);
        assert_eq!(r.p99_us, 731.0); // in the overflow
        assert_eq!(r.max_us, 731.0);
        assert_eq!(r.overflows, 2);
        assert_eq!(r.late, 3); // bucket 5 plus two overflows
        assert_eq!(r.curve.last(), Some(&(100.0, 731_000.0)));
        let r = parse(SAMPLE, 3).unwrap();
        assert_eq!(r.late, 10);
    }

    #[test]
    fn refuses_garbage() {
        assert!(parse("", 1000).is_err());
        assert!(parse("hello\nworld\n", 1000).is_err());
        assert!(parse("# Histogram\n000001 000001\n", 1000).is_err()); // no max line
        assert!(parse("# Histogram\n000001 000000\n# Max Latencies: 00001\n", 1000).is_err());
    }

    #[test]
    fn sums_threads() {
        let t = "# Histogram\n000001 000001 000003\n000002 000000 000004\n# Max Latencies: 00002 00002\n# Histogram Overflows: 00000 00000\n";
        let r = parse(t, 1000).unwrap();
        assert_eq!(r.count, 8);
        assert_eq!(r.p50_us, 1.0);
        assert_eq!(r.p90_us, 2.0);
        assert_eq!(r.late, 0);
    }

    #[test]
    fn command_line() {
        let r = CtRun {
            exe: "cyclictest".into(),
            prio: Some(80),
            interval_us: 1000,
            late_us: 333,
            loops: 5000,
            max_us: 10000,
            cpu: None,
        };
        assert_eq!(
            r.command_line(),
            "cyclictest -m -p 80 -i 1000 -l 5000 -q -h 10000"
        );
        let r = CtRun { prio: None, ..r };
        assert_eq!(r.args().join(" "), "-m -i 1000 -l 5000 -q -h 10000");
    }
}
