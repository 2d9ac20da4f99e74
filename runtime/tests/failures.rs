//! Failures: an infeasible problem, a non-finite measurement and invalid definitions give a
//! clear status and a bounded input, never a panic.

#![allow(clippy::needless_range_loop)]

mod common;

use common::model;
use runtime::{
    Bounds, ControllerSettings, FallbackReason, NmpcController, NmpcError, OcpDefinition, OcpError,
    QpStatus, Softening, SqpStatus, StateBound, StepOutcome,
};

#[test]
fn infeasible_problem_gives_status_and_bounded_input() {
    // No input at all, and a hard |theta1_dot| <= 1 bound violated at the start (5 rad/s).
    let ocp = OcpDefinition {
        input_bounds: Some(Bounds::symmetric([0.0])),
        state_bounds: vec![StateBound {
            index: 3,
            lower: -1.0,
            upper: 1.0,
            softening: Softening::Hard,
        }],
        ..OcpDefinition::furuta_default()
    };
    for mode in [
        runtime::SolveMode::RealTimeIteration,
        runtime::SolveMode::AdvancedStep,
        runtime::SolveMode::SqpToConvergence,
    ] {
        let settings = ControllerSettings {
            mode,
            ..ControllerSettings::furuta()
        };
        let mut c = NmpcController::new(model(), ocp.clone(), settings).unwrap();
        let x = [0.0, 0.0, 0.5, 5.0];
        for _ in 0..3 {
            let r = c.step(&x);
            assert_eq!(
                r.outcome,
                StepOutcome::Fallback(FallbackReason::QpFailed(QpStatus::Infeasible)),
                "{r:?}"
            );
            assert_eq!(r.sqp_status, SqpStatus::QpFailed(QpStatus::Infeasible));
            assert_eq!(r.input, [0.0]);
        }
    }
}

