//! Angle branches: a measured theta1 is taken on the branch nearest the prediction, the
//! reference follows the branch the pendulum is on, and the pendulum never unwinds.

mod common;

use common::{model, plant_step, upright_error, Simplified};
use core::f64::consts::PI;
use runtime::{ControllerSettings, NmpcController, OcpDefinition, StepOutcome};

/// `theta` wrapped into (-pi, pi], like an absolute encoder.
fn wrap(theta: f64) -> f64 {
    let w = (theta + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}

/// Closed loop where the controller sees `measure(plant state)`; returns the plant's theta1.
fn run(x0: [f64; 4], seconds: f64, measure: impl Fn([f64; 4]) -> [f64; 4]) -> Vec<f64> {
    let plant = Simplified::default();
    let mut c = NmpcController::new(
        model(),
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let mut x = x0;
    let mut theta1 = vec![x[2]];
    for _ in 0..(seconds / 0.05) as usize {
        let r = c.step(&measure(x));
        assert_eq!(r.outcome, StepOutcome::Solved);
        x = plant_step(&plant, x, r.input[0], 0.0, 0.05);
        theta1.push(x[2]);
    }
    theta1
}

#[test]
fn the_three_pi_branch_behaves_exactly_like_the_pi_branch() {
    // Same physical state on two branches: the closed loops must be the same up to 2 pi.
    for offset in [0.15, 0.3, 2.5] {
        let on_pi = run([0.0, 0.0, PI - offset, 0.0], 3.0, |x| x);
        let on_3pi = run([0.0, 0.0, 3.0 * PI - offset, 0.0], 3.0, |x| x);
        for (a, b) in on_pi.iter().zip(&on_3pi) {
            assert!(
                (b - a - 2.0 * PI).abs() < 1e-6,
                "offset {offset}: {a} vs {b}"
            );
        }
        assert!(
            (on_3pi.last().unwrap() - 3.0 * PI).abs() < 0.05,
            "offset {offset}"
        );
    }
    // Close to the top it is caught without leaving the branch. (With the default scaled
    // terminal cost a start 0.15 rad off at rest is not caught: the plan lets it fall and
    // swings it back up; with the exact cost-to-go it is caught.)
    let th = run([0.0, 0.0, 3.0 * PI - 0.1, 0.0], 3.0, |x| x);
    assert!(th.iter().all(|t| (t - 3.0 * PI).abs() < 0.5), "{th:?}");
}

#[test]
fn wrapped_measurements_do_not_unwind_the_pendulum() {
    // The encoder wraps into (-pi, pi]: upright reads +-pi, flipping sign at every crossing.
    let th = run([0.0, 0.0, PI - 0.2, 1.5], 3.0, |x| {
        [x[0], x[1], wrap(x[2]), x[3]]
    });
    let start = th[0];
    assert!(
        th.iter().all(|t| (t - start).abs() < PI),
        "the pendulum unwound: {th:?}"
    );
    assert!(upright_error(*th.last().unwrap()) < 0.05);
    // And it really crossed the +-pi seam of the measurement.
    assert!(th.iter().any(|t| *t > PI) && th.iter().any(|t| *t < PI));
}

#[test]
fn swing_up_with_wrapped_measurements() {
    let th = run([0.0; 4], 4.0, |x| [x[0], x[1], wrap(x[2]), x[3]]);
    let last_second = &th[th.len() - 20..];
    assert!(
        last_second.iter().all(|t| upright_error(*t) < 0.05),
        "{:?}",
        last_second
    );
    // Upright on one branch and staying there (no extra turn after reaching the top).
    let top = *th.last().unwrap();
    assert!(last_second.iter().all(|t| (t - top).abs() < 0.1));
}
