//! The generated Furuta models against independent references: the hand-solved closed form of
//! the corrected eq. 18, the full-to-simplified reduction, energy conservation, and central
//! finite differences for every Jacobian.

mod common;

use common::{Rng, Simplified};
use generated::{cartpole, furuta_full, furuta_simplified, Model};

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, b| a.max(b.abs()))
}

/// `||a - b||_inf <= tol * ||b||_inf` (norm-wise relative error).
fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    let diff: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let scale = inf_norm(b).max(1e-300);
    assert!(
        inf_norm(&diff) <= tol * scale,
        "{what}: {a:?} vs {b:?} (relative error {:e})",
        inf_norm(&diff) / scale
    );
}

#[test]
fn simplified_model_matches_the_hand_solved_eq_18() {
    let reference = Simplified::default();
    let mut rng = Rng(1);
    for _ in 0..200 {
        let x = rng.state(8.0);
        let (tau1, tau2) = (rng.uniform(-0.5, 0.5), rng.uniform(-0.05, 0.05));
        let want = reference.xdot(x, tau1, tau2);
        assert_close(
            &furuta_simplified::dynamics(&x, &[tau1], &[tau2]),
            &want,
            1e-12,
            "folded",
        );
        let p = furuta_simplified::Params::default();
        assert_close(&p.dynamics(&x, &[tau1], &[tau2]), &want, 1e-12, "params");
        assert_close(
            &[furuta_simplified::energy(&x)],
            &[reference.energy(x)],
            1e-12,
            "energy",
        );
    }
}

#[test]
fn simplified_model_follows_runtime_parameters() {
    let mut rng = Rng(2);
    for _ in 0..100 {
        let reference = Simplified {
            m1: rng.uniform(0.01, 0.2),
            m2: rng.uniform(0.01, 0.1),
            l1: rng.uniform(0.05, 0.2),
            l2: rng.uniform(0.05, 0.3),
            big_l1: rng.uniform(0.1, 0.4),
            j1: rng.uniform(1e-5, 1e-3),
            j2: rng.uniform(1e-5, 1e-3),
            b1: rng.uniform(0.0, 1e-3),
            b2: rng.uniform(0.0, 1e-3),
            g: 9.81,
        };
        let p = furuta_simplified::Params {
            m1: reference.m1,
            L1: reference.big_l1,
            l1: reference.l1,
            J1: reference.j1,
            b1: reference.b1,
            m2: reference.m2,
            l2: reference.l2,
            J2: reference.j2,
            b2: reference.b2,
            g: reference.g,
        };
        let x = rng.state(8.0);
        let (tau1, tau2) = (rng.uniform(-0.5, 0.5), rng.uniform(-0.05, 0.05));
        assert_close(
            &p.dynamics(&x, &[tau1], &[tau2]),
            &reference.xdot(x, tau1, tau2),
            1e-12,
            "params",
        );
    }
}

#[test]
fn full_model_reduces_to_the_simplified_one() {
    let s = furuta_simplified::Params::default();
    // J1xx = J2xx = 0 (zero thickness), J1yy = J1zz = J1, J2yy = J2zz = J2.
    let f = furuta_full::Params {
        d1: 0.0,
        d2: 0.0,
        J1yy: s.J1,
        J1zz: s.J1,
        J2yy: s.J2,
        J2zz: s.J2,
        ..furuta_full::Params::default()
    };
    let mut rng = Rng(3);
    for _ in 0..200 {
        let x = rng.state(8.0);
        let (u, d) = ([rng.uniform(-0.5, 0.5)], [rng.uniform(-0.05, 0.05)]);
        assert_close(
            &f.dynamics(&x, &u, &d),
            &s.dynamics(&x, &u, &d),
            1e-12,
            "reduced dynamics",
        );
        let (jf, js) = (
            f.dynamics_jacobians(&x, &u, &d),
            s.dynamics_jacobians(&x, &u, &d),
        );
        assert_close(
            jf.dfdx.as_flattened(),
            js.dfdx.as_flattened(),
            1e-12,
            "reduced dfdx",
        );
        assert_close(&[f.energy(&x)], &[s.energy(&x)], 1e-12, "reduced energy");
    }
    // With the real (tiny) axial inertias the two differ, but only a little.
    // At this state the accelerations differ by about 1.5e-4 and 1.8e-4 relative (J1xx and
    // J2xx are 1e-7 against inertias of 1e-4 to 5e-4): more than 1e-5, less than 3e-4.
    let x = [0.0, 5.0, 1.0, 0.0];
    let a = furuta_full::dynamics(&x, &[0.0], &[0.0]);
    let b = furuta_simplified::dynamics(&x, &[0.0], &[0.0]);
    for i in [1, 3] {
        let rel = ((a[i] - b[i]) / b[i]).abs();
        assert!(
            rel > 1e-5 && rel < 3e-4,
            "xdot[{i}]: {} vs {}: {rel:e}",
            a[i],
            b[i]
        );
    }
}

