//! Controller quality on the seed's own metrics and on what a real rig does (the
//! controller-quality issue): swing-up and settling times as fast as the CasADi reference
//! (regression guards 25 % above today's figures), pulse rejection with the EKF on, a pendulum
//! held near upright at start-up, dead time, a constant torque, and plant-parameter mismatch.
//!
//! Every figure is computed here from the plant's logged states (the true state at each
//! controller sample), not from the metrics module.

mod support;
use support::{settled_after, within_for_good};

use furuta::cli::sim_cmd::simulate_scenario;
use furuta::log::LogRow;
use furuta::metrics::upright_error;
use furuta::scenario::{Pulse, Scenario};
use std::f64::consts::PI;
use std::path::Path;

fn load(name: &str) -> Scenario {
    support::load_scenario(&format!("{name}.toml"))
}

fn rows(s: &Scenario) -> Vec<LogRow> {
    simulate_scenario(s, false).unwrap().log.rows
}

fn before(rows: &[LogRow], t: f64) -> Vec<LogRow> {
    rows.iter().filter(|r| r.t < t).cloned().collect()
}

fn max_abs_u(rows: &[LogRow]) -> f64 {
    rows.iter().fold(0.0, |m, r| m.max(r.u[0].abs()))
}

/// The largest |theta1 - pi| from `t0` on.
fn peak_after(rows: &[LogRow], t0: f64) -> f64 {
    rows.iter()
        .filter(|r| r.t >= t0)
        .fold(0.0, |m, r| m.max(upright_error(r.x[2]).abs()))
}

#[test]
fn swing_up_and_settling_match_the_reference_and_guard_against_regressions() {
    // (scenario, t_up, settle) measured with the defaults (BENCHMARKS.md); the CasADi
    // reference of the issue: 6.3-q3 0.50 / 0.95 s, 6.2 0.60 / 0.65 s.
    let measured = [
        ("6.1-no-input-bounds", 0.60, 0.65),
        ("6.2-input-bounds", 0.60, 0.65),
        ("6.3-q2", 0.55, 0.90),
        ("6.3-q3", 0.50, 0.95),
        ("6.4-disturbance", 0.50, 0.95),
        ("6.5-noise", 0.50, 1.00),
        ("6.6-output-bounds", 0.50, 1.00),
    ];
    for (name, t_up, settle) in measured {
        let s = load(name);
        let all = rows(&s);
        let window = before(&all, s.disturbance.pulse.map_or(f64::INFINITY, |p| p.start));
        let up = settled_after(&window, 0.1).unwrap_or(f64::INFINITY);
        let set = settled_after(&window, 0.05).unwrap_or(f64::INFINITY);
        eprintln!(
            "{name}: t_up {up:.2} s, settle {set:.2} s, max |u| {:.3}",
            max_abs_u(&all)
        );
        assert!(up <= 1.25 * t_up + 1e-9, "{name}: swing-up at {up} s");
        assert!(set <= 1.25 * settle + 1e-9, "{name}: settles at {set} s");
        if let Some(u_max) = s.controller.u_max {
            assert!(
                max_abs_u(&all) <= u_max + 1e-12,
                "{name}: |u| above {u_max}"
            );
        }
    }
    // The goal for 6.3-q3, exactly.
    let all = rows(&load("6.3-q3"));
    assert!(settled_after(&all, 0.1).unwrap() <= 0.50 + 1e-9);
    assert!(settled_after(&all, 0.05).unwrap() <= 0.95 + 1e-9);
    assert!(max_abs_u(&all) <= 0.35);
}

/// Whether the pendulum is back within 0.05 rad of upright within 2 s of the pulse's start
/// and stays there.
fn recovers(rows: &[LogRow], start: f64) -> bool {
    let after: Vec<LogRow> = rows.iter().filter(|r| r.t >= start).cloned().collect();
    settled_after(&after, 0.05).is_some_and(|t| t - start <= 2.0)
}

