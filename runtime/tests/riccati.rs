//! The stagewise interior-point method with a Riccati recursion (`QpBackend::Riccati`) against
//! independent references: Clarabel on the same sparse QP (step, multipliers, KKT residual)
//! with active input, input-rate, hard and soft state bounds and move blocking at Hp = 10, 40
//! and 80; an unconstrained QP against its dense KKT solution (written out here and solved by
//! LU); and a closed-loop swing-up at Hp = 40 against Clarabel's. The Clarabel comparisons
//! need the `clarabel` feature; the dense one runs in the `no_std` build too.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, Rng};
use runtime::qp::QpBackend;
#[cfg(feature = "clarabel")]
use runtime::{Bounds, ControlHorizon, Softening, StateBound};
use runtime::{OcpDefinition, QpForm, QpSettings, SqpSettings, SqpSolver};

type Solver = SqpSolver<common::ControllerModel, 4, 1, 1>;

/// `riccati`: the Riccati method for every horizon; else Clarabel on the sparse QP.
fn solver(def: &OcpDefinition<4, 1>, riccati: bool) -> Solver {
    let qp = if riccati {
        QpSettings {
            riccati_min_horizon: 0,
            riccati_all_rows: true,
            ..QpSettings::default()
        }
    } else {
        QpSettings {
            form: QpForm::Sparse,
            condensed_box: false,
            tolerance: 1e-12,
            max_iterations: 200,
            ..QpSettings::default()
        }
    };
    let settings = SqpSettings {
        qp,
        ..SqpSettings::default()
    };
    SqpSolver::new(model(), def.clone(), settings).unwrap()
}

#[cfg(feature = "clarabel")]
fn soft(index: usize, limit: f64, l2: f64) -> StateBound {
    StateBound {
        index,
        lower: -limit,
        upper: limit,
        softening: Softening::Soft {
            linear_weight: 100.0,
            quadratic_weight: l2,
        },
    }
}

/// The OCPs compared, for horizon `hp`: name and definition.
#[cfg(feature = "clarabel")]
fn definitions(hp: usize) -> Vec<(&'static str, OcpDefinition<4, 1>)> {
    let base = OcpDefinition {
        prediction_horizon: hp,
        control_horizon: hp.into(),
        substeps: 1,
        ..OcpDefinition::furuta_default()
    };
    let hard = StateBound {
        index: 1,
        lower: -8.0,
        upper: 8.0,
        softening: Softening::Hard,
    };
    vec![
        ("input bounds", base.clone()),
        (
            "no bounds",
            OcpDefinition {
                input_bounds: None,
                ..base.clone()
            },
        ),
        (
            "input and rate bounds",
            OcpDefinition {
                input_rate_bounds: Some(Bounds::symmetric([0.05])),
                ..base.clone()
            },
        ),
        (
            "soft state bounds",
            OcpDefinition {
                state_bounds: vec![soft(3, 6.0, 1.0), soft(1, 5.0, 0.0)],
                ..base.clone()
            },
        ),
        (
            "hard and soft state bounds, rate bounds, Hc < Hp",
            OcpDefinition {
                control_horizon: (hp / 3).into(),
                input_rate_bounds: Some(Bounds::symmetric([0.05])),
                state_bounds: vec![soft(3, 6.0, 1.0), hard],
                ..base.clone()
            },
        ),
        (
            "move blocking by block lengths",
            OcpDefinition {
                control_horizon: ControlHorizon::Blocks(vec![1, 2, 3, hp - 6]),
                state_bounds: vec![soft(3, 6.0, 1.0)],
                ..base.clone()
            },
        ),
    ]
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[cfg(feature = "clarabel")]
#[test]
fn riccati_matches_clarabel_on_the_sparse_qp() {
    let mut rng = Rng(7);
    let (mut compared, mut infeasible, mut active_rows) = (0usize, 0usize, [0usize; 3]);
    for (h, hp) in [10usize, 40, 80].into_iter().enumerate() {
        for (name, def) in definitions(hp) {
            for trial in 0..3 {
                let x0 = [
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-2.0, 2.0),
                    rng.uniform(-3.0, 3.0),
                    rng.uniform(-3.0, 3.0),
                ];
                let u0 = rng.uniform(-0.1, 0.1);
                let x_hat: [f64; 4] = core::array::from_fn(|k| x0[k] + rng.uniform(-0.05, 0.05));
                let (mut r, mut c) = (solver(&def, true), solver(&def, false));
                for s in [&mut r, &mut c] {
                    s.set_previous_input(&[0.01]);
                    s.initialise(&x0, &[u0]);
                }
                let (rr, rc) = (r.feedback(&x_hat), c.feedback(&x_hat));
                let what = format!("{name}, Hp = {hp}, trial {trial}");
                if !rc.status.is_usable() {
                    // An infeasible QP (the hard bound): the Riccati method must not return a
                    // step either (it hands the QP to Clarabel, which reports it).
                    assert_eq!(rr.status, rc.status, "{what}");
                    infeasible += 1;
                    continue;
                }
                assert_eq!(r.qp_backend(), QpBackend::Riccati, "{what}: {rr:?}");
                assert!(rr.status.is_usable(), "{what}: {rr:?}");
                compared += 1;
                // The applied move tightly; the late moves of a long horizon of the unstable
                // pendulum barely change the cost, so both solvers' tolerances leave them
                // determined to about 1e-6 only.
                for (j, (a, b)) in r.moves().iter().zip(c.moves()).enumerate() {
                    let tol = if j == 0 { 1e-7 } else { 1e-5 };
                    assert!(close(a[0], b[0], tol), "{what}: move {j} {a:?} vs {b:?}");
                }
                for (a, b) in r.states().iter().zip(c.states()) {
                    for k in 0..4 {
                        assert!(close(a[k], b[k], 1e-5), "{what}: states {a:?} vs {b:?}");
                    }
                }
                for (a, b) in r.slacks().iter().zip(c.slacks()) {
                    assert!(close(*a, *b, 1e-5), "{what}: slacks {a} vs {b}");
                }
                assert!(
                    close(rr.kkt_residual, rc.kkt_residual, 1e-6),
                    "{what}: KKT {} vs {}",
                    rr.kkt_residual,
                    rc.kkt_residual
                );
                let (zr, zc) = (r.qp_multipliers(), c.qp_multipliers());
                assert_eq!(zr.len(), zc.len());
                let zmax = zc.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                for (i, (a, b)) in zr.iter().zip(zc).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-5 * (1.0 + zmax),
                        "{what}: multiplier {i}: {a} vs {b} (largest {zmax})"
                    );
                }
                let n_eq = 4 * (hp + 1);
                active_rows[h] += zc[n_eq..].iter().filter(|z| **z > 1e-4).count();
            }
        }
    }
    assert_eq!(compared + infeasible, 3 * 6 * 3);
    assert!(
        compared >= 3 * 5 * 3,
        "{compared} compared, {infeasible} infeasible"
    );
    // The comparisons include active inequality rows at every horizon.
    assert!(
        active_rows.iter().all(|&n| n >= 10),
        "active rows {active_rows:?}"
    );
}