fn rk4<M: Model<4, 1, 1>>(m: &M, x: [f64; 4], h: f64) -> [f64; 4] {
    let f = |x: &[f64; 4]| m.dynamics(x, &[0.0], &[0.0]);
    let add = |a: &[f64; 4], b: &[f64; 4], s: f64| std::array::from_fn(|i| a[i] + s * b[i]);
    let k1 = f(&x);
    let k2 = f(&add(&x, &k1, h / 2.0));
    let k3 = f(&add(&x, &k2, h / 2.0));
    let k4 = f(&add(&x, &k3, h));
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

#[test]
fn energy_is_conserved_without_damping_and_decays_with_it() {
    let starts = [
        [0.0, 0.0, 2.0, 0.0],
        [0.3, 4.0, 0.5, -3.0],
        [0.0, -2.0, 3.0, 6.0],
        [1.0, 1.0, -1.0, 1.0],
    ];
    let undamped_full = furuta_full::Params {
        b1: 0.0,
        b2: 0.0,
        ..Default::default()
    };
    let undamped_simplified = furuta_simplified::Params {
        b1: 0.0,
        b2: 0.0,
        ..Default::default()
    };
    let damped_full = furuta_full::Params {
        b1: 2e-4,
        b2: 2.5e-4,
        ..Default::default()
    };
    for x0 in starts {
        for (name, e0, e_end) in [
            ("full", undamped_full.energy(&x0), run(&undamped_full, x0)),
            (
                "simplified",
                undamped_simplified.energy(&x0),
                run(&undamped_simplified, x0),
            ),
        ] {
            assert!(
                ((e_end - e0) / e0).abs() < 1e-9,
                "{name} from {x0:?}: energy {e0} -> {e_end}"
            );
        }
        // Damped: energy never increases (up to the integrator's rounding).
        let mut x = x0;
        let mut e = damped_full.energy(&x);
        for _ in 0..20_000 {
            x = rk4(&damped_full, x, 1e-4);
            let e_next = damped_full.energy(&x);
            assert!(
                e_next <= e + 1e-13 * e.abs(),
                "damped energy rose from {e} to {e_next}"
            );
            e = e_next;
        }
        assert!(e < damped_full.energy(&x0));
    }
    fn run<M: Model<4, 1, 1>>(m: &M, mut x: [f64; 4]) -> f64 {
        for _ in 0..100_000 {
            x = rk4(m, x, 1e-4);
        }
        m.energy(&x)
    }
}

/// Central differences of `f` along each coordinate of `at` (step scaled to the value).
fn central_columns<const N: usize>(
    at: [f64; N],
    f: impl Fn([f64; N]) -> Vec<f64>,
) -> Vec<Vec<f64>> {
    (0..N)
        .map(|j| {
            let h = 1e-6 * at[j].abs().max(1.0);
            let mut p = at;
            let mut m = at;
            p[j] += h;
            m[j] -= h;
            f(p).iter()
                .zip(f(m))
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect()
        })
        .collect()
}

/// Element-wise: `|a_i - b_i| <= tol * max(|b_i|, floor)` for every entry, so that small
/// entries are checked too (a norm-wise check lets them be off by `tol * ||b||`). `floor` is
/// the size below which an entry is compared absolutely: the central differences' own
/// rounding (about 1e-10 of the function's size) is not a relative error of a tiny entry.
fn assert_close_each(a: &[f64], b: &[f64], tol: f64, floor: f64, what: &str) {
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * y.abs().max(floor),
            "{what}: entry {i}: {x} vs {y} ({a:?} vs {b:?})"
        );
    }
}

/// Relative tolerance of each Jacobian entry against central differences, and the floor
/// (relative to the size of `xdot`) below which entries are compared absolutely.
const TOL: f64 = 1e-6;
const FLOOR: f64 = 1e-3;

fn check_jacobians<const NX: usize>(
    name: &str,
    model: &impl Model<NX, 1, 1>,
    rng: &mut Rng,
    state: impl Fn(&mut Rng) -> [f64; NX],
) {
    for _ in 0..150 {
        let x = state(rng);
        let (u, d) = ([rng.uniform(-0.5, 0.5)], [rng.uniform(-0.05, 0.05)]);
        let j = model.jacobians(&x, &u, &d);
        assert_close(
            &j.xdot,
            &model.dynamics(&x, &u, &d),
            1e-14,
            "xdot of jacobians()",
        );
        let floor = FLOOR * inf_norm(&j.xdot).max(1.0);
        let cols = central_columns(x, |x| model.dynamics(&x, &u, &d).to_vec());
        for (c, col) in cols.iter().enumerate() {
            let exact: Vec<f64> = (0..NX).map(|i| j.dfdx[i][c]).collect();
            assert_close_each(
                &exact,
                col,
                TOL,
                floor,
                &format!("{name} dfdx column {c} at {x:?}"),
            );
        }
        let du = central_columns(u, |u| model.dynamics(&x, &u, &d).to_vec());
        assert_close_each(
            &j.dfdu.iter().map(|r| r[0]).collect::<Vec<_>>(),
            &du[0],
            TOL,
            floor,
            &format!("{name} dfdu"),
        );
        let dd = central_columns(d, |d| model.dynamics(&x, &u, &d).to_vec());
        assert_close_each(
            &j.dfdd.iter().map(|r| r[0]).collect::<Vec<_>>(),
            &dd[0],
            TOL,
            floor,
            &format!("{name} dfdd"),
        );
    }
}

