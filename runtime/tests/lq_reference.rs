//! On a linear model (the Furuta model's Jacobian at the upright point, discretised by RK4) with
//! no constraints, the NMPC's first move equals the finite-horizon LQ solution computed here
//! independently: by a backward Riccati recursion (Hc = Hp) and by a dense least-squares
//! solution (move blocking, Hc < Hp).

#![allow(clippy::needless_range_loop)]

mod common;

use common::{rk4_linear_map, LinearModel};
use nalgebra::DMatrix;
use runtime::{OcpDefinition, SqpSettings, SqpSolver, SqpStatus, TerminalCost};

const X0: [f64; 4] = [0.3, -0.5, 0.2, 1.0];
const U_PREV: f64 = 0.05;

fn ocp(hp: usize, hc: usize, terminal: TerminalCost, substeps: usize) -> OcpDefinition<4, 1> {
    OcpDefinition {
        prediction_horizon: hp,
        control_horizon: hc.into(),
        terminal_cost: terminal,
        reference: [0.0; 4],
        input_bounds: None,
        substeps,
        ..OcpDefinition::furuta_default()
    }
}

/// An arbitrary symmetric positive definite terminal matrix on [x; u].
fn some_terminal() -> Vec<f64> {
    let l = DMatrix::from_fn(5, 5, |i, j| {
        if i >= j {
            1.0 + 0.3 * (i as f64) - 0.2 * (j as f64)
        } else {
            0.0
        }
    });
    let p = &l * l.transpose() * 2.0;
    p.iter().copied().collect::<Vec<_>>() // symmetric, so column-major == row-major
}

fn nmpc_first_move(def: OcpDefinition<4, 1>) -> (f64, Vec<f64>) {
    let mut s = SqpSolver::new(LinearModel::upright(), def, SqpSettings::default()).unwrap();
    s.set_previous_input(&[U_PREV]);
    s.initialise(&X0, &[0.0]);
    let r = s.solve(&X0);
    assert_eq!(r.status, SqpStatus::Converged, "{r:?}");
    (s.moves()[0][0], s.moves().iter().map(|v| v[0]).collect())
}

/// Backward Riccati recursion on z = [x; u_prev] with input du.
fn riccati_first_move(hp: usize, substeps: usize, terminal: Option<&[f64]>) -> f64 {
    let (m, n) = rk4_linear_map(&LinearModel::upright(), 0.05, substeps);
    let mut az = DMatrix::<f64>::zeros(5, 5);
    let mut bz = DMatrix::<f64>::zeros(5, 1);
    az.view_mut((0, 0), (4, 4)).copy_from(&m);
    az.view_mut((0, 4), (4, 1)).copy_from(&n);
    az[(4, 4)] = 1.0;
    bz.view_mut((0, 0), (4, 1)).copy_from(&n);
    bz[(4, 0)] = 1.0;
    let mut qz = DMatrix::<f64>::zeros(5, 5);
    for (i, q) in OcpDefinition::Q3.iter().enumerate() {
        qz[(i, i)] = *q;
    }
    let r = DMatrix::from_element(1, 1, 0.01);
    let mut p = match terminal {
        Some(t) => DMatrix::from_row_slice(5, 5, t),
        None => qz.clone(),
    };
    let mut k0 = DMatrix::<f64>::zeros(1, 5);
    for i in (0..hp).rev() {
        let s = &r + bz.transpose() * &p * &bz;
        let k = s.try_inverse().unwrap() * bz.transpose() * &p * &az;
        let stage = if i >= 1 {
            qz.clone()
        } else {
            DMatrix::zeros(5, 5)
        };
        p = stage + az.transpose() * &p * (&az - &bz * &k);
        k0 = k;
    }
    let z0 = DMatrix::from_column_slice(5, 1, &[X0[0], X0[1], X0[2], X0[3], U_PREV]);
    let du0 = -(k0 * z0)[(0, 0)];
    U_PREV + du0
}

/// Dense least squares over the Hc free moves (condensed by hand), scalar Hc: stage `i` uses
/// move `min(i, Hc - 1)`.
fn dense_moves(hp: usize, hc: usize, substeps: usize, terminal: Option<&[f64]>) -> Vec<f64> {
    let stage_move: Vec<usize> = (0..hp).map(|i| i.min(hc - 1)).collect();
    dense_moves_of(&stage_move, substeps, terminal)
}