/// Without inequalities the QP is an equality-constrained LQ problem: its solution from the
/// dense KKT system of the full sparse QP (states and moves, every equation written out here
/// from the RK4 sensitivities and the cost, solved by LU) is the Riccati method's step.
#[test]
fn unconstrained_step_is_the_dense_kkt_solution() {
    use nalgebra::{DMatrix, DVector};
    let mut rng = Rng(11);
    for (hp, hc) in [(40usize, 40usize), (40, 7), (80, 80)] {
        let def = OcpDefinition {
            prediction_horizon: hp,
            control_horizon: hc.into(),
            substeps: 1,
            input_bounds: None,
            terminal_cost: runtime::TerminalCost::None,
            ..OcpDefinition::furuta_default()
        };
        let x0 = [
            rng.uniform(-0.5, 0.5),
            rng.uniform(-1.0, 1.0),
            rng.uniform(2.5, 3.5),
            rng.uniform(-1.0, 1.0),
        ];
        let (u0, u_prev) = (rng.uniform(-0.1, 0.1), 0.02);
        let x_hat: [f64; 4] = core::array::from_fn(|k| x0[k] + rng.uniform(-0.05, 0.05));
        let mut s = solver(&def, true);
        s.set_previous_input(&[u_prev]);
        s.initialise(&x0, &[u0]);
        let xs: Vec<[f64; 4]> = s.states().to_vec();
        let report = s.feedback(&x_hat);
        assert!(report.status.is_usable(), "{report:?}");
        assert_eq!(s.qp_backend(), QpBackend::Riccati);
        // Variables: dx(0..=hp) (4 each), dv(0..hc); equations: dx(0) = x_hat - x0 and the
        // linearised dynamics (the rollout has no defects).
        let nv = 4 * (hp + 1) + hc;
        let ne = 4 * (hp + 1);
        let mut k = DMatrix::<f64>::zeros(nv + ne, nv + ne);
        let mut rhs = DVector::<f64>::zeros(nv + ne);
        let q = def.state_weight;
        let r = def.input_rate_weight[0][0];
        let dvi = |j: usize| 4 * (hp + 1) + j;
        for i in 1..=hp {
            for a in 0..4 {
                for b in 0..4 {
                    k[(4 * i + a, 4 * i + b)] += 2.0 * q[a][b];
                    rhs[4 * i + a] -= 2.0 * q[a][b] * (xs[i][b] - def.reference[b]);
                }
            }
        }
        for j in 0..hc {
            // r (u0 + dv(j) - prev)^2, prev = u_prev for j = 0, else u0 + dv(j-1).
            let du = if j == 0 { u0 - u_prev } else { 0.0 };
            k[(dvi(j), dvi(j))] += 2.0 * r;
            rhs[dvi(j)] -= 2.0 * r * du;
            if j >= 1 {
                k[(dvi(j - 1), dvi(j - 1))] += 2.0 * r;
                k[(dvi(j), dvi(j - 1))] -= 2.0 * r;
                k[(dvi(j - 1), dvi(j))] -= 2.0 * r;
            }
        }
        let mut row = nv;
        for a in 0..4 {
            k[(row, a)] = 1.0;
            k[(a, row)] = 1.0;
            rhs[row] = x_hat[a] - x0[a];
            row += 1;
        }
        for i in 0..hp {
            let lin = runtime::rk4_with_sensitivities(&model(), &xs[i], &[u0], &[0.0], def.ts, 1);
            let j = def.block_of(i);
            for a in 0..4 {
                let mut put = |c: usize, v: f64| {
                    k[(row, c)] += v;
                    k[(c, row)] += v;
                };
                put(4 * (i + 1) + a, 1.0);
                for b in 0..4 {
                    put(4 * i + b, -lin.a[a][b]);
                }
                put(dvi(j), -lin.b[a][0]);
                row += 1;
            }
        }
        let sol = k.lu().solve(&rhs).expect("the KKT matrix is regular");
        for j in 0..hc {
            let reference = u0 + sol[dvi(j)];
            let tol = if j == 0 { 1e-8 } else { 1e-6 };
            assert!(
                close(s.moves()[j][0], reference, tol),
                "Hp {hp} Hc {hc}: move {j}: {} vs dense {reference}",
                s.moves()[j][0]
            );
        }
        for i in 0..=hp {
            for a in 0..4 {
                let reference = xs[i][a] + sol[4 * i + a];
                assert!(
                    close(s.states()[i][a], reference, 1e-6),
                    "Hp {hp} Hc {hc}: state {i}.{a}: {} vs dense {reference}",
                    s.states()[i][a]
                );
            }
        }
    }
}

