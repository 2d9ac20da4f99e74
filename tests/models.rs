//! The generated Furuta models against independent references: the hand-solved closed form of
//! the corrected eq. 18, the full-to-simplified reduction, energy conservation, and central
//! finite differences for every Jacobian; the outputs (energy, tip position, power) against the
//! kinematics of eq. 1-13 written here, differentiated by forward-mode AD, and against
//! Richardson-extrapolated central differences.

mod common;

use common::{Rng, Simplified};
use generated::{cartpole, furuta_full, furuta_simplified, Model, Outputs};
use num_dual::{DualNum, DualSVec64};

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

// ---- Outputs ---------------------------------------------------------------------------

/// Dual numbers over `z = (x, u)`: values and exact derivatives of the closed forms below.
type D = DualSVec64<5>;

/// A Furuta pendulum's parameters as the kinematics need them (diagonal inertia tensors about
/// each arm's centre of mass, in the arm's own frame, x along the arm).
#[derive(Clone, Copy, Debug)]
struct Arms {
    m1: f64,
    big_l1: f64,
    l1: f64,
    j1: [f64; 3],
    m2: f64,
    big_l2: f64,
    l2: f64,
    j2: [f64; 3],
    g: f64,
}

impl Arms {
    fn full(p: &furuta_full::Params) -> Arms {
        Arms {
            m1: p.m1,
            big_l1: p.L1,
            l1: p.l1,
            // ERRATA: axial inertias of solid rods of thickness d, m d^2 / 8.
            j1: [p.m1 * p.d1 * p.d1 / 8.0, p.J1yy, p.J1zz],
            m2: p.m2,
            big_l2: p.L2,
            l2: p.l2,
            j2: [p.m2 * p.d2 * p.d2 / 8.0, p.J2yy, p.J2zz],
            g: p.g,
        }
    }

    /// Section 2.4: J1 = diag(0, J1, J1), J2 = diag(0, J2, J2); the pendulum is a uniform rod,
    /// so its length is twice the distance to its centre of mass.
    fn simplified(p: &furuta_simplified::Params) -> Arms {
        Arms {
            m1: p.m1,
            big_l1: p.L1,
            l1: p.l1,
            j1: [0.0, p.J1, p.J1],
            m2: p.m2,
            big_l2: 2.0 * p.l2,
            l2: p.l2,
            j2: [0.0, p.J2, p.J2],
            g: p.g,
        }
    }

    /// Base-frame position (z up, zero at the pivot's height) of the point at distance `r`
    /// along arm 2: `R1' ([L1, 0, 0] + R2' [r, 0, 0])` with eq. 1 and 2.
    fn point_on_arm2(&self, th0: D, th1: D, r: f64) -> [D; 3] {
        let zero = th0 * 0.0;
        let one = zero + 1.0;
        let (s0, c0, s1, c1) = (th0.sin(), th0.cos(), th1.sin(), th1.cos());
        let r1 = [[c0, s0, zero], [-s0, c0, zero], [zero, zero, one]];
        let r2 = [[zero, s1, -c1], [zero, c1, s1], [one, zero, zero]];
        let transpose_times = |m: &[[D; 3]; 3], v: [D; 3]| -> [D; 3] {
            std::array::from_fn(|i| m[0][i] * v[0] + m[1][i] * v[1] + m[2][i] * v[2])
        };
        let in_arm1 = transpose_times(&r2, [one * r, zero, zero]);
        let in_arm1 = [in_arm1[0] + self.big_l1, in_arm1[1], in_arm1[2]];
        transpose_times(&r1, in_arm1)
    }

    /// Total energy from eq. 5-13 (corrected per ERRATA.md): the centre-of-mass velocities and
    /// angular velocities in each arm's frame, `T = sum 1/2 m |v_c|^2 + 1/2 w' J w`, and the
    /// potential energy of the pendulum's centre of mass, zero hanging.
    fn energy(&self, z: [D; 5]) -> D {
        let [th0, th0d, th1, th1d, _] = z;
        let (s, c) = (th1.sin(), th1.cos());
        let zero = th0 * 0.0;
        let v1c = [zero, th0d * self.l1, zero];
        let w1 = [zero, zero, th0d];
        let v2c = [
            th0d * s * self.big_l1,
            th0d * c * self.big_l1 + th1d * self.l2,
            -(th0d * s * self.l2),
        ];
        let w2 = [-(c * th0d), s * th0d, th1d];
        let sq =
            |v: &[D; 3], w: [f64; 3]| v[0] * v[0] * w[0] + v[1] * v[1] * w[1] + v[2] * v[2] * w[2];
        let t = sq(&v1c, [self.m1; 3]) * 0.5
            + sq(&w1, self.j1) * 0.5
            + sq(&v2c, [self.m2; 3]) * 0.5
            + sq(&w2, self.j2) * 0.5;
        let height = self.point_on_arm2(th0, th1, self.l2)[2];
        t + (height + self.l2) * (self.m2 * self.g)
    }

