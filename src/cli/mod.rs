//! The `furuta` command line.

use clap::{Parser, Subcommand};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

mod eval_cmd;
mod plant_cmd;
pub mod sim_cmd;
pub mod sweep_cmd;

/// Lagrangian -> exact straight-line dynamics, and an NMPC that swings up a Furuta pendulum.
#[derive(Parser, Debug)]
#[command(name = "furuta", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write a spec's generated model as one standalone Rust file (a library crate of its own).
    Codegen {
        /// The spec file (TOML).
        spec: PathBuf,
        /// Output file (default: standard output).
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Emit `#![no_std]` code that uses the `libm` crate (its only dependency).
        #[arg(long)]
        no_std: bool,
    },
    /// Evaluate a model at points read as JSON lines on stdin: {"x":[..],"u":number,"d":number};
    /// one JSON line out per input line, {"line":N,"error":"..."} for a bad one (blank lines
    /// are skipped).
    Eval {
        /// A built-in model: full, simplified or cartpole.
        #[arg(long, default_value = "full", conflicts_with = "spec")]
        model: String,
        /// Any spec file, evaluated by the expression-graph interpreter (no rebuild needed).
        #[arg(long)]
        spec: Option<PathBuf>,
    },
    /// Simulate the plant (full model, the spec's parameters) open loop under an input table;
    /// CSV t,theta0,theta0_dot,theta1,theta1_dot,tau1,tau2,energy at every integration step.
    Plant {
        /// Initial state theta0,theta0_dot,theta1,theta1_dot (rad, rad/s).
        #[arg(long, allow_hyphen_values = true, value_name = "a,b,c,d")]
        x0: String,
        /// Input table with columns t,tau1,tau2; each row's values held until the next row's time.
        #[arg(long, value_name = "FILE.csv")]
        input: PathBuf,
        /// Simulated time (s), >= 0.
        #[arg(long, value_name = "T", allow_hyphen_values = true)]
        duration: f64,
        /// Largest RK4 step (s), from 1e-9 to 0.01.
        #[arg(
            long,
            default_value_t = 0.001,
            value_name = "h",
            allow_hyphen_values = true
        )]
        dt: f64,
        /// Refuse a run of more than this many integration steps (duration / dt).
        #[arg(long, default_value_t = plant_cmd::DEFAULT_MAX_STEPS, value_name = "N")]
        max_steps: u64,
        /// Write the CSV here (whole or not at all) instead of standard output.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Run one scenario's closed loop: CSV, state and input plots (SVG and PNG) in DIR.
    Simulate {
        /// The scenario file, e.g. scenarios/6.4-disturbance.toml.
        scenario: PathBuf,
        /// Output directory.
        #[arg(long, default_value = "results", value_name = "DIR")]
        out: PathBuf,
        /// Use the seed's exact controller settings (Hc = 2, no terminal cost).
        #[arg(long)]
        seed_settings: bool,
    },
    /// Run every scenario (working and seed settings) into DIR with plots and summary.md.
    RunAll {
        /// Directory of scenario files.
        #[arg(long, default_value = "scenarios", value_name = "DIR")]
        scenarios: PathBuf,
        /// Output directory.
        #[arg(long, default_value = "results", value_name = "DIR")]
        out: PathBuf,
        /// Skip the search for the largest rejected pulse.
        #[arg(long)]
        no_pulse_search: bool,
    },
    /// Monte Carlo sweep of a scenario: plant parameters scaled by random factors and/or random
    /// initial states, in parallel; writes sweep.csv, sweep.md and figures into DIR.
    Sweep {
        /// The scenario file, e.g. scenarios/6.2-input-bounds.toml.
        scenario: PathBuf,
        /// Scale every plant parameter (but g) by an independent U(1 - a, 1 + a) factor.
        #[arg(
            long,
            default_value_t = 0.0,
            value_name = "a",
            allow_negative_numbers = true
        )]
        mismatch: f64,
        /// Only these parameters (comma-separated names of the plant model's parameters, each non-zero in the plant).
        #[arg(long, value_name = "NAMES")]
        params: Option<String>,
        /// Random initial states: each state within +-0.5 of the scenario's (or the ranges
        /// given by --start-range).
        #[arg(long)]
        random_starts: bool,
        /// A state's range of initial values, e.g. theta1=-0.5:0.5 (repeatable; implies
        /// --random-starts for that state).
        #[arg(long, value_name = "NAME=LO:HI", allow_hyphen_values = true)]
        start_range: Vec<String>,
        /// Number of runs.
        #[arg(long, default_value_t = 100, value_name = "N")]
        runs: usize,
        /// Seed of the random draws (the results depend on it only, not on the thread count).
        #[arg(long, default_value_t = 1, value_name = "S")]
        seed: u64,
        /// Simulated time per run [s] (default: the scenario's).
        #[arg(long, value_name = "T")]
        duration: Option<f64>,
        /// Worker threads (default: all cores; never more than --runs).
        #[arg(long, value_name = "N")]
        threads: Option<usize>,
        /// Output directory.
        #[arg(long, default_value = "results/sweep", value_name = "DIR")]
        out: PathBuf,
        /// Run only run K of the sweep (its drawn plant and start, as in sweep.csv) and write
        /// its closed loop into DIR as `furuta simulate` does: CSV, plots, the replay page.
        #[arg(long, value_name = "K")]
        run: Option<usize>,
    },
    /// Run a scenario's controller and estimator against an outside plant: JSON lines
    /// {"t":number,"y":[4 numbers]} on stdin, one answer per line out:
    /// {"u":number,"status":"...","solve_us":number,"deadline_missed":bool,"xhat":[..],"dhat":[..],"estimator":"..."}.
    Control {
        /// The scenario file.
        scenario: PathBuf,
    },
}

