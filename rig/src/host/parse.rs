//! Pure parsers of what the kernel shows in /proc and /sys (and of `uname -v`): CPU lists,
//! the kernel command line, RT throttling, governors, the preemption model, capabilities
//! and CPU flags. Each takes the file's text and never reads a file itself.

/// Parses a kernel CPU list (`0-3,5,8-9`); `None` when it is not one. Empty (or
/// `(null)`, what some kernels print for an unset nohz_full) is the empty list.
pub fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let s = s.trim();
    if s.is_empty() || s == "(null)" {
        return Some(Vec::new());
    }
    let mut out = Vec::new();
    for part in s.split(',') {
        let part = part.trim();
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if b < a || b - a > 65_536 {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    out.sort_unstable();
    out.dedup();
    Some(out)
}

/// Formats CPUs as a kernel CPU list (`0-3,5`); `none` when empty.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut v = cpus.to_vec();
    v.sort_unstable();
    v.dedup();
    let mut out = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if j == i {
            v[i].to_string()
        } else {
            format!("{}-{}", v[i], v[j])
        });
        i = j + 1;
    }
    if out.is_empty() {
        "none".into()
    } else {
        out.join(",")
    }
}

/// The kernel's own part of a command line: everything before a lone `--` (what follows
/// goes to init).
fn kernel_args(cmdline: &str) -> impl Iterator<Item = &str> {
    cmdline.split_whitespace().take_while(|w| *w != "--")
}

/// The value of `key=value` on a kernel command line (the last one wins, as in the kernel).
pub fn cmdline_value<'a>(cmdline: &'a str, key: &str) -> Option<&'a str> {
    kernel_args(cmdline)
        .filter_map(|w| w.split_once('='))
        .filter(|(k, _)| *k == key)
        .map(|(_, v)| v)
        .last()
}

/// Whether a bare flag (no `=`) or `key=...` is on a kernel command line.
pub fn cmdline_has(cmdline: &str, key: &str) -> bool {
    kernel_args(cmdline).any(|w| w == key || w.split_once('=').is_some_and(|(k, _)| k == key))
}

/// RT throttling as read from `sched_rt_runtime_us` and `sched_rt_period_us`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtThrottle {
    /// `sched_rt_runtime_us` = -1: real-time tasks may take the whole CPU.
    Off,
    /// Real-time tasks may take `runtime_us` of every `period_us`.
    Limited {
        /// Runtime, us.
        runtime_us: u64,
        /// Period, us.
        period_us: u64,
    },
}

/// Parses the two RT throttling files; `None` when either is unreadable or malformed.
pub fn parse_rt_throttle(runtime: &str, period: &str) -> Option<RtThrottle> {
    let rt: i64 = runtime.trim().parse().ok()?;
    let p: u64 = period.trim().parse().ok()?;
    if rt < 0 {
        return Some(RtThrottle::Off);
    }
    if p == 0 {
        return None;
    }
    Some(RtThrottle::Limited {
        runtime_us: rt as u64,
        period_us: p,
    })
}

/// Groups per-CPU governors: `performance on 0-3; powersave on 4-7`, and whether every CPU
/// runs `performance`.
pub fn summarize_governors(per_cpu: &[(usize, String)]) -> (String, bool) {
    let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
    for (cpu, g) in per_cpu {
        match groups.iter_mut().find(|(n, _)| n == g) {
            Some((_, v)) => v.push(*cpu),
            None => groups.push((g.clone(), vec![*cpu])),
        }
    }
    let all_perf = !per_cpu.is_empty() && per_cpu.iter().all(|(_, g)| g == "performance");
    let text = groups
        .iter()
        .map(|(g, v)| format!("{g} on CPU {}", format_cpu_list(v)))
        .collect::<Vec<_>>()
        .join("; ");
    (text, all_perf)
}

/// The selected mode in `/sys/kernel/debug/sched/preempt` (`none voluntary (full) lazy`).
pub fn parse_preempt_debugfs(s: &str) -> Option<String> {
    s.split_whitespace()
        .find(|w| w.starts_with('(') && w.ends_with(')') && w.len() > 2)
        .map(|w| w[1..w.len() - 1].to_string())
}

/// The preemption words of `uname -v` (`PREEMPT_RT`, `PREEMPT_DYNAMIC`, `PREEMPT`, ...).
pub fn preempt_words(uname_version: &str) -> Vec<String> {
    uname_version
        .split_whitespace()
        .filter(|w| w.starts_with("PREEMPT"))
        .map(str::to_string)
        .collect()
}

/// `CapEff` of `/proc/<pid>/status`.
pub fn parse_cap_eff(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
}

/// Bit of CAP_IPC_LOCK in a capability mask.
pub const CAP_IPC_LOCK: u32 = 14;

/// Bit of CAP_SYS_NICE in a capability mask.
pub const CAP_SYS_NICE: u32 = 23;

