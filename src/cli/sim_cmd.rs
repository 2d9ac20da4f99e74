//! `furuta simulate`, `furuta run-all` (also `furuta` with no subcommand) and `furuta control`.

use crate::closed_loop::{
    estimator_from_scenario, metrics_context, run, AppliedInputs, ClosedLoopError,
};
use crate::log::ClosedLoopLog;
use crate::metrics::{Limits, Metrics};
use crate::report::{write_comparison, write_run, write_summary_with, Staging};
use crate::scenario::Scenario;
use crate::scenario_nmpc::controller_for;
use runtime::estimator::Estimator;
use serde_json::{json, Value};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One finished run: its scenario, log and metrics.
pub struct Run {
    /// The scenario (with the settings actually used).
    pub scenario: Scenario,
    /// The closed-loop log.
    pub log: ClosedLoopLog,
    /// Its summary.
    pub metrics: Metrics,
}

/// Runs one scenario's closed loop (no files written), showing progress on stderr when
/// `progress` is set.
pub fn simulate_scenario(scenario: &Scenario, progress: bool) -> Result<Run, String> {
    simulate_or_diverge(scenario, progress).map_err(|(e, _)| e)
}

/// [`simulate_scenario`], and on a closed loop that diverged (the plant's state non-finite)
/// its log up to the divergence beside the message.
fn simulate_or_diverge(
    scenario: &Scenario,
    progress: bool,
) -> Result<Run, (String, Option<Box<ClosedLoopLog>>)> {
    let mut controller =
        controller_for(scenario, None).map_err(|e| (e.in_file(&scenario.file), None))?;
    let started = Instant::now();
    let name = scenario.name.clone();
    let mut on_progress_line = false;
    let log = run(scenario, controller.as_mut(), |k, n| {
        if progress && (k % 100 == 0 || k == n) {
            on_progress_line = k != n;
            eprint!(
                "\r  {name}: {:>5.1} s of {:.1} s simulated",
                k as f64 * scenario.controller.ts,
                n as f64 * scenario.controller.ts
            );
            if k == n {
                eprintln!("  ({:.2} s wall)", started.elapsed().as_secs_f64());
            }
        }
    })
    .map_err(|e| {
        // End the progress line, so that the message starts a line of its own.
        if on_progress_line {
            eprintln!();
        }
        let message = e.in_file(&scenario.file);
        match e {
            ClosedLoopError::Diverged { log, .. } => (message, Some(log)),
            _ => (message, None),
        }
    })?;
    let metrics = crate::metrics::compute(&log, &metrics_context(scenario));
    Ok(Run {
        scenario: scenario.clone(),
        log,
        metrics,
    })
}

fn limits(s: &Scenario) -> Limits {
    metrics_context(s).bounds
}

/// The largest `lambda ts` (the unstable mode's growth per sample, as a logarithm) that
/// [`warn_about`] lets pass without a warning.
pub const MAX_UNSTABLE_GROWTH_PER_SAMPLE: f64 = 1.5;

/// What is legal in a scenario but probably not meant, said on stderr before it runs: a
/// sample time long against the reference's unstable mode
/// ([`crate::scenario_nmpc::reference_instability`]), a pulse that starts after the run ends
/// (a shortened copy of a scenario keeps its pulse).
pub fn warn_about(s: &Scenario) {
    // Samples long against the reference's unstable mode: the Furuta pendulum (rate 9.65 /s
    // upright) swings up and holds with ts = 0.15 s (lambda ts = 1.45), more slowly at each
    // step up from 0.05 s, and at 0.2 s (1.93) its QPs fail from the first swing on.
    if let Some((lambda, _)) = crate::scenario_nmpc::reference_instability(s) {
        let ts = s.controller.ts;
        if lambda * ts > MAX_UNSTABLE_GROWTH_PER_SAMPLE {
            eprintln!(
                "{}: warning: key `controller.ts`: at the reference the controller model's \
                 unstable mode grows by {:.1}x per sample (rate {:.2} /s, ts = {} s): a sampled \
                 controller can hardly hold it, expect failed steps; ts <= {:.3} s keeps the \
                 growth below {:.1}x",
                s.file.display(),
                (lambda * ts).exp(),
                lambda,
                ts,
                MAX_UNSTABLE_GROWTH_PER_SAMPLE / lambda,
                MAX_UNSTABLE_GROWTH_PER_SAMPLE.exp()
            );
        }
    }
    if let Some(p) = s.disturbance.pulse {
        if p.start >= s.duration {
            eprintln!(
                "{}: warning: key `disturbance.pulse.start`: the pulse starts at {} s, after \
                 the run ends ({} s): it never acts",
                s.file.display(),
                p.start,
                s.duration
            );
        }
    }
}

