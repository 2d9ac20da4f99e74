//! Summary metrics of a closed-loop run, and the markdown table of `results/summary.md`.
//!
//! # Definitions
//!
//! All are computed from the log's samples (the plant's true state at each controller sample).
//! The pendulum is one angle coordinate of the model ([`MetricsContext::pendulum`]: `theta1`
//! of the Furuta pendulum, `phi` of the cart-pole) with its reference `r` (upright, `pi`); its
//! error is `e(t) = wrap(theta1(t) - r)`, the distance to the *nearest* branch of the
//! reference (`r (mod 2 pi)`), wrapped into `(-pi, pi]`.
//!
//! - **swing-up time**: the first sample time from which `|e| < 0.1 rad` holds at every later
//!   sample of the window (the definition);
//! - **settling time**: the same with the band `|e| < 0.05 rad` (the band the issue asks the
//!   pendulum to stay in after settling);
//! - the *window* is the whole run, or, when the run has a disturbance pulse, the samples
//!   before the pulse starts; the pulse's effect is reported separately as the **peak
//!   deviation** (max `|e|` from the pulse on) and the **recovery time** (from the pulse's start
//!   until `|e| < 0.05` holds to the end);
//! - **overshoot**: how far theta1 passes the upright on its first crossing: with `k` the first
//!   sample where `e` changes sign with `|e| < pi/2` on both sides (a crossing of the upright,
//!   not of the hanging position), `max(s * e_j)` over the window's samples `j >= k`, `s` the
//!   sign of `e` just after the crossing (so it is >= 0); `None` if `e` never changes sign;
//! - **max |u|**, **max |du|** with `du_k = u_k - u_{k-1}` and `u_{-1} = 0` (over every input),
//!   **max |pendulum rate|** at the plant's resolution (each row's `peak_abs`, the largest over
//!   the plant's integration steps in its sample interval, and the sampled value);
//! - **violations** of each bound given: the number of samples (for state bounds: sample
//!   intervals, at the plant's resolution, summed over the bounded states) beyond it by more
//!   than 1e-9, and the worst excess;
//! - **input energy**: `sum u_k^2 Ts` [N^2 m^2 s];
//! - **steady-state base error**: the mean of `x_0 - r_0` (theta0 of the Furuta pendulum, the
//!   cart's position of the cart-pole) over the last 2 s of the run;
//! - **RMS after settling**: the RMS of `e` from the settling time (or, if it never settles, the
//!   swing-up time) to the end of the run, leaving out the disturbance's response (from the
//!   pulse's start until its recovery time; to the end if it never recovers);
//! - **solver time**: median and max of the per-step solve times; and the number of steps whose
//!   status was not ok.

use std::f64::consts::FRAC_PI_2;

use crate::log::ClosedLoopLog;

/// Limits to count violations against (`None`: not checked).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Limits {
    /// |u| <= u_max (every input).
    pub u_max: Option<f64>,
    /// |du| <= du_max per sample (every input).
    pub du_max: Option<f64>,
    /// State bounds `|x_i| <= max` as `(i, max)`, checked at the plant's resolution.
    pub state_max: Vec<(usize, f64)>,
}

/// Violations of one bound.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Violation {
    /// Samples beyond the bound (by more than 1e-9).
    pub count: usize,
    /// The largest excess over the bound (0 if none).
    pub worst: f64,
}

/// What the metrics need to know besides the log.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsContext {
    /// The bounds of the scenario.
    pub bounds: Limits,
    /// The start of the disturbance pulse, if any.
    pub disturbance_start: Option<f64>,
    /// The state index of the pendulum's angle (2, `theta1`, for the Furuta pendulum).
    pub pendulum: usize,
    /// Its reference (`pi`: upright).
    pub pendulum_reference: f64,
    /// The state index of the pendulum's rate (3, `theta1_dot`).
    pub pendulum_rate: usize,
    /// The reference of state 0 (theta0: 0 in every seed scenario).
    pub base_reference: f64,
}

