//! The condensed QP and the sparse QP solve the same problem: the same Gauss-Newton step
//! (states, moves, slacks) and the same KKT residual (which uses the multipliers the condensed
//! form recovers by its adjoint recursion), with and without bounds and move blocking.
//!
//! The reference is always Clarabel on the sparse QP (`condensed_box` off: with it on, a QP
//! without soft bounds goes to the active-set solver whatever the form, and the test would
//! compare that solver with itself). It is compared with the default condensed solver (the
//! active-set method where there are no soft bounds) and with Clarabel on the condensed QP.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, Rng};
use runtime::{
    Bounds, OcpDefinition, QpForm, QpSettings, Softening, SqpSettings, SqpSolver, StateBound,
};

fn solver(
    def: &OcpDefinition<4, 1>,
    form: QpForm,
    condensed_box: bool,
) -> SqpSolver<common::ControllerModel, 4, 1, 1> {
    let settings = SqpSettings {
        qp: QpSettings {
            form,
            condensed_box,
            ..QpSettings::default()
        },
        ..SqpSettings::default()
    };
    SqpSolver::new(model(), def.clone(), settings).unwrap()
}

fn definitions() -> Vec<OcpDefinition<4, 1>> {
    let soft = StateBound {
        index: 3,
        lower: -6.0,
        upper: 6.0,
        softening: Softening::Soft {
            linear_weight: 100.0,
            quadratic_weight: 1.0,
        },
    };
    let hard = StateBound {
        index: 1,
        lower: -8.0,
        upper: 8.0,
        softening: Softening::Hard,
    };
    vec![
        OcpDefinition::furuta_default(),
        OcpDefinition::seed_exact(),
        OcpDefinition {
            input_bounds: None,
            ..OcpDefinition::furuta_default()
        },
        OcpDefinition {
            control_horizon: 3.into(),
            input_rate_bounds: Some(Bounds::symmetric([0.05])),
            state_bounds: vec![soft, hard],
            ..OcpDefinition::furuta_default()
        },
    ]
}

#[test]
fn condensed_and_sparse_give_the_same_step() {
    let mut rng = Rng(42);
    let (mut compared, mut usable) = (0, 0);
    for def in definitions() {
        for _ in 0..6 {
            let x0 = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
            ];
            let u0 = rng.uniform(-0.1, 0.1);
            let x_hat: [f64; 4] = core::array::from_fn(|k| x0[k] + rng.uniform(-0.05, 0.05));
            for condensed_box in [true, false] {
                let mut sparse = solver(&def, QpForm::Sparse, false);
                let mut cond = solver(&def, QpForm::Condensed, condensed_box);
                for s in [&mut sparse, &mut cond] {
                    s.set_previous_input(&[0.01]);
                    s.initialise(&x0, &[u0]);
                }
                let (rs, rc) = (sparse.feedback(&x_hat), cond.feedback(&x_hat));
                compared += 1;
                assert_eq!(rs.status, rc.status, "{def:?}");
                if !rs.status.is_usable() {
                    continue;
                }
                usable += 1;
                let scale = 1.0 + rs.kkt_residual.abs();
                assert!(
                    (rs.kkt_residual - rc.kkt_residual).abs() < 1e-6 * scale,
                    "KKT {} vs {}",
                    rs.kkt_residual,
                    rc.kkt_residual
                );
                for (a, b) in sparse.moves().iter().zip(cond.moves()) {
                    assert!(
                        (a[0] - b[0]).abs() < 1e-6,
                        "moves {:?} vs {:?}",
                        sparse.moves(),
                        cond.moves()
                    );
                }
                for (a, b) in sparse.states().iter().zip(cond.states()) {
                    for k in 0..4 {
                        assert!(
                            (a[k] - b[k]).abs() < 1e-5 * (1.0 + a[k].abs()),
                            "states differ"
                        );
                    }
                }
                for (a, b) in sparse.slacks().iter().zip(cond.slacks()) {
                    assert!((a - b).abs() < 1e-6);
                }
            }
        }
    }
    assert_eq!(compared, 4 * 6 * 2);
    eprintln!("{usable} of {compared} steps usable and compared");
    assert!(
        usable >= 40,
        "only {usable} of {compared} steps were usable"
    );
}
