//! Where a cycle file lives: in memory while the flight lasts, in the run directory after.

use super::{io, CycleFile, CycleFileError, CycleFileSpec, Opened};
use quadrig_msg::Topic;
use std::path::{Path, PathBuf};

/// Environment variable naming the directory for the cycle files in flight (default
/// `/dev/shm`). It should be a tmpfs: on a disk filesystem writeback faults the loops.
pub const CYCLE_DIR_ENV: &str = "QUADRIG_CYCLE_DIR";

/// `statfs` type of tmpfs (and of /dev/shm).
const TMPFS_MAGIC: i64 = 0x0102_1994;

/// The directory for cycle files in flight.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemoryDir {
    /// The directory.
    pub path: PathBuf,
    /// Whether it is a tmpfs (writeback never touches its pages).
    pub tmpfs: bool,
}

fn is_tmpfs(dir: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_bytes()) else {
        return false;
    };
    // SAFETY: a NUL-terminated path and a zeroed statfs for the kernel to fill.
    let mut st: libc::statfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    let rc = unsafe { libc::statfs(c.as_ptr(), &mut st) };
    rc == 0 && st.f_type as i64 == TMPFS_MAGIC
}

/// The directory for cycle files in flight: [`CYCLE_DIR_ENV`] if set, else `/dev/shm` if
/// it is a tmpfs directory; `None` if neither (the files then stay in the run directory).
pub fn memory_dir() -> Option<MemoryDir> {
    let path = match std::env::var_os(CYCLE_DIR_ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from("/dev/shm"),
    };
    if !path.is_dir() {
        return None;
    }
    let tmpfs = is_tmpfs(&path);
    (tmpfs || std::env::var_os(CYCLE_DIR_ENV).is_some()).then_some(MemoryDir { path, tmpfs })
}

/// Opens the cycle file `path` of the run directory for writing. If a file or link is
/// there (a restarted process of this flight), it is opened as
/// [`CycleFile::open_or_create`] does. Otherwise the file is made in `mem` (when given)
/// under a name of its own, and `path` becomes a symbolic link to it.
pub fn open_in_memory<M: Topic>(
    path: &Path,
    mem: Option<&MemoryDir>,
    spec: &CycleFileSpec,
) -> Result<(CycleFile<M>, Opened), CycleFileError> {
    let link = std::fs::symlink_metadata(path);
    let dangling = link.as_ref().is_ok_and(|m| m.file_type().is_symlink()) && !path.exists();
    let Some(mem) = mem.filter(|_| link.is_err() || dangling) else {
        return CycleFile::open_or_create(path, spec);
    };
    if dangling {
        // Its memory is gone (a reboot, a cleaner): a new file.
        let _ = std::fs::remove_file(path);
    }
    let name = format!(
        "quadrig-{:016x}-{}-{}.cycles",
        spec.run_id,
        spec.role.name(),
        std::process::id()
    );
    let target = mem.path.join(name);
    let f = CycleFile::create(&target, spec)?;
    let abs = std::fs::canonicalize(&target).map_err(io("resolving", &target))?;
    std::os::unix::fs::symlink(&abs, path).map_err(io("linking", path))?;
    Ok((f, Opened::Created))
}

/// Moves the cycle file that `path` links to into `path` (copied beside it, renamed over
/// the link, the memory file removed). Nothing to do if `path` is a plain file or absent.
/// Safe to call while another process still has the file open or mapped (its mapping
/// stays valid), and from any process: the writer at its exit, the launcher after a crash.
pub fn settle(path: &Path) -> std::io::Result<bool> {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return Ok(false);
    };
    if !meta.file_type().is_symlink() {
        return Ok(false);
    }
    let target = std::fs::read_link(path)?;
    if !target.is_file() {
        return Ok(false);
    }
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".settling");
    let tmp = path.with_file_name(tmp_name);
    std::fs::copy(&target, &tmp)?;
    std::fs::rename(&tmp, path)?;
    std::fs::remove_file(&target)?;
    Ok(true)
}

/// Cycle files left in `mem` by writers that are gone (killed, with no one left to move
/// them into their run directory): each path and its size in bytes. The run directory that
/// links to one can still read it; nothing else refers to it. Recognised by name
/// (`quadrig-<run id>-<role>-<pid>.cycles`) and judged by its writer's pid.
pub fn orphans(mem: &MemoryDir) -> Vec<(PathBuf, u64)> {
    let Ok(rd) = std::fs::read_dir(&mem.path) else {
        return Vec::new();
    };
    let mut out: Vec<(PathBuf, u64)> = rd
        .filter_map(|e| {
            let e = e.ok()?;
            let name = e.file_name().into_string().ok()?;
            let pid: i32 = name
                .strip_prefix("quadrig-")?
                .strip_suffix(".cycles")?
                .rsplit('-')
                .next()?
                .parse()
                .ok()?;
            // SAFETY: kill with signal 0 only checks whether the pid exists.
            let alive = unsafe { libc::kill(pid, 0) } == 0
                || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
            (!alive).then(|| (e.path(), e.metadata().map_or(0, |m| m.len())))
        })
        .collect();
    out.sort();
    out
}
