//! Monte Carlo sweeps of a scenario (`furuta sweep`): many closed-loop runs with the plant's
//! parameters scaled by random factors (model mismatch) and/or random initial states, run in
//! parallel, with a table, a report and two figures.
//!
//! - **Mismatch** `a`: every scaled plant parameter `p` becomes `f p` with `f` drawn from an
//!   independent `U(1 - a, 1 + a)` (applied as a `[plant.params]` override on top of the
//!   scenario's own; the controller keeps its nominal model). By default every parameter of
//!   the plant's model is scaled except gravity `g` and those that are zero (scaling them
//!   changes nothing); [`SweepSettings::params`] picks others (a zero one is refused).
//! - **Random starts**: each state given a range `[lo, hi]` starts at a value drawn from
//!   `U(lo, hi)`; the other states keep the scenario's initial value.
//! - **Determinism**: run `i` draws from its own generator (splitmix64 seeded from
//!   `(seed, i)`), always in the same order (the model's parameters in `PARAMETER_NAMES` order,
//!   then the states in order), so the rows depend on the seed only, never on the number of
//!   threads or the order the runs finish in. The runs go to rayon's current thread pool
//!   (all cores by default; `ThreadPool::install` picks another).
//! - **Success**: the pendulum settles (`|e| < 0.05 rad` for good, `crate::metrics`'s
//!   settling time) at least 2 s before the run ends (before the pulse, if the scenario has
//!   one), with no bound violated in the plant and no period-2 input oscillation over those
//!   last 2 s ([`input_alternation`] at most [`ALTERNATION_LIMIT`]). `why` says what failed
//!   otherwise.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::closed_loop::{metrics_context, run_nmpc};
use crate::log::write_atomic;
use crate::metrics::{compute, Metrics};
use crate::scenario::{ParamOverride, Scenario, PLAUSIBLE_STATE};
use crate::scenario_nmpc::controller_for;
use plotters::prelude::*;
use rayon::prelude::*;

use crate::plot::{png_bytes, svg_text, PlotError, FONT};

/// The state names, in state order, as ranges name them.
pub const STATE_NAMES: [&str; 4] = ["theta0", "theta0_dot", "theta1", "theta1_dot"];

/// The most runs of one sweep (`--runs`): a million runs of a few seconds each is days of
/// work on a machine's cores, and the table of them already about a gigabyte of memory.
pub const MAX_RUNS: usize = 1_000_000;

/// How long a run must stay settled before its end to count as a success \[s\].
pub const HOLD: f64 = 2.0;

/// A bad sweep setting, said plainly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepError(pub String);

impl std::fmt::Display for SweepError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SweepError {}

impl From<PlotError> for SweepError {
    fn from(e: PlotError) -> Self {
        SweepError(e.to_string())
    }
}

/// A state's range of initial values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartRange {
    /// Index into the state (see [`STATE_NAMES`]).
    pub state: usize,
    /// Lower end.
    pub lo: f64,
    /// Upper end (>= `lo`).
    pub hi: f64,
}

impl StartRange {
    /// Reads `NAME=LO:HI` (e.g. `theta1=-0.5:0.5`).
    pub fn parse(text: &str) -> Result<StartRange, SweepError> {
        let bad = |why: String| {
            SweepError(format!(
                "--start-range `{text}`: {why} (expected NAME=LO:HI with NAME one of {}, e.g. theta1=-0.5:0.5)",
                STATE_NAMES.join(", ")
            ))
        };
        let (name, range) = text.split_once('=').ok_or_else(|| bad("no `=`".into()))?;
        let name = name.trim();
        let state = STATE_NAMES
            .iter()
            .position(|n| *n == name)
            .ok_or_else(|| bad(format!("unknown state `{name}`")))?;
        let (lo, hi) = range
            .split_once(':')
            .ok_or_else(|| bad("no `:` between the ends".into()))?;
        let num = |s: &str| -> Result<f64, SweepError> {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("`{}` is not a finite number", s.trim())))
        };
        let ends = [lo.trim(), hi.trim()];
        let (lo, hi) = (num(ends[0])?, num(ends[1])?);
        if let Some(typed) = ends
            .iter()
            .zip([lo, hi])
            .find(|(_, v)| v.abs() > PLAUSIBLE_STATE)
            .map(|(t, _)| t)
        {
            return Err(bad(format!(
                "`{typed}` is not a plausible state; each end must be within \
                 +-{PLAUSIBLE_STATE} (rad, rad/s), as in a scenario's initial_state"
            )));
        }
        if lo > hi {
            return Err(bad(format!(
                "the lower end {lo} is above the upper end {hi}"
            )));
        }
        Ok(StartRange { state, lo, hi })
    }
}