#[test]
fn every_jacobian_matches_central_differences() {
    let mut rng = Rng(4);
    let furuta_state = |r: &mut Rng| r.state(8.0);
    check_jacobians("full", &furuta_full::Nominal, &mut rng, furuta_state);
    check_jacobians(
        "full params",
        &furuta_full::Params {
            b1: 1e-4,
            ..Default::default()
        },
        &mut rng,
        furuta_state,
    );
    check_jacobians(
        "simplified",
        &furuta_simplified::Nominal,
        &mut rng,
        furuta_state,
    );
    check_jacobians(
        "simplified params",
        &furuta_simplified::Params::default(),
        &mut rng,
        furuta_state,
    );
    check_jacobians("cartpole", &cartpole::Nominal, &mut rng, |r| {
        [
            r.uniform(-1.0, 1.0),
            r.uniform(-2.0, 2.0),
            r.uniform(-4.0, 4.0),
            r.uniform(-8.0, 8.0),
        ]
    });
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_and_matches_the_energy() {
    let mut rng = Rng(5);
    for _ in 0..100 {
        let x = rng.state(5.0);
        let m = furuta_full::mass_matrix(&[x[0], x[2]]);
        assert_eq!(m[0][1], m[1][0]);
        assert!(m[0][0] > 0.0 && m[0][0] * m[1][1] - m[0][1] * m[1][0] > 0.0);
        // T = qd' M qd / 2 for a kinetic energy quadratic in the velocities.
        let t = 0.5 * (m[0][0] * x[1] * x[1] + 2.0 * m[0][1] * x[1] * x[3] + m[1][1] * x[3] * x[3]);
        assert_close(
            &[furuta_full::kinetic_energy(&x)],
            &[t],
            1e-13,
            "T = qd'Mqd/2",
        );
    }
}

#[test]
fn cartpole_matches_its_textbook_equations() {
    // Written by hand for the cart-pole of cartpole.toml (phi = 0 hanging):
    // (mc + mp) s'' + mp l cos(phi) phi'' - mp l sin(phi) phi'^2 + bc s' = F
    // mp l cos(phi) s'' + (Jp + mp l^2) phi'' + mp g l sin(phi) + bp phi' = w
    let p = cartpole::Params::default();
    let mut rng = Rng(6);
    for _ in 0..100 {
        let x = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-2.0, 2.0),
            rng.uniform(-4.0, 4.0),
            rng.uniform(-8.0, 8.0),
        ];
        let (f, w) = (rng.uniform(-5.0, 5.0), rng.uniform(-0.1, 0.1));
        let (s, c) = x[2].sin_cos();
        let a = [
            [p.mc + p.mp, p.mp * p.l * c],
            [p.mp * p.l * c, p.Jp + p.mp * p.l * p.l],
        ];
        let r = [
            f + p.mp * p.l * s * x[3] * x[3] - p.bc * x[1],
            w - p.mp * p.g * p.l * s - p.bp * x[3],
        ];
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        let sdd = (a[1][1] * r[0] - a[0][1] * r[1]) / det;
        let pdd = (a[0][0] * r[1] - a[1][0] * r[0]) / det;
        assert_close(
            &cartpole::dynamics(&x, &[f], &[w]),
            &[x[1], sdd, x[3], pdd],
            1e-12,
            "cartpole",
        );
    }
}

#[test]
fn parameters_by_name_follow_the_spec_order() {
    let p = furuta_full::Params {
        m2: 0.5,
        J2yy: 7.0,
        ..Default::default()
    };
    let v = p.to_array();
    let at = |name: &str| {
        furuta_full::PARAMETER_NAMES
            .iter()
            .position(|n| *n == name)
            .unwrap()
    };
    assert_eq!(v[at("m2")], 0.5);
    assert_eq!(v[at("J2yy")], 7.0);
    assert_eq!(v[at("g")], 9.81);
    assert_eq!(furuta_full::Params::from_array(v), p);
    let mut w = furuta_simplified::Params::NOMINAL.to_array();
    w[furuta_simplified::PARAMETER_NAMES
        .iter()
        .position(|n| *n == "l2")
        .unwrap()] = 0.2;
    assert_eq!(furuta_simplified::Params::from_array(w).l2, 0.2);
}
