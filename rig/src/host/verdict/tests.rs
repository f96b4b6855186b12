//! The verdicts on facts built here: a tuned bare-metal host, an untuned VM, a host where
//! nothing can be read, and the cases between.

use super::*;
use crate::host::facts::{Cpus, Kernel, Platform, Power, Scheduling};
use quadrig_runtime::timing::Summary;

/// The findings in order (`rig doctor` adds the probe's last).
const NAMES: [&str; 15] = [
    "scheduler",
    "sched_fifo",
    "rlimit_rtprio",
    "privilege",
    "rlimit_memlock",
    "rt_throttling",
    "isolated_cpus",
    "nohz_full",
    "cpufreq_governor",
    "cpuidle",
    "preemption",
    "virtualization",
    "clocksource",
    "cpus_allowed",
    "rig_cpu",
];

fn state(name: &str, latency_us: u64) -> IdleState {
    IdleState {
        name: name.into(),
        latency_us: Some(latency_us),
        disabled: false,
    }
}

/// A bare-metal host set up for real time: root, an isolated nohz_full CPU 3 for the rig,
/// the performance governor, idle=poll, PREEMPT_RT.
fn tuned() -> HostFacts {
    HostFacts {
        scheduling: Scheduling {
            policy: "SCHED_OTHER".into(),
            priority: 0,
            fifo: FifoGrant::At80,
            rtprio: Some((95, 95)),
            memlock: Some((libc::RLIM_INFINITY, libc::RLIM_INFINITY)),
            euid: 0,
            cap_eff: Some(0x1ff_ffff_ffff),
        },
        kernel: Kernel {
            cmdline: Some("root=/dev/sda1 isolcpus=3 nohz_full=3 idle=poll".into()),
            rt_throttle: Some(Some(RtThrottle::Off)),
            realtime: Some("1".into()),
            uname_version: Some("#1 SMP PREEMPT_RT".into()),
            preempt_debugfs: None,
            clocksource: Some("tsc".into()),
        },
        cpus: Cpus {
            allowed: vec![0, 1, 2, 3],
            online: Some(vec![0, 1, 2, 3]),
            rig_cpu: Some(3),
            isolated: Some(vec![3]),
            nohz_full: Some(Some(vec![3])),
        },
        power: Power {
            governors: (0..4).map(|c| (c, "performance".to_string())).collect(),
            cpuidle_driver: Some("none".into()),
            idle_cpu: 3,
            idle_states: vec![state("POLL", 0)],
        },
        platform: Platform {
            hypervisor_flag: Some(false),
            cpuid_vendor: None,
            dmi_vendor: Some("Dell Inc.".into()),
            dmi_product: Some("PowerEdge R650".into()),
            hypervisor_type: None,
        },
    }
}

/// A user's VM with none of it: no privilege, shared CPUs, deep idle states.
fn untuned_vm() -> HostFacts {
    HostFacts {
        scheduling: Scheduling {
            policy: "SCHED_OTHER".into(),
            priority: 0,
            fifo: FifoGrant::Refused {
                refused_1: "Operation not permitted (os error 1)".into(),
            },
            rtprio: Some((0, 0)),
            memlock: Some((8 << 20, 8 << 20)),
            euid: 1000,
            cap_eff: Some(0),
        },
        kernel: Kernel {
            cmdline: Some("root=/dev/vda1 isolcpus=2".into()),
            rt_throttle: Some(Some(RtThrottle::Limited {
                runtime_us: 950_000,
                period_us: 1_000_000,
            })),
            realtime: None,
            uname_version: Some("#1 SMP PREEMPT_DYNAMIC".into()),
            preempt_debugfs: Some("voluntary".into()),
            clocksource: Some("hpet".into()),
        },
        cpus: Cpus {
            allowed: vec![3],
            online: Some(vec![0, 1, 2, 3]),
            rig_cpu: Some(3),
            isolated: Some(vec![2]),
            nohz_full: Some(Some(vec![])),
        },
        power: Power {
            governors: vec![(0, "powersave".into()), (1, "performance".into())],
            cpuidle_driver: Some("intel_idle".into()),
            idle_cpu: 3,
            idle_states: vec![state("POLL", 0), state("C1", 2), state("C6", 133)],
        },
        platform: Platform {
            hypervisor_flag: Some(true),
            cpuid_vendor: Some("KVMKVMKVM".into()),
            dmi_vendor: Some("QEMU".into()),
            dmi_product: Some("Standard PC (Q35 + ICH9, 2009)".into()),
            hypervisor_type: None,
        },
    }
}

fn get<'a>(v: &'a [Finding], name: &str) -> &'a Finding {
    v.iter()
        .find(|f| f.name == name)
        .unwrap_or_else(|| panic!("{name} missing"))
}

