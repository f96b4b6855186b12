//! Progress of a long command on a terminal, drawn on stderr with `indicatif`: elapsed
//! time, a bar and a message such as "alpha 0.7 (3/9)". Silent with `--json`, when stderr
//! is not a terminal (pipes, CI, the tests) and with `TERM=dumb`: then nothing is drawn
//! and stdout and stderr carry what they carried without it. Between updates the bar is
//! redrawn once a second, so it loads nothing beside a real-time measurement.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressFinish, ProgressStyle};
use std::fmt::Display;
use std::io::IsTerminal;
use std::time::Duration;

/// A progress bar that is a no-op when hidden. Cheap to clone and shareable between
/// threads (one bar behind it).
#[derive(Clone, Default)]
pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar of `total` steps on stderr; hidden with `json`, when stderr is not a
    /// terminal, and with `TERM=dumb`.
    pub fn new(total: u64, json: bool) -> Self {
        let dumb = std::env::var_os("TERM").is_some_and(|t| t == "dumb");
        if json || dumb || !std::io::stderr().is_terminal() {
            return Self::hidden();
        }
        // Cleared when the last clone is dropped, so nothing is left above what follows.
        let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr())
            .with_finish(ProgressFinish::AndClear);
        let style = ProgressStyle::with_template("{spinner} {elapsed_precise} [{bar:30}] {msg}")
            .expect("a valid template")
            .progress_chars("=> ");
        bar.set_style(style);
        bar.enable_steady_tick(Duration::from_secs(1));
        Self { bar: Some(bar) }
    }

    /// Whether it draws (a terminal, and not --json).
    pub fn visible(&self) -> bool {
        self.bar.is_some()
    }

    /// A progress that draws nothing.
    pub fn hidden() -> Self {
        Self { bar: None }
    }

    /// Sets the message after the bar, e.g. "t 3.2/10 s · cycles 3200 · misses 0".
    pub fn set_message(&self, msg: impl Into<String>) {
        if let Some(b) = &self.bar {
            b.set_message(msg.into());
        }
    }

    /// Names the step now running: "`label` (i/n)", i = steps done + 1.
    pub fn step(&self, label: impl Display) {
        if let Some(b) = &self.bar {
            let n = b.length().unwrap_or(0);
            b.set_message(format!(
                "{label} ({}/{n})",
                (b.position() + 1).min(n.max(1))
            ));
        }
    }

    /// Advances the bar by `n` steps.
    pub fn inc(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
    }

    /// Sets the steps done.
    pub fn set_position(&self, pos: u64) {
        if let Some(b) = &self.bar {
            b.set_position(pos);
        }
    }

    /// Steps done so far (0 when hidden).
    pub fn position(&self) -> u64 {
        self.bar.as_ref().map_or(0, |b| b.position())
    }

    /// Prints a line on stderr: above the bar when shown, as a plain line otherwise.
    pub fn println(&self, line: impl AsRef<str>) {
        match &self.bar {
            Some(b) => b.println(line.as_ref()),
            None => eprintln!("{}", line.as_ref()),
        }
    }

    /// Removes the bar from the terminal (done too when the last clone is dropped).
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hidden_is_a_no_op() {
        let p = Progress::new(9, true);
        assert!(p.bar.is_none());
        p.step("alpha 0.7");
        p.inc(3);
        p.set_message("t 3.2/10 s");
        assert_eq!(p.position(), 0);
        p.finish();
    }
}
