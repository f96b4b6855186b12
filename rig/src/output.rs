//! Run directories, atomic writes, telemetry CSV (bit-exact floats) and the files of one
//! flight.

use anyhow::{bail, Context};
use quadrig::config::RunConfig;
use quadrig::sim::MetricsReport;
use quadrig::telemetry::TelemetryRow;
use std::fmt::Write as _;
use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};

/// UTC `YYYYMMDD-HHMMSS` for a Unix time in seconds.
pub fn utc_stamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Creates a fresh run directory `<root>/<stamp>-<label>-<unique>` (never reused).
pub fn fresh_run_dir(root: &Path, label: &str) -> anyhow::Result<PathBuf> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    let stamp = utc_stamp(now.as_secs());
    for n in 0..10_000u32 {
        let dir = root.join(format!("{stamp}-{label}-{}{n:02}", std::process::id()));
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("creating {}", dir.display())),
        }
    }
    bail!(
        "could not create a fresh run directory under {}",
        root.display()
    )
}

/// Writes a file through a temporary name and a rename, so a reader never sees half of it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// Writes the telemetry CSV. Floats use Rust's shortest round-trip form, so they read back
/// bit-exact.
pub fn write_telemetry(path: &Path, rows: &[TelemetryRow]) -> anyhow::Result<()> {
    let mut w = TelemetryCsv::create(path)?;
    for r in rows {
        w.row(r)?;
    }
    w.finish()
}

/// `telemetry.csv` written row by row (as a flight goes), into `<path>.tmp` and renamed
/// into place by [`TelemetryCsv::finish`]; the bytes [`write_telemetry`] writes.
pub struct TelemetryCsv {
    path: PathBuf,
    tmp: PathBuf,
    w: BufWriter<std::fs::File>,
    line: String,
}

impl TelemetryCsv {
    /// Starts the file at `path` with its header.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let tmp = path.with_extension("tmp");
        let f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut w = BufWriter::new(f);
        writeln!(w, "{}", TelemetryRow::CSV_HEADER)?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            w,
            line: String::with_capacity(1024),
        })
    }

    /// The next row.
    pub fn row(&mut self, r: &TelemetryRow) -> anyhow::Result<()> {
        let line = &mut self.line;
        line.clear();
        write!(line, "{}", r.tick)?;
        for v in r.floats() {
            write!(line, ",{v:?}")?;
        }
        writeln!(line, ",{}", r.flags)?;
        self.w.write_all(line.as_bytes())?;
        Ok(())
    }

    /// Flushes the file and renames it into place.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.w.flush()?;
        drop(self.w);
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("renaming to {}", self.path.display()))?;
        Ok(())
    }
}

/// The telemetry of a run directory: from `flight.mcap`, else (older runs) `telemetry.csv`.
pub fn read_flight_rows(dir: &Path) -> anyhow::Result<Vec<TelemetryRow>> {
    if dir.join(quadrig_mcap::FILE).exists() || !dir.join("telemetry.csv").exists() {
        Ok(quadrig_mcap::read_rows(dir)?)
    } else {
        read_telemetry(&dir.join("telemetry.csv"))
    }
}

/// Reads a telemetry CSV written by [`write_telemetry`].
pub fn read_telemetry(path: &Path) -> anyhow::Result<Vec<TelemetryRow>> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut rows = Vec::new();
    for (n, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line?;
        if n == 0 {
            if line != TelemetryRow::CSV_HEADER {
                bail!(
                    "{}: not a quadrig telemetry file (unexpected header)",
                    path.display()
                );
            }
            continue;
        }
        let cols: Vec<&str> = line.split(',').collect();
        if cols.len() != 38 {
            bail!(
                "{}:{}: expected 38 columns, found {}",
                path.display(),
                n + 1,
                cols.len()
            );
        }
        let bad = |c: &str| format!("{}:{}: bad value `{c}`", path.display(), n + 1);
        let tick: u64 = cols[0].parse().with_context(|| bad(cols[0]))?;
        let mut f = [0.0; 36];
        for (i, c) in cols[1..37].iter().enumerate() {
            f[i] = c.parse().with_context(|| bad(c))?;
        }
        let flags: u32 = cols[37].parse().with_context(|| bad(cols[37]))?;
        rows.push(TelemetryRow::from_floats(tick, &f, flags));
    }
    Ok(rows)
}

/// Writes `config.toml`, `flight.mcap` and `metrics.json` of one flight into `dir`, and
/// `telemetry.csv` with `csv`; the recording takes the chunks `streamed` built during the
/// flight.
pub fn write_flight(
    dir: &Path,
    cfg: &RunConfig,
    rows: &[TelemetryRow],
    m: &MetricsReport,
    csv: bool,
    streamed: quadrig_mcap::Streamer,
) -> anyhow::Result<()> {
    write_atomic(&dir.join("config.toml"), cfg.to_toml().as_bytes())?;
    streamed.finish(rows)?;
    if csv {
        write_telemetry(&dir.join("telemetry.csv"), rows)?;
    }
    write_atomic(
        &dir.join("metrics.json"),
        serde_json::to_string_pretty(m)?.as_bytes(),
    )?;
    Ok(())
}