#[test]
fn every_finding_comes_once_in_order_with_a_value_and_advice() {
    for facts in [tuned(), untuned_vm()] {
        let v = findings(&facts);
        let names: Vec<&str> = v.iter().map(|f| f.name).collect();
        assert_eq!(names, NAMES);
        assert!(v
            .iter()
            .all(|f| !f.value.is_empty() && !f.advice.is_empty()));
    }
}

#[test]
fn a_tuned_bare_metal_host_is_no_limit() {
    let v = findings(&tuned());
    for f in &v {
        let want = if f.name == "scheduler" {
            Status::Info
        } else {
            Status::Ok
        };
        assert_eq!(f.status, want, "{f:?}");
    }
    assert_eq!(get(&v, "rlimit_rtprio").value, "soft 95, hard 95");
    assert_eq!(
        get(&v, "rlimit_memlock").value,
        "soft unlimited, hard unlimited"
    );
    assert_eq!(
        get(&v, "isolated_cpus").value,
        "3 (the rig's CPU is one of them)"
    );
    assert_eq!(get(&v, "nohz_full").value, "3 (includes the rig's CPU)");
    assert_eq!(get(&v, "cpufreq_governor").value, "performance on CPU 0-3");
    assert_eq!(
        get(&v, "cpuidle").value,
        "driver none; CPU 3 states: POLL (0 us); cmdline: idle=poll"
    );
    assert!(get(&v, "preemption").value.starts_with("PREEMPT_RT;"));
    assert_eq!(
        get(&v, "rig_cpu").value,
        "CPU 3 (the last allowed), isolated"
    );
    assert_eq!(get(&v, "cpus_allowed").value, "4 allowed (0-3) of 4 online");
}

#[test]
fn an_untuned_vm_warns_with_advice_for_each_limit() {
    let v = findings(&untuned_vm());
    for name in [
        "sched_fifo",
        "rlimit_rtprio",
        "privilege",
        "rlimit_memlock",
        "isolated_cpus",
        "cpufreq_governor",
        "cpuidle",
        "preemption",
        "virtualization",
        "clocksource",
        "cpus_allowed",
    ] {
        assert_eq!(get(&v, name).status, Status::Warn, "{:?}", get(&v, name));
    }
    for name in ["scheduler", "rt_throttling", "nohz_full", "rig_cpu"] {
        assert_eq!(get(&v, name).status, Status::Info, "{:?}", get(&v, name));
    }
    let f = get(&v, "sched_fifo");
    assert_eq!(
        f.value,
        "SCHED_FIFO refused (Operation not permitted (os error 1)): the rig will run under SCHED_OTHER"
    );
    assert!(f.advice.contains("rtprio 90"), "{}", f.advice);
    assert_eq!(get(&v, "privilege").value, "euid 1000, CAP_SYS_NICE no");
    assert!(get(&v, "rlimit_memlock")
        .advice
        .starts_with("only 8 MiB may be locked"));
    assert_eq!(
        get(&v, "rt_throttling").value,
        "950000 us of every 1000000 us (95 %)"
    );
    let f = get(&v, "isolated_cpus");
    assert_eq!(f.value, "2, but the rig would pin to CPU 3");
    assert!(f.advice.contains("taskset -c 2"), "{}", f.advice);
    assert_eq!(
        get(&v, "cpufreq_governor").value,
        "powersave on CPU 0; performance on CPU 1"
    );
    assert_eq!(
        get(&v, "cpuidle").value,
        "driver intel_idle; CPU 3 states: POLL (0 us), C1 (2 us), C6 (133 us); cmdline: no idle limits"
    );
    assert_eq!(
        get(&v, "preemption").value,
        "not PREEMPT_RT; uname -v: PREEMPT_DYNAMIC; mode: voluntary (debugfs)"
    );
    assert!(get(&v, "virtualization")
        .value
        .contains("CPUID vendor KVMKVMKVM; DMI QEMU"));
    assert_eq!(get(&v, "cpus_allowed").value, "1 allowed (3) of 4 online");
}

