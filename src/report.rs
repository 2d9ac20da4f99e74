//! The files a scenario run leaves: `DIR/NAME.csv`, `DIR/NAME-states.{svg,png}`,
//! `DIR/NAME-input.{svg,png}`, comparison figures of several runs, and `DIR/summary.md`.
//! Every file is written whole or not at all.
//!
//! With a controller (anything implementing [`crate::closed_loop::Controller`]):
//!
//! ```text
//! let scenario = Scenario::load("scenarios/6.4-disturbance.toml")?;
//! let log = crate::closed_loop::run(&scenario, &mut controller, |k, n| progress(k, n))?;
//! let metrics = report::write_run(Path::new("results"), &scenario, &log)?;
//! report::write_summary(Path::new("results"), &[(scenario.name.clone(), limits, metrics)])?;
//! ```

use std::path::{Path, PathBuf};

use crate::closed_loop::metrics_context;
use crate::log::{write_atomic, ClosedLoopLog};
use crate::metrics::{compute, summary_document, Limits, Metrics};
use crate::scenario::Scenario;

use crate::plot::{write_run_plots, PlotError, Trace};

/// A failure writing a run's files, naming the file or figure.
#[derive(Debug)]
pub enum ReportError {
    /// Creating the directory or writing a file failed.
    Io(PathBuf, std::io::Error),
    /// Drawing a figure failed.
    Plot(PlotError),
}

impl std::fmt::Display for ReportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            // write_atomic's errors already name the path: do not print it twice.
            ReportError::Io(path, e) if e.to_string().starts_with(&path.display().to_string()) => {
                write!(f, "{e}")
            }
            ReportError::Io(path, e) => write!(f, "{}: {e}", path.display()),
            ReportError::Plot(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ReportError {}

impl From<PlotError> for ReportError {
    fn from(e: PlotError) -> Self {
        ReportError::Plot(e)
    }
}

fn ensure_dir(dir: &Path) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(|e| ReportError::Io(dir.to_path_buf(), e))
}

/// Writes the run's CSV and its two figures (SVG and PNG) into `dir` (created if needed),
/// named after the scenario, and returns its metrics.
pub fn write_run(
    dir: &Path,
    scenario: &Scenario,
    log: &ClosedLoopLog,
) -> Result<Metrics, ReportError> {
    ensure_dir(dir)?;
    let csv_path = dir.join(format!("{}.csv", scenario.name));
    write_atomic(&csv_path, log.to_csv().as_bytes()).map_err(|e| ReportError::Io(csv_path, e))?;
    write_run_plots(
        dir,
        &scenario.name,
        &[Trace {
            label: &scenario.name,
            log,
        }],
        &scenario.controller.reference,
        scenario.controller.u_max,
        scenario.estimator.enabled,
    )?;
    Ok(compute(log, &metrics_context(scenario)))
}

/// Writes the comparison figures `DIR/NAME-states.*` and `DIR/NAME-input.*` of several runs
/// (e.g. `6.3-comparison` with Q2 and Q3), the reference and bound taken from the first.
pub fn write_comparison(
    dir: &Path,
    name: &str,
    runs: &[(&str, &Scenario, &ClosedLoopLog)],
) -> Result<Vec<PathBuf>, ReportError> {
    ensure_dir(dir)?;
    let Some((_, first, _)) = runs.first() else {
        return Ok(Vec::new());
    };
    let traces: Vec<Trace<'_>> = runs
        .iter()
        .map(|(label, _, log)| Trace { label, log })
        .collect();
    Ok(write_run_plots(
        dir,
        name,
        &traces,
        &first.controller.reference,
        first.controller.u_max,
        false,
    )?)
}

/// Writes `DIR/summary.md` (the table and its definitions) and returns its text.
pub fn write_summary(
    dir: &Path,
    runs: &[(String, Limits, Metrics)],
) -> Result<String, ReportError> {
    write_summary_with(dir, runs, "")
}

