//! SQP to convergence (KKT residual below 1e-8 from a nearby start, checked against the
//! test's own single-shooting cost and its finite-difference gradient), and RTI tracking the
//! converged solution along a closed-loop run.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, plant_step, ControllerModel, Simplified};
use generated::Model;
use runtime::{
    ControllerSettings, NmpcController, OcpDefinition, SolveMode, SqpSettings, SqpSolver,
    SqpStatus, StepOutcome,
};

const X0: [f64; 4] = [0.1, 0.2, core::f64::consts::PI - 0.15, 0.3];

/// The test's own RK4 (from the model's `dynamics` only).
fn rk4_own(x: [f64; 4], u: f64, ts: f64, n: usize) -> [f64; 4] {
    let m = model();
    let h = ts / n as f64;
    let f = |x: [f64; 4]| m.dynamics(&x, &[u], &[0.0]);
    let add = |x: [f64; 4], c: f64, k: [f64; 4]| -> [f64; 4] {
        core::array::from_fn(|i| x[i] + c * k[i])
    };
    let mut x = x;
    for _ in 0..n {
        let k1 = f(x);
        let k2 = f(add(x, 0.5 * h, k1));
        let k3 = f(add(x, 0.5 * h, k2));
        let k4 = f(add(x, h, k3));
        x = core::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    x
}

/// The OCP's cost by single shooting, written from the crate docs' statement.
fn cost_own(def: &OcpDefinition<4, 1>, terminal: &[f64], moves: &[f64], u_prev: f64) -> f64 {
    let (hp, hc) = (def.prediction_horizon, def.moves());
    let mut x = X0;
    let mut j = 0.0;
    for i in 0..hp {
        let u = moves[i.min(hc - 1)];
        x = rk4_own(x, u, def.ts, def.substeps);
        let e: Vec<f64> = (0..4).map(|k| x[k] - def.reference[k]).collect();
        if i + 1 < hp {
            j += (0..4)
                .map(|k| def.state_weight[k][k] * e[k] * e[k])
                .sum::<f64>();
        } else {
            let z = [e[0], e[1], e[2], e[3], u - def.input_reference[0]];
            for r in 0..5 {
                for c in 0..5 {
                    j += z[r] * terminal[r * 5 + c] * z[c];
                }
            }
        }
    }
    let mut prev = u_prev;
    for &v in &moves[..hc] {
        j += def.input_rate_weight[0][0] * (v - prev) * (v - prev);
        prev = v;
    }
    j
}

fn solver() -> SqpSolver<ControllerModel, 4, 1, 1> {
    SqpSolver::new(
        model(),
        OcpDefinition::furuta_default(),
        SqpSettings::default(),
    )
    .unwrap()
}

#[test]
fn sqp_reaches_kkt_below_1e_8_from_a_nearby_start() {
    let u_prev = 0.02;
    let mut reference = solver();
    reference.set_previous_input(&[u_prev]);
    reference.initialise(&X0, &[0.0]);
    let first = reference.solve(&X0);
    assert_eq!(first.status, SqpStatus::Converged, "{first:?}");

    // A nearby start: the converged plan, perturbed.
    let mut s = solver();
    s.set_previous_input(&[u_prev]);
    let states: Vec<[f64; 4]> = reference
        .states()
        .iter()
        .enumerate()
        .map(|(i, x)| core::array::from_fn(|k| x[k] + 0.02 * ((i * 4 + k) as f64).sin()))
        .collect();
    s.set_iterate(&states, |j| {
        [reference.moves()[j][0] + 0.01 * (j as f64).cos()]
    });
    let r = s.solve(&X0);
    eprintln!("from a nearby start: {r:?}");
    assert_eq!(r.status, SqpStatus::Converged);
    assert!(r.kkt_residual < 1e-8);
    assert!(r.sqp_iterations <= 10, "{} iterations", r.sqp_iterations);
    for (a, b) in s.moves().iter().zip(reference.moves()) {
        assert!((a[0] - b[0]).abs() < 1e-6);
    }

    // Independent check: the plan is a stationary point of the test's own single-shooting
    // cost (no bound is active here), and nearby plans cost more.
    let def = OcpDefinition::furuta_default();
    let terminal = s.terminal_matrix().unwrap().to_vec();
    let moves: Vec<f64> = s.moves().iter().map(|v| v[0]).collect();
    assert!(
        moves.iter().all(|u| u.abs() < 0.35 - 1e-3),
        "a bound is active: {moves:?}"
    );
    let j0 = cost_own(&def, &terminal, &moves, u_prev);
    assert!(
        (j0 - r.cost).abs() < 1e-6 * (1.0 + j0),
        "cost {} vs own {j0}",
        r.cost
    );
    for k in 0..moves.len() {
        // The single-shooting cost is stiff in the moves (d2J/dv0^2 ~ 1e8: a newton metre is
        // a lot of torque over an unstable 0.5 s horizon), so use a small step and fourth-order
        // central differences, and compare the slope with the curvature.
        let at = |d: f64| {
            let mut p = moves.clone();
            p[k] += d;
            cost_own(&def, &terminal, &p, u_prev)
        };
        let h = 1e-7;
        let grad = (8.0 * (at(h) - at(-h)) - (at(2.0 * h) - at(-2.0 * h))) / (12.0 * h);
        let curvature = (at(1e-4) - 2.0 * j0 + at(-1e-4)) / 1e-8;
        eprintln!("dJ/dv{k} = {grad:.3e}, d2J/dv{k}^2 = {curvature:.3e}");
        assert!(curvature > 0.0);
        assert!(grad.abs() < 1e-6 * curvature, "dJ/dv{k} = {grad}");
        assert!(at(1e-3) > j0 && at(-1e-3) > j0);
    }
}

#[test]
fn rti_tracks_the_converged_solution_in_closed_loop() {
    let settings = ControllerSettings {
        mode: SolveMode::RealTimeIteration,
        ..ControllerSettings::furuta()
    };
    let mut rti = NmpcController::new(model(), OcpDefinition::furuta_default(), settings).unwrap();
    let mut sqp = solver();
    sqp.settings.max_iterations = 100;
    // Full Gauss-Newton steps, as the controller's first plan: from the zero-input rollout the
    // merit line search stops at another local minimum (first move -0.034 against 0.046,
    // still -0.108 where the pendulum is at rest upright and a fresh solve gives 5e-5).
    sqp.settings.line_search = false;
    let plant = Simplified::default();
    let mut x = [0.2, -0.3, core::f64::consts::PI - 0.2, 0.5];
    let mut u_prev = 0.0;
    let mut diffs = Vec::new();
    sqp.initialise(&x, &[0.0]);
    for k in 0..60 {
        // The converged solution for the same measurement and the same last input.
        sqp.set_previous_input(&[u_prev]);
        let rs = sqp.solve(&x);
        assert_eq!(rs.status, SqpStatus::Converged, "step {k}: {rs:?}");
        let u_sqp = sqp.moves()[0][0];
        sqp.shift();
        let r = rti.step(&x);
        assert_eq!(r.outcome, StepOutcome::Solved);
        diffs.push((r.input[0] - u_sqp).abs());
        u_prev = r.input[0];
        x = plant_step(&plant, x, u_prev, 0.0, 0.05);
    }
    let early = diffs[..10].iter().fold(0.0f64, |m, d| m.max(*d));
    let late = diffs[10..].iter().fold(0.0f64, |m, d| m.max(*d));
    eprintln!("|u_RTI - u_SQP|: max over steps 0..10 {early:.2e}, over 10..60 {late:.2e}");
    assert!(early < 2e-2, "{diffs:?}");
    assert!(late < 1e-4, "{diffs:?}");
    assert!(common::upright_error(x[2]) < 0.05);
}