impl Default for MetricsContext {
    /// The Furuta pendulum's: theta1 to `pi`, its rate theta1_dot, no bounds, no pulse.
    fn default() -> Self {
        MetricsContext {
            bounds: Limits::default(),
            disturbance_start: None,
            pendulum: 2,
            pendulum_reference: std::f64::consts::PI,
            pendulum_rate: 3,
            base_reference: 0.0,
        }
    }
}

/// The summary of one run (see the module docs for the definitions).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metrics {
    /// Swing-up time \[s\].
    pub swing_up_time: Option<f64>,
    /// Settling time \[s\].
    pub settling_time: Option<f64>,
    /// Overshoot \[rad\].
    pub overshoot: Option<f64>,
    /// Peak |e| from the disturbance's start on \[rad\].
    pub disturbance_peak: Option<f64>,
    /// Time from the disturbance's start until |e| < 0.05 for good \[s\].
    pub recovery_time: Option<f64>,
    /// max |u| [N m].
    pub max_abs_u: f64,
    /// max |du| per sample [N m].
    pub max_abs_du: f64,
    /// max |pendulum rate| (theta1_dot) [rad/s].
    pub max_abs_pendulum_rate: f64,
    /// Violations of |u| <= u_max.
    pub u_violations: Violation,
    /// Violations of |du| <= du_max.
    pub du_violations: Violation,
    /// Violations of the state bounds (summed over the bounded states).
    pub state_violations: Violation,
    /// sum u^2 Ts.
    pub input_energy: f64,
    /// Mean of x_0 - r_0 (theta0) over the last 2 s.
    pub steady_state_base_error: f64,
    /// RMS of e after settling \[rad\].
    pub rms_after_settling: Option<f64>,
    /// Median solve time \[us\].
    pub solve_us_median: f64,
    /// Max solve time \[us\].
    pub solve_us_max: f64,
    /// 99th percentile of the solve times (nearest rank) \[us\].
    pub solve_us_p99: f64,
    /// Max time of the controller's work after the input (the online identification's fit;
    /// 0 without) \[us\].
    pub after_step_us_max: f64,
    /// Steps whose status was not ok.
    pub failed_steps: usize,
}

/// Whether a run rejected its disturbance pulse: back within 0.05 rad of upright within 2 s
/// of the pulse's start and staying there, with no fallback step (the definition of
/// run-all's largest-pulse scan).
pub fn rejects_pulse(m: &Metrics) -> bool {
    m.recovery_time.is_some_and(|t| t <= 2.0) && m.failed_steps == 0
}

/// `theta1 - pi` wrapped into `(-pi, pi]`.
pub fn upright_error(theta1: f64) -> f64 {
    angle_error(theta1, std::f64::consts::PI)
}

