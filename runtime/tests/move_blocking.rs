//! Move blocking as MATLAB `nlmpc` defines it: a scalar control horizon `m` means blocks of
//! lengths `1, ..., 1, Hp - m + 1`; a vector gives the block lengths (summing to `Hp`). The
//! plans have exactly the given blocks, the scalar form is the explicit vector, two free moves
//! can be laid out in different ways and both solve, the three QP paths agree on blocked
//! layouts, and bad vectors are refused with a clear error.

mod common;

use common::{model, plant_step, Rng, Simplified};
use runtime::{
    ControlHorizon, ControllerSettings, NmpcController, NmpcError, OcpDefinition, OcpError,
    SqpSettings, SqpSolver, SqpStatus, StepOutcome,
};
use std::f64::consts::PI;

fn ocp(hc: ControlHorizon) -> OcpDefinition<4, 1> {
    OcpDefinition {
        control_horizon: hc,
        ..OcpDefinition::furuta_default()
    }
}

/// The block of every stage, written out from the lengths: `[2, 3]` -> `[0, 0, 1, 1, 1]`.
fn stage_blocks(lengths: &[usize]) -> Vec<usize> {
    let mut out = Vec::new();
    for (k, &len) in lengths.iter().enumerate() {
        for _ in 0..len {
            out.push(k);
        }
    }
    out
}

/// MATLAB's meaning of a scalar control horizon `m` for `Hp = hp`.
fn scalar_as_vector(m: usize, hp: usize) -> Vec<usize> {
    let mut v = vec![1; m - 1];
    v.push(hp - m + 1);
    v
}

/// Asserts that `plan` (one input per stage) is constant within each block and (when
/// `changes`) changes at every block start.
fn assert_blocks(plan: &[[f64; 1]], lengths: &[usize], changes: bool, what: &str) {
    let blocks = stage_blocks(lengths);
    assert_eq!(plan.len(), blocks.len(), "{what}: one input per stage");
    for i in 1..plan.len() {
        if blocks[i] == blocks[i - 1] {
            assert_eq!(
                plan[i],
                plan[i - 1],
                "{what}: stage {i} is inside block {} but its input changes: {plan:?}",
                blocks[i]
            );
        } else if changes {
            assert!(
                (plan[i][0] - plan[i - 1][0]).abs() > 1e-9,
                "{what}: block {} starts at stage {i} but the input does not change: {plan:?}",
                blocks[i]
            );
        }
    }
}

#[test]
fn the_plan_has_exactly_the_given_blocks() {
    let truth = Simplified::default();
    for lengths in [
        vec![5, 5],
        vec![1, 9],
        vec![3, 3, 4],
        vec![2, 2, 2, 2, 2],
        vec![1, 1, 8],
        vec![4, 1, 5],
    ] {
        let def = ocp(ControlHorizon::Blocks(lengths.clone()));
        assert_eq!(def.moves(), lengths.len());
        for (i, b) in stage_blocks(&lengths).into_iter().enumerate() {
            assert_eq!(def.block_of(i), b, "{lengths:?} stage {i}");
        }
        let mut start = 0;
        for (j, &len) in lengths.iter().enumerate() {
            assert_eq!((def.block_start(j), def.block_len(j)), (start, len));
            start += len;
        }
        assert_eq!(def.control_horizon.block_lengths(10), lengths);
        // The SQP solution: one move per block, the stage inputs are the block's move.
        let mut s = SqpSolver::new(model(), def.clone(), SqpSettings::default()).unwrap();
        // Near the upright, where SQP to convergence converges for every layout (far from it
        // the nonconvex problem can stall SQP whatever the blocking, Hc = Hp included).
        let x0 = [0.0, 0.0, PI - 0.1, 0.0];
        s.initialise(&x0, &[0.0]);
        let r = s.solve(&x0);
        assert_eq!(r.status, SqpStatus::Converged, "{lengths:?}: {r:?}");
        assert_eq!(s.moves().len(), lengths.len());
        let plan: Vec<[f64; 1]> = (0..10).map(|i| s.input(i)).collect();
        assert_blocks(&plan, &lengths, true, &format!("SQP {lengths:?}"));
        // The predicted states are the rollout of that plan (the blocks are what the dynamics
        // see, not only what the moves say).
        for (i, u) in plan.iter().enumerate() {
            let next = runtime::rk4(&model(), &s.states()[i], u, &[0.0], 0.05, 2);
            for (a, b) in next.iter().zip(&s.states()[i + 1]) {
                assert!((a - b).abs() < 1e-9, "{lengths:?}");
            }
        }
        // In closed loop (RTI steps, shifts) every plan keeps the layout.
        let mut c = NmpcController::new(model(), def, ControllerSettings::furuta()).unwrap();
        let mut x = x0;
        c.warm_up(&x);
        for step in 0..30 {
            let rep = c.step(&x);
            assert_eq!(rep.outcome, StepOutcome::Solved, "{lengths:?} step {step}");
            assert_blocks(
                c.planned_inputs(),
                &lengths,
                true,
                &format!("closed loop {lengths:?} step {step}"),
            );
            assert_eq!(rep.input, c.planned_inputs()[0]);
            x = plant_step(&truth, x, rep.input[0], 0.0, 0.05);
        }
    }
}