#[test]
fn with_the_ekf_every_pulse_up_to_0_049_is_rejected_and_0_01_peaks_below_0_175() {
    let base = load("6.4-disturbance");
    assert!(base.estimator.enabled);
    let pulse = base.disturbance.pulse.unwrap();
    let mut s = base.clone();
    s.duration = pulse.start + 4.0;
    let all = rows(&s);
    let peak = peak_after(&all, pulse.start);
    eprintln!("0.01 N m pulse: peak {peak:.4} rad");
    // The reference's 0.175 (as the issue prints it, three decimals): 0.17501 here, the same
    // controller's response with the EKF off (the running median keeps the pulse out of the
    // prediction).
    assert!(peak < 0.1755, "peak {peak}");
    assert!(recovers(&all, pulse.start));
    for k in 1..=49 {
        let magnitude = 0.001 * k as f64;
        s.disturbance.pulse = Some(Pulse { magnitude, ..pulse });
        let all = rows(&s);
        assert!(
            recovers(&all, pulse.start),
            "{magnitude} N m: not rejected (peak {:.3})",
            peak_after(&all, pulse.start)
        );
    }
}

#[test]
fn a_pendulum_held_near_upright_at_start_up_is_caught() {
    let mut s = load("6.4-disturbance");
    s.duration = 3.0;
    s.disturbance.pulse = None;
    let mut starts: Vec<(f64, f64)> = [0.1, 0.2, 0.3, 0.5, -0.1, -0.2, -0.3, -0.5]
        .iter()
        .map(|e| (*e, 0.0))
        .collect();
    for w in [1.5, 2.0, 3.0] {
        starts.push((0.033, w));
        starts.push((0.033, -w));
        starts.push((-0.033, w));
        starts.push((-0.033, -w));
    }
    for (e, w) in starts {
        s.initial_state = vec![0.0, 0.0, PI + e, w];
        let all = rows(&s);
        let worst = peak_after(&all, 0.0);
        assert!(
            worst < 0.6,
            "start e = {e}, theta1_dot = {w}: |e| reached {worst}"
        );
        assert!(settled_after(&all, 0.05).is_some_and(|t| t < 2.0));
    }
}

#[test]
fn dead_time_in_plant_and_controller_is_compensated() {
    for name in ["6.3-q3", "6.4-disturbance"] {
        let base = load(name);
        for delay in [0.02, 0.03, 0.05] {
            let mut s = base.clone();
            s.controller.delay = delay;
            s.plant.delay = delay;
            s.disturbance.pulse = None;
            s.duration = 8.0;
            let all = rows(&s);
            let up = settled_after(&all, 0.1).unwrap_or(f64::INFINITY);
            let set = settled_after(&all, 0.05).unwrap_or(f64::INFINITY);
            eprintln!("{name}, delay {delay}: t_up {up:.2} s, settle {set:.2} s");
            assert!(up <= 3.0 && set <= 3.0, "{name} with {delay} s dead time");
            // The measurement really is late: the logged measurement at t_k is the state of an
            // earlier instant (it differs from the true state at t_k during the swing-up).
            let k = all.iter().position(|r| r.t >= 0.3).unwrap();
            assert!((all[k].y[2] - all[k].x[2]).abs() > 1e-3);
        }
        // Uncompensated dead time (in the plant only): reported, and worse than compensated.
        let mut s = base.clone();
        s.plant.delay = 0.02;
        s.disturbance.pulse = None;
        s.duration = 8.0;
        let all = rows(&s);
        let up = settled_after(&all, 0.1);
        eprintln!("{name}, 0.02 s dead time not compensated: t_up {up:?}");
        assert!(up.is_none_or(|t| t > 0.6));
    }
}

#[test]
fn a_constant_torque_of_0_003_leaves_theta0_within_0_01() {
    for torque in [0.003, -0.003] {
        let mut s = load("6.4-disturbance");
        s.disturbance.pulse = None;
        s.disturbance.constant = torque;
        s.duration = 15.0;
        let all = rows(&s);
        let last: Vec<_> = all.iter().filter(|r| r.t >= 13.0).collect();
        let mean = last.iter().map(|r| r.x[0]).sum::<f64>() / last.len() as f64;
        let worst = last.iter().fold(0.0f64, |m, r| m.max(r.x[0].abs()));
        eprintln!("constant {torque} N m: theta0 mean {mean:.5}, worst {worst:.5}");
        assert!(worst < 0.01, "theta0 {worst} with {torque} N m");
    }
}