/// What a sweep varies.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSettings {
    /// Number of runs.
    pub runs: usize,
    /// The seed of every run's generator.
    pub seed: u64,
    /// Mismatch `a` in `[0, 1)`: factors from `U(1 - a, 1 + a)`; 0 scales nothing.
    pub mismatch: f64,
    /// The parameters to scale (`None`: all of the plant model's but `g` and the zero ones).
    pub params: Option<Vec<String>>,
    /// Random initial states (empty: the scenario's initial state).
    pub starts: Vec<StartRange>,
    /// Simulated time of each run (`None`: the scenario's).
    pub duration: Option<f64>,
}

impl Default for SweepSettings {
    fn default() -> Self {
        SweepSettings {
            runs: 100,
            seed: 1,
            mismatch: 0.0,
            params: None,
            starts: Vec::new(),
            duration: None,
        }
    }
}

impl SweepSettings {
    /// `--random-starts` without ranges: each state within +-0.5 (rad, rad/s) of the
    /// scenario's initial state.
    pub fn default_starts(base: &Scenario) -> Vec<StartRange> {
        (0..base.initial_state.len())
            .map(|state| StartRange {
                state,
                lo: base.initial_state[state] - 0.5,
                hi: base.initial_state[state] + 0.5,
            })
            .collect()
    }
}

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRow {
    /// Run index (0-based).
    pub index: usize,
    /// The factor of each scaled parameter, in the model's parameter order.
    pub factors: Vec<(String, f64)>,
    /// The initial state.
    pub initial_state: Vec<f64>,
    /// Swing-up time (`|e| < 0.1` for good) \[s\].
    pub t_up: Option<f64>,
    /// Settling time (`|e| < 0.05` for good) \[s\].
    pub settle: Option<f64>,
    /// max |u| [N m].
    pub max_abs_u: f64,
    /// Samples beyond a bound (u, du and theta1_dot together).
    pub violations: usize,
    /// Controller steps that were not ok.
    pub failed_steps: usize,
    /// Whether the run succeeded (module docs).
    pub success: bool,
    /// `ok`, or what failed.
    pub why: String,
}

/// A run's generator: the plant noise's splitmix64 ([`crate::plant::SplitMix64`]), seeded
/// per run from `(seed, index)`.
#[derive(Debug, Clone)]
pub struct SplitMix64(crate::plant::SplitMix64);

