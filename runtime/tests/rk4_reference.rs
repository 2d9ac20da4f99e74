//! The structured RK4 sensitivities (`runtime::rk4_with_sensitivities`: velocity rows copied,
//! zero Jacobian entries skipped, the first stage read off the Jacobian) against the plain
//! propagation written out here (full `J_x S` products at every stage, as the runtime did
//! before), on random states of every generated model, both handles, and a model with no
//! structure at all. Same operations in the same order, so the results must be equal bit for
//! bit (`==`, which also takes `-0.0 == 0.0`).

#![allow(clippy::needless_range_loop)]

mod common;

use common::Rng;
use generated::{Jacobians, Model};
use runtime::{rk4_with_sensitivities, Discretised};

/// The plain propagation: `S_k = J_x S_X + [0, J_u, J_d]` with full products, `S_X = S + c h S_k`.
fn reference<M: Model<NX, NU, ND>, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
) -> Discretised<NX, NU, ND> {
    type S<const NX: usize, const NU: usize, const ND: usize> =
        ([[f64; NX]; NX], [[f64; NU]; NX], [[f64; ND]; NX]);
    fn stage<const NX: usize, const NU: usize, const ND: usize>(
        j: &Jacobians<NX, NU, ND>,
        s: &S<NX, NU, ND>,
    ) -> S<NX, NU, ND> {
        let mut out = ([[0.0; NX]; NX], j.dfdu, j.dfdd);
        for i in 0..NX {
            for l in 0..NX {
                let f = j.dfdx[i][l];
                for c in 0..NX {
                    out.0[i][c] += f * s.0[l][c];
                }
                for c in 0..NU {
                    out.1[i][c] += f * s.1[l][c];
                }
                for c in 0..ND {
                    out.2[i][c] += f * s.2[l][c];
                }
            }
        }
        out
    }
    fn axpy<const NX: usize, const NU: usize, const ND: usize>(
        s: &S<NX, NU, ND>,
        a: f64,
        k: &S<NX, NU, ND>,
    ) -> S<NX, NU, ND> {
        let mut out = *s;
        for i in 0..NX {
            for c in 0..NX {
                out.0[i][c] += a * k.0[i][c];
            }
            for c in 0..NU {
                out.1[i][c] += a * k.1[i][c];
            }
            for c in 0..ND {
                out.2[i][c] += a * k.2[i][c];
            }
        }
        out
    }
    let add = |x: &[f64; NX], c: f64, k: &[f64; NX]| -> [f64; NX] {
        core::array::from_fn(|i| x[i] + c * k[i])
    };
    let h = ts / substeps as f64;
    let mut x = *x;
    let mut s: S<NX, NU, ND> = (
        core::array::from_fn(|i| core::array::from_fn(|j| if i == j { 1.0 } else { 0.0 })),
        [[0.0; NU]; NX],
        [[0.0; ND]; NX],
    );
    for _ in 0..substeps {
        let j1 = model.jacobians(&x, u, d);
        let s1 = stage(&j1, &s);
        let j2 = model.jacobians(&add(&x, 0.5 * h, &j1.xdot), u, d);
        let s2 = stage(&j2, &axpy(&s, 0.5 * h, &s1));
        let j3 = model.jacobians(&add(&x, 0.5 * h, &j2.xdot), u, d);
        let s3 = stage(&j3, &axpy(&s, 0.5 * h, &s2));
        let j4 = model.jacobians(&add(&x, h, &j3.xdot), u, d);
        let s4 = stage(&j4, &axpy(&s, h, &s3));
        for i in 0..NX {
            x[i] += h / 6.0 * (j1.xdot[i] + 2.0 * j2.xdot[i] + 2.0 * j3.xdot[i] + j4.xdot[i]);
        }
        s = axpy(
            &axpy(&axpy(&axpy(&s, h / 6.0, &s1), h / 3.0, &s2), h / 3.0, &s3),
            h / 6.0,
            &s4,
        );
    }
    Discretised {
        x_next: x,
        a: s.0,
        b: s.1,
        bd: s.2,
    }
}

/// A model with no structure: every Jacobian entry depends on the state (no unit rows, no
/// zeros), to exercise the general path.
struct Dense;

