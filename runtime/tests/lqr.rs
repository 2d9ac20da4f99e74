//! The discrete Riccati solution (`runtime::lqr`) against independent references: the closed
//! form of a scalar equation, and the defining equation itself (its residual, and the closed
//! loop's stability) for the Furuta pendulum's terminal cost with a nearly uncosted arm
//! angle, where the fixed-point iteration alone runs out of iterations.

#![allow(clippy::needless_range_loop)]

mod common;

use common::model;
use nalgebra::DMatrix;
use runtime::lqr::{discrete_riccati, terminal_cost_to_go};
use runtime::OcpDefinition;

/// The stabilising root of the scalar equation `p = q + a^2 p - a^2 b^2 p^2 / (r + b^2 p)`,
/// i.e. of `b^2 p^2 + (r (1 - a^2) - q b^2) p - q r = 0`.
fn scalar_dare(a: f64, b: f64, q: f64, r: f64) -> f64 {
    let c1 = r * (1.0 - a * a) - q * b * b;
    (-c1 + (c1 * c1 + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b)
}

#[test]
fn a_slow_scalar_riccati_equation_has_its_closed_form_solution() {
    // An integrator with a nearly free state: the closed-loop pole is 1 - 1e-5, so the
    // fixed-point iteration contracts by 1 - 2e-5 per iteration and stops at the cap.
    let (a, b, q, r) = (1.0, 1.0, 1e-10, 1.0);
    let exact = scalar_dare(a, b, q, r);
    let m = |v: f64| DMatrix::from_element(1, 1, v);
    let (p, k) = discrete_riccati(&m(a), &m(b), &m(q), &m(r), 1e-12, 200_000)
        .expect("the equation has a stabilising solution");
    assert!(
        (p[(0, 0)] - exact).abs() <= 1e-9 * exact,
        "P = {}, closed form {exact}",
        p[(0, 0)]
    );
    let k_exact = b * exact * a / (r + b * b * exact);
    assert!((k[(0, 0)] - k_exact).abs() <= 1e-9 * k_exact);
    // An unstable one that converges within the cap keeps its solution too.
    let (a, b, q, r) = (1.2, 0.5, 2.0, 0.3);
    let exact = scalar_dare(a, b, q, r);
    let (p, _) = discrete_riccati(&m(a), &m(b), &m(q), &m(r), 1e-12, 200_000).unwrap();
    assert!((p[(0, 0)] - exact).abs() <= 1e-9 * exact);
    // Not stabilisable (an unstable mode the input does not reach): still refused.
    assert!(discrete_riccati(&m(1.2), &m(0.0), &m(1.0), &m(1.0), 1e-12, 1000).is_err());
}

#[test]
fn the_terminal_cost_exists_for_a_nearly_uncosted_arm_angle() {
    // Q = diag(1e-7, 0.9, 9, 1) is positive definite, so the cost-to-go exists; before the
    // doubling fallback this was refused after 200 000 fixed-point iterations.
    let mut ocp = OcpDefinition::furuta_default();
    ocp.state_weight = [[0.0; 4]; 4];
    for (i, w) in [1e-7, 0.9, 9.0, 1.0].into_iter().enumerate() {
        ocp.state_weight[i][i] = w;
    }
    let p = terminal_cost_to_go(&model(), &ocp, &[0.0]).expect("the cost-to-go exists");
    // The augmented system z = [x; u(i-1)], input du, of the module docs, written out here.
    let lin = runtime::discretisation::rk4_with_sensitivities(
        &model(),
        &ocp.reference,
        &[0.0],
        &[0.0],
        ocp.ts,
        ocp.substeps,
    );
    let n = 5;
    let mut az = DMatrix::<f64>::zeros(n, n);
    let mut bz = DMatrix::<f64>::zeros(n, 1);
    let mut qz = DMatrix::<f64>::zeros(n, n);
    for i in 0..4 {
        for j in 0..4 {
            az[(i, j)] = lin.a[i][j];
        }
        az[(i, 4)] = lin.b[i][0];
        bz[(i, 0)] = lin.b[i][0];
        qz[(i, i)] = ocp.state_weight[i][i];
    }
    az[(4, 4)] = 1.0;
    bz[(4, 0)] = 1.0;
    let r = ocp.input_rate_weight[0][0];
    let p = DMatrix::from_row_slice(n, n, &p);
    // The residual of P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA.
    let pb = &p * &bz;
    let s = r + (bz.transpose() * &pb)[(0, 0)];
    let rhs = &qz + az.transpose() * &p * &az - az.transpose() * &pb * pb.transpose() * &az / s;
    let residual = (&p - &rhs).amax();
    assert!(
        residual <= 1e-9 * p.amax(),
        "residual {residual:e}, max |P| {:e}",
        p.amax()
    );
    // The stabilising solution: A - B K is stable, its 2^40-th power (by squaring) vanishes.
    let k = pb.transpose() * &az / s;
    let mut power = &az - &bz * &k;
    for _ in 0..40 {
        power = &power * &power;
    }
    assert!(power.amax() < 1e-6, "A - BK is not stable: {power}");
}