impl SplitMix64 {
    /// The generator of run `index` of a sweep seeded with `seed`.
    pub fn for_run(seed: u64, index: usize) -> Self {
        let s = crate::plant::SplitMix64::new(seed ^ 0x6A09_E667_F3BC_C909).next_u64();
        SplitMix64(crate::plant::SplitMix64::new(
            s ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// A draw from `U(lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.0.next_unit()
    }
}

/// The plant model's parameter names and the scenario's values of them (its overrides applied).
fn plant_params(base: &Scenario) -> Result<(Vec<&'static str>, Vec<f64>), SweepError> {
    let values = base.plant_params().map_err(|e| SweepError(e.to_string()))?;
    let info = crate::models::info(&base.plant.model)
        .ok_or_else(|| SweepError(format!("no model called \"{}\"", base.plant.model)))?;
    Ok((info.parameter_names.to_vec(), values))
}

/// Checks the settings against the scenario; returns the parameters to scale (their indices).
fn check(base: &Scenario, s: &SweepSettings) -> Result<Vec<usize>, SweepError> {
    if s.runs == 0 {
        return Err(SweepError("--runs: must be at least 1".into()));
    }
    if s.runs > MAX_RUNS {
        return Err(SweepError(format!(
            "--runs {}: more than the limit of {MAX_RUNS} runs",
            s.runs
        )));
    }
    if !(s.mismatch.is_finite() && (0.0..1.0).contains(&s.mismatch)) {
        return Err(SweepError(format!(
            "--mismatch {}: must be in [0, 1) (factors from U(1 - a, 1 + a) stay positive)",
            s.mismatch
        )));
    }
    if let Some(d) = s.duration {
        // The same checks as the file's `duration`, its `[limits]` included.
        base.with_duration(d, "--duration").map_err(SweepError)?;
    }
    for (k, r) in s.starts.iter().enumerate() {
        if r.state >= base.initial_state.len()
            || !(r.lo.is_finite() && r.hi.is_finite())
            || r.lo > r.hi
        {
            return Err(SweepError(format!(
                "start range {k}: {r:?} is not a range of a state"
            )));
        }
        if r.lo.abs() > PLAUSIBLE_STATE || r.hi.abs() > PLAUSIBLE_STATE {
            return Err(SweepError(format!(
                "start range of {}: [{}, {}] goes beyond +-{PLAUSIBLE_STATE} (rad, rad/s), the \
                 bound of a scenario's initial_state",
                STATE_NAMES.get(r.state).copied().unwrap_or("a state"),
                r.lo,
                r.hi
            )));
        }
        if s.starts[..k].iter().any(|o| o.state == r.state) {
            return Err(SweepError(format!(
                "--start-range: {} given twice",
                STATE_NAMES[r.state]
            )));
        }
    }
    let (names, _) = plant_params(base)?;
    match &s.params {
        None => {
            let (_, values) = plant_params(base)?;
            Ok((0..names.len())
                .filter(|&i| names[i] != "g" && values[i] != 0.0)
                .collect())
        }
        Some(list) => {
            let (_, values) = plant_params(base)?;
            let mut out = Vec::new();
            for p in list {
                let i = names.iter().position(|n| n == p).ok_or_else(|| {
                    SweepError(format!(
                        "--params: `{p}` is not a parameter of the plant's {:?} model (its parameters: {})",
                        base.plant.model,
                        names.join(", ")
                    ))
                })?;
                // A factor on zero is zero: the sweep would report factors that change nothing.
                if values[i] == 0.0 {
                    return Err(SweepError(format!(
                        "--params: `{p}` is 0 in the plant of {}, and a factor on 0 changes \
                         nothing: give it a value in the scenario's [plant.params] first",
                        base.file.display()
                    )));
                }
                if !out.contains(&i) {
                    out.push(i);
                }
            }
            out.sort_unstable();
            Ok(out)
        }
    }
}

/// The scenario of run `index`: its factors and initial state drawn, applied.
pub fn run_scenario(
    base: &Scenario,
    settings: &SweepSettings,
    index: usize,
) -> Result<(Scenario, Vec<(String, f64)>), SweepError> {
    let scaled = check(base, settings)?;
    Ok(draw(base, settings, &scaled, index))
}

fn draw(
    base: &Scenario,
    s: &SweepSettings,
    scaled: &[usize],
    index: usize,
) -> (Scenario, Vec<(String, f64)>) {
    let mut rng = SplitMix64::for_run(s.seed, index);
    let mut sc = base.clone();
    sc.name = format!("{}-sweep-{index}", base.name);
    if let Some(d) = s.duration {
        sc.duration = d;
    }
    let mut factors = Vec::new();
    if let Ok((names, values)) = plant_params(base) {
        // Every parameter draws, scaled or not, so that a factor does not depend on the list.
        for (i, name) in names.iter().enumerate() {
            let f = rng.uniform(1.0 - s.mismatch, 1.0 + s.mismatch);
            if s.mismatch > 0.0 && scaled.contains(&i) {
                sc.plant.params.retain(|o| o.name != *name);
                sc.plant.params.push(ParamOverride {
                    name: name.to_string(),
                    value: values[i] * f,
                    line: 0,
                });
                factors.push((name.to_string(), f));
            }
        }
    }
    for state in 0..sc.initial_state.len() {
        let v = rng.uniform(0.0, 1.0);
        if let Some(r) = s.starts.iter().find(|r| r.state == state) {
            sc.initial_state[state] = r.lo + (r.hi - r.lo) * v;
        }
    }
    (sc, factors)
}

/// The sustained period-2 (alternating-sign) part of the input over the 2 s before `end` (the
/// run's end, or its pulse's start): `|mean_k (-1)^k d_k|` of the second differences
/// `d_k = (u_k - 2 u_{k-1} + u_{k-2}) / 4`. Zero for a smooth input (a constant, a ramp), the
/// amplitude `a` of an oscillation `a (-1)^k` at half the sampling frequency, and small for
/// the jitter that sensor noise leaves on the input: white jitter of standard deviation `s`
/// gives about `s / sqrt(40)`, where the largest `|d_k|` (the measure until 18 December) was
/// about `1.5 s` and called the noise response of 6.5's stabilised runs (0.0010-0.0020 N m)
/// oscillations.
pub fn input_alternation(log: &crate::log::ClosedLoopLog, end: f64) -> f64 {
    let tail: Vec<f64> = log
        .rows
        .iter()
        .filter(|r| r.t < end && r.t >= end - 2.0)
        .map(|r| r.u[0])
        .collect();
    let n = tail.len().saturating_sub(2);
    if n == 0 {
        return 0.0;
    }
    let sum: f64 = tail
        .windows(3)
        .enumerate()
        .map(|(k, w)| {
            let d = (w[0] - 2.0 * w[1] + w[2]) / 4.0;
            if k % 2 == 0 {
                d
            } else {
                -d
            }
        })
        .sum();
    (sum / n as f64).abs()
}

/// Alternation of the input (see [`input_alternation`]) above which a run counts as
/// oscillating [N m].
pub const ALTERNATION_LIMIT: f64 = 1e-3;

fn outcome(sc: &Scenario) -> Result<(Metrics, f64, f64), String> {
    let log = run_nmpc(sc, |_, _| {}).map_err(|e| e.to_string())?;
    let end = log.rows.last().map(|r| r.t).unwrap_or(0.0);
    let window_end = sc.disturbance.pulse.map(|p| p.start).unwrap_or(end);
    // The alternation window includes the last sample of a run without a pulse.
    let alternation_end = sc.disturbance.pulse.map_or(end + log.ts, |p| p.start);
    Ok((
        compute(&log, &metrics_context(sc)),
        window_end,
        input_alternation(&log, alternation_end),
    ))
}

fn one_run(base: &Scenario, s: &SweepSettings, scaled: &[usize], index: usize) -> SweepRow {
    let (sc, factors) = draw(base, s, scaled, index);
    let mut row = SweepRow {
        index,
        factors,
        initial_state: sc.initial_state.clone(),
        t_up: None,
        settle: None,
        max_abs_u: f64::NAN,
        violations: 0,
        failed_steps: 0,
        success: false,
        why: String::new(),
    };
    match outcome(&sc) {
        Err(e) => row.why = e.replace([',', '\n'], ";"),
        Ok((m, window_end, alternation)) => {
            row.t_up = m.swing_up_time;
            row.settle = m.settling_time;
            row.max_abs_u = m.max_abs_u;
            row.violations =
                m.u_violations.count + m.du_violations.count + m.state_violations.count;
            row.failed_steps = m.failed_steps;
            let mut why = Vec::new();
            match m.settling_time {
                None => why.push("never settled".to_string()),
                Some(t) if t > window_end - HOLD + 1e-9 => {
                    why.push(format!("settled only at {t:.2} s (held < {HOLD} s)"))
                }
                Some(_) => {}
            }
            if row.violations > 0 {
                why.push(format!("{} bound violations", row.violations));
            }
            if alternation > ALTERNATION_LIMIT {
                why.push(format!(
                    "period-2 input oscillation ({alternation:.4} N m over the last 2 s)"
                ));
            }
            row.success = why.is_empty();
            row.why = if why.is_empty() {
                "ok".into()
            } else {
                why.join("; ")
            };
        }
    }
    row
}

/// Runs the sweep on rayon's current thread pool; `progress()` is called after each run
/// (from any thread). The rows come back in run order.
pub fn run_sweep(
    base: &Scenario,
    settings: &SweepSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<SweepRow>, SweepError> {
    let scaled = check(base, settings)?;
    // The base scenario's controller must build: otherwise every run fails the same way.
    controller_for(base, None).map_err(|e| SweepError(e.in_file(&base.file)))?;
    // The table of rows, allocated up front: a failure is an error, not an abort.
    let mut rows: Vec<SweepRow> = Vec::new();
    rows.try_reserve_exact(settings.runs).map_err(|e| {
        SweepError(format!(
            "--runs {}: cannot allocate the table of {} runs: {e}",
            settings.runs, settings.runs
        ))
    })?;
    rows.par_extend((0..settings.runs).into_par_iter().map(|i| {
        let r = one_run(base, settings, &scaled, i);
        progress();
        r
    }));
    Ok(rows)
}

fn opt(v: Option<f64>) -> String {
    v.map_or("never".into(), |v| format!("{v:.2}"))
}

/// `sweep.csv`: one line per run.
pub fn csv(rows: &[SweepRow]) -> String {
    let mut out = String::from("run");
    if let Some(r) = rows.first() {
        for (n, _) in &r.factors {
            let _ = write!(out, ",factor_{n}");
        }
    }
    for n in STATE_NAMES {
        let _ = write!(out, ",{n}_0");
    }
    out.push_str(",t_up,settle,max_abs_u,violations,failed_steps,success,why\n");
    for r in rows {
        let _ = write!(out, "{}", r.index);
        for (_, f) in &r.factors {
            let _ = write!(out, ",{f:.6}");
        }
        for v in &r.initial_state {
            let _ = write!(out, ",{v:.6}");
        }
        let _ = writeln!(
            out,
            ",{},{},{:.4},{},{},{},{}",
            opt(r.t_up),
            opt(r.settle),
            r.max_abs_u,
            r.violations,
            r.failed_steps,
            r.success,
            r.why.replace([',', '\n'], ";")
        );
    }
    out
}

/// The variables a sweep varied: the factors, then the random initial states.
fn variables(rows: &[SweepRow], settings: &SweepSettings) -> Vec<(String, Vec<f64>)> {
    let mut vars: Vec<(String, Vec<f64>)> = Vec::new();
    if let Some(first) = rows.first() {
        for (k, (n, _)) in first.factors.iter().enumerate() {
            vars.push((n.clone(), rows.iter().map(|r| r.factors[k].1).collect()));
        }
    }
    for r in &settings.starts {
        if r.hi > r.lo {
            vars.push((
                format!("{}_0", STATE_NAMES[r.state]),
                rows.iter().map(|row| row.initial_state[r.state]).collect(),
            ));
        }
    }
    vars
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    if a.len() < 2 {
        return 0.0;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// The variables ranked by influence: |correlation| of each with the run's score (its settling
/// time, a failure counting as `duration`, plus `duration` again so failures weigh most).
pub fn influence(rows: &[SweepRow], settings: &SweepSettings, duration: f64) -> Vec<(String, f64)> {
    let score: Vec<f64> = rows
        .iter()
        .map(|r| match (r.success, r.settle) {
            (true, Some(t)) => t,
            _ => 2.0 * duration,
        })
        .collect();
    let mut v: Vec<(String, f64)> = variables(rows, settings)
        .into_iter()
        .map(|(n, x)| {
            let c = correlation(&x, &score);
            (n, c)
        })
        .collect();
    v.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
    v
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos - pos.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + f * (sorted[j] - sorted[i])
}

fn distribution(values: impl Iterator<Item = f64>) -> String {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return "no run".into();
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    format!(
        "{} runs: min {:.2}, 5 % {:.2}, median {:.2}, mean {:.2}, 95 % {:.2}, max {:.2} s",
        v.len(),
        v[0],
        quantile(&v, 0.05),
        quantile(&v, 0.5),
        mean,
        quantile(&v, 0.95),
        v[v.len() - 1]
    )
}

/// The sweep's success rate, distributions and failures, as a markdown section (headings at
/// `level`).
pub fn markdown(
    base: &Scenario,
    settings: &SweepSettings,
    rows: &[SweepRow],
    level: usize,
) -> String {
    let h = "#".repeat(level);
    let duration = settings.duration.unwrap_or(base.duration);
    let ok = rows.iter().filter(|r| r.success).count();
    let mut out = format!("{h} Sweep of {}\n\n", base.name);
    let what = {
        let mut w = Vec::new();
        if settings.mismatch > 0.0 {
            let n = rows.first().map(|r| r.factors.len()).unwrap_or(0);
            w.push(format!(
                "{n} plant parameters each scaled by an independent U({:.2}, {:.2}) factor",
                1.0 - settings.mismatch,
                1.0 + settings.mismatch
            ));
        }
        for r in &settings.starts {
            w.push(format!(
                "{} from U({}, {})",
                STATE_NAMES[r.state], r.lo, r.hi
            ));
        }
        if w.is_empty() {
            "nothing varied".to_string()
        } else {
            w.join("; ")
        }
    };
    let _ = writeln!(
        out,
        "{} runs of {duration} s, seed {}: {what}. Success: settled (|e| < 0.05 rad for good) at least {HOLD} s before the end{}, no bound violated in the plant.\n",
        rows.len(),
        settings.seed,
        if base.disturbance.pulse.is_some() { " of the window before the pulse" } else { "" }
    );
    let _ = writeln!(
        out,
        "- success: {ok} of {} ({:.1} %)",
        rows.len(),
        100.0 * ok as f64 / rows.len().max(1) as f64
    );
    let _ = writeln!(
        out,
        "- swing-up time (|e| < 0.1 rad for good): {}",
        distribution(rows.iter().filter_map(|r| r.t_up))
    );
    let _ = writeln!(
        out,
        "- settling time (|e| < 0.05 rad for good): {}",
        distribution(rows.iter().filter_map(|r| r.settle))
    );
    let max_u = rows
        .iter()
        .map(|r| r.max_abs_u)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let _ = writeln!(out, "- max |u| over all runs: {max_u:.3} N m");
    let inf = influence(rows, settings, duration);
    if !inf.is_empty() {
        let top: Vec<String> = inf
            .iter()
            .take(4)
            .map(|(n, c)| format!("{n} ({c:+.2})"))
            .collect();
        let _ = writeln!(
            out,
            "- most influential (correlation with the settling time, a failure counting as 2 x the run): {}",
            top.join(", ")
        );
    }
    let failures: Vec<&SweepRow> = rows.iter().filter(|r| !r.success).collect();
    if failures.is_empty() {
        let _ = writeln!(out, "\nNo failure.");
    } else {
        let _ = writeln!(out, "\n{h}# Failures\n");
        let _ = writeln!(
            out,
            "| run | why | t_up [s] | settle [s] | initial state | factors |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|");
        for r in failures {
            let f: Vec<String> = r
                .factors
                .iter()
                .map(|(n, f)| format!("{n} {f:.3}"))
                .collect();
            let x: Vec<String> = r.initial_state.iter().map(|v| format!("{v:.3}")).collect();
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | [{}] | {} |",
                r.index,
                r.why,
                opt(r.t_up),
                opt(r.settle),
                x.join(", "),
                f.join(", ")
            );
        }
    }
    out
}

/// Size of the sweep figures \[px\].
pub const FIGURE_SIZE: (u32, u32) = (800, 500);

fn draw_histogram<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    rows: &[SweepRow],
) -> Result<(), PlotError> {
    let e = |w: &'static str| {
        move |x: plotters::drawing::DrawingAreaErrorKind<DB::ErrorType>| {
            PlotError(format!("{w}: {x}"))
        }
    };
    root.fill(&WHITE).map_err(e("background"))?;
    let t: Vec<f64> = rows.iter().filter_map(|r| r.t_up).collect();
    let bin = 0.05;
    // The axis ends at 3 s at most: later swing-ups are counted in the last bar, as said.
    let cap = 3.0;
    let hi = t.iter().copied().fold(0.0, f64::max).min(cap);
    let lo = t.iter().copied().fold(f64::INFINITY, f64::min).min(hi);
    let (lo, hi) = if t.is_empty() {
        (0.0, 1.0)
    } else {
        (
            ((lo / bin).floor() * bin - bin).max(0.0),
            (hi / bin).ceil() * bin + 2.0 * bin,
        )
    };
    let nbins = (((hi - lo) / bin).round() as usize).max(1);
    let mut counts = vec![0usize; nbins];
    let mut late = 0;
    for v in &t {
        if *v > cap {
            late += 1;
        }
        let k = (((v.min(cap) - lo) / bin + 1e-9).floor().max(0.0) as usize).min(nbins - 1);
        counts[k] += 1;
    }
    let cmax = counts.iter().copied().max().unwrap_or(0).max(1);
    let never = rows.len() - t.len();
    let mut notes = Vec::new();
    if late > 0 {
        notes.push(format!("{late} later than {cap} s in the last bar"));
    }
    if never > 0 {
        notes.push(format!("{never} never swung up"));
    }
    let x_desc = if notes.is_empty() {
        "swing-up time t_up [s] (bins of 50 ms)".to_string()
    } else {
        format!(
            "swing-up time t_up [s] (bins of 50 ms; {})",
            notes.join(", ")
        )
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, 0.0..(cmax as f64 * 1.1))
        .map_err(|x| PlotError(format!("histogram axes: {x}")))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("runs")
        .max_light_lines(1)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .x_label_formatter(&|v| crate::plot::tick_label(*v, 1))
        .y_label_formatter(&|v| crate::plot::tick_label(*v, 0))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|x| PlotError(format!("histogram grid: {x}")))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(k, &c)| {
            let x0 = lo + k as f64 * bin;
            Rectangle::new(
                [(x0 + 0.002, 0.0), (x0 + bin - 0.002, c as f64)],
                RGBColor(31, 119, 180).filled(),
            )
        }))
        .map_err(|x| PlotError(format!("histogram bars: {x}")))?;
    root.present().map_err(e("finishing the figure"))?;
    Ok(())
}

