//! The controller's first plan (`warm_up`), the terminal cost added to the stage cost, and
//! the dead-time prediction, each against a reference computed here another way.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, plant_step, Simplified};
use runtime::lqr::terminal_cost_to_go;
use runtime::{
    ControllerSettings, InitialGuess, NmpcController, OcpDefinition, SqpSettings, SqpSolver,
    SqpStatus, StepOutcome, TerminalCost,
};
use std::f64::consts::PI;

#[test]
fn lqr_plus_stage_is_the_cost_to_go_plus_the_stage_weight() {
    let ocp = OcpDefinition::furuta_default();
    assert_eq!(ocp.terminal_cost, TerminalCost::LqrPlusStage(1.0));
    let p = terminal_cost_to_go(&model(), &ocp, &[0.0]).unwrap();
    for factor in [1.0, 1.5] {
        let def = OcpDefinition {
            terminal_cost: TerminalCost::LqrPlusStage(factor),
            ..ocp.clone()
        };
        let s = SqpSolver::new(model(), def, SqpSettings::default()).unwrap();
        let t = s.terminal_matrix().unwrap();
        for r in 0..5 {
            for c in 0..5 {
                let q = if r < 4 && c < 4 {
                    ocp.state_weight[r][c]
                } else {
                    0.0
                };
                let expected = factor * p[r * 5 + c] + q;
                assert!((t[r * 5 + c] - expected).abs() <= 1e-12 * (1.0 + expected.abs()));
            }
        }
    }
}

/// The cost of the best converged plan an independent full-step SQP reaches from a rollout
/// holding `u = 0`.
fn hold_input_plan_cost(x0: &[f64; 4]) -> f64 {
    let mut s = SqpSolver::new(
        model(),
        OcpDefinition::furuta_default(),
        SqpSettings {
            max_iterations: 300,
            line_search: false,
            ..SqpSettings::default()
        },
    )
    .unwrap();
    s.initialise(x0, &[0.0]);
    let r = s.solve(x0);
    assert_eq!(r.status, SqpStatus::Converged, "{r:?}");
    r.cost
}

#[test]
fn warm_up_converges_and_the_first_step_is_one_ordinary_rti_step() {
    for x0 in [
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, PI - 0.3, 0.0],
        [0.1, -0.2, PI + 0.033, 2.0],
    ] {
        let mut c = NmpcController::new(
            model(),
            OcpDefinition::furuta_default(),
            ControllerSettings::furuta(),
        )
        .unwrap();
        let first = c.warm_up(&x0).unwrap();
        assert_eq!(first.report.status, SqpStatus::Converged, "{first:?}");
        assert!(first.converged >= 1 && first.candidates >= 2);
        // At least as good as the plan from the hold-input rollout alone.
        assert!(first.report.cost <= hold_input_plan_cost(&x0) + 1e-9);
        let planned = c.solver().input(0)[0];
        let r = c.step(&x0);
        assert_eq!(r.outcome, StepOutcome::Solved);
        assert_eq!(r.sqp_status, SqpStatus::RtiStep);
        assert_eq!(r.sqp_iterations, 1);
        // Same measurement as the warm-up: the QP's correction is zero.
        assert!(
            (r.input[0] - planned).abs() < 1e-6,
            "{} vs {planned}",
            r.input[0]
        );
    }
}

