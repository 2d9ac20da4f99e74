//! RK4 sensitivities (propagated through the stages with the generated model's exact
//! Jacobians) against
//! central finite differences of the RK4 map itself, at random points, for 1 and 4 substeps;
//! the SQP's variant without `Bd` (`rk4_with_state_input_sensitivities`) against the same
//! differences and equal to the whole map's `x+`, `A`, `B` bit for bit.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, Rng};
use runtime::{rk4, rk4_with_sensitivities, rk4_with_state_input_sensitivities};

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

/// The relative deviation of `rk4_with_sensitivities`'s `[A, B, Bd]` from central differences
/// of `rk4` (the plain integrator on `dynamics`, not on the Jacobians) at one point, scaled by
/// the largest entry of each block; `rk4_with_state_input_sensitivities` (the columns of `A`
/// that stay unit columns not propagated, no `Bd`) must give the same `x+`, `A`, `B` bit for
/// bit, so the deviation is its too.
fn deviation_from_central_differences<M, const NX: usize, const NU: usize, const ND: usize>(
    m: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
) -> f64
where
    M: generated::Model<NX, NU, ND>,
{
    let s = rk4_with_sensitivities(m, x, u, d, ts, substeps);
    let plain = rk4(m, x, u, d, ts, substeps);
    let sqp = rk4_with_state_input_sensitivities(m, x, u, d, ts, substeps);
    let bits = |v: &[f64]| v.iter().map(|e| e.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&sqp.x_next),
        bits(&s.x_next),
        "x+ of the SQP's variant"
    );
    assert_eq!(
        bits(sqp.a.as_flattened()),
        bits(s.a.as_flattened()),
        "A of the SQP's variant"
    );
    assert_eq!(
        bits(sqp.b.as_flattened()),
        bits(s.b.as_flattened()),
        "B of the SQP's variant"
    );
    // A column of `df/dx` zero by `DFDX_CONSTANTS` keeps its unit column in `A`.
    for j in 0..NX {
        if (0..NX).all(|i| M::DFDX_CONSTANTS[i][j] == Some(0.0)) {
            for i in 0..NX {
                assert_eq!(s.a[i][j], if i == j { 1.0 } else { 0.0 });
            }
        }
    }
    for i in 0..NX {
        assert!(
            (s.x_next[i] - plain[i]).abs() <= 1e-12 * (1.0 + plain[i].abs()),
            "x+ differs from plain RK4"
        );
    }
    // Column `c` of `[A, B, Bd]` by central differences in the matching argument.
    let column = |c: usize| -> Vec<f64> {
        let (mut xp, mut xm, mut up, mut um, mut dp, mut dm) = (*x, *x, *u, *u, *d, *d);
        let h;
        if c < NX {
            h = 1e-5 * (1.0 + x[c].abs());
            xp[c] += h;
            xm[c] -= h;
        } else if c < NX + NU {
            h = 1e-5 * (1.0 + u[c - NX].abs());
            up[c - NX] += h;
            um[c - NX] -= h;
        } else {
            h = 1e-5 * (1.0 + d[c - NX - NU].abs());
            dp[c - NX - NU] += h;
            dm[c - NX - NU] -= h;
        }
        let (fp, fm) = (
            rk4(m, &xp, &up, &dp, ts, substeps),
            rk4(m, &xm, &um, &dm, ts, substeps),
        );
        (0..NX).map(|i| (fp[i] - fm[i]) / (2.0 * h)).collect()
    };
    let ours = |c: usize| -> Vec<f64> {
        (0..NX)
            .map(|i| {
                if c < NX {
                    s.a[i][c]
                } else if c < NX + NU {
                    s.b[i][c - NX]
                } else {
                    s.bd[i][c - NX - NU]
                }
            })
            .collect()
    };
    let mut worst = 0.0f64;
    for (first, len) in [(0, NX), (NX, NU), (NX + NU, ND)] {
        let fd: Vec<Vec<f64>> = (first..first + len).map(column).collect();
        let scale = fd.iter().flatten().fold(1e-12f64, |a, v| a.max(v.abs()));
        for (k, c) in (first..first + len).enumerate() {
            for (o, f) in ours(c).iter().zip(&fd[k]) {
                worst = worst.max((o - f).abs() / scale);
            }
        }
    }
    worst
}

/// A model with no mechanical structure, three states (an odd count: one column of `A` on
/// its own), two inputs and two disturbances (`B` and `Bd` column by column).
struct Coupled;

