//! Output cost terms and bounds (issue 10, part 2).
//!
//! - On a linear model with linear outputs `y = C x + D u` the nonlinear least-squares terms
//!   are exact quadratics, so the converged plan equals a dense least-squares solution built
//!   here by hand (states eliminated, the outputs' rows added), for every QP back end.
//! - A bound on an output `y = x_k` is the state bound on `x_k`: the same plan, hard and soft.
//! - Bad input is refused with an error, not a panic.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{rk4_linear_map, LinearModel};
use generated::{OutputJacobians, Outputs};
use nalgebra::DMatrix;
use runtime::{
    ControlHorizon, NmpcError, OcpDefinition, OcpError, OutputBound, OutputCost, OutputEval,
    OutputStages, OutputTerms, QpSettings, Softening, SqpSettings, SqpSolver, StateBound,
    TerminalCost,
};

const X0: [f64; 4] = [0.3, -0.5, 0.2, 1.0];
const U_PREV: f64 = 0.05;

/// Linear outputs: `y0 = C0 x + D0 u` (depends on the input too), `y1 = C1 x`, `y2 = x[3]`.
const C: [[f64; 4]; 3] = [
    [0.7, -0.2, 1.3, 0.1],
    [-0.4, 0.9, 0.25, -0.6],
    [0.0, 0.0, 0.0, 1.0],
];
const D: [f64; 3] = [0.8, 0.0, 0.0];

