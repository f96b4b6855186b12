//! `rig clean`: removes the stale iceoryx2 resources of dead nodes
//! ([`quadrig_runtime::ipc::cleanup`]) and reports what it removed; live nodes are only
//! listed.

use quadrig_runtime::ipc::{self as svc, CleanupReport, NodeInfo};
use std::fmt::Write as _;

/// Remove the iceoryx2 resources that processes killed without cleaning up left behind
/// (shared memory in /dev/shm, files under /tmp/iceoryx2), and say what was removed.
///
/// A process killed with `kill -9` (or one that crashed) leaves its iceoryx2 node behind:
/// its shared-memory segments, its ports, and its place in each service's limits (a data
/// topic has one publisher, so a dead plant-proc blocks the next one on the same prefix
/// until it is cleaned). iceoryx2 tells a dead node from a live one by the lock its process
/// held, which the kernel releases when the process ends. `rig clean` lists every node of
/// this machine's iceoryx2 domain, removes the resources of the dead ones and never
/// touches a live node (a flight in progress keeps flying) or another user's. A node is
/// cleaned only when iceoryx2 calls it dead and its process is gone too. A process killed
/// while it was still opening its ports can leave a half-made port that iceoryx2 0.10
/// cannot remove: that node is reported as not cleaned, with iceoryx2's error.
///
/// It also lists the cycle files left in memory (tmpfs) by processes killed with no
/// launcher left to move them into their run directory, without removing them.
///
/// `rig run` and each rig process do the same cleaning on their own before they open any
/// port; `rig clean` is for looking, or for cleaning up after a crash without starting a
/// run. The exit status is 2 when a dead node could not be cleaned or the nodes could not be
/// listed, else 0.
#[derive(clap::Args, Debug)]
pub struct CleanArgs {
    /// Print only JSON: {"dead_nodes_removed": N, "removed": [{"name", "pid",
    /// "executable"}], "failed": [... with "error"], "cleaned_elsewhere": N, "alive":
    /// [...], "running": [...], "inaccessible": N, "undefined": N,
    /// "cycle_files_in_memory": [{"path", "bytes"}]}.
    #[arg(long)]
    pub json: bool,
}

fn node_line(n: &NodeInfo) -> String {
    let name = if n.name.is_empty() {
        "(unnamed)"
    } else {
        &n.name
    };
    let mut s = format!("{name} (pid {}", n.pid);
    if !n.executable.is_empty() {
        let _ = write!(s, ", {}", n.executable);
    }
    s.push(')');
    if let Some(e) = &n.error {
        let _ = write!(s, ": {e}");
    }
    s
}

/// The human-readable report.
fn render(r: &CleanupReport) -> String {
    let mut s = String::new();
    let n = r.removed.len();
    let _ = writeln!(
        s,
        "removed the stale resources of {n} dead iceoryx2 node{}{}",
        if n == 1 { "" } else { "s" },
        if n > 0 { ":" } else { "" }
    );
    for d in &r.removed {
        let _ = writeln!(s, "  {}", node_line(d));
    }
    if !r.failed.is_empty() {
        let _ = writeln!(s, "could not clean {} dead node(s):", r.failed.len());
        for d in &r.failed {
            let _ = writeln!(s, "  {}", node_line(d));
        }
    }
    if !r.running.is_empty() {
        let _ = writeln!(
            s,
            "left alone: {} node(s) iceoryx2 called dead whose process is still running (or whose pid was reused):",
            r.running.len()
        );
        for d in &r.running {
            let _ = writeln!(s, "  {}", node_line(d));
        }
    }
    if r.cleaned_elsewhere > 0 {
        let _ = writeln!(
            s,
            "{} dead node(s) were being cleaned by another process meanwhile",
            r.cleaned_elsewhere
        );
    }
    let _ = writeln!(
        s,
        "left alone: {} live node{}, {} of other users, {} undefined",
        r.alive.len(),
        if r.alive.len() == 1 { "" } else { "s" },
        r.inaccessible,
        r.undefined
    );
    for a in &r.alive {
        let _ = writeln!(s, "  {}", node_line(a));
    }
    s
}

/// Entry point of `rig clean`.
pub fn main(a: CleanArgs) -> anyhow::Result<()> {
    use quadrig_runtime::cycle_file as cf;
    svc::quiet_logs();
    let r = svc::cleanup()?;
    let orphans = cf::memory_dir().map_or_else(Vec::new, |m| cf::orphans(&m));
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        if let serde_json::Value::Object(m) = &mut v {
            m.insert("dead_nodes_removed".into(), r.removed.len().into());
            let files: Vec<serde_json::Value> = orphans
                .iter()
                .map(|(p, n)| serde_json::json!({"path": p.display().to_string(), "bytes": n}))
                .collect();
            m.insert("cycle_files_in_memory".into(), files.into());
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", render(&r));
        if !orphans.is_empty() {
            println!(
                "left alone: {} cycle file(s) in memory whose writer is gone (its run directory links to it; delete one when that run is no longer wanted):",
                orphans.len()
            );
            for (p, n) in &orphans {
                println!(
                    "  {} ({:.1} MiB)",
                    p.display(),
                    *n as f64 / (1 << 20) as f64
                );
            }
        }
    }
    if !r.failed.is_empty() {
        anyhow::bail!(
            "{} dead iceoryx2 node(s) could not be cleaned",
            r.failed.len()
        );
    }
    Ok(())
}