/// `furuta simulate SCENARIO [--out DIR] [--seed-settings]`.
pub fn simulate(path: &Path, out: &Path, seed_settings: bool) -> i32 {
    let scenario = match Scenario::load(path) {
        Ok(s) if seed_settings => s.with_seed_settings(),
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return 1;
        }
    };
    match simulate_and_write(&scenario, out) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{e}");
            1
        }
    }
}

/// Simulates one scenario and writes its CSV, plots and replay page into `out` (whole or not
/// at all), then prints its metrics row.
pub fn simulate_and_write(scenario: &Scenario, out: &Path) -> Result<(), String> {
    crate::report::check_out_dir(out)?;
    warn_about(scenario);
    let r = match simulate_or_diverge(scenario, true) {
        Ok(r) => r,
        // A diverged loop: its files up to the divergence, to see how it went.
        Err((e, Some(partial))) => {
            let written = write_files(scenario, &partial, out).map(|_| ());
            return Err(match written {
                Ok(()) => format!(
                    "{e}; its CSV, plots and replay page up to there are in {}",
                    out.display()
                ),
                Err(w) => format!("{e}; writing its files up to there failed too: {w}"),
            });
        }
        Err((e, None)) => return Err(e),
    };
    let m = write_files(&r.scenario, &r.log, out)?;
    warn_about_fallbacks(scenario, &r.log);
    let text = format!(
        "{}\nwrote {}\n",
        crate::metrics::markdown_table(&[(r.scenario.name.clone(), limits(&r.scenario), m)]),
        out.join(format!("{}.csv", r.scenario.name)).display()
    );
    crate::cli::print_stdout(&text)
        .map_err(|e| format!("furuta simulate: {e} (the results are written)"))
}

/// A run's CSV, plots and replay page into `out` (whole or not at all); its metrics.
fn write_files(scenario: &Scenario, log: &ClosedLoopLog, out: &Path) -> Result<Metrics, String> {
    Staging::begin(out).and_then(|staging| {
        let m = write_run(staging.dir(), scenario, log).map_err(|e| e.to_string())?;
        let replay = crate::replay::ReplayRun {
            scenario,
            log,
            metrics: &m,
        };
        // The page of the output folder, with this run added, written with the run's files
        // (the page draws the Furuta rig: other mechanisms are left out of it).
        if scenario.is_furuta() {
            crate::replay::update_index(out, staging.dir(), &replay).map_err(|e| e.to_string())?;
        }
        staging.commit()?;
        Ok(m)
    })
}

/// A run whose controller fell back at some steps (its plan not used: a failed QP, a
/// non-finite solution) says so on stderr, with the first time and the count of each status:
/// the summary's "failed steps" column is easy to miss.
pub fn warn_about_fallbacks(s: &Scenario, log: &crate::log::ClosedLoopLog) {
    let failed: Vec<&crate::log::LogRow> = log.rows.iter().filter(|r| !r.ok).collect();
    let Some(first) = failed.first() else {
        return;
    };
    let mut counts: Vec<(&str, usize)> = Vec::new();
    for r in &failed {
        match counts.iter_mut().find(|(w, _)| *w == r.status) {
            Some((_, n)) => *n += 1,
            None => counts.push((&r.status, 1)),
        }
    }
    let list: Vec<String> = counts.iter().map(|(w, n)| format!("{w} {n}")).collect();
    eprintln!(
        "{}: warning: {} of {} steps fell back (no new plan: the input is the last plan's \
         next one, or the input reference once that is used up), the first at t = {:.2} s: \
         {}; see the CSV's status column",
        s.file.display(),
        failed.len(),
        log.rows.len(),
        first.t,
        list.join(", ")
    );
}

