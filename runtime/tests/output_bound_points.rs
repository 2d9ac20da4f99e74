//! Output bounds at interior points of each interval (`OcpDefinition::output_bound_points`).
//!
//! - The interior points' states and sensitivities against an RK4 rollout written here and its
//!   central differences.
//! - On a linear model with linear outputs, the converged plan with a hard and a soft bound at
//!   the interior points equals the solution of the dense QP built here (states eliminated,
//!   every node and interior point a row), solved by Clarabel, for every back end.

#![allow(clippy::needless_range_loop)]

mod common;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT};
use common::{rk4_linear_map, LinearModel};
use generated::{furuta_simplified, Model, OutputJacobians, Outputs};
use nalgebra::DMatrix;
use runtime::qp::QpBackend;
use runtime::{
    rk4_with_state_input_sensitivities, rk4_with_state_input_sensitivities_at_points,
    ControlHorizon, OcpDefinition, OutputBound, OutputEval, OutputTerms, QpForm, QpSettings,
    Softening, SqpSettings, SqpSolver, SqpStatus, TerminalCost,
};

/// One classical RK4 step of length `h`.
fn rk4_step<M: Model<4, 1, 1>>(m: &M, x: &[f64; 4], u: f64, h: f64) -> [f64; 4] {
    let f = |x: &[f64; 4]| m.dynamics(x, &[u], &[0.0]);
    let add = |x: &[f64; 4], c: f64, k: &[f64; 4]| -> [f64; 4] {
        core::array::from_fn(|i| x[i] + c * k[i])
    };
    let k1 = f(x);
    let k2 = f(&add(x, h / 2.0, &k1));
    let k3 = f(&add(x, h / 2.0, &k2));
    let k4 = f(&add(x, h, &k3));
    core::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// The state at `k ts / points` (`k = 1..points`) by the definition: `substeps` RK4 steps of
/// `h = ts / substeps` up to the substep holding the point, then one RK4 step of the rest.
fn point_state<M: Model<4, 1, 1>>(
    m: &M,
    x: &[f64; 4],
    u: f64,
    (ts, substeps, points, k): (f64, usize, usize, usize),
) -> [f64; 4] {
    let h = ts / substeps as f64;
    let t = k as f64 * ts / points as f64;
    let full = (k * substeps) / points;
    let mut x = *x;
    for _ in 0..full {
        x = rk4_step(m, &x, u, h);
    }
    let rest = t - full as f64 * h;
    if rest > 1e-15 * ts {
        x = rk4_step(m, &x, u, rest);
    }
    x
}

#[test]
fn interior_point_sensitivities_match_central_differences() {
    let m = furuta_simplified::Nominal;
    let x0 = [0.3, -1.2, 2.5, 3.0];
    let u = 0.2;
    for (substeps, points) in [(2, 2), (2, 5), (2, 4), (3, 7), (1, 10)] {
        let ts = 0.05;
        let mut seen = Vec::new();
        let end = rk4_with_state_input_sensitivities_at_points(
            &m,
            &x0,
            &[u],
            &[0.0],
            ts,
            substeps,
            points,
            |k, p| seen.push((k, *p)),
        );
        // The interval's end is the plain map's, bit for bit.
        let plain = rk4_with_state_input_sensitivities(&m, &x0, &[u], &[0.0], ts, substeps);
        assert_eq!(end, plain);
        assert_eq!(
            seen.iter().map(|s| s.0).collect::<Vec<_>>(),
            (1..points).collect::<Vec<_>>()
        );
        for (k, p) in &seen {
            let spec = (ts, substeps, points, *k);
            let xr = point_state(&m, &x0, u, spec);
            for i in 0..4 {
                assert!((p.x_next[i] - xr[i]).abs() < 1e-12, "{spec:?} state {i}");
            }
            let eps = 1e-6;
            for j in 0..5 {
                let shifted = |s: f64| {
                    let mut x = x0;
                    let mut uu = u;
                    if j < 4 {
                        x[j] += s;
                    } else {
                        uu += s;
                    }
                    point_state(&m, &x, uu, spec)
                };
                let (xp, xm) = (shifted(eps), shifted(-eps));
                for i in 0..4 {
                    let fd = (xp[i] - xm[i]) / (2.0 * eps);
                    let exact = if j < 4 { p.a[i][j] } else { p.b[i][0] };
                    assert!(
                        (exact - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "{spec:?}: d x{i} / d col {j}: exact {exact}, central difference {fd}"
                    );
                }
            }
        }
    }
}

const X0: [f64; 4] = [0.3, -0.5, 0.2, 1.0];
const U_PREV: f64 = 0.05;
const C0: [f64; 4] = [0.7, -0.2, 1.3, 0.1];
const D0: f64 = 0.8;

/// Output `y0 = C0 x + D0 u` of the linear model.
impl Outputs<4, 1, 1> for LinearModel {
    const NAMES: [&'static str; 1] = ["y0"];
    fn outputs(&self, x: &[f64; 4], u: &[f64; 1]) -> [f64; 1] {
        [(0..4).map(|j| C0[j] * x[j]).sum::<f64>() + D0 * u[0]]
    }
    fn output_jacobians(&self, x: &[f64; 4], u: &[f64; 1]) -> OutputJacobians<4, 1, 1> {
        OutputJacobians {
            y: self.outputs(x, u),
            dydx: [C0],
            dydu: [[D0]],
        }
    }
}

const HP: usize = 6;
const HC: usize = 3;
const SUBSTEPS: usize = 2;
const POINTS: usize = 3;
const TS: f64 = 0.05;
const SOFT: Softening = Softening::Soft {
    linear_weight: 1.0e3,
    quadratic_weight: 1.0,
};

fn ocp(bound: Option<(f64, Softening)>, points: usize) -> OcpDefinition<4, 1> {
    OcpDefinition {
        ts: TS,
        substeps: SUBSTEPS,
        prediction_horizon: HP,
        control_horizon: ControlHorizon::Moves(HC),
        terminal_cost: TerminalCost::None,
        reference: [0.0; 4],
        input_bounds: None,
        outputs: OutputTerms {
            costs: Vec::new(),
            bounds: bound
                .map(|(hi, softening)| OutputBound {
                    output: 0,
                    lower: f64::NEG_INFINITY,
                    upper: hi,
                    softening,
                })
                .into_iter()
                .collect(),
        },
        output_bound_points: points,
        ..OcpDefinition::furuta_default()
    }
}

fn plan(def: OcpDefinition<4, 1>, qp: QpSettings) -> Vec<f64> {
    common::converged_moves::<1>(def, qp, &X0, U_PREV)
}

/// The linear map from `(x(i), u(i))` to the state at interior point `k` of an interval, by
/// the definition (whole substeps, then one RK4 step of the rest).
fn point_map(k: usize) -> (DMatrix<f64>, DMatrix<f64>) {
    let lin = LinearModel::upright();
    let h = TS / SUBSTEPS as f64;
    let full = k * SUBSTEPS / POINTS;
    let rest = k as f64 * TS / POINTS as f64 - full as f64 * h;
    let (m1, n1) = if full > 0 {
        rk4_linear_map(&lin, full as f64 * h, full)
    } else {
        (DMatrix::identity(4, 4), DMatrix::zeros(4, 1))
    };
    if rest > 1e-12 {
        let (m2, n2) = rk4_linear_map(&lin, rest, 1);
        (&m2 * &m1, &m2 * &n1 + n2)
    } else {
        (m1, n1)
    }
}

/// Upper-triangular (`upper`) or full CSC of a dense matrix.
fn csc(m: &DMatrix<f64>, upper: bool) -> CscMatrix<f64> {
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for c in 0..m.ncols() {
        for r in 0..m.nrows() {
            if (!upper || r <= c) && m[(r, c)] != 0.0 {
                rowval.push(r);
                nzval.push(m[(r, c)]);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m.nrows(), m.ncols(), colptr, rowval, nzval)
}

/// The dense QP over `z = [v; s]` (the moves, then with a soft bound one slack per stage
/// `1..=Hp`), written from the definition: `x(i) = a(i) + G(i) v`, `u(i) = v(min(i, Hc - 1))`,
/// `J = sum_i ||x(i)||_Q3^2 + sum_j R dv(j)^2 (+ sum_i l1 s(i) + l2 s(i)^2)`, and
/// `y0 <= hi` at the nodes (hard: `0..=Hp`, soft: `1..=Hp` with `s(i)`) and at the interior
/// points of every interval `i` (soft: with `s(max(i, 1))`). Returns the moves and the largest
/// `y0` over the interior points.
fn dense(bound: Option<(f64, Softening)>) -> (Vec<f64>, f64) {
    let (m, n) = rk4_linear_map(&LinearModel::upright(), TS, SUBSTEPS);
    let soft = match bound {
        Some((
            _,
            Softening::Soft {
                linear_weight,
                quadratic_weight,
            },
        )) => Some((linear_weight, quadratic_weight)),
        _ => None,
    };
    let nz = HC + if soft.is_some() { HP } else { 0 };
    let mv = |i: usize| i.min(HC - 1);
    let c0 = DMatrix::from_row_slice(1, 4, &C0);
    // States along the horizon: x(i) = a(i) + G(i) v.
    let mut xa = vec![DMatrix::from_column_slice(4, 1, &X0)];
    let mut xg = vec![DMatrix::<f64>::zeros(4, HC)];
    for i in 0..HP {
        let mut e = DMatrix::<f64>::zeros(1, HC);
        e[(0, mv(i))] = 1.0;
        xa.push(&m * &xa[i]);
        xg.push(&m * &xg[i] + &n * &e);
    }
    let q = DMatrix::from_fn(4, 4, |i, j| if i == j { OcpDefinition::Q3[i] } else { 0.0 });
    let mut h = DMatrix::<f64>::zeros(nz, nz);
    let mut g = DMatrix::<f64>::zeros(nz, 1);
    for i in 1..=HP {
        let mut gz = DMatrix::<f64>::zeros(4, nz);
        gz.columns_mut(0, HC).copy_from(&xg[i]);
        h += 2.0 * gz.transpose() * &q * &gz;
        g += 2.0 * gz.transpose() * &q * &xa[i];
    }
    let r = 0.01;
    for j in 0..HC {
        h[(j, j)] += 2.0 * r;
        if j == 0 {
            g[(0, 0)] -= 2.0 * r * U_PREV;
        } else {
            h[(j - 1, j - 1)] += 2.0 * r;
            h[(j, j - 1)] -= 2.0 * r;
            h[(j - 1, j)] -= 2.0 * r;
        }
    }
    if let Some((l1, l2)) = soft {
        for i in 0..HP {
            h[(HC + i, HC + i)] += 2.0 * l2;
            g[(HC + i, 0)] += l1;
        }
    }
    // Rows `row z <= rhs`: y0 = C0 x + D0 u with `x = xa + xg v` (`slack`: the stage's).
    let mut rows: Vec<(DMatrix<f64>, f64)> = Vec::new();
    let mut add = |xa: &DMatrix<f64>, xg: &DMatrix<f64>, move_: usize, slack: Option<usize>| {
        let mut row = DMatrix::<f64>::zeros(1, nz);
        row.columns_mut(0, HC).copy_from(&(&c0 * xg));
        row[(0, move_)] += D0;
        if let Some(s) = slack {
            row[(0, HC + s - 1)] = -1.0;
        }
        let y_fixed = (&c0 * xa)[(0, 0)];
        rows.push((row, y_fixed));
    };
    for i in 0..=HP {
        let slack = soft.map(|_| i);
        if soft.is_some() && i == 0 {
            continue;
        }
        add(&xa[i], &xg[i], mv(i.min(HP - 1)), slack);
    }
    let maps: Vec<_> = (1..POINTS).map(point_map).collect();
    let n_node_rows = if soft.is_some() { HP } else { HP + 1 };
    for i in 0..HP {
        for (pm, pn) in &maps {
            let mut e = DMatrix::<f64>::zeros(1, HC);
            e[(0, mv(i))] = 1.0;
            add(
                &(pm * &xa[i]),
                &(pm * &xg[i] + pn * &e),
                mv(i),
                soft.map(|_| i.max(1)),
            );
        }
    }
    let hi = bound.map_or(f64::INFINITY, |b| b.0);
    let mut a = DMatrix::<f64>::zeros(0, nz);
    let mut b = Vec::new();
    if bound.is_some() {
        a = DMatrix::from_fn(rows.len(), nz, |r, c| rows[r].0[(0, c)]);
        b = rows.iter().map(|(_, y)| hi - y).collect();
        if soft.is_some() {
            a = a.insert_rows(rows.len(), HP, 0.0);
            for i in 0..HP {
                a[(rows.len() + i, HC + i)] = -1.0;
                b.push(0.0);
            }
        }
    }
    let cones = if b.is_empty() {
        vec![]
    } else {
        vec![SupportedConeT::NonnegativeConeT(b.len())]
    };
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(
        &csc(&h, true),
        g.as_slice(),
        &csc(&a, false),
        &b,
        &cones,
        settings,
    )
    .unwrap();
    solver.solve();
    let z = DMatrix::from_column_slice(nz, 1, &solver.solution.x);
    let y_points = rows[n_node_rows..]
        .iter()
        .map(|(row, y)| (row.columns(0, HC) * z.rows(0, HC))[(0, 0)] + y)
        .fold(f64::NEG_INFINITY, f64::max);
    (solver.solution.x[..HC].to_vec(), y_points)
}

/// The QP back ends: the active set on the condensed QP, Clarabel on the condensed and on the
/// sparse QP, and the Riccati interior-point method (every horizon, tried first).
fn backends() -> Vec<(&'static str, QpSettings, QpBackend)> {
    let d = QpSettings::default();
    vec![
        ("active set", d, QpBackend::ActiveSet),
        (
            "Clarabel condensed",
            QpSettings {
                condensed_box: false,
                ..d
            },
            QpBackend::ClarabelCondensed,
        ),
        (
            "Clarabel sparse",
            QpSettings {
                condensed_box: false,
                form: QpForm::Sparse,
                ..d
            },
            QpBackend::ClarabelSparse,
        ),
        (
            "Riccati",
            QpSettings {
                riccati_min_horizon: 0,
                riccati_all_rows: true,
                ..d
            },
            QpBackend::Riccati,
        ),
    ]
}

#[test]
fn interior_point_bounds_give_the_dense_qp_solution() {
    let (free, y_free) = dense(None);
    for (name, qp, _) in backends() {
        let got = plan(ocp(None, POINTS), qp);
        for (a, b) in got.iter().zip(&free) {
            assert!(
                (a - b).abs() < 1e-6,
                "{name}, no bound: {got:?} vs {free:?}"
            );
        }
    }
    assert!(
        y_free > 0.0,
        "the free plan's output at the points {y_free}"
    );
    let hi = 0.5 * y_free;
    for softening in [Softening::Hard, SOFT] {
        let bound = Some((hi, softening));
        let (reference, y_points) = dense(bound);
        // Hard: the interior rows bind (the nodes-only plan is another) and hold. (Soft, here
        // the node rows' slacks exceed the interior points' violations, which the shared slack
        // then covers: the same plan as nodes only, which the comparison below also checks.)
        if softening == Softening::Hard {
            let nodes_only = plan(ocp(bound, 1), QpSettings::default());
            let gap = nodes_only
                .iter()
                .zip(&reference)
                .fold(0.0f64, |g, (a, b)| g.max((a - b).abs()));
            assert!(gap > 1e-3, "the interior rows change nothing ({gap})");
            assert!(y_points <= hi + 1e-8, "{y_points} above {hi}");
        }
        for (name, qp, backend) in backends() {
            let m = LinearModel::upright();
            let settings = SqpSettings {
                qp,
                ..SqpSettings::default()
            };
            let mut s =
                SqpSolver::with_outputs(m, ocp(bound, POINTS), settings, OutputEval::new(&m))
                    .unwrap();
            s.set_previous_input(&[U_PREV]);
            s.initialise(&X0, &[0.0]);
            let r = s.solve(&X0);
            assert_eq!(
                r.status,
                SqpStatus::Converged,
                "{name}, {softening:?}: {r:?}"
            );
            assert_eq!(s.qp_backend(), backend, "{name}, {softening:?}");
            let got: Vec<f64> = s.moves().iter().map(|v| v[0]).collect();
            for (a, b) in got.iter().zip(&reference) {
                assert!(
                    (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                    "{name}, {softening:?}: {got:?} vs dense {reference:?}"
                );
            }
        }
    }
}
