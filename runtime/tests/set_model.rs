//! `NmpcController::set_model`: a controller that switches to a model plans as one built on
//! that model (SQP to convergence: the same OCP, so the same optimum whatever the warm start).

use generated::furuta_simplified::Params;
use runtime::{
    ControllerSettings, NmpcController, OcpDefinition, SolveMode, SqpSettings, SqpSolver,
    StepOutcome, TerminalCost,
};

fn sqp_settings() -> ControllerSettings {
    ControllerSettings {
        mode: SolveMode::SqpToConvergence,
        ..ControllerSettings::furuta()
    }
}

#[test]
fn after_set_model_the_plan_is_the_one_of_a_controller_built_on_that_model() {
    let mut other = Params::NOMINAL;
    other.L1 *= 1.2;
    other.l2 *= 0.85;
    other.J2 *= 1.1;
    // set_model keeps the terminal cost of the model the controller was built with: give both
    // controllers the nominal model's terminal matrix explicitly.
    let nominal = SqpSolver::new(
        Params::NOMINAL,
        OcpDefinition::furuta_default(),
        SqpSettings::default(),
    )
    .unwrap();
    let ocp = OcpDefinition {
        terminal_cost: TerminalCost::Matrix(nominal.terminal_matrix().unwrap().to_vec()),
        ..OcpDefinition::furuta_default()
    };
    for x in [
        [0.0, 0.0, 3.0, 0.0],
        [0.1, -0.5, 3.3, 1.0],
        [0.0, 0.0, 2.6, -2.0],
    ] {
        let mut switched =
            NmpcController::new(Params::NOMINAL, ocp.clone(), sqp_settings()).unwrap();
        let mut built = NmpcController::new(other, ocp.clone(), sqp_settings()).unwrap();
        // The switched one plans on the nominal model for two samples, then switches.
        switched.warm_up(&x);
        switched.step(&x);
        switched.step(&x);
        switched.set_model(other);
        built.warm_up(&x);
        let u0 = [0.05];
        switched.set_previous_input(&u0);
        built.set_previous_input(&u0);
        let rs = switched.step(&x);
        let rb = built.step(&x);
        assert_eq!(rs.outcome, StepOutcome::Solved);
        assert_eq!(rb.outcome, StepOutcome::Solved);
        assert!(
            (rs.input[0] - rb.input[0]).abs() < 1e-6,
            "x = {x:?}: {} against {}",
            rs.input[0],
            rb.input[0]
        );
        // ... and not the nominal model's (the test can tell them apart).
        let mut stayed = NmpcController::new(Params::NOMINAL, ocp.clone(), sqp_settings()).unwrap();
        stayed.warm_up(&x);
        stayed.set_previous_input(&u0);
        let rn = stayed.step(&x);
        assert!(
            (rn.input[0] - rb.input[0]).abs() > 1e-4,
            "x = {x:?}: the models plan alike"
        );
        // The whole plan is the built controller's.
        for (k, (a, b)) in switched
            .planned_inputs()
            .iter()
            .zip(built.planned_inputs())
            .enumerate()
        {
            assert!(
                (a[0] - b[0]).abs() < 1e-6,
                "x = {x:?}, move {k}: {} against {}",
                a[0],
                b[0]
            );
        }
    }
}