/// The scenario files of a directory, sorted by name.
fn scenario_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: cannot read the scenario directory: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(format!("{}: no scenario files (*.toml)", dir.display()));
    }
    Ok(v)
}

/// Step [N m] of the scan in [`largest_rejected_pulse`].
pub const PULSE_SCAN_STEP: f64 = 0.0005;

/// The largest pulse magnitude (same start and duration as the scenario's pulse) below which
/// every tested magnitude is rejected (the pendulum back within 0.05 rad of upright within
/// 2 s and staying, no fallback step: [`crate::metrics::rejects_pulse`]), scanning up from
/// [`PULSE_SCAN_STEP`] in steps of it; returns (largest rejected, first not rejected). A scan
/// rather than a bisection: the rejected set need not be an interval (a bisection steps over
/// a hole). `None` without a pulse; the scan stops at 1 N m.
pub fn largest_rejected_pulse(base: &Scenario) -> Option<(f64, f64)> {
    let pulse = base.disturbance.pulse?;
    let rejects = |magnitude: f64| -> bool {
        let mut s = base.clone();
        s.disturbance.pulse = Some(crate::scenario::Pulse { magnitude, ..pulse });
        // Enough time after the pulse to see recovery (or a fall).
        s.duration = (pulse.start + pulse.duration + 4.0).min(base.duration);
        simulate_scenario(&s, false).is_ok_and(|r| crate::metrics::rejects_pulse(&r.metrics))
    };
    let sign = if pulse.magnitude < 0.0 { -1.0 } else { 1.0 };
    let mut last_rejected = 0.0;
    for k in 1..=(1.0 / PULSE_SCAN_STEP) as usize {
        let m = k as f64 * PULSE_SCAN_STEP;
        if !rejects(sign * m) {
            return Some((last_rejected, m));
        }
        last_rejected = m;
    }
    Some((last_rejected, f64::INFINITY))
}

/// `furuta run-all`: every scenario of `scenarios` (working settings and the seed's exact
/// settings), the 6.3 comparison figure, the largest rejected pulse, and `summary.md`.
pub fn run_all(scenarios: &Path, out: &Path, pulse_search: bool) -> i32 {
    match run_all_inner(scenarios, out, pulse_search) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("{e}");
            1
        }
    }
}