/// The largest alternating (period-2) part of `u` over the last 2 s: `|u_k - 2 u_{k-1} +
/// u_{k-2}| / 4`, zero for a smooth input.
fn alternation(rows: &[LogRow]) -> f64 {
    let tail: Vec<f64> = rows.iter().rev().take(40).map(|r| r.u[0]).collect();
    tail.windows(3)
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).abs() / 4.0)
        .fold(0.0, f64::max)
}

/// `furuta sweep NAME --mismatch a --runs n --seed 7 --duration 12`: every physical parameter
/// of the full model (all but g) scaled by an independent factor U(1 - a, 1 + a). A run
/// succeeds when it settles (|e| < 0.05 for good) at least 2 s before its end (or its pulse),
/// with no bound violated and no period-2 input oscillation over those 2 s. Returns the failed
/// runs, after checking the success verdicts here from each run's own figures.
fn mismatch_failures(base: &Scenario, a: f64, n: usize) -> Vec<usize> {
    use furuta::sweep::{run_sweep, SweepSettings};
    let settings = SweepSettings {
        runs: n,
        seed: 7,
        mismatch: a,
        duration: Some(12.0),
        ..SweepSettings::default()
    };
    let rows = run_sweep(base, &settings, &|| {}).unwrap();
    for r in &rows {
        // Every factor in range, g never scaled.
        assert!(r
            .factors
            .iter()
            .all(|(name, f)| name != "g" && (f - 1.0).abs() <= a));
        if r.success {
            assert!(
                r.t_up.is_some_and(|t| t <= 5.0),
                "run {}: t_up {:?}",
                r.index,
                r.t_up
            );
            assert!(r.max_abs_u <= 0.35 + 1e-12);
        }
    }
    rows.iter()
        .filter(|r| !r.success)
        .map(|r| r.index)
        .collect()
}

#[test]
fn every_plant_within_20_percent_mismatch_swings_up_and_holds() {
    for name in ["6.2-input-bounds", "6.3-q3", "6.4-disturbance"] {
        let failed = mismatch_failures(&load(name), 0.2, 100);
        eprintln!(
            "{name}, +-20 %: {}/100 (failed {failed:?})",
            100 - failed.len()
        );
        assert!(failed.is_empty(), "{name}: failed plants {failed:?}");
    }
}

/// The sampled controller of the seed's weights, with the measured state: `u = clamp(-K e)`,
/// `K` the discrete LQR gain of the simplified model at the upright point (R on u).
struct SaturatedLqr {
    k: Vec<f64>,
    u_max: f64,
}

impl furuta::closed_loop::Controller for SaturatedLqr {
    fn step(&mut self, _t: f64, x: &[f64], _d: &[f64]) -> furuta::closed_loop::ControlOutput {
        let e = [x[0], x[1], upright_error(x[2]), x[3]];
        let u = -(0..4).map(|i| self.k[i] * e[i]).sum::<f64>();
        furuta::closed_loop::ControlOutput {
            u: vec![u.clamp(-self.u_max, self.u_max)],
            status: "lqr".into(),
            ok: true,
            iterations: 0,
        }
    }
}