/// `angle - reference` wrapped into `(-pi, pi]`.
pub fn angle_error(angle: f64, reference: f64) -> f64 {
    use std::f64::consts::PI;
    let e = angle - reference;
    let w = e - 2.0 * PI * (e / (2.0 * PI)).round();
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// The first index from which `|e| < band` holds for every later element of `e`.
fn enters_for_good(e: &[f64], band: f64) -> Option<usize> {
    let mut first = None;
    for (i, v) in e.iter().enumerate().rev() {
        if v.abs() < band {
            first = Some(i);
        } else {
            break;
        }
    }
    first
}

fn violation(values: impl Iterator<Item = f64>, bound: Option<f64>) -> Violation {
    let Some(b) = bound else {
        return Violation::default();
    };
    let mut v = Violation::default();
    for x in values {
        let excess = x.abs() - b;
        if excess > 1e-9 {
            v.count += 1;
            v.worst = v.worst.max(excess);
        }
    }
    v
}

/// The nearest-rank percentile `p` (in (0, 1]) of `values` (0 if empty).
fn percentile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Computes the summary of a run.
pub fn compute(log: &ClosedLoopLog, ctx: &MetricsContext) -> Metrics {
    let rows = &log.rows;
    if rows.is_empty() {
        return Metrics::default();
    }
    let t: Vec<f64> = rows.iter().map(|r| r.t).collect();
    let e: Vec<f64> = rows
        .iter()
        .map(|r| angle_error(r.x[ctx.pendulum], ctx.pendulum_reference))
        .collect();
    // The window before the disturbance.
    let window_end = match ctx.disturbance_start {
        Some(ts) => t.partition_point(|&ti| ti < ts),
        None => rows.len(),
    };
    let ew = &e[..window_end];
    let swing_up = enters_for_good(ew, 0.1);
    let settle = enters_for_good(ew, 0.05);

    let overshoot = ew
        .windows(2)
        .position(|w| {
            // A crossing of the upright (not of the hanging position, where e jumps by 2 pi).
            let near = w[0].abs() < FRAC_PI_2 && w[1].abs() < FRAC_PI_2;
            near && w[0] != 0.0 && w[1] != 0.0 && w[0].signum() != w[1].signum()
        })
        .map(|k| {
            let s = ew[k + 1].signum();
            ew[k + 1..].iter().map(|v| s * v).fold(0.0, f64::max)
        });

    let (disturbance_peak, recovery_time) = match ctx.disturbance_start {
        Some(ts) if window_end < rows.len() => {
            let after = &e[window_end..];
            let peak = after.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let rec = enters_for_good(after, 0.05).map(|i| t[window_end + i] - ts);
            (Some(peak), rec)
        }
        _ => (None, None),
    };

    let nu = rows[0].u.len();
    let u: Vec<f64> = rows.iter().flat_map(|r| r.u.iter().copied()).collect();
    let du: Vec<f64> = u
        .iter()
        .enumerate()
        .map(|(i, v)| v - if i < nu { 0.0 } else { u[i - nu] })
        .collect();
    let max_abs = |v: &mut dyn Iterator<Item = f64>| v.map(f64::abs).fold(0.0, f64::max);

    let t_end = t[t.len() - 1];
    let tail: Vec<f64> = rows
        .iter()
        .filter(|r| r.t >= t_end - 2.0 + 1e-9)
        .map(|r| r.x[0] - ctx.base_reference)
        .collect();
    let steady_state_base_error = tail.iter().sum::<f64>() / tail.len() as f64;

    // The disturbance's response (from its start until it has recovered) is left out: it is
    // reported by the peak and recovery columns.
    let excluded = |i: usize| match (ctx.disturbance_start, recovery_time) {
        (Some(ts), Some(rec)) => t[i] >= ts && t[i] < ts + rec,
        (Some(ts), None) => t[i] >= ts,
        _ => false,
    };
    let rms_after_settling = settle.or(swing_up).and_then(|k| {
        let kept: Vec<f64> = (k..e.len())
            .filter(|&i| !excluded(i))
            .map(|i| e[i])
            .collect();
        (!kept.is_empty())
            .then(|| (kept.iter().map(|v| v * v).sum::<f64>() / kept.len() as f64).sqrt())
    });

    let solve: Vec<f64> = rows.iter().map(|r| r.solve_us).collect();
    let peak = |r: &crate::log::LogRow, i: usize| r.x[i].abs().max(r.peak_abs[i]);
    let rate_peaks: Vec<f64> = rows.iter().map(|r| peak(r, ctx.pendulum_rate)).collect();
    let mut state_violations = Violation::default();
    for &(i, max) in &ctx.bounds.state_max {
        let v = violation(rows.iter().map(|r| peak(r, i)), Some(max));
        state_violations.count += v.count;
        state_violations.worst = state_violations.worst.max(v.worst);
    }
    Metrics {
        swing_up_time: swing_up.map(|k| t[k]),
        settling_time: settle.map(|k| t[k]),
        overshoot,
        disturbance_peak,
        recovery_time,
        max_abs_u: max_abs(&mut u.iter().copied()),
        max_abs_du: max_abs(&mut du.iter().copied()),
        max_abs_pendulum_rate: max_abs(&mut rate_peaks.iter().copied()),
        u_violations: violation(u.iter().copied(), ctx.bounds.u_max),
        du_violations: violation(du.iter().copied(), ctx.bounds.du_max),
        state_violations,
        input_energy: u.iter().map(|v| v * v * log.ts).sum(),
        steady_state_base_error,
        rms_after_settling,
        solve_us_median: median(&solve),
        solve_us_max: solve.iter().copied().fold(0.0, f64::max),
        solve_us_p99: percentile(&solve, 0.99),
        after_step_us_max: rows.iter().map(|r| r.after_step_us).fold(0.0, f64::max),
        failed_steps: rows.iter().filter(|r| !r.ok).count(),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(v) => format!("{v:.digits$}"),
        None => "never".to_string(),
    }
}

fn viol(v: &Violation, checked: bool) -> String {
    if !checked {
        "-".to_string()
    } else if v.count == 0 {
        "0".to_string()
    } else {
        format!("{} (worst {:.3e})", v.count, v.worst)
    }
}

/// The markdown table for `results/summary.md`: one row per `(scenario name, bounds, metrics)`.
pub fn markdown_table(runs: &[(String, Limits, Metrics)]) -> String {
    let mut out = String::new();
    out.push_str(
        "| scenario | swing-up [s] | settling [s] | overshoot [rad] | pulse peak [rad] \
| recovery [s] | max abs u | max abs du | max abs pendulum rate [rad/s] \
| u violations | du violations | state-bound violations | input energy [u^2 s] \
| steady base error | RMS after settling [rad] | solve median / p99 / max [us] \
| after-step max [us] | failed steps |\n",
    );
    out.push_str(&format!("|{}\n", "---|".repeat(18)));
    for (name, b, m) in runs {
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {:.3} | {:.4} | {:.2} | {} | {} | {} | {:.4} | {:.4} | {} | {:.0} / {:.0} / {:.0} | {:.0} | {} |\n",
            opt(m.swing_up_time, 2),
            opt(m.settling_time, 2),
            m.overshoot.map_or("-".to_string(), |v| format!("{v:.3}")),
            m.disturbance_peak.map_or("-".to_string(), |v| format!("{v:.3}")),
            if m.disturbance_peak.is_some() { opt(m.recovery_time, 2) } else { "-".into() },
            m.max_abs_u,
            m.max_abs_du,
            m.max_abs_pendulum_rate,
            viol(&m.u_violations, b.u_max.is_some()),
            viol(&m.du_violations, b.du_max.is_some()),
            viol(&m.state_violations, !b.state_max.is_empty()),
            m.input_energy,
            m.steady_state_base_error,
            opt(m.rms_after_settling, 4),
            m.solve_us_median,
            m.solve_us_p99,
            m.solve_us_max,
            m.after_step_us_max,
            m.failed_steps,
        ));
    }
    out
}