/// Runs the command line; returns the process exit code.
pub fn main() -> i32 {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Codegen { spec, out, no_std }) => codegen(&spec, out.as_deref(), no_std),
        Some(Command::Eval { model, spec }) => {
            let stdin = std::io::stdin();
            let stdout = std::io::stdout();
            let stderr = std::io::stderr();
            eval_cmd::run(
                &model,
                spec.as_deref(),
                stdin.lock(),
                stdout.lock(),
                stderr.lock(),
            )
        }
        Some(Command::Plant {
            x0,
            input,
            duration,
            dt,
            max_steps,
            out,
        }) => plant_cmd::run(&x0, &input, duration, dt, max_steps, out.as_deref()),
        Some(Command::Simulate {
            scenario,
            out,
            seed_settings,
        }) => sim_cmd::simulate(&scenario, &out, seed_settings),
        Some(Command::RunAll {
            scenarios,
            out,
            no_pulse_search,
        }) => sim_cmd::run_all(&scenarios, &out, !no_pulse_search),
        Some(Command::Sweep {
            scenario,
            mismatch,
            params,
            random_starts,
            start_range,
            runs,
            seed,
            duration,
            threads,
            out,
            run,
        }) => sweep_cmd::run(&sweep_cmd::SweepArgs {
            scenario: &scenario,
            out: &out,
            runs,
            seed,
            mismatch,
            params: params.as_deref(),
            random_starts,
            start_ranges: &start_range,
            duration,
            threads,
            only_run: run,
        }),
        Some(Command::Control { scenario }) => {
            let stdin = std::io::stdin();
            sim_cmd::control(
                &scenario,
                stdin.lock(),
                std::io::stdout().lock(),
                std::io::stderr().lock(),
            )
        }
        None => sim_cmd::run_all(Path::new("scenarios"), Path::new("results"), true),
    }
}

fn codegen(spec: &Path, out: Option<&Path>, no_std: bool) -> i32 {
    let model = match model_spec::compile_file(spec) {
        Ok(m) => m,
        Err(errors) => {
            eprintln!("{errors}");
            return 1;
        }
    };
    let label = spec
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let opts = model_spec::EmitOptions {
        math: model_spec::MathBackend::Std,
        spec_label: label,
    };
    let text = model_spec::standalone_file(&model, &opts, no_std);
    match out {
        Some(path) => match crate::log::write_atomic(path, text.as_bytes()) {
            Ok(()) => 0,
            Err(e) => {
                // write_atomic's error names the path already.
                eprintln!("furuta codegen: cannot write the code: {e}");
                1
            }
        },
        None => match print_stdout(&text) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("furuta codegen: {e}");
                1
            }
        },
    }
}

/// Writes `text` to standard output and flushes it; a closed or full output (EPIPE, ENOSPC)
/// is an error with a message instead of a panic.
pub fn print_stdout(text: &str) -> Result<(), String> {
    let mut o = std::io::stdout().lock();
    o.write_all(text.as_bytes())
        .and_then(|_| o.flush())
        .map_err(|e| format!("cannot write to standard output: {e}"))
}

/// One line of a JSON-lines stream: its text, or why it is not text.
pub enum Line {
    /// The line (without its `\n` or `\r\n`).
    Text(String),
    /// The line is not valid UTF-8; the message says at which byte.
    NotUtf8(String),
}

/// Reads lines as bytes for `eval` and `control`, so that a line that is not UTF-8 is one bad
/// line (reported, then the next line is read) instead of the end of the stream. An I/O error
/// ends the stream (yielded once, then `None`).
pub fn lines<R: BufRead>(mut r: R) -> impl Iterator<Item = std::io::Result<Line>> {
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        let mut buf = Vec::new();
        loop {
            match r.read_until(b'\n', &mut buf) {
                Ok(0) if buf.is_empty() => {
                    done = true;
                    return None;
                }
                Ok(_) => break,
                // Interrupted by a signal: what was read so far stays in `buf`; read on.
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    done = true;
                    return Some(Err(e));
                }
            }
        }
        if buf.last() == Some(&b'\n') {
            buf.pop();
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
        }
        Some(Ok(match String::from_utf8(buf) {
            Ok(s) => Line::Text(s),
            Err(e) => {
                // Bytes counted from 1, as lines and columns are.
                let at = e.utf8_error().valid_up_to();
                let byte = e.as_bytes().get(at).copied().unwrap_or(0);
                Line::NotUtf8(format!(
                    "not valid UTF-8 (byte {} of the line, counting from 1, is 0x{byte:02X})",
                    at + 1
                ))
            }
        }))
    })
}