#[test]
fn non_finite_measurement_applies_the_previous_plan() {
    let mut c = NmpcController::new(
        model(),
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let plant = common::Simplified::default();
    let mut x = [0.0; 4];
    for _ in 0..8 {
        let r = c.step(&x);
        assert_eq!(r.outcome, StepOutcome::Solved);
        x = plant_step(&plant, x, r.input[0]);
    }
    let plan: Vec<f64> = c.planned_inputs().iter().map(|u| u[0]).collect();
    for (k, bad) in [[f64::NAN, 0.0, 0.0, 0.0], [0.0, f64::INFINITY, 0.0, 0.0]]
        .iter()
        .enumerate()
    {
        let r = c.step(bad);
        assert_eq!(
            r.outcome,
            StepOutcome::Fallback(FallbackReason::NonFiniteMeasurement)
        );
        assert_eq!(r.consecutive_fallbacks, k + 1);
        let expected = plan[k + 1].clamp(-0.35, 0.35);
        assert_eq!(
            r.input,
            [expected],
            "the previous plan's next input, clamped"
        );
        x = plant_step(&plant, x, r.input[0]);
    }
    let r = c.step(&x);
    assert_eq!(
        r.outcome,
        StepOutcome::Solved,
        "recovers on a good measurement"
    );
    assert!(r.input[0].abs() <= 0.35);
}

/// Failures that outlast the plan: the plan's inputs while they last, then the input reference
/// (zero torque) approached within the rate bound, never the plan's last input held for good.
#[test]
fn failures_past_the_plan_go_to_the_input_reference_within_the_rate_bound() {
    for du in [None, Some(0.02)] {
        let ocp = OcpDefinition {
            input_rate_bounds: du.map(|d| Bounds::symmetric([d])),
            ..OcpDefinition::furuta_default()
        };
        let hp = ocp.prediction_horizon;
        let mut c = NmpcController::new(model(), ocp, ControllerSettings::furuta()).unwrap();
        let plant = common::Simplified::default();
        let mut x = [0.0; 4];
        let mut last = 0.0;
        for _ in 0..6 {
            let r = c.step(&x);
            assert_eq!(r.outcome, StepOutcome::Solved);
            last = r.input[0];
            x = plant_step(&plant, x, last);
        }
        let plan: Vec<f64> = c.planned_inputs().iter().map(|u| u[0]).collect();
        assert_eq!(plan.len(), hp);
        let mut reached_reference = false;
        for k in 0..3 * hp {
            let r = c.step(&[f64::NAN; 4]);
            assert_eq!(
                r.outcome,
                StepOutcome::Fallback(FallbackReason::NonFiniteMeasurement)
            );
            let target = if k + 1 < hp { plan[k + 1] } else { 0.0 };
            let expected = match du {
                Some(d) => target.clamp(last - d, last + d),
                None => target,
            }
            .clamp(-0.35, 0.35);
            assert!(
                (r.input[0] - expected).abs() < 1e-15,
                "du {du:?}, failure {k}: {} against {expected}",
                r.input[0]
            );
            last = r.input[0];
            reached_reference |= k + 1 >= hp && last == 0.0;
        }
        assert!(reached_reference, "du {du:?}: the input reached zero");
        assert_eq!(last, 0.0, "du {du:?}: and stays there");
    }
}

fn plant_step(p: &common::Simplified, x: [f64; 4], u: f64) -> [f64; 4] {
    common::plant_step(p, x, u, 0.0, 0.05)
}

#[test]
fn invalid_definitions_are_rejected_with_typed_errors() {
    let base = OcpDefinition::furuta_default;
    let cases: Vec<(OcpDefinition<4, 1>, OcpError)> = vec![
        (
            OcpDefinition {
                control_horizon: 11.into(),
                ..base()
            },
            OcpError::Horizons { hp: 10, hc: 11 },
        ),
        (
            OcpDefinition {
                prediction_horizon: 0,
                control_horizon: 0.into(),
                ..base()
            },
            OcpError::Horizons { hp: 0, hc: 0 },
        ),
        (
            OcpDefinition {
                ts: -0.05,
                ..base()
            },
            OcpError::SamplingTime(-0.05),
        ),
        (
            OcpDefinition {
                substeps: 0,
                ..base()
            },
            OcpError::Substeps,
        ),
        (
            OcpDefinition {
                input_rate_weight: [[0.0]],
                ..base()
            },
            OcpError::Weight("input_rate_weight R"),
        ),
        (
            OcpDefinition {
                input_bounds: Some(Bounds {
                    lower: [1.0],
                    upper: [-1.0],
                }),
                ..base()
            },
            OcpError::Bounds("input_bounds"),
        ),
        (
            OcpDefinition {
                state_bounds: vec![StateBound {
                    index: 7,
                    lower: -1.0,
                    upper: 1.0,
                    softening: Softening::Hard,
                }],
                ..base()
            },
            OcpError::StateIndex { index: 7, nx: 4 },
        ),
        (
            OcpDefinition {
                terminal_cost: runtime::TerminalCost::Matrix(vec![1.0; 3]),
                ..base()
            },
            OcpError::TerminalSize {
                expected: 25,
                found: 3,
            },
        ),
    ];
    for (def, expected) in cases {
        assert_eq!(def.validate(), Err(expected.clone()));
        match NmpcController::new(model(), def, ControllerSettings::furuta()) {
            Err(NmpcError::Ocp(e)) => assert_eq!(e, expected),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("accepted an invalid definition"),
        }
    }
    assert_eq!(OcpDefinition::furuta_default().validate(), Ok(()));
    assert_eq!(OcpDefinition::seed_exact().validate(), Ok(()));
}

/// Without the `clarabel` feature, what only Clarabel solves is refused at construction with a
/// clear error (not a panic, not a silent change of problem).
#[cfg(not(feature = "clarabel"))]
#[test]
fn without_clarabel_soft_bounds_and_forced_clarabel_are_refused() {
    let soft = |quadratic_weight: f64| OcpDefinition {
        state_bounds: vec![StateBound {
            index: 3,
            lower: -10.0,
            upper: 10.0,
            softening: Softening::Soft {
                linear_weight: 1.0,
                quadratic_weight,
            },
        }],
        ..OcpDefinition::furuta_default()
    };
    // A soft bound with a quadratic weight goes to the active-set method (slacks condensed):
    // accepted, and it solves.
    let mut c = NmpcController::new(model(), soft(1.0), ControllerSettings::furuta()).unwrap();
    let r = c.step(&[0.0, 0.0, 3.0, 0.0]);
    assert_eq!(r.outcome, runtime::StepOutcome::Solved, "{r:?}");
    // Without one the condensed Hessian is singular: only Clarabel takes it.
    let err = NmpcController::new(model(), soft(0.0), ControllerSettings::furuta())
        .err()
        .expect("a purely linear soft penalty needs Clarabel");
    assert_eq!(
        err,
        NmpcError::NeedsClarabel("a soft state bound without a positive quadratic weight")
    );
    assert!(err.to_string().contains("`clarabel` feature"), "{err}");

    let mut settings = ControllerSettings::furuta();
    settings.sqp.qp.condensed_box = false;
    let err = NmpcController::new(model(), OcpDefinition::furuta_default(), settings)
        .err()
        .expect("condensed_box = false needs Clarabel");
    assert_eq!(
        err,
        NmpcError::NeedsClarabel("QpSettings::condensed_box = false")
    );

    // Hard state bounds go to the active-set method: accepted.
    let hard = OcpDefinition {
        state_bounds: vec![StateBound {
            index: 3,
            lower: -10.0,
            upper: 10.0,
            softening: Softening::Hard,
        }],
        ..OcpDefinition::furuta_default()
    };
    assert!(NmpcController::new(model(), hard, ControllerSettings::furuta()).is_ok());
}
