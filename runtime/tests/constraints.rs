//! Bounds: hard bounds hold to solver tolerance on the planned inputs and states; soft bounds
//! give exactly the hard solution when the hard problem is feasible and are violated only when
//! it is not.

#![allow(clippy::needless_range_loop)]

mod common;

use common::model;
use runtime::{
    rk4, Bounds, OcpDefinition, QpStatus, Softening, SqpSettings, SqpSolver, SqpStatus, StateBound,
};

const TOL: f64 = 1e-6;
const LIMIT: f64 = 1.5;
const U_MAX: f64 = 0.04;
/// 0.2 rad off upright at rest: with |u| <= 0.04 the catch needs the full input and a pendulum
/// rate that reaches the bound.
const X_NEAR_TOP: [f64; 4] = [0.0, 0.0, core::f64::consts::PI - 0.2, 0.0];

fn bounded(rate_bound: Softening, rate_limit: f64) -> OcpDefinition<4, 1> {
    OcpDefinition {
        input_bounds: Some(Bounds::symmetric([U_MAX])),
        input_rate_bounds: Some(Bounds::symmetric([0.08])),
        state_bounds: vec![StateBound {
            index: 3,
            lower: -rate_limit,
            upper: rate_limit,
            softening: rate_bound,
        }],
        ..OcpDefinition::furuta_default()
    }
}

type Solver = SqpSolver<common::ControllerModel, 4, 1, 1>;

/// SQP from a forward rollout with zero input.
fn solve(def: OcpDefinition<4, 1>, x0: [f64; 4]) -> (Solver, runtime::SqpReport) {
    let mut s = SqpSolver::new(
        model(),
        def,
        SqpSettings {
            max_iterations: 100,
            ..SqpSettings::default()
        },
    )
    .unwrap();
    s.set_previous_input(&[0.0]);
    s.initialise(&x0, &[0.0]);
    let r = s.solve(&x0);
    (s, r)
}

/// SQP from another solver's plan (states and moves).
fn solve_from(
    def: OcpDefinition<4, 1>,
    x0: [f64; 4],
    guess: &Solver,
) -> (Solver, runtime::SqpReport) {
    let mut s = SqpSolver::new(
        model(),
        def,
        SqpSettings {
            max_iterations: 100,
            ..SqpSettings::default()
        },
    )
    .unwrap();
    s.set_previous_input(&[0.0]);
    s.set_iterate(guess.states(), |j| guess.moves()[j]);
    let r = s.solve(&x0);
    (s, r)
}

const SOFT: Softening = Softening::Soft {
    linear_weight: 1e3,
    quadratic_weight: 1.0,
};

/// Checks the plan against the bounds and against the test's own rollout of the dynamics.
fn check_plan(s: &SqpSolver<common::ControllerModel, 4, 1, 1>, rate_limit: f64) -> f64 {
    let def = s.ocp();
    let mut prev = 0.0;
    for v in s.moves() {
        assert!(v[0].abs() <= U_MAX + TOL, "input bound: {}", v[0]);
        assert!(
            (v[0] - prev).abs() <= 0.08 + TOL,
            "input-rate bound: {} after {}",
            v[0],
            prev
        );
        prev = v[0];
    }
    let mut worst = 0.0f64;
    for (i, x) in s.states().iter().enumerate().skip(1) {
        worst = worst.max(x[3].abs() - rate_limit);
        // The plan is a trajectory of the model (continuity met).
        let next = rk4(
            &model(),
            &s.states()[i - 1],
            &s.input(i - 1),
            &[0.0],
            def.ts,
            def.substeps,
        );
        for k in 0..4 {
            assert!((next[k] - x[k]).abs() < 1e-6, "continuity at stage {i}");
        }
    }
    worst
}

#[test]
fn hard_bounds_hold_and_bind() {
    let limit = LIMIT;
    // From the zero-input rollout (the pendulum falls through the bottom) the first linearised
    // QP of the hard problem is infeasible: start the hard problem from the soft one's plan.
    let (soft, _) = solve(bounded(SOFT, limit), X_NEAR_TOP);
    let (s, r) = solve_from(bounded(Softening::Hard, limit), X_NEAR_TOP, &soft);
    assert_eq!(r.status, SqpStatus::Converged, "{r:?}");
    let excess = check_plan(&s, limit);
    assert!(
        excess <= TOL,
        "|theta1_dot| exceeds the hard bound by {excess}"
    );
    // Both bounds are active (otherwise the test would show nothing).
    assert!(
        excess > -1e-4,
        "the theta1_dot bound is not active: {excess}"
    );
    assert!(
        s.moves().iter().any(|v| v[0].abs() > U_MAX - 1e-6),
        "{:?}",
        s.moves()
    );
}

#[test]
fn soft_bound_equals_hard_when_feasible() {
    let limit = LIMIT;
    let (soft, rs) = solve(bounded(SOFT, limit), X_NEAR_TOP);
    let (hard, rh) = solve_from(bounded(Softening::Hard, limit), X_NEAR_TOP, &soft);
    assert!(rh.status.is_usable() && rs.status.is_usable());
    let max_slack = soft.slacks().iter().fold(0.0f64, |m, s| m.max(*s));
    assert!(
        max_slack < 1e-7,
        "soft bound violated although the hard one is feasible: slack {max_slack}"
    );
    for (a, b) in hard.moves().iter().zip(soft.moves()) {
        assert!(
            (a[0] - b[0]).abs() < 1e-5,
            "{:?} vs {:?}",
            hard.moves(),
            soft.moves()
        );
    }
    assert!(check_plan(&soft, limit) <= TOL);
}

#[test]
fn soft_bound_violated_only_when_hard_is_infeasible() {
    // theta1_dot = 8 rad/s now: no admissible input brings it under 2 rad/s in one sample.
    let x0 = [0.0, 0.0, 1.0, 8.0];
    let limit = 2.0;
    let (_, rh) = solve(bounded(Softening::Hard, limit), x0);
    assert_eq!(
        rh.status,
        SqpStatus::QpFailed(QpStatus::Infeasible),
        "{rh:?}"
    );
    let (s, rs) = solve(bounded(SOFT, limit), x0);
    assert!(rs.status.is_usable(), "{rs:?}");
    let excess = check_plan(&s, limit);
    assert!(excess > 0.1, "expected a violation, got {excess}");
    // Each slack covers exactly the violation at its stage (no gratuitous slack).
    for (i, x) in s.states().iter().enumerate().skip(1) {
        let violation = (x[3].abs() - limit).max(0.0);
        assert!(
            (s.slacks()[i - 1] - violation).abs() < 1e-6,
            "stage {i}: slack {} violation {violation}",
            s.slacks()[i - 1]
        );
    }
}
