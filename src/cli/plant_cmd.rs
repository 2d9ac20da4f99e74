//! `furuta plant`: the plant (full model, the spec's parameters) open loop under an input
//! table, one CSV row per integration step.

use std::io::Write;
use std::path::Path;

use crate::log::write_atomic;
use crate::open_loop::{open_loop, open_loop_csv, InputTable};
use crate::scenario::PLAUSIBLE_STATE;
use generated::furuta_full;

/// Parses `a,b,c,d` into a state, each value within the bound a scenario's `initial_state`
/// is held to ([`PLAUSIBLE_STATE`]).
pub fn parse_x0(text: &str) -> Result<[f64; 4], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|f| f.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| format!("--x0 `{text}`: expected 4 comma-separated finite numbers"))?;
    if let Some((k, _)) = values
        .iter()
        .enumerate()
        .find(|(_, v)| v.abs() > PLAUSIBLE_STATE)
    {
        let typed = text.split(',').nth(k).unwrap_or("").trim();
        return Err(format!(
            "--x0 `{text}`: value {} (`{typed}`) is not a plausible state; each value must be \
             within +-{PLAUSIBLE_STATE} (rad, rad/s), as in a scenario's initial_state",
            k + 1
        ));
    }
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("--x0 `{text}`: expected 4 numbers, found {}", v.len()))
}

/// The default of `--max-steps`: a million rows is about 120 MB of CSV.
pub const DEFAULT_MAX_STEPS: u64 = 1_000_000;

/// The range of `--dt` (s): below it the run is round-off, above it RK4 on the pendulum's
/// fastest motions (a few rad/s, up to ~30 rad/s) is no longer accurate.
pub const DT_RANGE: (f64, f64) = (1e-9, 0.01);

/// Checks `--duration`, `--dt` and the number of steps they make, before anything runs.
pub fn check_sizes(duration: f64, dt: f64, max_steps: u64) -> Result<(), String> {
    if !(duration.is_finite() && duration >= 0.0) {
        return Err(format!(
            "--duration {duration}: must be a finite number of seconds >= 0"
        ));
    }
    let (lo, hi) = DT_RANGE;
    if !(dt.is_finite() && (lo..=hi).contains(&dt)) {
        return Err(format!(
            "--dt {dt}: the RK4 step must be from {lo} s to {hi} s"
        ));
    }
    let steps = (duration / dt).ceil();
    if steps > max_steps as f64 {
        return Err(format!(
            "--duration {duration} at --dt {dt} is {steps:.3e} integration steps, more than \
             --max-steps {max_steps} (raise it with --max-steps if you mean it)"
        ));
    }
    Ok(())
}

fn simulate(
    x0: &str,
    input: &Path,
    duration: f64,
    dt: f64,
    max_steps: u64,
    out: Option<&Path>,
) -> Result<(), String> {
    let x0 = parse_x0(x0)?;
    check_sizes(duration, dt, max_steps)?;
    let table = InputTable::load(input).map_err(|e| e.to_string())?;
    let rows =
        open_loop(furuta_full::Nominal, x0, &table, duration, dt).map_err(|e| e.to_string())?;
    let csv = open_loop_csv(&rows);
    match out {
        Some(path) => write_atomic(path, csv.as_bytes()).map_err(|e| e.to_string()),
        None => {
            let mut o = std::io::stdout().lock();
            o.write_all(csv.as_bytes())
                .and_then(|_| o.flush())
                .map_err(|e| format!("writing to stdout: {e}"))
        }
    }
}

/// Runs the subcommand; returns the exit code (1 with a message on stderr on any error).
pub fn run(
    x0: &str,
    input: &Path,
    duration: f64,
    dt: f64,
    max_steps: u64,
    out: Option<&Path>,
) -> i32 {
    match simulate(x0, input, duration, dt, max_steps, out) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("furuta plant: {e}");
            1
        }
    }
}
