//! `furuta plant`: the plant (full model, the spec's parameters) open loop under an input
//! table, one CSV row per integration step.

use std::io::Write;
use std::path::Path;

use generated::furuta_full;
use runtime::log::write_atomic;
use runtime::open_loop::{open_loop, open_loop_csv, InputTable};

/// Parses `a,b,c,d` into a state.
pub fn parse_x0(text: &str) -> Result<[f64; 4], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|f| f.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| format!("--x0 `{text}`: expected 4 comma-separated finite numbers"))?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("--x0 `{text}`: expected 4 numbers, found {}", v.len()))
}

fn simulate(
    x0: &str,
    input: &Path,
    duration: f64,
    dt: f64,
    out: Option<&Path>,
) -> Result<(), String> {
    let x0 = parse_x0(x0)?;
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
pub fn run(x0: &str, input: &Path, duration: f64, dt: f64, out: Option<&Path>) -> i32 {
    match simulate(x0, input, duration, dt, out) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("furuta plant: {e}");
            1
        }
    }
}
