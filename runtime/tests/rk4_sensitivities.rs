//! RK4 sensitivities (propagated through the stages with the generated model's exact
//! Jacobians) against
//! central finite differences of the RK4 map itself, at random points, for 1 and 4 substeps.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, Rng};
use runtime::{rk4, rk4_with_sensitivities};

fn max_abs(m: &[f64]) -> f64 {
    m.iter().fold(0.0f64, |a, v| a.max(v.abs()))
}

fn check(substeps: usize) {
    let m = model();
    let ts = 0.05;
    let mut rng = Rng(0x5EED_0001 + substeps as u64);
    let mut worst = 0.0f64;
    for _ in 0..40 {
        let x = rng.state(6.0);
        let u = [rng.uniform(-0.35, 0.35)];
        let d = [rng.uniform(-0.01, 0.01)];
        let s = rk4_with_sensitivities(&m, &x, &u, &d, ts, substeps);
        let plain = rk4(&m, &x, &u, &d, ts, substeps);
        for k in 0..4 {
            // Same map; the generated Jacobian shares subexpressions, so round-off may differ.
            let err = (s.x_next[k] - plain[k]).abs();
            assert!(
                err <= 1e-12 * (1.0 + plain[k].abs()),
                "x+ differs from plain RK4 by {err}"
            );
        }
        // Central differences of the discrete map, column by column.
        let mut fd_a = [[0.0; 4]; 4];
        for j in 0..4 {
            let h = 1e-5 * (1.0 + x[j].abs());
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (
                rk4(&m, &xp, &u, &d, ts, substeps),
                rk4(&m, &xm, &u, &d, ts, substeps),
            );
            for i in 0..4 {
                fd_a[i][j] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let h = 1e-5;
        let (fp, fm) = (
            rk4(&m, &x, &[u[0] + h], &d, ts, substeps),
            rk4(&m, &x, &[u[0] - h], &d, ts, substeps),
        );
        let (gp, gm) = (
            rk4(&m, &x, &u, &[d[0] + h], ts, substeps),
            rk4(&m, &x, &u, &[d[0] - h], ts, substeps),
        );
        let fd_b: Vec<f64> = (0..4).map(|i| (fp[i] - fm[i]) / (2.0 * h)).collect();
        let fd_bd: Vec<f64> = (0..4).map(|i| (gp[i] - gm[i]) / (2.0 * h)).collect();
        let a: Vec<f64> = s.a.iter().flatten().copied().collect();
        let fa: Vec<f64> = fd_a.iter().flatten().copied().collect();
        let b: Vec<f64> = s.b.iter().flatten().copied().collect();
        let bd: Vec<f64> = s.bd.iter().flatten().copied().collect();
        for (ours, fd) in [(&a, &fa), (&b, &fd_b), (&bd, &fd_bd)] {
            let scale = max_abs(fd);
            for (o, f) in ours.iter().zip(fd.iter()) {
                let rel = (o - f).abs() / scale;
                worst = worst.max(rel);
                assert!(rel < 1e-6, "substeps {substeps}: {o} vs finite difference {f} (relative {rel:e}) at x = {x:?}");
            }
        }
    }
    eprintln!("substeps {substeps}: worst relative deviation from central differences {worst:e}");
}

#[test]
fn sensitivities_match_central_differences_one_substep() {
    check(1);
}

#[test]
fn sensitivities_match_central_differences_four_substeps() {
    check(4);
}

/// On a linear model the RK4 map is the degree-4 Taylor polynomial of the matrix exponential:
/// the propagated sensitivities must equal it exactly (test's own formula).
#[test]
fn linear_model_sensitivities_equal_rk4_polynomial() {
    let lin = common::LinearModel::upright();
    let h = 0.05;
    let s = rk4_with_sensitivities(&lin, &[0.0; 4], &[0.0], &[0.0], h, 1);
    let (m, n) = common::rk4_linear_map(&lin, h, 1);
    for i in 0..4 {
        for j in 0..4 {
            assert!((s.a[i][j] - m[(i, j)]).abs() < 1e-12 * (1.0 + m[(i, j)].abs()));
        }
        assert!((s.b[i][0] - n[(i, 0)]).abs() < 1e-12 * (1.0 + n[(i, 0)].abs()));
    }
}