fn run_all_inner(scenarios: &Path, out: &Path, pulse_search: bool) -> Result<(), String> {
    crate::report::check_out_dir(out)?;
    let files = scenario_files(scenarios)?;
    // Read every file first: a bad file is refused before anything runs.
    let loaded = files
        .iter()
        .map(|f| Scenario::load(f).map_err(|e| e.to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    loaded.iter().for_each(warn_about);
    let started = Instant::now();
    let staging = Staging::begin(out)?;
    let total: usize = loaded.iter().map(|s| 1 + usize::from(s.is_furuta())).sum();
    let mut runs: Vec<Run> = Vec::new();
    // A run that fails is reported and the others go on: their results are kept.
    let mut failed: Vec<(String, String)> = Vec::new();
    for (i, s) in loaded
        .iter()
        .flat_map(|s| {
            // The seed's exact settings are the Furuta pendulum's: compared only there.
            let seed = s.is_furuta().then(|| s.with_seed_settings());
            std::iter::once(s.clone()).chain(seed)
        })
        .enumerate()
    {
        eprintln!("[{}/{total}] {}", i + 1, s.name);
        match simulate_scenario(&s, true) {
            Ok(r) => runs.push(r),
            Err(e) => {
                eprintln!("  {} failed: {e}", s.name);
                failed.push((s.name.clone(), e));
            }
        }
    }
    let mut rows = Vec::new();
    for r in &runs {
        let m = write_run(staging.dir(), &r.scenario, &r.log).map_err(|e| e.to_string())?;
        rows.push((r.scenario.name.clone(), limits(&r.scenario), m));
    }
    let out_final = out;
    let out = staging.dir();
    let pair: Vec<(&str, &Scenario, &ClosedLoopLog)> = runs
        .iter()
        .filter(|r| {
            // Q2 against Q3 with our default controller (not the seed's settings, not Hc = 2).
            r.scenario.name.starts_with("6.3-")
                && !r.scenario.name.ends_with("-seed")
                && r.scenario.controller.prediction_feedback.is_none()
        })
        .map(|r| (r.scenario.name.as_str(), &r.scenario, &r.log))
        .collect();
    if pair.len() >= 2 {
        write_comparison(out, "6.3-comparison", &pair).map_err(|e| e.to_string())?;
    }
    let mut extra = String::new();
    if pulse_search {
        if let Some(base) = loaded.iter().find(|s| {
            s.disturbance.pulse.is_some()
                && s.noise.is_none()
                && s.controller.prediction_feedback.is_none()
        }) {
            eprintln!("searching the largest rejected pulse on {} ...", base.name);
            if let Some((lo, hi)) = largest_rejected_pulse(base) {
                let p = base.disturbance.pulse.map(|p| p.duration).unwrap_or(0.0);
                extra = format!(
                    "\n## Largest rejected pulse\n\nOn `{}` (a {p} s pulse on the pendulum at t = {} s), scanning the magnitude up in steps of {PULSE_SCAN_STEP} N m: every pulse is rejected (back within 0.05 rad of upright within 2 s and staying, no fallback step) up to {lo:.4} N m; {hi:.4} N m is not.\n",
                    base.name,
                    base.disturbance.pulse.map(|p| p.start).unwrap_or(0.0)
                );
            }
        }
    }
    extra.push_str(&crate::sweep::run_all_section(&loaded, out).map_err(|e| e.to_string())?);
    if !failed.is_empty() {
        extra.push_str("\n## Failed runs\n\n");
        for (name, e) in &failed {
            extra.push_str(&format!("- `{name}`: {}\n", e.replace('\n', " ")));
        }
    }
    write_summary_with(out, &rows, &extra).map_err(|e| e.to_string())?;
    // The replay page draws the Furuta rig: the other mechanisms' runs are in the CSVs and
    // figures.
    let replay: Vec<crate::replay::ReplayRun<'_>> = runs
        .iter()
        .zip(&rows)
        .filter(|(r, _)| r.scenario.is_furuta())
        .map(|(r, (_, _, m))| crate::replay::ReplayRun {
            scenario: &r.scenario,
            log: &r.log,
            metrics: m,
        })
        .collect();
    crate::replay::write_index(out, &replay).map_err(|e| e.to_string())?;
    staging.commit()?;
    crate::cli::print_stdout(&format!(
        "{}\n{extra}\nall scenarios in {:.1} s; results in {}\n",
        crate::metrics::markdown_table(&rows),
        started.elapsed().as_secs_f64(),
        out_final.display()
    ))
    .map_err(|e| format!("furuta run-all: {e} (the results are written)"))?;
    if failed.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "furuta run-all: {} of {total} runs failed ({}); the others' results are in {}",
            failed.len(),
            failed
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            out_final.display()
        ))
    }
}