#[test]
fn a_scalar_control_horizon_is_the_vector_of_ones_and_the_rest() {
    let truth = Simplified::default();
    let mut rng = Rng(0xB10C);
    let hp = 10;
    for m in 1..=hp {
        let scalar = ocp(ControlHorizon::Moves(m));
        let vector = ocp(ControlHorizon::Blocks(scalar_as_vector(m, hp)));
        // Today's meaning of a scalar Hc, written out: stage i uses move min(i, Hc - 1).
        for i in 0..hp {
            assert_eq!(scalar.block_of(i), i.min(m - 1));
            assert_eq!(vector.block_of(i), i.min(m - 1));
        }
        assert_eq!(
            scalar.control_horizon.block_lengths(hp),
            scalar_as_vector(m, hp)
        );
        let mut a = NmpcController::new(model(), scalar, ControllerSettings::furuta()).unwrap();
        let mut b = NmpcController::new(model(), vector, ControllerSettings::furuta()).unwrap();
        let mut x = [
            rng.uniform(-0.5, 0.5),
            rng.uniform(-1.0, 1.0),
            rng.uniform(PI - 0.6, PI + 0.6),
            rng.uniform(-1.0, 1.0),
        ];
        a.warm_up(&x);
        b.warm_up(&x);
        for step in 0..25 {
            let (ra, rb) = (a.step(&x), b.step(&x));
            assert_eq!(ra.outcome, rb.outcome, "Hc = {m} step {step}");
            for (pa, pb) in a.planned_inputs().iter().zip(b.planned_inputs()) {
                assert!(
                    (pa[0] - pb[0]).abs() <= 1e-12,
                    "Hc = {m} step {step}: {:?} vs {:?}",
                    a.planned_inputs(),
                    b.planned_inputs()
                );
            }
            for (xa, xb) in a.predicted_states().iter().zip(b.predicted_states()) {
                for k in 0..4 {
                    assert!((xa[k] - xb[k]).abs() <= 1e-12 * (1.0 + xb[k].abs()));
                }
            }
            x = plant_step(&truth, x, ra.input[0], 0.0, 0.05);
        }
    }
}

#[test]
fn two_free_moves_laid_out_differently_both_solve() {
    let mut plans = Vec::new();
    for lengths in [vec![5, 5], vec![1, 9], vec![9, 1]] {
        let def = ocp(ControlHorizon::Blocks(lengths.clone()));
        assert_eq!(def.moves(), 2);
        let mut s = SqpSolver::new(model(), def, SqpSettings::default()).unwrap();
        // Near the upright, where SQP to convergence converges (from hanging SQP stalls for
        // Hc = 2 and Hc = Hp alike).
        let x0 = [0.0, 0.0, PI - 0.1, 0.0];
        s.initialise(&x0, &[0.0]);
        let r = s.solve(&x0);
        assert_eq!(r.status, SqpStatus::Converged, "{lengths:?}: {r:?}");
        assert!(r.kkt_residual < 1e-6, "{lengths:?}: {r:?}");
        let plan: Vec<[f64; 1]> = (0..10).map(|i| s.input(i)).collect();
        assert_blocks(&plan, &lengths, true, &format!("{lengths:?}"));
        assert!(plan.iter().all(|u| u[0].abs() <= 0.35 + 1e-9));
        plans.push((lengths, plan, s.cost_of_iterate()));
    }
    // Different layouts are different problems: different plans and optimal costs.
    for a in 0..plans.len() {
        for b in a + 1..plans.len() {
            let (la, pa, ja) = &plans[a];
            let (lb, pb, jb) = &plans[b];
            assert!(
                pa.iter().zip(pb).any(|(x, y)| (x[0] - y[0]).abs() > 1e-6),
                "{la:?} and {lb:?} give the same plan"
            );
            assert!(
                (ja - jb).abs() > 1e-9 * ja.abs(),
                "{la:?} {ja} vs {lb:?} {jb}"
            );
        }
    }
}