/// The whole `results/summary.md`: a heading, [`markdown_table`], and the definitions of the
/// columns (the module docs, in short).
pub fn summary_document(runs: &[(String, Limits, Metrics)]) -> String {
    let mut out = String::from("# Closed-loop summary\n\n");
    out.push_str(&markdown_table(runs));
    out.push_str(
        "\nDefinitions (from the plant's true state at each controller sample; e = pendulum angle \
(theta1 of the Furuta pendulum, phi of the cart-pole) minus its reference, taken to the nearest \
branch):\n\n\
- swing-up: first time from which |e| < 0.1 rad holds until the end (or until the pulse);\n\
- settling: the same with |e| < 0.05 rad;\n\
- overshoot: how far the pendulum passes the upright on its first crossing;\n\
- pulse peak / recovery: max |e| from the pulse's start, and the time from its start until \
|e| < 0.05 rad for good;\n\
- du = u(k) - u(k-1) with u(-1) = 0; pendulum rate and state bounds at the plant's integration steps;\n\
- violations: samples beyond a bound by more than 1e-9 (count, worst excess); - where the \
scenario has no such bound;\n\
- input energy: sum u^2 Ts; steady base error: mean of the first state minus its reference (theta0; the cart's position) over the last 2 s;\n\
- RMS after settling: RMS of e from the settling time (else the swing-up time) to the end, \
without the pulse's response (start to recovery);\n\
- solve: the controller's wall time per step, from the estimate to the input with the next step's preparation (median, 99th percentile, max); after-step: the largest wall time of the work after the input that the input does not wait for (the online identification's fit, every 0.1 s near the upright until three fits in a row keep the model; 0 without); failed steps: steps whose status was not ok.\n",
    );
    out
}
