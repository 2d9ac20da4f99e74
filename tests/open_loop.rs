//! The open-loop plant against independent references written here: the hand-derived
//! equations (simplified: `tests/common`; full: below, from the corrected eq. 17) integrated by
//! an adaptive Dormand-Prince RK5(4) at tight tolerance; and the energy balance with and
//! without damping.

mod common;

use common::Simplified;
use furuta::open_loop::{open_loop, open_loop_csv, InputTable, OpenLoopRow};
use generated::{furuta_full, furuta_simplified};

/// The full model by hand (corrected eq. 17 of the seed, ERRATA.md): mass matrix and bias
/// terms, solved by Cramer's rule. Independent of the generator.
#[derive(Clone, Copy)]
struct FullByHand {
    p: furuta_full::Params,
}

impl FullByHand {
    fn xdot(&self, x: [f64; 4], tau1: f64, tau2: f64) -> [f64; 4] {
        let p = &self.p;
        // Arm 1 spins about its own z axis only: J1xx does not enter.
        let j2xx = p.m2 * p.d2 * p.d2 / 8.0;
        let [_, w0, th1, w1] = x;
        let (s, c) = th1.sin_cos();
        let s2 = (2.0 * th1).sin();
        let k = p.m2 * p.L1 * p.l2;
        let a = p.m2 * p.l2 * p.l2 + p.J2yy - j2xx;
        let m00 = p.J1zz
            + p.m1 * p.l1 * p.l1
            + p.m2 * p.L1 * p.L1
            + (p.J2yy + p.m2 * p.l2 * p.l2) * s * s
            + j2xx * c * c;
        let m01 = k * c;
        let m11 = p.J2zz + p.m2 * p.l2 * p.l2;
        let r0 = tau1 + k * s * w1 * w1 - w0 * w1 * s2 * a - p.b1 * w0;
        let r1 = tau2 + 0.5 * w0 * w0 * s2 * a - p.b2 * w1 - p.g * p.m2 * p.l2 * s;
        let det = m00 * m11 - m01 * m01;
        [
            w0,
            (m11 * r0 - m01 * r1) / det,
            w1,
            (m00 * r1 - m01 * r0) / det,
        ]
    }
}