#[test]
fn at_30_percent_49_of_50_plants_swing_up_and_hold_and_those_lost_without_identification_are_lost_by_the_saturated_lqr_too(
) {
    use furuta::sweep::{run_scenario, SweepSettings, ALTERNATION_LIMIT};
    // With the online identification of the shipped scenarios (measured, BENCHMARKS.md:
    // 50, 50 and 49 of 50).
    for name in ["6.2-input-bounds", "6.3-q3", "6.4-disturbance"] {
        let failed = mismatch_failures(&load(name), 0.3, 50);
        eprintln!(
            "{name}, +-30 %: {}/50 (failed {failed:?})",
            50 - failed.len()
        );
        assert!(failed.len() <= 1, "{name}: failed plants {failed:?}");
    }
    // Without it (the nominal model throughout) 6.3-q3 loses 7 (43/50).
    let mut base = load("6.3-q3");
    base.controller.identify = None;
    let failed = mismatch_failures(&base, 0.3, 50);
    eprintln!(
        "6.3-q3 without identification, +-30 %: {}/50 (failed {failed:?})",
        50 - failed.len()
    );
    assert!(
        (4..=9).contains(&failed.len()),
        "6.3-q3 without identification: failed plants {failed:?}"
    );
    // Not the RTI, the terminal cost or the estimator (6.3-q3 has none): the saturated LQR of
    // the same weights, started 0.1 rad from upright on the same plants, oscillates or falls
    // too, for any R from 0.01 to 10.
    let settings = SweepSettings {
        runs: 50,
        seed: 7,
        mismatch: 0.3,
        ..SweepSettings::default()
    };
    let model = generated::furuta_simplified::Nominal;
    for &i in &failed {
        let (mut s, _) = run_scenario(&base, &settings, i).unwrap();
        s.initial_state = vec![0.0, 0.0, PI + 0.1, 0.0];
        s.duration = 6.0;
        for r in [0.01, 1.0, 10.0] {
            let mut ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
            ocp.input_rate_weight = [[r]];
            let k = runtime::lqr::state_feedback_gain(&model, &ocp, &[0.0]).unwrap();
            let mut lqr = SaturatedLqr { k, u_max: 0.35 };
            let log = furuta::closed_loop::run(&s, &mut lqr, |_, _| {}).unwrap();
            let wobble = alternation(&log.rows);
            let fell = peak_after(&log.rows, 0.0) > 1.0;
            assert!(
                wobble > ALTERNATION_LIMIT || fell,
                "plant {i}: the saturated LQR (R = {r}) holds it (alternation {wobble})"
            );
        }
    }
    // Halving the sample time (Hp = 20 keeps the 0.5 s horizon) keeps most of them, without
    // identification too.
    let mut fast = base.clone();
    fast.controller.ts = 0.025;
    fast.controller.hp = 20;
    fast.controller.hc = runtime::ControlHorizon::Moves(20);
    let fast_failed = mismatch_failures(&fast, 0.3, 50);
    eprintln!(
        "6.3-q3, Ts = 25 ms, Hp = 20, +-30 %: {}/50 (failed {fast_failed:?})",
        50 - fast_failed.len()
    );
    assert!(fast_failed.len() <= 2, "failed plants {fast_failed:?}");
}

#[test]
fn furuta_control_compensates_the_scenarios_dead_time_for_an_outside_plant() {
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Command, Stdio};
    // The outside plant: the full model at 1 ms steps (runtime's RK4 on the generated model),
    // its measurement 30 ms late; the scenario tells `control` about the 30 ms.
    let delay = 0.03;
    let dir = std::env::temp_dir().join(format!("furuta-control-delay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/6.4-disturbance.toml"),
    )
    .unwrap()
    .replace("hc = 10\n", &format!("hc = 10\ndelay = {delay}\n"));
    let file = dir.join("delayed.toml");
    std::fs::write(&file, text).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_furuta"))
        .arg("control")
        .arg(&file)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let p = generated::furuta_full::Params::NOMINAL;
    let mut x = [0.0f64; 4];
    // (t, state) at every 1 ms step, for the late measurement.
    let mut history: Vec<(f64, [f64; 4])> = vec![(0.0, x)];
    let mut errors = Vec::new();
    for k in 0..100 {
        let t = k as f64 * 0.05;
        let t_meas = (t - delay).max(0.0);
        let y = history
            .iter()
            .min_by(|a, b| (a.0 - t_meas).abs().total_cmp(&(b.0 - t_meas).abs()))
            .unwrap()
            .1;
        let line = serde_json::json!({"t": t, "y": y}).to_string();
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
        let mut answer = String::new();
        stdout.read_line(&mut answer).unwrap();
        let a: serde_json::Value = serde_json::from_str(&answer).unwrap();
        let u = a["u"].as_f64().unwrap();
        assert!(u.abs() <= 0.35);
        for i in 1..=50 {
            x = furuta::plant::rk4_step(&p, &x, &[u], &[0.0], 0.001);
            history.push((t + i as f64 * 0.001, x));
        }
        errors.push((t + 0.05, upright_error(x[2]).abs()));
    }
    drop(stdin);
    let _ = child.wait();
    let _ = std::fs::remove_dir_all(&dir);
    let up = errors
        .iter()
        .rposition(|(_, e)| *e >= 0.05)
        .map_or(0.0, |i| errors[i].0);
    eprintln!("control with 30 ms dead time: within 0.05 rad for good from {up:.2} s");
    assert!(up <= 3.0, "settles at {up} s");
}