/// The default controller with Hp = Hc = 40 swinging up from hanging at rest: the Riccati
/// path's closed loop is Clarabel's on the sparse QP. (Not the condensed path's: at this
/// horizon its condensed Hessian is numerically indefinite, the active set hands the QPs to
/// Clarabel on the condensed QP, and that fails at step 9 with a numerical error, so the
/// controller applies its fallback input there.)
#[cfg(feature = "clarabel")]
#[test]
fn closed_loop_swing_up_at_hp_40_matches_clarabel() {
    use runtime::{ControllerSettings, NmpcController, StepOutcome};
    let def = OcpDefinition {
        prediction_horizon: 40,
        control_horizon: 40.into(),
        ..OcpDefinition::furuta_default()
    };
    let run = |riccati: bool| {
        let mut settings = ControllerSettings::furuta();
        if riccati {
            settings.sqp.qp.riccati_min_horizon = 0;
            settings.sqp.qp.riccati_all_rows = true;
        } else {
            settings.sqp.qp.form = QpForm::Sparse;
            settings.sqp.qp.condensed_box = false;
        }
        let mut c = NmpcController::new(model(), def.clone(), settings).unwrap();
        let mut x = [0.0; 4];
        let mut log = Vec::new();
        for _ in 0..80 {
            let r = c.step(&x);
            assert_eq!(
                r.outcome,
                StepOutcome::Solved,
                "riccati {riccati}, step {}",
                log.len()
            );
            log.push((x, r.input[0]));
            x = runtime::rk4(&model(), &x, &r.input, &[0.0], def.ts, 50);
        }
        (log, x)
    };
    let ((a, xa), (b, xb)) = (run(true), run(false));
    let (mut du, mut dx) = (0.0f64, 0.0f64);
    for ((xa, ua), (xb, ub)) in a.iter().zip(&b) {
        du = du.max((ua - ub).abs());
        for i in 0..4 {
            dx = dx.max((xa[i] - xb[i]).abs() / (1.0 + xa[i].abs()));
        }
    }
    eprintln!("closed loop, Riccati vs Clarabel: inputs within {du:e}, states within {dx:e}");
    assert!(
        du < 2e-6 && dx < 1e-5,
        "inputs within {du:e}, states within {dx:e}"
    );
    // And it is a swing-up: upright at the end.
    for x in [xa, xb] {
        assert!(common::upright_error(x[2]) < 0.05, "{x:?}");
    }
}