impl generated::Model<3, 2, 2> for Coupled {
    const NAME: &'static str = "coupled";
    const STATE_NAMES: [&'static str; 3] = ["a", "b", "c"];
    const INPUT_NAMES: [&'static str; 2] = ["u0", "u1"];
    const DISTURBANCE_NAMES: [&'static str; 2] = ["d0", "d1"];
    const ANGLES: [bool; 3] = [false; 3];
    // Claimed structure: xdot_2 does not depend on x_2.
    const DFDX_CONSTANTS: [[Option<f64>; 3]; 3] = [
        [None, None, None],
        [None, None, None],
        [None, None, Some(0.0)],
    ];
    fn dynamics(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 2]) -> [f64; 3] {
        [
            x[1].sin() * x[0] + u[0] * u[1] + d[0] * x[2],
            x[2] * x[2] - x[0].cos() + u[1] * x[1] + d[1],
            x[0] * x[1] + u[0] - d[0] * d[1],
        ]
    }
    fn jacobians(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 2]) -> generated::Jacobians<3, 2, 2> {
        generated::Jacobians {
            xdot: self.dynamics(x, u, d),
            dfdx: [
                [x[1].sin(), x[1].cos() * x[0], d[0]],
                [x[0].sin(), u[1], 2.0 * x[2]],
                [x[1], x[0], 0.0],
            ],
            dfdu: [[u[1], u[0]], [0.0, x[1]], [1.0, 0.0]],
            dfdd: [[x[2], 0.0], [0.0, 1.0], [-d[1], -d[0]]],
        }
    }
    fn energy(&self, _x: &[f64; 3]) -> f64 {
        0.0
    }
}

/// Three states of which the middle one is cyclic (no `xdot` depends on it: a unit column of
/// `A`, not propagated), two inputs and one disturbance: the propagated columns pair as
/// states with states, inputs with inputs, the disturbance alone.
struct Cyclic;

impl generated::Model<3, 2, 1> for Cyclic {
    const NAME: &'static str = "cyclic";
    const STATE_NAMES: [&'static str; 3] = ["a", "b", "c"];
    const INPUT_NAMES: [&'static str; 2] = ["u0", "u1"];
    const DISTURBANCE_NAMES: [&'static str; 1] = ["d0"];
    const ANGLES: [bool; 3] = [false, true, false];
    const DFDX_CONSTANTS: [[Option<f64>; 3]; 3] = [
        [None, Some(0.0), Some(1.0)],
        [None, Some(0.0), None],
        [None, Some(0.0), None],
    ];
    fn dynamics(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 1]) -> [f64; 3] {
        [
            x[0].sin() + x[2] + u[0],
            x[0] * x[2] + u[1] * u[0],
            -x[0].cos() * x[2] + u[1] + d[0] * x[0],
        ]
    }
    fn jacobians(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 1]) -> generated::Jacobians<3, 2, 1> {
        generated::Jacobians {
            xdot: self.dynamics(x, u, d),
            dfdx: [
                [x[0].cos(), 0.0, 1.0],
                [x[2], 0.0, x[0]],
                [x[0].sin() * x[2] + d[0], 0.0, -x[0].cos()],
            ],
            dfdu: [[1.0, 0.0], [u[1], u[0]], [0.0, 1.0]],
            dfdd: [[0.0], [0.0], [x[0]]],
        }
    }
    fn energy(&self, _x: &[f64; 3]) -> f64 {
        0.0
    }
}

/// The staged propagation (products one stage late, the first substep from `[I, 0, 0]`,
/// `B` and `Bd` side by side or column by column) against central differences on every
/// shipped model, both handles, and a model without mechanical structure, for 1 to 4 substeps.
#[test]
fn sensitivities_match_central_differences_on_every_model() {
    fn check<M: generated::Model<4, 1, 1>>(name: &str, m: &M, rng: &mut Rng, force: f64) {
        let mut worst = 0.0f64;
        for substeps in 1..=4 {
            for _ in 0..20 {
                let x = rng.state(4.0);
                let u = [rng.uniform(-force, force)];
                let d = [rng.uniform(-0.05 * force, 0.05 * force)];
                let dev = deviation_from_central_differences(m, &x, &u, &d, 0.05, substeps);
                assert!(
                    dev < 1e-6,
                    "{name}, {substeps} substeps: {dev:e} at x = {x:?}"
                );
                worst = worst.max(dev);
            }
        }
        eprintln!("{name}: worst relative deviation from central differences {worst:e}");
    }
    let mut rng = Rng(0x5EED_0021);
    use generated::{cartpole, furuta_full, furuta_simplified};
    check(
        "furuta_simplified::Nominal",
        &furuta_simplified::Nominal,
        &mut rng,
        0.35,
    );
    check(
        "furuta_simplified::Params",
        &furuta_simplified::Params::NOMINAL,
        &mut rng,
        0.35,
    );
    check(
        "furuta_full::Nominal",
        &furuta_full::Nominal,
        &mut rng,
        0.35,
    );
    check(
        "furuta_full::Params",
        &furuta_full::Params::NOMINAL,
        &mut rng,
        0.35,
    );
    check("cartpole::Nominal", &cartpole::Nominal, &mut rng, 10.0);
    check(
        "cartpole::Params",
        &cartpole::Params::NOMINAL,
        &mut rng,
        10.0,
    );
    let mut worst = 0.0f64;
    for substeps in 1..=4 {
        for _ in 0..20 {
            let x = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ];
            let u = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
            let d = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)];
            let dev = deviation_from_central_differences(&Coupled, &x, &u, &d, 0.05, substeps);
            assert!(
                dev < 1e-6,
                "coupled, {substeps} substeps: {dev:e} at x = {x:?}"
            );
            worst = worst.max(dev);
        }
    }
    eprintln!("coupled: worst relative deviation from central differences {worst:e}");
    let mut worst = 0.0f64;
    for substeps in 1..=4 {
        for _ in 0..20 {
            let x = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-1.0, 1.0),
            ];
            let u = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
            let d = [rng.uniform(-0.5, 0.5)];
            let dev = deviation_from_central_differences(&Cyclic, &x, &u, &d, 0.05, substeps);
            assert!(
                dev < 1e-6,
                "cyclic, {substeps} substeps: {dev:e} at x = {x:?}"
            );
            worst = worst.max(dev);
        }
    }
    eprintln!("cyclic: worst relative deviation from central differences {worst:e}");
}
