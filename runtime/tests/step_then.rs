//! `NmpcController::step_then`: an update given with a step goes into the next step's
//! preparation. Against the same update given to the solver after a plain step (the solver is
//! then unprepared and the next feedback prepares at the same iterate), the step's input is the
//! same bit for bit and the next step's the same to rounding (1e-12; under prediction feedback
//! the second preparation starts from the first one's rollout), while `step_then` leaves the
//! solver prepared. Under prediction
//! feedback a reference change cannot move a prepared QP, which is what the hook is for; the
//! plain OCP is checked the same way. The update runs exactly once in every outcome, a
//! fallback on a non-finite measurement included.

mod common;

use common::{model, plant_step, ControllerModel, Simplified};
use runtime::{
    ControlHorizon, ControllerSettings, FeedbackGain, NmpcController, OcpDefinition,
    PredictionFeedback, StepOutcome, TerminalCost,
};

const PI: f64 = core::f64::consts::PI;

fn prediction_feedback() -> OcpDefinition<4, 1> {
    OcpDefinition {
        reference: [0.0, 0.0, PI, 0.0],
        terminal_cost: TerminalCost::LqrPlusStage(1.0),
        prediction_feedback: Some(PredictionFeedback {
            offsets: ControlHorizon::Moves(2),
            gain: FeedbackGain::Lqr,
            region: f64::INFINITY,
            output_costs_outside: false,
            pump: None,
        }),
        ..OcpDefinition::furuta_default()
    }
}

fn controller(ocp: &OcpDefinition<4, 1>) -> NmpcController<ControllerModel, 4, 1, 1> {
    NmpcController::new(model(), ocp.clone(), ControllerSettings::furuta()).unwrap()
}

/// The reference with the pendulum's target moved by `by` (as a disturbance estimate moves
/// the equilibrium the controller holds).
fn moved(by: f64) -> [f64; 4] {
    [0.0, 0.0, PI + by, 0.0]
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-12 * a.abs().max(1e-3),
        "{what}: {a} against {b}"
    );
}

#[test]
fn an_update_with_the_step_is_the_update_after_it_without_the_feedbacks_preparation() {
    let plant = Simplified::default();
    for (name, ocp) in [
        ("prediction feedback", prediction_feedback()),
        ("plain", OcpDefinition::furuta_default()),
    ] {
        let feedback = ocp.prediction_feedback.is_some();
        let (mut hooked, mut after) = (controller(&ocp), controller(&ocp));
        let mut x = [0.1, -0.2, PI - 0.12, 0.3];
        hooked.warm_up(&x);
        after.warm_up(&x);
        for k in 0..20 {
            let r = moved(0.002 * (k + 1) as f64);
            let a = hooked.step_then(&x, |s| s.set_reference(&[r]).unwrap());
            let b = after.step(&x);
            // The same feedback (the update comes after it): bit for bit at the first step,
            // to rounding from there (the plans agree to rounding).
            if k == 0 {
                assert_eq!(a.input, b.input, "{name}, step {k}");
            }
            close(a.input[0], b.input[0], &format!("{name}, step {k}"));
            assert_eq!(a.outcome, StepOutcome::Solved, "{name}, step {k}");
            assert!(hooked.solver().is_prepared(), "{name}, step {k}");
            assert_eq!(hooked.solver().reference()[0], r, "{name}, step {k}");
            after.solver_mut().set_reference(&[r]).unwrap();
            // What the hook avoids: under prediction feedback the change unprepares the QP.
            assert_eq!(after.solver().is_prepared(), !feedback, "{name}, step {k}");
            x = plant_step(&plant, x, a.input[0], 0.0, 0.05);
        }
        // The last update is in both; the next inputs agree.
        let (a, b) = (hooked.step(&x), after.step(&x));
        close(
            a.input[0],
            b.input[0],
            &format!("{name}: the step after the last update"),
        );
    }
}

#[test]
fn the_update_runs_once_in_a_fallback_and_in_a_first_plan() {
    let ocp = prediction_feedback();
    let mut c = controller(&ocp);
    let mut runs = 0;
    // No warm-up: this step makes the first plan.
    let first = c.step_then(&[0.0, 0.0, PI - 0.1, 0.0], |s| {
        runs += 1;
        s.set_reference(&[moved(0.01)]).unwrap();
    });
    assert_eq!(first.outcome, StepOutcome::Solved);
    assert_eq!(runs, 1);
    assert_eq!(c.solver().reference()[0], moved(0.01));
    assert!(c.solver().is_prepared());
    // A non-finite measurement: a fallback input, and the update still applies.
    let fallback = c.step_then(&[f64::NAN, 0.0, PI, 0.0], |s| {
        runs += 1;
        s.set_reference(&[moved(0.02)]).unwrap();
    });
    assert_ne!(fallback.outcome, StepOutcome::Solved);
    assert!(fallback.input[0].is_finite());
    assert_eq!(runs, 2);
    assert_eq!(c.solver().reference()[0], moved(0.02));
}