impl Outputs<4, 1, 3> for LinearModel {
    const NAMES: [&'static str; 3] = ["y0", "y1", "x3"];
    fn outputs(&self, x: &[f64; 4], u: &[f64; 1]) -> [f64; 3] {
        core::array::from_fn(|k| (0..4).map(|j| C[k][j] * x[j]).sum::<f64>() + D[k] * u[0])
    }
    fn output_jacobians(&self, x: &[f64; 4], u: &[f64; 1]) -> OutputJacobians<4, 1, 3> {
        OutputJacobians {
            y: self.outputs(x, u),
            dydx: C,
            dydu: core::array::from_fn(|k| [D[k]]),
        }
    }
}

fn base(hp: usize, hc: ControlHorizon) -> OcpDefinition<4, 1> {
    OcpDefinition {
        prediction_horizon: hp,
        control_horizon: hc,
        terminal_cost: TerminalCost::None,
        reference: [0.0; 4],
        input_bounds: None,
        ..OcpDefinition::furuta_default()
    }
}

fn solve(def: OcpDefinition<4, 1>, qp: QpSettings) -> Vec<f64> {
    common::converged_moves::<3>(def, qp, &X0, U_PREV)
}

/// The QP back ends: the active set on the condensed QP, and with the `clarabel` feature
/// Clarabel on the condensed QP and on the sparse QP.
fn backends() -> Vec<(&'static str, QpSettings)> {
    let d = QpSettings::default();
    #[allow(unused_mut)]
    let mut all = vec![("active set", d)];
    #[cfg(feature = "clarabel")]
    all.extend([
        (
            "Clarabel condensed",
            QpSettings {
                condensed_box: false,
                ..d
            },
        ),
        (
            "Clarabel sparse",
            QpSettings {
                condensed_box: false,
                form: runtime::QpForm::Sparse,
                ..d
            },
        ),
    ]);
    all
}

/// Dense least squares over the moves, written from the definition: `x(i) = a(i) + G(i) v`,
/// `u(i) = v(b(i))` (the last move at `Hp`), `J = sum_i ||x(i)||_Q3^2 + sum_j R dv(j)^2 +
/// sum_terms w (C_k x(i) + D_k u(i) - r)^2`.
fn dense(stage_move: &[usize], costs: &[OutputCost]) -> Vec<f64> {
    let (hp, hc) = (stage_move.len(), stage_move[stage_move.len() - 1] + 1);
    let (m, n) = rk4_linear_map(&LinearModel::upright(), 0.05, 2);
    let q = DMatrix::from_fn(4, 4, |i, j| if i == j { OcpDefinition::Q3[i] } else { 0.0 });
    let mut h = DMatrix::<f64>::zeros(hc, hc);
    let mut g = DMatrix::<f64>::zeros(hc, 1);
    let mut a = DMatrix::from_column_slice(4, 1, &X0);
    let mut gm = DMatrix::<f64>::zeros(4, hc);
    for i in 0..hp {
        let mut e = DMatrix::<f64>::zeros(1, hc);
        e[(0, stage_move[i])] = 1.0;
        a = &m * &a;
        gm = &m * &gm + &n * &e;
        let stage = i + 1;
        h += gm.transpose() * &q * &gm;
        g += gm.transpose() * &q * &a;
        let mv = if stage < hp {
            stage_move[stage]
        } else {
            hc - 1
        };
        for c in costs {
            if !c.stages.contains(stage, hp) {
                continue;
            }
            let ck = DMatrix::from_row_slice(1, 4, &C[c.output]);
            let mut row = &ck * &gm;
            row[(0, mv)] += D[c.output];
            let offset = (&ck * &a)[(0, 0)] - c.reference;
            h += row.transpose() * &row * c.weight;
            g += row.transpose() * (c.weight * offset);
        }
    }
    for j in 0..hc {
        let mut d = DMatrix::<f64>::zeros(1, hc);
        d[(0, j)] = 1.0;
        let mut c = 0.0;
        if j >= 1 {
            d[(0, j - 1)] = -1.0;
        } else {
            c = -U_PREV;
        }
        h += d.transpose() * &d * 0.01;
        g += d.transpose() * (0.01 * c);
    }
    let v = h.lu().solve(&(-g)).unwrap();
    v.iter().copied().collect()
}

#[test]
fn nls_plan_equals_dense_least_squares() {
    let costs = vec![
        OutputCost {
            output: 0,
            weight: 3.0,
            reference: 0.4,
            stages: OutputStages::Both,
        },
        OutputCost {
            output: 1,
            weight: 20.0,
            reference: -0.3,
            stages: OutputStages::Terminal,
        },
        OutputCost {
            output: 1,
            weight: 0.5,
            reference: 0.1,
            stages: OutputStages::Stage,
        },
    ];
    for hc in [
        ControlHorizon::Moves(10),
        ControlHorizon::Moves(2),
        ControlHorizon::Blocks(vec![3, 7]),
        ControlHorizon::Blocks(vec![1, 4, 2, 3]),
    ] {
        let mut def = base(10, hc.clone());
        let reference = dense(&def.stage_moves(), &costs);
        let without = dense(&def.stage_moves(), &[]);
        // The terms matter: the plan differs from the one without them.
        let diff = reference
            .iter()
            .zip(&without)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(diff > 1e-3, "{hc:?}: the output terms change nothing");
        def.outputs.costs = costs.clone();
        for (name, qp) in backends() {
            let moves = solve(def.clone(), qp);
            for (a, b) in moves.iter().zip(&reference) {
                assert!(
                    (a - b).abs() < 1e-7 * (1.0 + b.abs()),
                    "{hc:?}, {name}: {moves:?} vs dense {reference:?}"
                );
            }
        }
    }
}

/// A bound on the output `y2 = x[3]` is the state bound on `x[3]`: the same plan (binding).
#[test]
fn output_bound_on_a_state_equals_the_state_bound() {
    for softening in [
        Softening::Hard,
        Softening::Soft {
            linear_weight: 1e3,
            quadratic_weight: 1.0,
        },
        // A penalty too small to be exact: the slack is used, and must agree too.
        Softening::Soft {
            linear_weight: 0.5,
            quadratic_weight: 2.0,
        },
    ] {
        let (lo, hi) = (-0.25, 1.05);
        let mut with_state = base(10, ControlHorizon::Blocks(vec![2, 3, 5]));
        with_state.state_bounds = vec![StateBound {
            index: 3,
            lower: lo,
            upper: hi,
            softening,
        }];
        let mut with_output = base(10, ControlHorizon::Blocks(vec![2, 3, 5]));
        with_output.outputs.bounds = vec![OutputBound {
            output: 2,
            lower: lo,
            upper: hi,
            softening,
        }];
        let free = solve(
            base(10, ControlHorizon::Blocks(vec![2, 3, 5])),
            QpSettings::default(),
        );
        for (name, qp) in backends() {
            let a = solve(with_state.clone(), qp);
            let b = solve(with_output.clone(), qp);
            let binding = a.iter().zip(&free).any(|(x, y)| (x - y).abs() > 1e-3);
            assert!(binding, "{softening:?}, {name}: the bound does not bind");
            for (x, y) in a.iter().zip(&b) {
                assert!(
                    (x - y).abs() < 1e-7 * (1.0 + x.abs()),
                    "{softening:?}, {name}: state bound {a:?} vs output bound {b:?}"
                );
            }
        }
    }
}

#[test]
fn bad_output_terms_are_refused() {
    let m = LinearModel::upright();
    let cost = OutputCost {
        output: 0,
        weight: 1.0,
        reference: 0.0,
        stages: OutputStages::Both,
    };
    let with = |costs: Vec<OutputCost>, bounds: Vec<OutputBound>| OcpDefinition {
        outputs: OutputTerms { costs, bounds },
        ..base(10, ControlHorizon::Moves(2))
    };
    // Terms without the model's outputs.
    let err = SqpSolver::new(m, with(vec![cost], vec![]), SqpSettings::default())
        .err()
        .unwrap();
    assert_eq!(err, NmpcError::Ocp(OcpError::OutputsUnavailable));
    let out = OutputEval::new(&m);
    let build = |def| {
        SqpSolver::with_outputs(m, def, SqpSettings::default(), out)
            .err()
            .unwrap()
    };
    // An output that does not exist.
    let bad = OutputCost { output: 3, ..cost };
    assert_eq!(
        build(with(vec![bad], vec![])),
        NmpcError::Ocp(OcpError::OutputIndex { index: 3, ny: 3 })
    );
    let bound = OutputBound {
        output: 7,
        lower: 0.0,
        upper: 1.0,
        softening: Softening::Hard,
    };
    assert_eq!(
        build(with(vec![], vec![bound])),
        NmpcError::Ocp(OcpError::OutputIndex { index: 7, ny: 3 })
    );
    // Weights and bounds.
    for w in [f64::NAN, -1.0, f64::INFINITY] {
        let bad = OutputCost { weight: w, ..cost };
        assert!(matches!(
            build(with(vec![bad], vec![])),
            NmpcError::Ocp(OcpError::Weight(_))
        ));
    }
    let bad = OutputCost {
        reference: f64::NAN,
        ..cost
    };
    assert!(matches!(
        build(with(vec![bad], vec![])),
        NmpcError::Ocp(OcpError::NonFinite(_))
    ));
    let bad = OutputBound {
        output: 0,
        lower: 2.0,
        ..bound
    };
    assert!(matches!(
        build(with(vec![], vec![bad])),
        NmpcError::Ocp(OcpError::Bounds(_))
    ));
    // No terms: the outputs are not needed, and a solver with them is the plain one.
    assert!(SqpSolver::new(
        m,
        base(10, ControlHorizon::Moves(2)),
        SqpSettings::default()
    )
    .is_ok());
    assert_eq!(out.len(), 3);
    assert_eq!(out.index("y1"), Some(1));
    assert_eq!(out.name(2), "x3");
}
