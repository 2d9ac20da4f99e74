//! The files a scenario run leaves: `DIR/NAME.csv`, `DIR/NAME-states.{svg,png}`,
//! `DIR/NAME-input.{svg,png}`, comparison figures of several runs, and `DIR/summary.md`.
//! Every file is written whole or not at all.
//!
//! With a controller (anything implementing [`runtime::closed_loop::Controller`]):
//!
//! ```text
//! let scenario = Scenario::load("scenarios/6.4-disturbance.toml")?;
//! let log = runtime::closed_loop::run(&scenario, &mut controller, |k, n| progress(k, n))?;
//! let metrics = report::write_run(Path::new("results"), &scenario, &log)?;
//! report::write_summary(Path::new("results"), &[(scenario.name.clone(), limits, metrics)])?;
//! ```

use std::path::{Path, PathBuf};

use runtime::closed_loop::metrics_context;
use runtime::log::{write_atomic, ClosedLoopLog};
use runtime::metrics::{compute, summary_document, Limits, Metrics};
use runtime::scenario::Scenario;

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
