//! `furuta sweep SCENARIO`: a Monte Carlo sweep (see [`crate::sweep`]) with a progress bar.

use std::path::Path;
use std::time::Instant;

use crate::scenario::Scenario;
use indicatif::{ProgressBar, ProgressStyle};

use crate::sweep::{run_sweep, write_sweep, StartRange, SweepError, SweepSettings};

/// The command line's sweep options, as given.
pub struct SweepArgs<'a> {
    /// The scenario file.
    pub scenario: &'a Path,
    /// Output directory.
    pub out: &'a Path,
    /// Number of runs.
    pub runs: usize,
    /// Seed.
    pub seed: u64,
    /// Mismatch `a`.
    pub mismatch: f64,
    /// Parameters to scale (`None`: all but g).
    pub params: Option<&'a str>,
    /// `--random-starts`.
    pub random_starts: bool,
    /// `--start-range NAME=LO:HI`, repeated.
    pub start_ranges: &'a [String],
    /// Simulated time per run.
    pub duration: Option<f64>,
    /// Threads (`None`: all cores).
    pub threads: Option<usize>,
    /// `--run K`: simulate and write only run K.
    pub only_run: Option<usize>,
}

/// The settings the arguments describe, checked (a bad range or name is an error).
pub fn settings(base: &Scenario, a: &SweepArgs<'_>) -> Result<SweepSettings, SweepError> {
    let mut starts = if a.random_starts && a.start_ranges.is_empty() {
        SweepSettings::default_starts(base)
    } else {
        Vec::new()
    };
    for r in a.start_ranges {
        let r = StartRange::parse(r)?;
        if starts.iter().any(|s: &StartRange| s.state == r.state) {
            return Err(SweepError(format!(
                "--start-range: {} given twice",
                crate::sweep::STATE_NAMES[r.state]
            )));
        }
        starts.push(r);
    }
    let params = a.params.map(|p| {
        p.split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect::<Vec<_>>()
    });
    if params.as_ref().is_some_and(|p| p.is_empty()) {
        return Err(SweepError("--params: no parameter named".into()));
    }
    let s = SweepSettings {
        runs: a.runs,
        seed: a.seed,
        mismatch: a.mismatch,
        params,
        starts,
        duration: a.duration,
    };
    // Checks everything against the scenario before anything runs.
    crate::sweep::run_scenario(base, &s, 0)?;
    Ok(s)
}

/// The worker threads of a sweep of `runs` runs: `--threads` (default: every core), never
/// more than the runs (a thread without a run to do is only started and stopped).
pub fn threads(asked: Option<usize>, runs: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    asked.unwrap_or(cores).min(runs).max(1)
}

/// Runs `furuta sweep`; returns the exit code.
pub fn run(a: &SweepArgs<'_>) -> i32 {
    match inner(a) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{e}");
            1
        }
    }
}

fn inner(a: &SweepArgs<'_>) -> Result<(), String> {
    let base = Scenario::load(a.scenario).map_err(|e| e.to_string())?;
    let s = settings(&base, a).map_err(|e| e.to_string())?;
    // The output folder is checked before anything runs, with `simulate`'s messages.
    crate::report::check_out_dir(a.out)?;
    if let Some(k) = a.only_run {
        if k >= s.runs {
            return Err(format!(
                "--run {k}: the sweep has runs 0 to {} (--runs {})",
                s.runs.saturating_sub(1),
                s.runs
            ));
        }
        let (scenario, factors) =
            crate::sweep::run_scenario(&base, &s, k).map_err(|e| e.to_string())?;
        let factors: Vec<String> = factors
            .iter()
            .map(|(n, f)| format!("{n} x {f:.6}"))
            .collect();
        eprintln!(
            "run {k}: start {:?}{}{}",
            scenario.initial_state,
            if factors.is_empty() { "" } else { ", plant " },
            factors.join(", ")
        );
        // It warns about the run's scenario itself, as `simulate` does.
        return crate::cli::sim_cmd::simulate_and_write(&scenario, a.out);
    }
    super::sim_cmd::warn_about(&base);
    if a.threads == Some(0) {
        return Err("--threads: must be at least 1".into());
    }
    std::fs::create_dir_all(a.out).map_err(|e| {
        format!(
            "--out {}: cannot create the directory: {e}",
            a.out.display()
        )
    })?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads(a.threads, s.runs))
        .build()
        .map_err(|e| format!("cannot start the worker threads: {e}"))?;
    let bar = ProgressBar::new(s.runs as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} runs, {elapsed} (eta {eta})")
            .map_err(|e| e.to_string())?
            .progress_chars("=> "),
    );
    bar.set_prefix(base.name.clone());
    let started = Instant::now();
    let rows = pool
        .install(|| run_sweep(&base, &s, &|| bar.inc(1)))
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let note = format!(
        "\nWall time: {wall:.1} s on {} threads.\n",
        pool.current_num_threads()
    );
    let md = write_sweep(a.out, &base, &s, &rows, &note).map_err(|e| e.to_string())?;
    print!("{md}");
    println!("wrote {}", a.out.join("sweep.csv").display());
    Ok(())
}