impl Model<3, 2, 1> for Dense {
    const NAME: &'static str = "dense";
    const STATE_NAMES: [&'static str; 3] = ["a", "b", "c"];
    const INPUT_NAMES: [&'static str; 2] = ["u0", "u1"];
    const DISTURBANCE_NAMES: [&'static str; 1] = ["d0"];
    const ANGLES: [bool; 3] = [false; 3];
    fn dynamics(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 1]) -> [f64; 3] {
        self.jacobians(x, u, d).xdot
    }
    fn jacobians(&self, x: &[f64; 3], u: &[f64; 2], d: &[f64; 1]) -> Jacobians<3, 2, 1> {
        // xdot_i = sin(x_{i+1}) * x_i + x_{i+2}^2 + (i + 1) u_0 u_1 x_i + d_0 x_{i+1}.
        let mut j = Jacobians {
            xdot: [0.0; 3],
            dfdx: [[0.0; 3]; 3],
            dfdu: [[0.0; 2]; 3],
            dfdd: [[0.0; 1]; 3],
        };
        for i in 0..3 {
            let (a, b, c) = (x[i], x[(i + 1) % 3], x[(i + 2) % 3]);
            let w = (i + 1) as f64;
            j.xdot[i] = b.sin() * a + c * c + w * u[0] * u[1] * a + d[0] * b;
            j.dfdx[i][i] = b.sin() + w * u[0] * u[1];
            j.dfdx[i][(i + 1) % 3] = b.cos() * a + d[0];
            j.dfdx[i][(i + 2) % 3] = 2.0 * c;
            j.dfdu[i] = [w * u[1] * a, w * u[0] * a];
            j.dfdd[i] = [b];
        }
        j
    }
    fn energy(&self, _x: &[f64; 3]) -> f64 {
        0.0
    }
}

fn assert_same<const NX: usize, const NU: usize, const ND: usize>(
    what: &str,
    ours: &Discretised<NX, NU, ND>,
    plain: &Discretised<NX, NU, ND>,
) {
    assert_eq!(ours.x_next, plain.x_next, "{what}: x+");
    assert_eq!(ours.a, plain.a, "{what}: A");
    assert_eq!(ours.b, plain.b, "{what}: B");
    assert_eq!(ours.bd, plain.bd, "{what}: Bd");
}

fn check_model<M: Model<4, 1, 1>>(name: &str, m: &M, rng: &mut Rng, force: f64) {
    for substeps in 1..=4 {
        for _ in 0..50 {
            let x = rng.state(10.0);
            let u = [rng.uniform(-force, force)];
            let d = [rng.uniform(-0.05 * force, 0.05 * force)];
            let ts = rng.uniform(0.01, 0.1);
            let ours = rk4_with_sensitivities(m, &x, &u, &d, ts, substeps);
            let plain = reference(m, &x, &u, &d, ts, substeps);
            assert_same(
                &format!("{name}, {substeps} substeps, x = {x:?}"),
                &ours,
                &plain,
            );
        }
    }
}

#[test]
fn same_as_the_plain_propagation_on_the_generated_models() {
    let mut rng = Rng(0x5EED_0011);
    check_model(
        "furuta_simplified::Nominal",
        &generated::furuta_simplified::Nominal,
        &mut rng,
        0.35,
    );
    check_model(
        "furuta_simplified::Params",
        &generated::furuta_simplified::Params::NOMINAL,
        &mut rng,
        0.35,
    );
    check_model(
        "furuta_full::Nominal",
        &generated::furuta_full::Nominal,
        &mut rng,
        0.35,
    );
    check_model(
        "furuta_full::Params",
        &generated::furuta_full::Params::NOMINAL,
        &mut rng,
        0.35,
    );
    check_model(
        "cartpole::Nominal",
        &generated::cartpole::Nominal,
        &mut rng,
        10.0,
    );
    check_model(
        "cartpole::Params",
        &generated::cartpole::Params::NOMINAL,
        &mut rng,
        10.0,
    );
}

#[test]
fn same_as_the_plain_propagation_without_structure() {
    let mut rng = Rng(0x5EED_0012);
    check_model(
        "linear (upright)",
        &common::LinearModel::upright(),
        &mut rng,
        0.35,
    );
    for substeps in 1..=4 {
        for _ in 0..50 {
            let x = [
                rng.uniform(-2.0, 2.0),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-2.0, 2.0),
            ];
            let u = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
            let d = [rng.uniform(-0.5, 0.5)];
            let ours = rk4_with_sensitivities(&Dense, &x, &u, &d, 0.05, substeps);
            let plain = reference(&Dense, &x, &u, &d, 0.05, substeps);
            assert_same(
                &format!("dense, {substeps} substeps, x = {x:?}"),
                &ours,
                &plain,
            );
        }
    }
}

/// The generator's `DFDX_CONSTANTS` (what the integrator relies on) hold at random points, and
/// they do describe the mechanical structure: the position rows are unit vectors.
#[test]
fn the_generated_dfdx_constants_hold() {
    fn check<M: Model<4, 1, 1>>(name: &str, m: &M, rng: &mut Rng) {
        let c = M::DFDX_CONSTANTS;
        for row in [0, 2] {
            for l in 0..4 {
                let unit = if l == row + 1 { 1.0 } else { 0.0 };
                assert_eq!(c[row][l], Some(unit), "{name}: dfdx[{row}][{l}]");
            }
        }
        for _ in 0..200 {
            let x = rng.state(10.0);
            let j = m.jacobians(&x, &[rng.uniform(-1.0, 1.0)], &[rng.uniform(-0.1, 0.1)]);
            for i in 0..4 {
                for l in 0..4 {
                    if let Some(v) = c[i][l] {
                        assert_eq!(j.dfdx[i][l], v, "{name}: dfdx[{i}][{l}] at {x:?}");
                    }
                }
            }
        }
    }
    let mut rng = Rng(0x5EED_0013);
    check(
        "furuta_simplified::Nominal",
        &generated::furuta_simplified::Nominal,
        &mut rng,
    );
    check(
        "furuta_simplified::Params",
        &generated::furuta_simplified::Params::NOMINAL,
        &mut rng,
    );
    check(
        "furuta_full::Nominal",
        &generated::furuta_full::Nominal,
        &mut rng,
    );
    check(
        "furuta_full::Params",
        &generated::furuta_full::Params::NOMINAL,
        &mut rng,
    );
    check("cartpole::Nominal", &generated::cartpole::Nominal, &mut rng);
    check(
        "cartpole::Params",
        &generated::cartpole::Params::NOMINAL,
        &mut rng,
    );
}