/// Adaptive Dormand-Prince 5(4) from `t0` to `t1` with inputs held, to relative and absolute
/// tolerance `tol`.
fn dopri(
    f: &dyn Fn([f64; 4]) -> [f64; 4],
    mut x: [f64; 4],
    t0: f64,
    t1: f64,
    tol: f64,
) -> [f64; 4] {
    // Autonomous between table rows: the nodes c_i are not needed.
    const A: [[f64; 6]; 7] = [
        [0.0; 6],
        [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
        [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
        [
            19372.0 / 6561.0,
            -25360.0 / 2187.0,
            64448.0 / 6561.0,
            -212.0 / 729.0,
            0.0,
            0.0,
        ],
        [
            9017.0 / 3168.0,
            -355.0 / 33.0,
            46732.0 / 5247.0,
            49.0 / 176.0,
            -5103.0 / 18656.0,
            0.0,
        ],
        [
            35.0 / 384.0,
            0.0,
            500.0 / 1113.0,
            125.0 / 192.0,
            -2187.0 / 6784.0,
            11.0 / 84.0,
        ],
    ];
    const B5: [f64; 7] = [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
        0.0,
    ];
    const B4: [f64; 7] = [
        5179.0 / 57600.0,
        0.0,
        7571.0 / 16695.0,
        393.0 / 640.0,
        -92097.0 / 339200.0,
        187.0 / 2100.0,
        1.0 / 40.0,
    ];
    let mut t = t0;
    let mut h = ((t1 - t0) / 10.0).min(1e-3);
    while t < t1 {
        if t + h > t1 {
            h = t1 - t;
        }
        let mut k = [[0.0; 4]; 7];
        for s in 0..7 {
            let mut xs = x;
            for (j, kj) in k.iter().enumerate().take(s) {
                for i in 0..4 {
                    xs[i] += h * A[s][j] * kj[i];
                }
            }
            k[s] = f(xs);
        }
        let mut x5 = x;
        let mut err: f64 = 0.0;
        for i in 0..4 {
            let (mut d5, mut d4) = (0.0, 0.0);
            for s in 0..7 {
                d5 += B5[s] * k[s][i];
                d4 += B4[s] * k[s][i];
            }
            x5[i] += h * d5;
            let sc = tol + tol * x[i].abs().max(x5[i].abs());
            err = err.max((h * (d5 - d4)).abs() / sc);
        }
        if err <= 1.0 {
            t += h;
            x = x5;
        }
        h *= (0.9 * err.max(1e-10).powf(-0.2)).clamp(0.2, 5.0);
    }
    x
}

fn table() -> InputTable {
    InputTable::parse_csv(
        "t,tau1,tau2\n0,0.1,0\n0.3,-0.1,0\n0.6,0.08,0\n0.9,0,0\n2.0,0,0.005\n2.1,0,0\n3.0,-0.02,0\n4.2,0.01,-0.002\n",
        "test-input.csv",
    )
    .unwrap()
}

/// Compares the plant's rows at every 0.1 s with the reference integrated piece by piece.
fn compare(rows: &[OpenLoopRow], f: &dyn Fn([f64; 4], f64, f64) -> [f64; 4], x0: [f64; 4]) -> f64 {
    let table = table();
    let mut cuts: Vec<f64> = (1..=50).map(|k| k as f64 * 0.1).collect();
    cuts.extend(table.rows.iter().map(|r| r.0).filter(|t| *t > 0.0));
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    let (mut t, mut x, mut worst) = (0.0, x0, 0.0f64);
    for t1 in cuts {
        let (tau1, tau2) = table.at(t + 1e-12);
        x = dopri(&|x| f(x, tau1, tau2), x, t, t1, 1e-13);
        t = t1;
        let row = rows
            .iter()
            .find(|r| (r.t - t).abs() < 1e-9)
            .unwrap_or_else(|| panic!("no plant row at t = {t}"));
        for (a, b) in row.x.iter().zip(x.iter()) {
            worst = worst.max((a - b).abs());
        }
    }
    worst
}

#[test]
fn simplified_plant_agrees_with_an_independent_integration_to_1e_6_over_5_s() {
    let x0 = [0.0, 0.0, 0.2, 0.0];
    let rows = open_loop(furuta_simplified::Nominal, x0, &table(), 5.0, 1e-3).unwrap();
    assert_eq!(rows.len(), 5001);
    assert!((rows.last().unwrap().t - 5.0).abs() < 1e-12);
    let hand = Simplified::default();
    let worst = compare(&rows, &|x, a, b| hand.xdot(x, a, b), x0);
    println!("simplified: worst state difference {worst:.3e}");
    assert!(worst < 1e-6, "{worst}");
}

#[test]
fn full_plant_agrees_with_an_independent_integration_to_1e_6_over_5_s() {
    let x0 = [0.1, -0.5, 2.5, 1.0];
    let p = furuta_full::Params::default();
    let rows = open_loop(p, x0, &table(), 5.0, 1e-3).unwrap();
    let hand = FullByHand { p };
    let worst = compare(&rows, &|x, a, b| hand.xdot(x, a, b), x0);
    println!("full: worst state difference {worst:.3e}");
    assert!(worst < 1e-6, "{worst}");
    // The nominal handle (constants folded in) gives the same trajectory.
    let nominal = open_loop(furuta_full::Nominal, x0, &table(), 5.0, 1e-3).unwrap();
    let last = (rows.last().unwrap().x, nominal.last().unwrap().x);
    for i in 0..4 {
        assert!((last.0[i] - last.1[i]).abs() < 1e-9);
    }
}

#[test]
fn energy_is_conserved_without_damping_and_decays_by_the_dissipated_power_with_it() {
    let x0 = [0.0, 3.0, 2.8, -2.0];
    let zero = InputTable {
        rows: vec![(0.0, 0.0, 0.0)],
    };
    let undamped = furuta_full::Params {
        b1: 0.0,
        b2: 0.0,
        ..Default::default()
    };
    let rows = open_loop(undamped, x0, &zero, 5.0, 1e-3).unwrap();
    let e0 = rows[0].energy;
    let drift = rows
        .iter()
        .map(|r| (r.energy - e0).abs())
        .fold(0.0, f64::max);
    println!("undamped: E0 = {e0:.6e}, max drift {drift:.3e}");
    assert!(drift < 1e-8 * e0, "{drift}");

    let damped = furuta_full::Params {
        b1: 0.002,
        b2: 0.00025,
        ..Default::default()
    };
    let rows = open_loop(damped, x0, &zero, 5.0, 1e-3).unwrap();
    for w in rows.windows(2) {
        assert!(
            w[1].energy <= w[0].energy + 1e-12,
            "energy rose at t = {}",
            w[1].t
        );
    }
    // E(T) - E(0) = -int (b1 theta0_dot^2 + b2 theta1_dot^2) dt (trapezoid on the rows).
    let mut dissipated = 0.0;
    for w in rows.windows(2) {
        let p = |r: &OpenLoopRow| damped.b1 * r.x[1] * r.x[1] + damped.b2 * r.x[3] * r.x[3];
        dissipated += 0.5 * (w[1].t - w[0].t) * (p(&w[0]) + p(&w[1]));
    }
    let lost = rows[0].energy - rows.last().unwrap().energy;
    println!("damped: lost {lost:.6e}, dissipated {dissipated:.6e}");
    assert!(lost > 0.0);
    assert!(
        (lost - dissipated).abs() < 1e-5 * dissipated,
        "{lost} vs {dissipated}"
    );
    assert!((rows[0].energy - damped.energy(&x0)).abs() < 1e-15);
}

#[test]
fn open_loop_csv_has_the_documented_columns() {
    let rows = open_loop(furuta_simplified::Nominal, [0.0; 4], &table(), 0.01, 1e-3).unwrap();
    let csv = open_loop_csv(&rows);
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t,theta0,theta0_dot,theta1,theta1_dot,tau1,tau2,energy")
    );
    let first: Vec<f64> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|f| f.parse().unwrap())
        .collect();
    assert_eq!(first, vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0]);
    assert_eq!(csv.lines().count(), 1 + 11);
}