    /// The spec's outputs in order: energy, tip x, y, height, motor power, the pendulum's own
    /// energy (the total energy with the arm at rest: T and V of the pendulum about its pivot)
    /// and the pump phase `-theta1_dot cos(theta1)`.
    fn outputs(&self, z: [D; 5]) -> [D; NO] {
        let tip = self.point_on_arm2(z[0], z[2], self.big_l2);
        let arm_at_rest = [z[0], z[0] * 0.0, z[2], z[3], z[4]];
        [
            self.energy(z),
            tip[0],
            tip[1],
            tip[2],
            z[4] * z[1],
            self.energy(arm_at_rest),
            -(z[3] * z[2].cos()),
        ]
    }
}

/// The cart-pole's outputs written from its kinematics: the pole's centre of mass at
/// `(s + l sin(phi), -l cos(phi))`.
fn cartpole_outputs(p: &cartpole::Params, z: [D; 5]) -> [D; NO] {
    let [s, sd, phi, phid, force] = z;
    let (sp, cp) = (phi.sin(), phi.cos());
    let (x, h) = (s + sp * p.l, -(cp * p.l));
    let (vx, vy) = (sd + cp * phid * p.l, sp * phid * p.l);
    let energy = sd * sd * (0.5 * p.mc)
        + (vx * vx + vy * vy) * (0.5 * p.mp)
        + phid * phid * (0.5 * p.Jp)
        + (h + p.l) * (p.mp * p.g);
    [
        energy,
        x,
        h,
        force * sd,
        zero_pad(s),
        zero_pad(s),
        zero_pad(s),
    ]
}

/// Number of output slots of the closed forms (the Furuta specs' seven).
const NO: usize = 7;

/// Pads a 4-output model to the `NO` slots of the closed-form signature.
fn zero_pad(any: D) -> D {
    any * 0.0
}

/// Values and Jacobian (rows: outputs, columns: `x` then `u`) of a closed form.
fn closed_form(f: impl Fn([D; 5]) -> [D; NO], z: [f64; 5]) -> ([f64; NO], [[f64; 5]; NO]) {
    let (v, j) = num_dual::jacobian(
        |x: nalgebra::SVector<D, 5>| nalgebra::SVector::<D, NO>::from(f(x.into())),
        &nalgebra::SVector::<f64, 5>::from(z),
    );
    (
        std::array::from_fn(|i| v[i]),
        std::array::from_fn(|i| std::array::from_fn(|k| j[(i, k)])),
    )
}

/// Central differences with two Richardson steps on `D(h), D(h/2), D(h/4)`: error O(h^6), so
/// the comparison can be as tight as the closed form's.
fn richardson_columns<const N: usize>(
    at: [f64; N],
    f: impl Fn([f64; N]) -> Vec<f64>,
) -> Vec<Vec<f64>> {
    let central = |j: usize, h: f64| -> Vec<f64> {
        let (mut p, mut m) = (at, at);
        p[j] += h;
        m[j] -= h;
        f(p).iter()
            .zip(f(m))
            .map(|(a, b)| (a - b) / (2.0 * h))
            .collect()
    };
    let step = |fine: &[f64], coarse: &[f64], k: f64| -> Vec<f64> {
        fine.iter()
            .zip(coarse)
            .map(|(f, c)| (k * f - c) / (k - 1.0))
            .collect()
    };
    (0..N)
        .map(|j| {
            let h = 1e-2 * at[j].abs().max(1.0);
            let (d1, d2, d4) = (central(j, h), central(j, h / 2.0), central(j, h / 4.0));
            let (r1, r2) = (step(&d2, &d1, 4.0), step(&d4, &d2, 4.0));
            step(&r2, &r1, 16.0)
        })
        .collect()
}