/// Whether `/proc/cpuinfo` lists `flag` among a CPU's flags.
pub fn cpuinfo_has_flag(cpuinfo: &str, flag: &str) -> bool {
    cpuinfo
        .lines()
        .filter(|l| l.starts_with("flags"))
        .filter_map(|l| l.split_once(':'))
        .any(|(_, v)| v.split_whitespace().any(|f| f == flag))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_and_format() {
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("\n"), Some(vec![]));
        assert_eq!(parse_cpu_list("(null)\n"), Some(vec![]));
        assert_eq!(parse_cpu_list("3"), Some(vec![3]));
        assert_eq!(
            parse_cpu_list("0-3,5,8-9\n"),
            Some(vec![0, 1, 2, 3, 5, 8, 9])
        );
        assert_eq!(parse_cpu_list("2,1,2"), Some(vec![1, 2]));
        assert_eq!(parse_cpu_list("x"), None);
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 5, 8, 9]), "0-3,5,8-9");
        assert_eq!(format_cpu_list(&[1]), "1");
        assert_eq!(format_cpu_list(&[]), "none");
    }

    const CMDLINE: &str = "BOOT_IMAGE=/vmlinuz root=/dev/sda1 ro quiet isolcpus=2,3 nohz_full=2-3 \
        intel_idle.max_cstate=1 idle=poll preempt=full mitigations=off -- --init-flag idle=halt";

    #[test]
    fn cmdline_flags_stop_at_the_init_separator() {
        assert_eq!(cmdline_value(CMDLINE, "nohz_full"), Some("2-3"));
        assert_eq!(cmdline_value(CMDLINE, "intel_idle.max_cstate"), Some("1"));
        assert_eq!(
            cmdline_value(CMDLINE, "idle"),
            Some("poll"),
            "init's idle=halt is not the kernel's"
        );
        assert_eq!(cmdline_value(CMDLINE, "preempt"), Some("full"));
        assert_eq!(cmdline_value(CMDLINE, "processor.max_cstate"), None);
        assert!(cmdline_has(CMDLINE, "quiet"));
        assert!(cmdline_has(CMDLINE, "isolcpus"));
        assert!(!cmdline_has(CMDLINE, "--init-flag"));
        assert_eq!(cmdline_value("a=1 a=2", "a"), Some("2"));
    }

    #[test]
    fn rt_throttling_parses() {
        assert_eq!(
            parse_rt_throttle("-1\n", "1000000\n"),
            Some(RtThrottle::Off)
        );
        assert_eq!(
            parse_rt_throttle("950000\n", "1000000\n"),
            Some(RtThrottle::Limited {
                runtime_us: 950_000,
                period_us: 1_000_000
            })
        );
        assert_eq!(parse_rt_throttle("x", "1000000"), None);
        assert_eq!(parse_rt_throttle("950000", "0"), None);
    }

    #[test]
    fn governors_group_by_name() {
        let g = |v: &[(usize, &str)]| {
            summarize_governors(
                &v.iter()
                    .map(|(c, s)| (*c, s.to_string()))
                    .collect::<Vec<_>>(),
            )
        };
        assert_eq!(
            g(&[(0, "performance"), (1, "performance")]),
            ("performance on CPU 0-1".to_string(), true)
        );
        assert_eq!(
            g(&[
                (0, "powersave"),
                (1, "performance"),
                (2, "powersave"),
                (3, "powersave")
            ]),
            (
                "powersave on CPU 0,2-3; performance on CPU 1".to_string(),
                false
            )
        );
        assert_eq!(g(&[]), (String::new(), false));
    }

    #[test]
    fn preemption_model_parses() {
        assert_eq!(
            parse_preempt_debugfs("none voluntary (full) lazy\n"),
            Some("full".into())
        );
        assert_eq!(
            parse_preempt_debugfs("(none) voluntary full\n"),
            Some("none".into())
        );
        assert_eq!(parse_preempt_debugfs("none voluntary full"), None);
        assert_eq!(
            preempt_words("#1 SMP PREEMPT_DYNAMIC @0"),
            vec!["PREEMPT_DYNAMIC"]
        );
        assert_eq!(
            preempt_words("#1 SMP PREEMPT_RT Thu Jan 1"),
            vec!["PREEMPT_RT"]
        );
        assert!(preempt_words("#1 SMP Thu Jan 1").is_empty());
    }

    #[test]
    fn capabilities_and_cpu_flags_parse() {
        let status = "Name:\trig\nCapInh:\t0000000000000000\nCapEff:\t000001fffeffffff\n";
        let c = parse_cap_eff(status).unwrap();
        assert!(c & (1 << CAP_SYS_NICE) != 0);
        assert!(c & (1 << CAP_IPC_LOCK) != 0);
        assert_eq!(parse_cap_eff("CapEff:\t0000000000000000\n"), Some(0));
        assert_eq!(parse_cap_eff("Name: x\n"), None);
        let cpuinfo =
            "processor\t: 0\nflags\t\t: fpu vme tsc hypervisor lahf_lm\n\nprocessor\t: 1\n";
        assert!(cpuinfo_has_flag(cpuinfo, "hypervisor"));
        assert!(!cpuinfo_has_flag(cpuinfo, "hyper"));
        assert!(!cpuinfo_has_flag("flags : fpu\n", "hypervisor"));
    }
}