/// Dense least squares with stage `i` using move `stage_move[i]` (the moves' count is the last
/// entry plus one; their changes are penalised by `R`).
fn dense_moves_of(stage_move: &[usize], substeps: usize, terminal: Option<&[f64]>) -> Vec<f64> {
    let (hp, hc) = (stage_move.len(), stage_move[stage_move.len() - 1] + 1);
    let (m, n) = rk4_linear_map(&LinearModel::upright(), 0.05, substeps);
    let x0 = DMatrix::from_column_slice(4, 1, &X0);
    let q = DMatrix::from_fn(4, 4, |i, j| if i == j { OcpDefinition::Q3[i] } else { 0.0 });
    let mut h = DMatrix::<f64>::zeros(hc, hc);
    let mut g = DMatrix::<f64>::zeros(hc, 1);
    // x_i = a_i + G_i v.
    let mut a = x0.clone();
    let mut gm = DMatrix::<f64>::zeros(4, hc);
    for i in 0..hp {
        let blk = stage_move[i];
        let mut e = DMatrix::<f64>::zeros(1, hc);
        e[(0, blk)] = 1.0;
        a = &m * &a;
        gm = &m * &gm + &n * &e;
        let stage = i + 1;
        if let (true, Some(terminal)) = (stage == hp, terminal) {
            let t = DMatrix::from_row_slice(5, 5, terminal);
            let mut za = DMatrix::<f64>::zeros(5, 1);
            za.view_mut((0, 0), (4, 1)).copy_from(&a);
            let mut zg = DMatrix::<f64>::zeros(5, hc);
            zg.view_mut((0, 0), (4, hc)).copy_from(&gm);
            zg[(4, hc - 1)] = 1.0;
            h += zg.transpose() * &t * &zg;
            g += zg.transpose() * &t * &za;
        } else {
            h += gm.transpose() * &q * &gm;
            g += gm.transpose() * &q * &a;
        }
    }
    // du_j = v_j - v_{j-1}, v_{-1} = u_prev.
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
fn first_move_equals_riccati_without_terminal_cost() {
    for substeps in [1, 2] {
        let (u0, _) = nmpc_first_move(ocp(10, 10, TerminalCost::None, substeps));
        let reference = riccati_first_move(10, substeps, None);
        eprintln!("substeps {substeps}: NMPC u0 = {u0:.12}, Riccati u0 = {reference:.12}");
        assert!(
            (u0 - reference).abs() < 1e-6 * (1.0 + reference.abs()),
            "{u0} vs Riccati {reference}"
        );
    }
}

#[test]
fn first_move_equals_riccati_with_terminal_cost() {
    let t = some_terminal();
    let (u0, _) = nmpc_first_move(ocp(12, 12, TerminalCost::Matrix(t.clone()), 2));
    let reference = riccati_first_move(12, 2, Some(&t));
    assert!(
        (u0 - reference).abs() < 1e-6 * (1.0 + reference.abs()),
        "{u0} vs Riccati {reference}"
    );
}

#[test]
fn move_blocked_plan_equals_dense_least_squares() {
    let t = some_terminal();
    for (hp, hc, term) in [
        (10, 2, None),
        (10, 3, Some(t.clone())),
        (15, 1, None),
        (8, 8, Some(t.clone())),
    ] {
        let tc = term
            .clone()
            .map_or(TerminalCost::None, TerminalCost::Matrix);
        let (_, moves) = nmpc_first_move(ocp(hp, hc, tc, 2));
        let reference = dense_moves(hp, hc, 2, term.as_deref());
        eprintln!("Hp {hp} Hc {hc}: NMPC {moves:?}\n          dense {reference:?}");
        for (a, b) in moves.iter().zip(&reference) {
            assert!(
                (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                "Hp {hp} Hc {hc}: {moves:?} vs {reference:?}"
            );
        }
    }
}

/// The LQR terminal cost is the fixed point of the Riccati recursion: with it, the
/// finite-horizon first move equals the infinite-horizon one (a 400-step recursion here).
#[test]
fn lqr_terminal_cost_gives_the_infinite_horizon_move() {
    let def = ocp(10, 10, TerminalCost::Lqr, 2);
    let s = SqpSolver::new(LinearModel::upright(), def.clone(), SqpSettings::default()).unwrap();
    let t = s.terminal_matrix().unwrap().to_vec();
    let (u0, _) = nmpc_first_move(def);
    let long = riccati_first_move(400, 2, None);
    assert!(
        (u0 - long).abs() < 1e-6 * (1.0 + long.abs()),
        "{u0} vs infinite-horizon {long}"
    );
    let short = riccati_first_move(10, 2, Some(&t));
    assert!((u0 - short).abs() < 1e-6 * (1.0 + short.abs()));
}

/// Block-length vectors (MATLAB's move blocking): the plan equals the dense least-squares
/// solution whose stage-to-move map is written out here from the lengths.
#[test]
fn block_vector_plan_equals_dense_least_squares() {
    let t = some_terminal();
    for (blocks, term) in [
        (vec![5, 5], None),
        (vec![1, 9], Some(t.clone())),
        (vec![9, 1], None),
        (vec![3, 3, 4], Some(t.clone())),
        (vec![2, 2, 2, 2, 2], None),
        (vec![4, 1, 1, 6], Some(t.clone())),
    ] {
        let hp: usize = blocks.iter().sum();
        let mut stage_move = Vec::new();
        for (k, len) in blocks.iter().enumerate() {
            stage_move.extend(std::iter::repeat_n(k, *len));
        }
        let tc = term
            .clone()
            .map_or(TerminalCost::None, TerminalCost::Matrix);
        let mut def = ocp(hp, 1, tc, 2);
        def.control_horizon = runtime::ControlHorizon::Blocks(blocks.clone());
        let (_, moves) = nmpc_first_move(def);
        let reference = dense_moves_of(&stage_move, 2, term.as_deref());
        assert_eq!(moves.len(), blocks.len());
        for (a, b) in moves.iter().zip(&reference) {
            assert!(
                (a - b).abs() < 1e-6 * (1.0 + b.abs()),
                "blocks {blocks:?}: {moves:?} vs {reference:?}"
            );
        }
    }
}