/// One model's outputs at `points` random points: `outputs` against `outputs_jacobians`, both
/// against the closed form and its AD Jacobian (1e-10), and the Jacobians against
/// Richardson-extrapolated central differences of `outputs`.
fn check_outputs<const NY: usize, M: Outputs<4, 1, NY>>(
    name: &str,
    model: &M,
    closed: impl Fn([D; 5]) -> [D; NO],
    rng: &mut Rng,
    state: impl Fn(&mut Rng) -> [f64; 4],
    points: usize,
) {
    for _ in 0..points {
        let x = state(rng);
        let u = [rng.uniform(-0.5, 0.5)];
        let y = model.outputs(&x, &u);
        let j = model.output_jacobians(&x, &u);
        assert_close(&j.y, &y, 1e-14, &format!("{name}: y of output_jacobians()"));
        let (want, want_jac) = closed_form(&closed, [x[0], x[1], x[2], x[3], u[0]]);
        for k in 0..NY {
            let what = format!("{name} output {} at {x:?}, u = {u:?}", M::NAMES[k]);
            assert_close(&[y[k]], &[want[k]], 1e-10, &what);
            let mut row = j.dydx[k].to_vec();
            row.push(j.dydu[k][0]);
            // Judged against the row's size and the output's own scale (a row of zeros, e.g.
            // the height's dependence on the rates, must come out as zeros).
            let scale = inf_norm(&want_jac[k]).max(1e-3 * want[k].abs()).max(1e-12);
            let err = inf_norm(
                &row.iter()
                    .zip(&want_jac[k])
                    .map(|(a, b)| a - b)
                    .collect::<Vec<_>>(),
            );
            assert!(
                err <= 1e-10 * scale,
                "{what}: d/d(x,u) {row:?} vs {:?}",
                want_jac[k]
            );
        }
        let cols = richardson_columns(x, |x| model.outputs(&x, &u).to_vec());
        let ucol = richardson_columns(u, |u| model.outputs(&x, &u).to_vec());
        for k in 0..NY {
            let mut fd: Vec<f64> = cols.iter().map(|c| c[k]).collect();
            fd.push(ucol[0][k]);
            let mut row = j.dydx[k].to_vec();
            row.push(j.dydu[k][0]);
            let scale = inf_norm(&row).max(1e-3 * y[k].abs()).max(1e-9);
            let err = inf_norm(&row.iter().zip(&fd).map(|(a, b)| a - b).collect::<Vec<_>>());
            assert!(
                err <= 1e-10 * scale,
                "{name} d{}/d(x,u) at {x:?}: {row:?} vs central differences {fd:?}",
                M::NAMES[k]
            );
        }
    }
}