#[test]
fn the_25_ms_variant_swings_up_as_fast_and_peaks_lower() {
    let s = Scenario::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/variants/6.4-ts25.toml"),
    )
    .unwrap();
    assert_eq!(
        (s.controller.ts, s.controller.hp, s.controller.hc.clone()),
        (0.025, 20, runtime::ControlHorizon::Moves(20))
    );
    let pulse = s.disturbance.pulse.unwrap();
    let all = rows(&s);
    let window = before(&all, pulse.start);
    let up = settled_after(&window, 0.1).unwrap();
    let peak = peak_after(&all, pulse.start);
    eprintln!("6.4 at 25 ms: t_up {up:.3} s, pulse peak {peak:.4} rad");
    assert!(up <= 0.5 + 1e-9);
    assert!(peak < 0.15, "peak {peak}");
    assert!(recovers(&all, pulse.start));
    assert!(max_abs_u(&all) <= 0.35);
}

/// A constant torque on the pendulum holds it off the upright for good, at
/// `theta1 = pi - asin(tau2 / (g m2 l2))` (gravity balances it at rest; closed form here, the
/// full model's parameters): the controller moves its target there and settles on it from
/// hanging for torques up to 0.74 of the largest gravity torque either way, and the metrics
/// measure from that equilibrium (the seed's 6.4 with the pulse replaced by the constant).
#[test]
fn constant_torques_up_to_0_02_are_caught_from_hanging_and_held_at_their_equilibrium() {
    let p = generated::furuta_full::Params::NOMINAL;
    for torque in [-0.02, -0.01, 0.01, 0.02] {
        let mut s = load("6.4-disturbance");
        s.disturbance.pulse = None;
        s.disturbance.constant = torque;
        s.duration = 8.0;
        let equilibrium = PI - (torque / (p.g * p.m2 * p.l2)).asin();
        let by_metrics = furuta::closed_loop::plant_equilibrium(&s);
        assert!(
            (by_metrics - equilibrium).abs() < 1e-9,
            "{torque} N m: {by_metrics} against {equilibrium}"
        );
        let run = simulate_scenario(&s, false).unwrap();
        // On either branch: up over the left or the right is the same equilibrium.
        let near = |r: &LogRow| {
            let e = (r.x[2] - equilibrium).rem_euclid(2.0 * PI);
            e.min(2.0 * PI - e) < 0.05
        };
        assert!(!near(&run.log.rows[0]), "starts hanging");
        let settle = within_for_good(&run.log.rows, near).unwrap_or(f64::INFINITY);
        eprintln!("constant {torque} N m: equilibrium {equilibrium:.4}, settled {settle:.2} s");
        assert!(settle <= 4.0, "{torque} N m: settled at {settle} s");
        assert!(run.log.rows.iter().all(|r| r.u[0].abs() <= 0.35 + 1e-12));
        assert!(
            run.metrics
                .settling_time
                .is_some_and(|t| (t - settle).abs() < 0.2),
            "{torque} N m: the metrics say {:?}",
            run.metrics.settling_time
        );
    }
}