/// `furuta control SCENARIO`: the scenario's controller (and estimator) against an outside
/// plant, one JSON line per sample on stdin, one answer line per sample on stdout.
pub fn control<R: BufRead, W: Write, E: Write>(path: &Path, input: R, out: W, mut err: E) -> i32 {
    let scenario = match Scenario::load(path) {
        Ok(s) => s,
        Err(e) => {
            let _ = writeln!(err, "{e}");
            return 1;
        }
    };
    warn_about(&scenario);
    struct Job<'a, R, W, E> {
        scenario: &'a Scenario,
        input: R,
        out: W,
        err: E,
    }
    impl<R: BufRead, W: Write, E: Write> crate::models::TunableJob for Job<'_, R, W, E> {
        type Output = i32;
        fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
            self,
            model: C,
            _outputs: runtime::OutputEval<C, NX, NU>,
        ) -> i32
        where
            C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
        {
            control_loop::<C, R, W, E, NX, NU, ND, NZ>(
                self.scenario,
                model,
                self.input,
                self.out,
                self.err,
            )
        }
    }
    let model = scenario.controller.model.clone();
    let job = Job {
        scenario: &scenario,
        input,
        out,
        err,
    };
    match crate::models::run_tunable_model(&model, job) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{}: {e}", scenario.file.display());
            1
        }
    }
}