#[test]
fn near_upright_both_guesses_converge_to_one_plan_and_the_pendulum_is_kept() {
    let plant = Simplified::default();
    let x0 = [0.0, 0.0, PI + 0.3, 0.0];
    let mut c = NmpcController::new(
        model(),
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let first = c.warm_up(&x0).unwrap();
    // Both guesses converge here, to the same plan: their costs agree to about 1e-15
    // (65.814978870322 each), so which one is kept is decided by round-off (the saturated LQR
    // guess before the QP layer's condensing was rewritten, the hold-input guess after). What
    // must hold is that the kept plan is a converged one and that it keeps the pendulum up.
    assert!(
        matches!(
            first.chosen,
            InitialGuess::SaturatedLqr | InitialGuess::HoldInput
        ) && first.converged == first.candidates
            && first.report.status == SqpStatus::Converged,
        "{first:?}"
    );
    let mut x = x0;
    for _ in 0..40 {
        let r = c.step(&x);
        assert_eq!(r.outcome, StepOutcome::Solved);
        x = plant_step(&plant, x, r.input[0], 0.0, 0.05);
        assert!(common::upright_error(x[2]) < 0.6, "dropped: {x:?}");
    }
    assert!(common::upright_error(x[2]) < 0.01);
}

#[test]
fn dead_time_is_predicted_with_the_inputs_already_sent() {
    // A controller with dead time D given x(t - D) must act as one without dead time given
    // x(t), the state the plant (the test's own RK4 on the hand-written model) reaches over D
    // under the inputs already applied.
    let plant = Simplified::default();
    let ts = 0.05;
    for delay in [0.02, 0.05, 0.08] {
        // Both solve to convergence, so that they differ only by the state they optimise from.
        let settings = ControllerSettings {
            delay,
            mode: runtime::SolveMode::SqpToConvergence,
            ..ControllerSettings::furuta()
        };
        let mut delayed =
            NmpcController::new(model(), OcpDefinition::furuta_default(), settings).unwrap();
        let mut sent: Vec<f64> = Vec::new();
        // Drive the delayed controller for a few samples from a measured state near upright,
        // recording what it sends.
        let x_meas = [0.05, 0.1, PI - 0.1, 0.2];
        for _ in 0..3 {
            let r = delayed.step(&x_meas);
            sent.push(r.input[0]);
        }
        // The measurement describes t - D; over [t - D, t] the inputs applied were the last
        // ones sent, the newest ending at t.
        let whole = (delay / ts).floor() as usize;
        let part = delay - whole as f64 * ts;
        let input_at = |back: usize| sent[sent.len() - 1 - back];
        let mut x = x_meas;
        if part > 1e-12 {
            x = plant_step(&plant, x, input_at(whole), 0.0, part);
        }
        for j in (0..whole).rev() {
            x = plant_step(&plant, x, input_at(j), 0.0, ts);
        }
        let r_delayed = delayed.step(&x_meas);
        // The same controller state without dead time: warm-started from the delayed one's
        // plan, its previous input the last one sent.
        let mut plain = NmpcController::new(
            model(),
            OcpDefinition::furuta_default(),
            ControllerSettings {
                mode: runtime::SolveMode::SqpToConvergence,
                ..ControllerSettings::furuta()
            },
        )
        .unwrap();
        plain.set_previous_input(&[*sent.last().unwrap()]);
        plain.warm_up(&x).unwrap();
        let r_plain = plain.step(&x);
        assert!(
            (r_delayed.input[0] - r_plain.input[0]).abs() < 2e-4,
            "delay {delay}: {} vs {}",
            r_delayed.input[0],
            r_plain.input[0]
        );
    }
}

#[test]
fn a_delay_beyond_the_limit_is_refused() {
    for delay in [
        -0.01,
        f64::NAN,
        1.01 * ControllerSettings::MAX_DELAY_SAMPLES * 0.05,
    ] {
        let settings = ControllerSettings {
            delay,
            ..ControllerSettings::furuta()
        };
        assert!(matches!(
            NmpcController::new(model(), OcpDefinition::furuta_default(), settings),
            Err(runtime::NmpcError::Setting { name: "delay", .. })
        ));
    }
}

#[test]
fn a_re_initialisation_inside_a_step_keeps_to_its_iteration_budget() {
    use runtime::{FallbackReason, QpStatus, Softening, StateBound};
    // A hard |theta1_dot| <= 20 bound (it does not bind in a swing-up, 14 rad/s at most): a
    // measurement at 60 rad/s makes the QP infeasible (|u| <= 0.35 cannot brake that fast).
    let ocp = OcpDefinition {
        state_bounds: vec![StateBound {
            index: 3,
            lower: -20.0,
            upper: 20.0,
            softening: Softening::Hard,
        }],
        ..OcpDefinition::furuta_default()
    };
    let settings = ControllerSettings::furuta();
    let budget = settings.step_iteration_budget;
    let mut c = NmpcController::new(model(), ocp.clone(), settings).unwrap();
    let calm = [0.0, 0.0, PI - 0.05, 0.0];
    c.warm_up(&calm).unwrap();
    assert_eq!(c.step(&calm).outcome, StepOutcome::Solved);
    let r = c.step(&[0.0, 0.0, PI, 60.0]);
    assert_eq!(
        r.outcome,
        StepOutcome::Fallback(FallbackReason::QpFailed(QpStatus::Infeasible))
    );
    // The next step re-initialises from every candidate, within the budget: from hanging the
    // whole first plan takes far more iterations.
    let hanging = [0.0; 4];
    let r = c.step(&hanging);
    assert_eq!(r.outcome, StepOutcome::Solved, "{r:?}");
    assert!(
        r.sqp_iterations <= budget,
        "{} iterations",
        r.sqp_iterations
    );
    assert!(r.input[0].abs() <= 0.35);
    let mut fresh = NmpcController::new(model(), ocp, ControllerSettings::furuta()).unwrap();
    let whole = fresh.warm_up(&hanging).unwrap();
    assert!(whole.sqp_iterations > budget, "{whole:?}");
}

/// A tuning whose full Gauss-Newton steps diverge from hanging at rest (a tester's: `r = 1000`
/// on the input rate, `Q = 1e-4 I`): the first plan solves its candidates again with the
/// L1-merit line search instead of giving no plan. Checked against the SQP alone from the
/// hold-input guess: with full steps it gives no usable plan, with the line search a KKT
/// point; the controller's plan is a KKT point too, and its first step uses it.
#[test]
fn a_first_plan_whose_full_steps_diverge_is_made_with_the_line_search() {
    let def = OcpDefinition {
        state_weight: {
            let mut q = [[0.0; 4]; 4];
            for (k, row) in q.iter_mut().enumerate() {
                row[k] = 1e-4;
            }
            q
        },
        input_rate_weight: [[1000.0]],
        ..OcpDefinition::furuta_default()
    };
    let settings = ControllerSettings::furuta();
    let x = [0.0; 4];
    let solve = |line_search: bool| {
        let mut s = SqpSolver::new(model(), def.clone(), settings.sqp).unwrap();
        s.settings.max_iterations = settings.initial_sqp_iterations;
        s.settings.line_search = line_search;
        s.initialise(&x, &[0.0]);
        s.solve(&x)
    };
    let full = solve(false);
    assert!(
        !full.status.is_usable() || !full.kkt_residual.is_finite(),
        "full steps were expected to fail here: {full:?}"
    );
    let searched = solve(true);
    assert!(
        searched.status.is_usable() && searched.kkt_residual < 1e-6,
        "{searched:?}"
    );
    let mut c = NmpcController::new(model(), def.clone(), settings.clone()).unwrap();
    let first = c.warm_up(&x).expect("a finite measurement");
    assert!(first.line_search_retry, "{first:?}");
    assert!(first.report.status.is_usable(), "{first:?}");
    assert!(first.report.kkt_residual < 1e-6, "{first:?}");
    // The first step uses that plan (no fallback).
    let step = c.step(&x);
    assert_eq!(step.outcome, StepOutcome::Solved, "{step:?}");
    // The default tuning needs no retry.
    let mut d = NmpcController::new(model(), OcpDefinition::furuta_default(), settings).unwrap();
    assert!(!d.warm_up(&x).unwrap().line_search_retry);
}
