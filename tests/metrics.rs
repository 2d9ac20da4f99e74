//! Summary metrics on hand-built logs whose answers are worked out by hand.

use furuta::log::{ClosedLoopLog, LogLayout, LogRow};
use furuta::metrics::{
    compute, markdown_table, summary_document, upright_error, Limits, MetricsContext,
};
use std::f64::consts::PI;

fn row(t: f64, theta0: f64, theta1: f64, theta1_dot: f64, u: f64, solve_us: f64) -> LogRow {
    let x = vec![theta0, 0.0, theta1, theta1_dot];
    LogRow {
        t,
        x: x.clone(),
        u: vec![u],
        d: vec![0.0],
        y: x.clone(),
        x_hat: x.clone(),
        d_hat: vec![0.0],
        status: "solved".into(),
        ok: true,
        iterations: 1,
        solve_us,
        after_step_us: 0.0,
        peak_abs: x.iter().map(|v| v.abs()).collect(),
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn swing_up_settling_overshoot_inputs_violations_energy_solver_times() {
    let theta1 = [0.0, 1.0, 2.0, 3.0, 3.3, 3.2, 3.1, 3.16, 3.145, 3.145];
    let theta1_dot = [0.0, 5.0, 10.0, 15.0, -16.0, 2.0, 0.0, 0.0, 0.0, 0.0];
    let u = [0.1, 0.3, -0.2, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0];
    let solve = [10.0, 30.0, 20.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 1000.0];
    let mut rows: Vec<LogRow> = (0..10)
        .map(|k| {
            row(
                k as f64 * 0.1,
                0.02,
                theta1[k],
                theta1_dot[k],
                u[k],
                solve[k],
            )
        })
        .collect();
    rows[9].ok = false;
    let log = ClosedLoopLog {
        ts: 0.1,
        layout: LogLayout::furuta(),
        rows,
    };
    let bounds = Limits {
        u_max: Some(0.25),
        du_max: Some(0.3),
        state_max: vec![(3, 14.5)],
    };
    let m = compute(
        &log,
        &MetricsContext {
            bounds,
            ..Default::default()
        },
    );
    // |theta1 - pi| < 0.1 from sample 5 (3.2: 0.058) on; sample 4 (3.3: 0.158) is outside.
    assert!(close(m.swing_up_time.unwrap(), 0.5), "{m:?}");
    // |theta1 - pi| < 0.05 from sample 6 (3.1: 0.042) on.
    assert!(close(m.settling_time.unwrap(), 0.6), "{m:?}");
    // First crossing between samples 3 and 4, from below: overshoot 3.3 - pi.
    assert!(close(m.overshoot.unwrap(), 3.3 - PI));
    assert_eq!((m.disturbance_peak, m.recovery_time), (None, None));
    assert!(close(m.max_abs_u, 0.3));
    // du = 0.1, 0.2, -0.5, 0.2, 0.05, -0.05, 0, ...
    assert!(close(m.max_abs_du, 0.5));
    assert!(close(m.max_abs_pendulum_rate, 16.0));
    assert_eq!(m.u_violations.count, 1);
    assert!(close(m.u_violations.worst, 0.05));
    assert_eq!(m.du_violations.count, 1);
    assert!(close(m.du_violations.worst, 0.2));
    assert_eq!(m.state_violations.count, 2);
    assert!(close(m.state_violations.worst, 1.5));
    assert!(close(m.input_energy, (0.01 + 0.09 + 0.04 + 0.0025) * 0.1));
    // The run is 0.9 s long: the steady-state window (last 2 s) is all of it.
    assert!(close(m.steady_state_base_error, 0.02));
    let tail = [3.1 - PI, 3.16 - PI, 3.145 - PI, 3.145 - PI];
    let rms = (tail.iter().map(|e| e * e).sum::<f64>() / 4.0).sqrt();
    assert!(close(m.rms_after_settling.unwrap(), rms));
    assert!(close(m.solve_us_median, 55.0));
    assert!(close(m.solve_us_max, 1000.0));
    // Nearest rank: ceil(0.99 * 10) = 10th of the sorted times.
    assert!(close(m.solve_us_p99, 1000.0));
    assert_eq!(m.failed_steps, 1);
}

#[test]
fn the_99th_percentile_is_the_nearest_rank() {
    // Solve times 200, 199, ..., 1 us: the 198th smallest is 198 us.
    let rows: Vec<LogRow> = (0..200)
        .map(|k| row(k as f64 * 0.05, 0.0, PI, 0.0, 0.0, (200 - k) as f64))
        .collect();
    let m = compute(
        &ClosedLoopLog {
            ts: 0.05,
            layout: LogLayout::furuta(),
            rows,
        },
        &MetricsContext::default(),
    );
    assert!(close(m.solve_us_p99, 198.0), "{}", m.solve_us_p99);
    assert!(close(m.solve_us_median, 100.5));
}

#[test]
fn a_run_that_never_swings_up_says_so() {
    let rows = (0..100)
        .map(|k| {
            let t = k as f64 * 0.05;
            row(t, 0.0, 0.3 * t.sin(), 0.3 * t.cos(), 0.01, 5.0)
        })
        .collect();
    let m = compute(
        &ClosedLoopLog {
            ts: 0.05,
            layout: LogLayout::furuta(),
            rows,
        },
        &MetricsContext::default(),
    );
    assert_eq!(m.swing_up_time, None);
    assert_eq!(m.settling_time, None);
    assert_eq!(m.overshoot, None);
    assert_eq!(m.rms_after_settling, None);
    // No bound given: nothing counted.
    assert_eq!(m.u_violations.count, 0);
    let table = markdown_table(&[("stuck".into(), Limits::default(), m)]);
    assert!(table.contains("| stuck | never | never | - |"), "{table}");
}

#[test]
fn disturbance_peak_recovery_and_steady_state_theta0() {
    // 4 s at Ts = 0.05: upright from the start; a pulse at t = 1.0 pushes theta1 off by
    // 0.17, 0.10, 0.06, 0.04, then 0.01 until the end. theta0 is 1.0 until 0.5 s, then 0.005.
    let ts = 0.05;
    let rows = (0..80)
        .map(|k| {
            let t = k as f64 * ts;
            let e = match k {
                21 => 0.17,
                22 => 0.10,
                23 => 0.06,
                24 => 0.04,
                k if k > 24 => 0.01,
                _ => 0.0,
            };
            row(t, if t < 0.5 { 1.0 } else { 0.005 }, PI + e, 0.0, 0.0, 1.0)
        })
        .collect();
    let log = ClosedLoopLog {
        ts,
        layout: LogLayout::furuta(),
        rows,
    };
    let m = compute(
        &log,
        &MetricsContext {
            disturbance_start: Some(1.0),
            ..Default::default()
        },
    );
    assert!(close(m.swing_up_time.unwrap(), 0.0));
    assert!(close(m.settling_time.unwrap(), 0.0));
    assert!(close(m.disturbance_peak.unwrap(), 0.17));
    // |e| < 0.05 for good from sample 24 (t = 1.2): 0.2 s after the pulse.
    assert!((m.recovery_time.unwrap() - 0.2).abs() < 1e-9);
    // Last 2 s: theta0 = 0.005.
    assert!(close(m.steady_state_base_error, 0.005));
    // RMS after settling leaves out the pulse's response (t in [1.0, 1.2)): 20 samples of 0
    // before it, then 0.04 once and 0.01 for 55 samples.
    let rms = ((0.04f64.powi(2) + 55.0 * 0.01f64.powi(2)) / 76.0).sqrt();
    assert!(close(m.rms_after_settling.unwrap(), rms), "{m:?}");
}

#[test]
fn upright_error_takes_the_nearest_upright_branch() {
    assert!(close(upright_error(PI + 0.02), 0.02));
    assert!(close(upright_error(3.0 * PI - 0.01), -0.01));
    assert!(close(upright_error(-PI + 0.03), 0.03));
    assert!(close(upright_error(0.0), PI));
}

#[test]
fn markdown_table_rows_have_as_many_cells_as_the_header() {
    let rows = (0..10)
        .map(|k| row(k as f64 * 0.1, 0.0, PI, 0.0, 0.1, 3.0))
        .collect();
    let m = compute(
        &ClosedLoopLog {
            ts: 0.1,
            layout: LogLayout::furuta(),
            rows,
        },
        &MetricsContext::default(),
    );
    let table = markdown_table(&[
        ("a".into(), Limits::default(), m.clone()),
        ("b".into(), Limits::default(), m),
    ]);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 4);
    let cells = |l: &str| l.matches('|').count();
    assert!(lines.iter().all(|l| cells(l) == cells(lines[0])), "{table}");
    let doc = summary_document(&[(
        "a".into(),
        Limits::default(),
        compute(&ClosedLoopLog::default(), &MetricsContext::default()),
    )]);
    assert!(
        doc.starts_with("# Closed-loop summary\n\n| scenario |"),
        "{doc}"
    );
    assert!(
        doc.contains("- settling: the same with |e| < 0.05 rad;"),
        "{doc}"
    );
}

#[test]
fn theta1_dot_is_checked_at_the_plants_resolution() {
    // Sampled theta1_dot stays at 14, but between samples 3 and 4 the plant reached 14.8.
    let mut rows: Vec<LogRow> = (0..6)
        .map(|k| row(k as f64 * 0.05, 0.0, PI, 14.0, 0.0, 1.0))
        .collect();
    rows[3].peak_abs[3] = 14.8;
    let ctx = MetricsContext {
        bounds: Limits {
            state_max: vec![(3, 14.5)],
            ..Default::default()
        },
        ..Default::default()
    };
    let m = compute(
        &ClosedLoopLog {
            ts: 0.05,
            layout: LogLayout::furuta(),
            rows,
        },
        &ctx,
    );
    assert!(close(m.max_abs_pendulum_rate, 14.8));
    assert_eq!(m.state_violations.count, 1);
    assert!((m.state_violations.worst - 0.3).abs() < 1e-12);
}