#[test]
fn outputs_match_the_kinematics_and_central_differences() {
    assert_eq!(
        furuta_full::OUTPUT_NAMES,
        [
            "energy",
            "tip_x",
            "tip_y",
            "tip_height",
            "motor_power",
            "pendulum_energy",
            "pump_phase"
        ]
    );
    assert_eq!(furuta_simplified::OUTPUT_NAMES, furuta_full::OUTPUT_NAMES);
    assert_eq!(
        cartpole::OUTPUT_NAMES,
        ["energy", "pole_x", "pole_height", "power"]
    );
    assert_eq!(furuta_full::Nominal::output_index("tip_height"), Some(3));
    assert_eq!(furuta_full::Nominal::output_index("nothing"), None);

    let mut rng = Rng(30);
    let furuta_state = |r: &mut Rng| r.state(8.0);
    let full = furuta_full::Params::default();
    check_outputs(
        "full",
        &furuta_full::Nominal,
        |z| Arms::full(&full).outputs(z),
        &mut rng,
        furuta_state,
        150,
    );
    let simplified = furuta_simplified::Params::default();
    check_outputs(
        "simplified",
        &furuta_simplified::Nominal,
        |z| Arms::simplified(&simplified).outputs(z),
        &mut rng,
        furuta_state,
        150,
    );
    // Parameters given at run time (the `Params` methods), drawn at random.
    for _ in 0..30 {
        let p = furuta_full::Params {
            m1: rng.uniform(0.01, 0.2),
            L1: rng.uniform(0.1, 0.4),
            l1: rng.uniform(0.05, 0.2),
            d1: rng.uniform(0.0, 0.02),
            J1yy: rng.uniform(1e-5, 1e-3),
            J1zz: rng.uniform(1e-5, 1e-3),
            m2: rng.uniform(0.01, 0.1),
            L2: rng.uniform(0.1, 0.4),
            l2: rng.uniform(0.05, 0.2),
            d2: rng.uniform(0.0, 0.02),
            J2yy: rng.uniform(1e-5, 1e-3),
            J2zz: rng.uniform(1e-5, 1e-3),
            g: rng.uniform(9.0, 10.0),
            ..Default::default()
        };
        check_outputs(
            "full params",
            &p,
            |z| Arms::full(&p).outputs(z),
            &mut rng,
            furuta_state,
            5,
        );
        let q = furuta_simplified::Params {
            m1: rng.uniform(0.01, 0.2),
            L1: rng.uniform(0.1, 0.4),
            l1: rng.uniform(0.05, 0.2),
            J1: rng.uniform(1e-5, 1e-3),
            m2: rng.uniform(0.01, 0.1),
            l2: rng.uniform(0.05, 0.2),
            J2: rng.uniform(1e-5, 1e-3),
            g: rng.uniform(9.0, 10.0),
            ..Default::default()
        };
        check_outputs(
            "simplified params",
            &q,
            |z| Arms::simplified(&q).outputs(z),
            &mut rng,
            furuta_state,
            5,
        );
    }
    let cp = cartpole::Params::default();
    check_outputs(
        "cartpole",
        &cartpole::Nominal,
        |z| cartpole_outputs(&cp, z),
        &mut rng,
        |r| {
            [
                r.uniform(-1.0, 1.0),
                r.uniform(-2.0, 2.0),
                r.uniform(-4.0, 4.0),
                r.uniform(-8.0, 8.0),
            ]
        },
        150,
    );
}

#[test]
fn energy_output_is_the_energy_and_the_tip_moves_as_eq_8_says() {
    let mut rng = Rng(31);
    let p = furuta_full::Params::default();
    let arms = Arms::full(&p);
    for _ in 0..200 {
        let x = rng.state(8.0);
        // Output 0 is the model's own energy function, exactly the same expression.
        let y = furuta_full::outputs(&x, &[0.0]);
        assert_close(&[y[0]], &[furuta_full::energy(&x)], 1e-15, "y[0] = energy");
        assert_close(
            &[p.outputs(&x, &[0.0])[0]],
            &[p.energy(&x)],
            1e-15,
            "Params y[0]",
        );
        // The velocity of the point of arm 2 at r = l2, by AD of the position along the motion
        // (d/dt = sum_i dq_i/dt d/dq_i), has eq. 8's magnitude: the kinematics of the tip are
        // those of the kinetic energy.
        let z = [x[0], x[1], x[2], x[3], 0.0];
        let (_, jac) = closed_form(
            |z| {
                let p = arms.point_on_arm2(z[0], z[2], arms.l2);
                let o = z[0] * 0.0;
                [p[0], p[1], p[2], o, o, o, o]
            },
            z,
        );
        let v: Vec<f64> = (0..3)
            .map(|i| jac[i][0] * x[1] + jac[i][2] * x[3])
            .collect();
        let (s, c) = x[2].sin_cos();
        let v2c = [
            x[1] * p.L1 * s,
            x[1] * p.L1 * c + x[3] * p.l2,
            -x[1] * p.l2 * s,
        ];
        let norm2 = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>();
        assert_close(&[norm2(&v)], &[norm2(&v2c)], 1e-12, "|v_2c|^2 (eq. 8)");
    }
    // Upright and hanging, the tip is at +-L2 above the pivot, over the end of arm 1.
    let up = furuta_full::outputs(&[0.0, 0.0, std::f64::consts::PI, 0.0], &[0.0]);
    assert!((up[3] - p.L2).abs() < 1e-15 && (up[1] - p.L1).abs() < 1e-15 && up[2].abs() < 1e-15);
    let down = furuta_full::outputs(&[0.0, 0.0, 0.0, 0.0], &[0.0]);
    assert!((down[3] + p.L2).abs() < 1e-15 && down[0] == 0.0);
}