/// [`write_summary`] with `appendix` (markdown) after the table and its definitions, in the
/// same single write.
pub fn write_summary_with(
    dir: &Path,
    runs: &[(String, Limits, Metrics)],
    appendix: &str,
) -> Result<String, ReportError> {
    ensure_dir(dir)?;
    let text = format!("{}{appendix}", summary_document(runs));
    let path = dir.join("summary.md");
    write_atomic(&path, text.as_bytes()).map_err(|e| ReportError::Io(path, e))?;
    Ok(text)
}

/// A run's files are written into a fresh hidden folder inside the output folder
/// (`DIR/.staging-PID`) and moved into `DIR` only when all of them are written, so that a run
/// that fails (or is killed) while writing leaves the previous run's files as they were, not a
/// mix. What a killed run leaves (a staging folder, `.NAME.tmp-PID` files) is removed by the
/// next run.
pub struct Staging {
    out: PathBuf,
    dir: PathBuf,
    done: bool,
}

impl Staging {
    /// Creates `out` if needed (refusing a path that is not a directory), removes what dead
    /// runs left in it, and makes the staging folder.
    pub fn begin(out: &Path) -> Result<Staging, String> {
        check_out_dir(out)?;
        std::fs::create_dir_all(out)
            .map_err(|e| format!("--out {}: cannot create the directory: {e}", out.display()))?;
        remove_stale(out);
        let dir = out.join(format!(".staging-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
        Ok(Staging {
            out: out.to_path_buf(),
            dir,
            done: false,
        })
    }

    /// Where to write the run's files.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Moves every file into the output folder (each by a rename: whole, never half-written),
    /// `summary.md` last, and removes the staging folder.
    pub fn commit(mut self) -> Result<(), String> {
        let mut names: Vec<std::ffi::OsString> = std::fs::read_dir(&self.dir)
            .map_err(|e| format!("{}: {e}", self.dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.file_name()))
            .collect();
        names.sort_by_key(|n| (n == "summary.md", n.clone()));
        for n in names {
            let (from, to) = (self.dir.join(&n), self.out.join(&n));
            // A folder (a sweep's files) replaces the previous run's folder of that name: the
            // old one is moved aside first (a rename cannot replace a non-empty folder), then
            // removed (by the next run if this one is killed in between).
            let aside = self.out.join(format!(
                ".{}.old.tmp-{}",
                n.to_string_lossy(),
                std::process::id()
            ));
            let replaced = from.is_dir() && to.is_dir();
            if replaced {
                std::fs::rename(&to, &aside)
                    .map_err(|e| format!("{}: cannot move aside: {e}", to.display()))?;
            }
            std::fs::rename(&from, &to)
                .map_err(|e| format!("{}: cannot move into place: {e}", to.display()))?;
            if replaced {
                let _ = std::fs::remove_dir_all(&aside);
            }
        }
        self.done = true;
        std::fs::remove_dir(&self.dir).map_err(|e| format!("{}: {e}", self.dir.display()))
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Refuses an output path that exists and is not a directory (checked before a run starts).
pub fn check_out_dir(out: &Path) -> Result<(), String> {
    if out.exists() && !out.is_dir() {
        return Err(format!(
            "--out {}: is a file, not a directory",
            out.display()
        ));
    }
    Ok(())
}

/// Whether the process `pid` is alive (on Linux, by /proc; elsewhere assumed alive, so that a
/// concurrent run's files are never removed).
fn alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    let proc = Path::new("/proc");
    if proc.join("self").exists() {
        proc.join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Removes `DIR/.staging-PID` folders and `DIR/.NAME.tmp-PID` files of processes that are
/// no longer running.
fn remove_stale(out: &Path) {
    let Ok(entries) = std::fs::read_dir(out) else {
        return;
    };
    for e in entries.filter_map(Result::ok) {
        let name = e.file_name().to_string_lossy().into_owned();
        let pid = if let Some(p) = name.strip_prefix(".staging-") {
            p.parse::<u32>().ok()
        } else if name.starts_with('.') {
            name.rsplit_once(".tmp-")
                .and_then(|(_, p)| p.parse::<u32>().ok())
        } else {
            None
        };
        if pid.is_some_and(|p| !alive(p)) {
            let path = e.path();
            let _ = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
        }
    }
}