// Soft bounds and Clarabel need the `clarabel` feature.
#[cfg(feature = "clarabel")]
#[test]
fn blocked_qp_paths_agree() {
    use runtime::{QpForm, Softening, StateBound};
    // Active set on the condensed box QP, Clarabel on the condensed QP and on the sparse QP:
    // the same step for blocked layouts at perturbed iterates (with and without a soft bound,
    // which takes the active-set path out).
    let mut rng = Rng(0xB10C_0002);
    for (case, lengths) in [
        vec![5, 5],
        vec![1, 9],
        vec![3, 3, 4],
        vec![2, 1, 7],
        vec![6, 4],
    ]
    .into_iter()
    .enumerate()
    {
        for soft in [false, true] {
            let mut def = ocp(ControlHorizon::Blocks(lengths.clone()));
            def.input_bounds = Some(runtime::Bounds::symmetric([0.2]));
            if soft {
                def.state_bounds.push(StateBound {
                    index: 3,
                    lower: -2.0,
                    upper: 2.0,
                    softening: Softening::Soft {
                        linear_weight: 10.0,
                        quadratic_weight: 1.0,
                    },
                });
            }
            let x0 = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
            ];
            let mut states = Vec::new();
            let mut x = x0;
            for _ in 0..=10 {
                states.push(x);
                x = core::array::from_fn(|k| x[k] + rng.uniform(-0.2, 0.2));
            }
            let moves: Vec<f64> = (0..lengths.len()).map(|_| rng.uniform(-0.1, 0.1)).collect();
            let run = |condensed_box: bool, form: QpForm| {
                let mut settings = SqpSettings::default();
                settings.qp.condensed_box = condensed_box;
                settings.qp.form = form;
                let mut s = SqpSolver::new(model(), def.clone(), settings).unwrap();
                s.set_previous_input(&[0.02]);
                s.set_iterate(&states, |j| [moves[j]]);
                let r = s.feedback(&x0);
                assert!(r.status.is_usable(), "case {case}: {r:?}");
                let plan: Vec<f64> = (0..10).map(|i| s.input(i)[0]).collect();
                plan
            };
            let a = run(true, QpForm::Condensed);
            let b = run(false, QpForm::Condensed);
            let c = run(false, QpForm::Sparse);
            for (name, other) in [("condensed Clarabel", &b), ("sparse Clarabel", &c)] {
                for (u, v) in a.iter().zip(other.iter()) {
                    assert!(
                        (u - v).abs() < 1e-6,
                        "case {case} {lengths:?} soft {soft}: {name} {other:?} vs {a:?}"
                    );
                }
            }
            assert_blocks(
                &a.iter().map(|u| [*u]).collect::<Vec<_>>(),
                &lengths,
                false,
                &format!("QP step {lengths:?}"),
            );
        }
    }
}

#[test]
fn bad_block_vectors_are_refused_with_a_clear_error() {
    for (lengths, says) in [
        (
            vec![5, 4],
            "sum to 9, not to the prediction horizon Hp = 10",
        ),
        (
            vec![5, 6],
            "sum to 11, not to the prediction horizon Hp = 10",
        ),
        (vec![5, 0, 5], "block 1 has length 0"),
        (vec![], "at least one block"),
        (vec![usize::MAX, 2], "not to the prediction horizon Hp = 10"),
    ] {
        let def = ocp(ControlHorizon::Blocks(lengths.clone()));
        let e = def.validate().unwrap_err();
        assert!(
            matches!(&e, OcpError::Blocks { blocks, .. } if *blocks == lengths),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(msg.contains(says) && msg.contains("blocks"), "{msg}");
        // Every constructor refuses it before using it.
        let err = SqpSolver::new(model(), def.clone(), SqpSettings::default())
            .err()
            .unwrap();
        assert!(
            matches!(err, NmpcError::Ocp(OcpError::Blocks { .. })),
            "{err:?}"
        );
        let err = NmpcController::new(model(), def, ControllerSettings::furuta())
            .err()
            .unwrap();
        assert!(err.to_string().contains(says), "{err}");
    }
    // Before validation the layout queries answer without panicking.
    for hc in [
        ControlHorizon::Moves(0),
        ControlHorizon::Moves(40),
        ControlHorizon::Blocks(vec![]),
    ] {
        let def = ocp(hc);
        for i in 0..12 {
            let _ = (def.block_of(i), def.block_start(i), def.block_len(i));
        }
        let _ = (def.stage_moves(), def.control_horizon.block_lengths(10));
        assert!(def.validate().is_err());
    }
    // The scalar form keeps its check.
    let e = ocp(ControlHorizon::Moves(11)).validate().unwrap_err();
    assert_eq!(e, OcpError::Horizons { hp: 10, hc: 11 });
    assert!(ocp(ControlHorizon::Moves(0)).validate().is_err());
}