fn draw_scatter<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    axes: [(&str, &[f64]); 2],
    success: &[bool],
) -> Result<(), PlotError> {
    root.fill(&WHITE)
        .map_err(|x| PlotError(format!("background: {x}")))?;
    let range = |v: &[f64]| {
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let pad = 0.06 * (hi - lo).max(1e-6);
        (lo - pad, hi + pad)
    };
    let (x0, x1) = range(axes[0].1);
    let (y0, y1) = range(axes[1].1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|x| PlotError(format!("scatter axes: {x}")))?;
    chart
        .configure_mesh()
        .x_desc(axes[0].0)
        .y_desc(axes[1].0)
        .max_light_lines(1)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .x_label_formatter(&|v| crate::plot::tick_label(*v, 2))
        .y_label_formatter(&|v| crate::plot::tick_label(*v, 2))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|x| PlotError(format!("scatter grid: {x}")))?;
    let pts = |want: bool| {
        axes[0]
            .1
            .iter()
            .zip(axes[1].1)
            .zip(success)
            .filter(move |(_, &s)| s == want)
            .map(|((&x, &y), _)| (x, y))
            .collect::<Vec<_>>()
    };
    let ok = RGBColor(120, 170, 120);
    chart
        .draw_series(
            pts(true)
                .into_iter()
                .map(|p| Circle::new(p, 3, ok.filled())),
        )
        .map_err(|x| PlotError(format!("scatter: {x}")))?
        .label("success")
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, ok.filled()));
    let bad = RGBColor(210, 30, 30);
    chart
        .draw_series(
            pts(false)
                .into_iter()
                .map(|p| Cross::new(p, 6, bad.stroke_width(3))),
        )
        .map_err(|x| PlotError(format!("scatter: {x}")))?
        .label("failure")
        .legend(move |(x, y)| Cross::new((x + 10, y), 5, bad.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(|x| PlotError(format!("legend: {x}")))?;
    root.present()
        .map_err(|x| PlotError(format!("finishing the figure: {x}")))?;
    Ok(())
}

/// Writes `sweep.csv`, `sweep.md` and the figures `sweep-t_up.{svg,png}` and
/// `sweep-failures.{svg,png}` (the runs against the two most influential variables, failures
/// marked) into `dir`, each whole or not at all; returns the markdown.
pub fn write_sweep(
    dir: &Path,
    base: &Scenario,
    settings: &SweepSettings,
    rows: &[SweepRow],
    note: &str,
) -> Result<String, SweepError> {
    let io = |p: &Path| {
        let p: PathBuf = p.to_path_buf();
        move |e: std::io::Error| SweepError(format!("{}: {e}", p.display()))
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let p = dir.join("sweep.csv");
    write_atomic(&p, csv(rows).as_bytes()).map_err(io(&p))?;
    let mut md = markdown(base, settings, rows, 1);
    md.push_str(note);
    md.push_str(
        "\nFiles: `sweep.csv` (one line per run), `sweep-t_up.png` (histogram of the swing-up \
time), `sweep-failures.png` (the runs against the two most influential variables).\n",
    );
    let p = dir.join("sweep.md");
    write_atomic(&p, md.as_bytes()).map_err(io(&p))?;

    let title = format!("{}: swing-up time of {} runs", base.name, rows.len());
    let svg = svg_text(FIGURE_SIZE, |r| draw_histogram(r, &title, rows))?;
    let png = png_bytes(FIGURE_SIZE, |r| draw_histogram(r, &title, rows))?;
    for (ext, bytes) in [("svg", svg.into_bytes()), ("png", png)] {
        let p = dir.join(format!("sweep-t_up.{ext}"));
        write_atomic(&p, &bytes).map_err(io(&p))?;
    }

    let duration = settings.duration.unwrap_or(base.duration);
    let inf = influence(rows, settings, duration);
    let vars = variables(rows, settings);
    let pick = |k: usize| -> Option<(String, Vec<f64>)> {
        let name = &inf.get(k)?.0;
        vars.iter().find(|(n, _)| n == name).cloned()
    };
    if let (Some(a), Some(b)) = (pick(0), pick(1)) {
        let success: Vec<bool> = rows.iter().map(|r| r.success).collect();
        let failures = success.iter().filter(|s| !**s).count();
        let title = format!(
            "{}: {failures} failures of {} against the two most influential",
            base.name,
            rows.len()
        );
        let label = |n: &str| {
            if n.ends_with("_0") {
                format!("initial {} [rad or rad/s]", n.trim_end_matches("_0"))
            } else {
                format!("factor on {n}")
            }
        };
        let (la, lb) = (label(&a.0), label(&b.0));
        let axes = [(la.as_str(), a.1.as_slice()), (lb.as_str(), b.1.as_slice())];
        let svg = svg_text(FIGURE_SIZE, |r| draw_scatter(r, &title, axes, &success))?;
        let png = png_bytes(FIGURE_SIZE, |r| draw_scatter(r, &title, axes, &success))?;
        for (ext, bytes) in [("svg", svg.into_bytes()), ("png", png)] {
            let p = dir.join(format!("sweep-failures.{ext}"));
            write_atomic(&p, &bytes).map_err(io(&p))?;
        }
    }
    Ok(md)
}

/// The sweep `furuta run-all` includes: 100 runs of 6.2 (the first scenario whose name starts
/// with `6.2-` and runs the default controller, not the Hc = 2 one) with every plant parameter
/// scaled by U(0.8, 1.2), seed 1, written into `OUT/sweep-NAME/`; returns its section of
/// `summary.md` (empty without a 6.2 scenario).
pub fn run_all_section(scenarios: &[Scenario], out: &Path) -> Result<String, SweepError> {
    let Some(base) = scenarios
        .iter()
        .find(|s| s.name.starts_with("6.2-") && s.controller.prediction_feedback.is_none())
    else {
        return Ok(String::new());
    };
    let settings = SweepSettings {
        runs: 100,
        seed: 1,
        mismatch: 0.2,
        ..SweepSettings::default()
    };
    eprintln!(
        "sweeping {} ({} runs, plant parameters +-20 %) ...",
        base.name, settings.runs
    );
    let started = std::time::Instant::now();
    let rows = run_sweep(base, &settings, &|| {})?;
    let wall = started.elapsed().as_secs_f64();
    let sub = format!("sweep-{}", base.name);
    let note = format!(
        "\nWall time: {wall:.1} s on {} threads (`furuta sweep {} --mismatch 0.2 --runs 100 --seed 1`).\n",
        rayon::current_num_threads(),
        base.file.display()
    );
    write_sweep(&out.join(&sub), base, &settings, &rows, &note)?;
    let mut md = String::from("\n");
    md.push_str(&markdown(base, &settings, &rows, 2));
    md.push_str(&note);
    md.push_str(&format!(
        "\nPer run: `{sub}/sweep.csv`; figures `{sub}/sweep-t_up.png` and `{sub}/sweep-failures.png`.\n"
    ));
    Ok(md)
}