/// [`control`] on the scenario's controller model.
fn control_loop<C, R, W, E, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
    scenario: &Scenario,
    model: C,
    input: R,
    mut out: W,
    mut err: E,
) -> i32
where
    C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
    R: BufRead,
    W: Write,
    E: Write,
{
    let mut controller = match controller_for(scenario, None) {
        Ok(c) => c,
        Err(e) => {
            let _ = writeln!(err, "{}", e.in_file(&scenario.file));
            return 1;
        }
    };
    // The estimator is built at the first measurement (it starts there); a scenario whose
    // estimator cannot be built is refused now, as `simulate` refuses it.
    let x0: [f64; NX] = crate::models::array(&scenario.initial_state);
    if let Err(e) = estimator_from_scenario::<C, NX, NU, ND, NZ>(scenario, model, x0) {
        let _ = writeln!(err, "{}: estimator: {e}", scenario.file.display());
        return 1;
    }
    let mut estimator: Option<Estimator<C, NX, NU, ND, NZ>> = None;
    let mut applied = AppliedInputs::<NU>::new(scenario.controller.delay, scenario.controller.ts);
    let mut first = true;
    let mut t_prev: Option<f64> = None;
    // Samples in a row whose `t` did not increase, and whether the clock was just taken as
    // reset.
    let (mut backwards, mut clock_reset) = (0usize, false);
    let ts = scenario.controller.ts;
    // An answer later than the sample time misses the next sample.
    let deadline_us = scenario.controller.ts * 1e6;
    let mut u_prev = [0.0f64; NU];
    // The last estimate the controller used, for the answers to bad lines.
    let mut last_estimate: Option<([f64; NX], [f64; ND])> = None;
    let u_max = scenario.controller.u_max.unwrap_or(f64::INFINITY);
    for (i, line) in crate::cli::lines(input).enumerate() {
        let lineno = i + 1;
        let line = match line {
            Ok(crate::cli::Line::Text(l)) => Ok(l),
            Ok(crate::cli::Line::NotUtf8(msg)) => Err(msg),
            Err(e) => {
                let _ = writeln!(err, "line {lineno}: cannot read standard input: {e}");
                return 1;
            }
        };
        if line.as_ref().is_ok_and(|l| l.trim().is_empty()) {
            continue;
        }
        let started = Instant::now();
        let sample = line
            .and_then(|l| parse_sample::<NX>(&l))
            .and_then(|(t, y)| match t_prev {
                // The plant's clock was reset (or one glitch was far ahead): after
                // CLOCK_RESET_AFTER samples in a row that do not increase, the new clock is
                // taken rather than ignoring the plant for good.
                Some(tp) if t <= tp && backwards + 1 >= CLOCK_RESET_AFTER => {
                    clock_reset = true;
                    Ok((t, y))
                }
                Some(tp) if t <= tp => {
                    backwards += 1;
                    Err(format!(
                        "`t` = {t:?} does not increase (the previous sample's t = {tp:?}): sample \
                         ignored ({backwards} in a row; the clock is taken as reset after \
                         {CLOCK_RESET_AFTER})"
                    ))
                }
                _ => Ok((t, y)),
            });
        let answer = match sample {
            Ok((t, y)) => {
                backwards = 0;
                // Samples missed since the last one (the plant held the last input over
                // them): the estimator predicts over them; after a long gap it restarts.
                let gap = match t_prev {
                    Some(tp) if !clock_reset => t - tp,
                    _ => 0.0,
                };
                let missed = (gap / ts).round() - 1.0;
                let long_gap = missed > MAX_PREDICTED_GAP;
                let reset_note = clock_reset.then(|| "the clock was reset: ".to_string());
                clock_reset = false;
                t_prev = Some(t);
                if long_gap {
                    estimator = None;
                }
                let est = match &mut estimator {
                    Some(e) => e,
                    None => match estimator_from_scenario(scenario, model, y) {
                        Ok(e) => estimator.insert(e),
                        Err(e) => {
                            let _ = writeln!(
                                err,
                                "line {lineno}: {}: estimator: {e}",
                                scenario.file.display()
                            );
                            return 1;
                        }
                    },
                };
                let gap_note = if long_gap {
                    Some(format!(
                        "a gap of {gap:?} s since the last sample (more than \
                         {MAX_PREDICTED_GAP} samples): restarted at the measurement; "
                    ))
                } else if missed >= 1.0 {
                    for _ in 0..missed as usize {
                        let _ = applied.advance(est, u_prev);
                    }
                    Some(format!(
                        "{missed} sample(s) missed before this one: predicted over them with \
                         the last input; "
                    ))
                } else {
                    None
                };
                // A rejected measurement (an outlier, see runtime::estimator::Gate): the
                // controller gets the prediction, never the measurement itself.
                let (x, d, note) = match est.update(&y) {
                    Ok(v) => {
                        let note = match est {
                            Estimator::Ekf(e) if e.gate_counts().last_restarted => {
                                "restarted at the measurement (after repeated outliers)".into()
                            }
                            Estimator::Ekf(_) => "updated".to_string(),
                            Estimator::Off => "off".to_string(),
                        };
                        (v.x, v.d, note)
                    }
                    Err(e) => match est.prior() {
                        Some(p) => (p.x, p.d, e.to_string()),
                        None => (y, [0.0; ND], e.to_string()),
                    },
                };
                last_estimate = Some((x, d));
                if first {
                    // The first plan, before the first answer (as the simulator's warm-up).
                    controller.warm_up(&x, &d);
                    first = false;
                }
                controller.observe(&y);
                let o = controller.step(t, &x, &d);
                let u: [f64; NU] = o.input().unwrap_or(u_prev);
                // With a dead time the estimate describes t - delay: the update spans the
                // inputs applied then (crate::closed_loop::AppliedInputs).
                let _ = applied.advance(est, u);
                u_prev = u;
                let solve_us = started.elapsed().as_secs_f64() * 1e6;
                json!({
                    "u": one_or_many(&u),
                    "status": o.status,
                    "solve_us": round_us(solve_us),
                    "deadline_missed": solve_us > deadline_us,
                    "xhat": x.to_vec(),
                    "dhat": d.to_vec(),
                    "estimator": format!(
                        "{}{}{note}",
                        reset_note.unwrap_or_default(),
                        gap_note.unwrap_or_default()
                    ),
                })
            }
            Err(msg) => {
                // Said on stderr too (the answer's status says it to the plant).
                let _ = writeln!(err, "line {lineno}: {msg}");
                // The previous plan's next input, bounded; the estimator is not advanced.
                let planned = controller
                    .planned_input(1)
                    .filter(|u| u.len() == NU)
                    .map(|u| crate::models::array::<NU>(&u))
                    .unwrap_or(u_prev);
                let u = planned.map(|v| {
                    if v.is_finite() {
                        v.clamp(-u_max, u_max)
                    } else {
                        0.0
                    }
                });
                let solve_us = started.elapsed().as_secs_f64() * 1e6;
                // Every documented field: the last estimate (null before the first good
                // line); the estimator did not run on this line.
                let (xhat, dhat) = match &last_estimate {
                    Some((x, d)) => (json!(x.to_vec()), json!(d.to_vec())),
                    None => (Value::Null, Value::Null),
                };
                json!({
                    "u": one_or_many(&u),
                    "status": format!("bad_input_line_{lineno}: {msg}"),
                    "solve_us": round_us(solve_us),
                    "deadline_missed": solve_us > deadline_us,
                    "xhat": xhat,
                    "dhat": dhat,
                    "estimator": BAD_LINE_ESTIMATOR,
                })
            }
        };
        if let Err(e) = writeln!(out, "{answer}").and_then(|_| out.flush()) {
            let _ = writeln!(
                err,
                "furuta control: cannot write the answer to line {lineno} to standard output: {e}"
            );
            return 1;
        }
        // The work the answer does not wait for (the online identification's fit); a model
        // it adopts serves the next sample, the EKF's included (as in the simulator).
        controller.after_step();
        if let Some(values) = controller.model_update() {
            if let (Some(est), Some(m)) = (
                estimator.as_mut(),
                crate::identification::with_parameters(model, &values),
            ) {
                est.set_model(m);
            }
        }
    }
    0
}