#[test]
fn what_cannot_be_read_is_unknown_and_info() {
    let mut f = untuned_vm();
    f.scheduling.rtprio = None;
    f.scheduling.memlock = None;
    f.scheduling.cap_eff = None;
    f.kernel = Kernel {
        cmdline: None,
        rt_throttle: None,
        realtime: None,
        uname_version: None,
        preempt_debugfs: None,
        clocksource: None,
    };
    f.cpus = Cpus {
        allowed: vec![],
        online: None,
        rig_cpu: None,
        isolated: None,
        nohz_full: None,
    };
    f.power = Power {
        governors: vec![],
        cpuidle_driver: None,
        idle_cpu: 0,
        idle_states: vec![],
    };
    f.platform = Platform {
        hypervisor_flag: None,
        cpuid_vendor: None,
        dmi_vendor: None,
        dmi_product: None,
        hypervisor_type: None,
    };
    let v = findings(&f);
    for name in &NAMES[2..] {
        if *name == "privilege" {
            continue;
        }
        let x = get(&v, name);
        assert_eq!(x.status, Status::Info, "{x:?}");
        assert!(
            x.value.contains("unknown") || x.value.contains("none"),
            "{x:?}"
        );
    }
    assert_eq!(
        get(&v, "privilege").value,
        "euid 1000, CAP_SYS_NICE unknown"
    );
    f.kernel.rt_throttle = Some(None);
    assert_eq!(
        get(&findings(&f), "rt_throttling").value,
        "unknown (unreadable values)"
    );
}

#[test]
fn fifo_1_without_80_and_a_raised_rtprio_are_told_apart() {
    let mut f = untuned_vm();
    f.scheduling.fifo = FifoGrant::At1 {
        refused_80: "Operation not permitted (os error 1)".into(),
    };
    let v = findings(&f);
    assert_eq!(
        get(&v, "sched_fifo").value,
        "SCHED_FIFO 80 refused (Operation not permitted (os error 1)); SCHED_FIFO 1 obtained"
    );
    f.scheduling.rtprio = Some((90, 90));
    let v = findings(&f);
    assert_eq!(get(&v, "rlimit_rtprio").status, Status::Ok);
    let p = get(&v, "privilege");
    assert_eq!(p.status, Status::Ok);
    assert!(p.advice.contains("RLIMIT_RTPRIO covers"), "{}", p.advice);
    f.scheduling.cap_eff = Some(1 << CAP_IPC_LOCK);
    assert_eq!(get(&findings(&f), "rlimit_memlock").status, Status::Ok);
}

#[test]
fn nohz_full_falls_back_to_the_command_line_and_isolcpus_syntax_is_flagged() {
    let mut f = untuned_vm();
    f.kernel.cmdline = Some("isolcpus=3x nohz_full=1-3".into());
    f.cpus.isolated = Some(vec![]);
    let v = findings(&f);
    let n = get(&v, "nohz_full");
    assert_eq!(
        (n.status, n.value.as_str()),
        (Status::Ok, "1-3 (includes the rig's CPU)")
    );
    assert_eq!(
        get(&v, "isolated_cpus").value,
        "none, although isolcpus= is on the command line (check its syntax)"
    );
    f.cpus.rig_cpu = Some(0);
    let n = get(&findings(&f), "nohz_full").clone();
    assert_eq!((n.status, n.value.as_str()), (Status::Info, "1-3"));
}

#[test]
fn limits_are_formatted() {
    assert_eq!(fmt_limit(libc::RLIM_INFINITY), "unlimited");
    assert_eq!(fmt_limit(95), "95");
    assert_eq!(fmt_bytes(8 << 20), "8 MiB");
    assert_eq!(fmt_bytes(64 << 10), "64 KiB");
    assert_eq!(fmt_bytes(1000), "1000 B");
    assert_eq!(fmt_bytes(libc::RLIM_INFINITY), "unlimited");
}

fn probe(late: u64, max: u64, policy: &str) -> ProbeResult {
    ProbeResult {
        wake_ns: Summary {
            p50: 4_000,
            max,
            count: 10_000,
            ..Summary::default()
        },
        late,
        late_fraction: late as f64 / 10_000.0,
        late_ns: 333_333,
        period_ns: 1_000_000,
        policy: policy.into(),
        cpu: Some(1),
    }
}

#[test]
fn probe_verdict_warns_on_late_fraction_or_max_above_the_slot() {
    assert_eq!(probe_verdict(&probe(0, 50_000, "SCHED_FIFO")).0, Status::Ok);
    assert_eq!(
        probe_verdict(&probe(0, 50_000, "SCHED_OTHER")).0,
        Status::Info
    );
    let (s, v, a) = probe_verdict(&probe(5, 2_000_000, "SCHED_FIFO"));
    assert_eq!(s, Status::Warn, "0.05 % late but a 2 ms stall");
    assert!(v.contains("max 2000.0 us") && v.contains("0.050 %"), "{v}");
    assert!(a.contains("PREEMPT_RT"), "{a}");
    let (s, _, a) = probe_verdict(&probe(11, 2_000_000, "SCHED_FIFO"));
    assert_eq!(s, Status::Warn);
    assert!(a.contains("isolate") && a.contains("dedicated host"), "{a}");
}