/// `furuta control`: samples in a row whose `t` does not increase after which the plant's
/// clock is taken as reset (the sample is then used, and the timing starts again from it).
pub const CLOCK_RESET_AFTER: usize = 3;

/// `furuta control`: the most samples missed in a row (a gap in `t`) that the estimator
/// predicts over with the last input; after a longer gap it restarts at the measurement.
pub const MAX_PREDICTED_GAP: f64 = 20.0;

/// `furuta control`: the `estimator` field of the answer to a bad input line (the estimator
/// was not given it; `xhat` and `dhat` are the last estimate, null before the first).
pub const BAD_LINE_ESTIMATOR: &str = "not_run";

/// `furuta control`: the largest magnitude of a measured value (rad, rad/s, or the model's
/// units); a line with a larger one (an arm wound up 160 000 turns, a sensor's overflow
/// value) is a bad input line, answered with the previous plan's next input.
pub const MAX_MEASUREMENT: f64 = 1e6;

/// A time in microseconds rounded to 0.1 us, as `control`'s answers print it (a clock read
/// twice is not finer than that; `31.229000000000003` says nothing more than `31.2`).
pub fn round_us(us: f64) -> f64 {
    (us * 10.0).round() / 10.0
}

/// An input as JSON: a number for a single input (the seed's pendulum), else an array.
fn one_or_many(u: &[f64]) -> Value {
    match u {
        [v] => json!(v),
        _ => json!(u),
    }
}

fn parse_sample<const NX: usize>(line: &str) -> Result<(f64, [f64; NX]), String> {
    let v: Value = serde_json::from_str(line).map_err(|e| format!("not valid JSON: {e}"))?;
    let t = v
        .get("t")
        .and_then(Value::as_f64)
        .ok_or("missing or non-numeric `t`")?;
    let y = v
        .get("y")
        .and_then(Value::as_array)
        .ok_or(format!("missing `y` ({NX} numbers)"))?;
    if y.len() != NX {
        return Err(format!("`y` has {} values, expected {NX}", y.len()));
    }
    let mut out = [0.0; NX];
    for (k, e) in y.iter().enumerate() {
        out[k] = e
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or(format!("`y[{k}]` is not a finite number"))?;
        if out[k].abs() > MAX_MEASUREMENT {
            return Err(format!(
                "`y[{k}]` = {:e} is beyond +-{MAX_MEASUREMENT:e}: not a measurement of the rig",
                out[k]
            ));
        }
    }
    if !t.is_finite() {
        return Err("`t` is not finite".into());
    }
    Ok((t, out))
}
