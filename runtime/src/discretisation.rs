//! Explicit RK4 over one sampling interval, with exact sensitivities.
//!
//! One interval of length `ts` is split into `substeps` classical RK4 steps of length
//! `h = ts / substeps`. Alongside the state, the map's Jacobians
//! `A = dx+/dx`, `B = dx+/du` and `Bd = dx+/dd` are propagated through every stage with the
//! model's continuous-time Jacobians (the "internal numerical differentiation" of the RK4
//! scheme): for a stage point `X = x + c h k` with sensitivity `S_X = S + c h S_k`,
//! `S_k' = (df/dx)(X) S_X + [0, df/du, df/dd](X)`. The result is the exact derivative of the
//! discrete map (up to round-off), never a finite-difference approximation.
//!
//! The products `J_x S_X` use the model's [`Model::DFDX_CONSTANTS`]: for the generated
//! mechanical models the position rows of `J_x` are unit vectors and cyclic coordinates give
//! zero columns, so those rows are additions and the zeros are skipped; the first stage of the
//! first substep (`S = I`) needs no product at all. The operations that remain run in the
//! order of the plain propagation, so the results are the same bit for bit
//! (`runtime/tests/rk4_reference.rs` keeps the plain version as the reference).

use generated::Model;

/// The discrete map over one interval and its sensitivities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Discretised<const NX: usize, const NU: usize, const ND: usize> {
    /// `x+ = Phi(x, u, d)`.
    pub x_next: [f64; NX],
    /// `A = dx+/dx`, row-major: `a[i][j] = d x+_i / d x_j`.
    pub a: [[f64; NX]; NX],
    /// `B = dx+/du`.
    pub b: [[f64; NU]; NX],
    /// `Bd = dx+/dd`.
    pub bd: [[f64; ND]; NX],
}

/// `k = J_x s + b` for `W` sensitivity columns side by side at one stage (`s[i][w]`: row `i`
/// of column `w`), `b(i, w)` the columns' entries of `[0, J_u, J_d]`.
///
/// `constants` is the model's [`Model::DFDX_CONSTANTS`]: an entry of `J_x` known to be `0`
/// everywhere (a cyclic coordinate, a decoupled rate) is skipped, one known to be `1` (the
/// position rows `xdot_i = x_{i+1}` of a mechanical state `[q_0, q_0_dot, ...]`) adds without a
/// multiply, the others multiply. The pattern is a constant of the model type, so after
/// inlining the choice costs nothing. The sum runs in the order of the plain product, so the
/// result is the plain product's bit for bit (up to the sign of a zero) for finite `s`.
#[inline(always)]
fn stage_columns<const NX: usize, const W: usize>(
    dfdx: &[[f64; NX]; NX],
    constants: &[[Option<f64>; NX]; NX],
    b: impl Fn(usize, usize) -> f64,
    s: &[[f64; W]; NX],
) -> [[f64; W]; NX] {
    let mut k = [[0.0; W]; NX];
    for i in 0..NX {
        let mut v: [f64; W] = core::array::from_fn(|w| b(i, w));
        for l in 0..NX {
            match constants[i][l] {
                Some(0.0) => {}
                Some(1.0) => {
                    for w in 0..W {
                        v[w] += s[l][w];
                    }
                }
                _ => {
                    let f = dfdx[i][l];
                    for w in 0..W {
                        v[w] += f * s[l][w];
                    }
                }
            }
        }
        k[i] = v;
    }
    k
}

/// `s + c k` on `W` columns side by side.
#[inline(always)]
fn add_scaled_columns<const NX: usize, const W: usize>(
    s: &[[f64; W]; NX],
    c: f64,
    k: &[[f64; W]; NX],
) -> [[f64; W]; NX] {
    core::array::from_fn(|i| core::array::from_fn(|w| s[i][w] + c * k[i][w]))
}

/// One RK4 substep of `W` sensitivity columns side by side (columns of `[A, B, Bd]`), given
/// the four stage Jacobians: `k_n = J_n s_n + b_n` with `s_1 = s`, `s_2 = s + h/2 k_1`,
/// `s_3 = s + h/2 k_2`, `s_4 = s + h k_3`, then `s + h/6 k_1 + h/3 k_2 + h/3 k_3 + h/6 k_4`
/// (summed in that order). `k1`, when given, is `k_1` already known (the first substep, where
/// the columns are those of `[I, 0, 0]`).
#[inline(always)]
fn substep_columns<const NX: usize, const NU: usize, const ND: usize, const W: usize>(
    jac: &[generated::Jacobians<NX, NU, ND>; 4],
    constants: &[[Option<f64>; NX]; NX],
    b: impl Fn(&generated::Jacobians<NX, NU, ND>, usize, usize) -> f64,
    h: f64,
    s: &mut [[f64; W]; NX],
    k1: Option<[[f64; W]; NX]>,
) {
    let k1 =
        k1.unwrap_or_else(|| stage_columns(&jac[0].dfdx, constants, |i, w| b(&jac[0], i, w), s));
    let s2 = add_scaled_columns(s, 0.5 * h, &k1);
    let k2 = stage_columns(&jac[1].dfdx, constants, |i, w| b(&jac[1], i, w), &s2);
    let s3 = add_scaled_columns(s, 0.5 * h, &k2);
    let k3 = stage_columns(&jac[2].dfdx, constants, |i, w| b(&jac[2], i, w), &s3);
    let s4 = add_scaled_columns(s, h, &k3);
    let k4 = stage_columns(&jac[3].dfdx, constants, |i, w| b(&jac[3], i, w), &s4);
    for i in 0..NX {
        for w in 0..W {
            s[i][w] = s[i][w]
                + h / 6.0 * k1[i][w]
                + h / 3.0 * k2[i][w]
                + h / 3.0 * k3[i][w]
                + h / 6.0 * k4[i][w];
        }
    }
}

/// One RK4 substep of the columns of `m` (`B` or `Bd`) one by one, `block` the matching block
/// of the Jacobian (`J_u` or `J_d`); `first`: the first substep, where `m` is zero.
#[inline(always)]
fn substep_single_columns<const NX: usize, const NU: usize, const ND: usize, const N: usize>(
    jac: &[generated::Jacobians<NX, NU, ND>; 4],
    constants: &[[Option<f64>; NX]; NX],
    h: f64,
    first: bool,
    m: &mut [[f64; N]; NX],
    block: impl Fn(&generated::Jacobians<NX, NU, ND>) -> &[[f64; N]; NX],
) {
    for c in 0..N {
        let mut col: [[f64; 1]; NX] = core::array::from_fn(|i| [m[i][c]]);
        let k1 = first.then(|| core::array::from_fn(|i| [block(&jac[0])[i][c]]));
        substep_columns(jac, constants, |j, i, _| block(j)[i][c], h, &mut col, k1);
        for i in 0..NX {
            m[i][c] = col[i][0];
        }
    }
}

#[inline]
fn add_scaled<const N: usize>(x: &[f64; N], c: f64, k: &[f64; N]) -> [f64; N] {
    let mut out = *x;
    for i in 0..N {
        out[i] += c * k[i];
    }
    out
}

/// `x+` after `substeps` RK4 steps over `ts` (no sensitivities): the plant-side integrator.
///
/// # Panics
/// If `substeps == 0` (programmer misuse; [`crate::OcpDefinition::validate`] rejects it).
pub fn rk4<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
) -> [f64; NX]
where
    M: Model<NX, NU, ND> + ?Sized,
{
    assert!(substeps > 0, "rk4: substeps must be at least 1");
    let h = ts / substeps as f64;
    let mut x = *x;
    for _ in 0..substeps {
        let k1 = model.dynamics(&x, u, d);
        let k2 = model.dynamics(&add_scaled(&x, 0.5 * h, &k1), u, d);
        let k3 = model.dynamics(&add_scaled(&x, 0.5 * h, &k2), u, d);
        let k4 = model.dynamics(&add_scaled(&x, h, &k3), u, d);
        for i in 0..NX {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
    x
}

/// `x+` after `substeps` RK4 steps over `ts`, with `A = dx+/dx`, `B = dx+/du`, `Bd = dx+/dd`
/// propagated exactly through the stages with the model's Jacobians.
///
/// # Panics
/// If `substeps == 0` (programmer misuse; [`crate::OcpDefinition::validate`] rejects it).
pub fn rk4_with_sensitivities<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
) -> Discretised<NX, NU, ND>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    assert!(
        substeps > 0,
        "rk4_with_sensitivities: substeps must be at least 1"
    );
    let h = ts / substeps as f64;
    let mut x = *x;
    // The sensitivities column by column: the columns of `[A, B, Bd]` are independent once
    // the stage Jacobians are known, so they go through the four stages in registers, the
    // columns of `A` two by two (`a[i][2p..2p + 2]`, one SSE2 register per row), those of `B`
    // and `Bd` together when there is one of each, else one by one.
    let mut a = [[0.0; NX]; NX];
    for (i, row) in a.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let mut bu = [[0.0; NU]; NX];
    let mut bd = [[0.0; ND]; NX];
    let constants = &M::DFDX_CONSTANTS;
    for step in 0..substeps {
        // The state through the stages (the stage points do not depend on the sensitivities).
        let j1 = model.jacobians(&x, u, d);
        debug_assert!(
            (0..NX).all(|i| (0..NX).all(|l| constants[i][l].is_none_or(|c| c == j1.dfdx[i][l]))),
            "the model's DFDX_CONSTANTS disagree with its jacobians"
        );
        let j2 = model.jacobians(&add_scaled(&x, 0.5 * h, &j1.xdot), u, d);
        let j3 = model.jacobians(&add_scaled(&x, 0.5 * h, &j2.xdot), u, d);
        let j4 = model.jacobians(&add_scaled(&x, h, &j3.xdot), u, d);
        for i in 0..NX {
            x[i] += h / 6.0 * (j1.xdot[i] + 2.0 * j2.xdot[i] + 2.0 * j3.xdot[i] + j4.xdot[i]);
        }
        let jac = [j1, j2, j3, j4];
        // In the first substep the columns are those of `[I, 0, 0]`, whose first stage
        // derivative is the column of `[J_x, J_u, J_d]` itself.
        let first = step == 0;
        for p in 0..NX / 2 {
            let mut cols: [[f64; 2]; NX] = core::array::from_fn(|i| [a[i][2 * p], a[i][2 * p + 1]]);
            let k1 = first.then(|| {
                core::array::from_fn(|i| [jac[0].dfdx[i][2 * p], jac[0].dfdx[i][2 * p + 1]])
            });
            substep_columns(&jac, constants, |_, _, _| 0.0, h, &mut cols, k1);
            for i in 0..NX {
                [a[i][2 * p], a[i][2 * p + 1]] = cols[i];
            }
        }
        if NX % 2 == 1 {
            let c = NX - 1;
            let mut col: [[f64; 1]; NX] = core::array::from_fn(|i| [a[i][c]]);
            let k1 = first.then(|| core::array::from_fn(|i| [jac[0].dfdx[i][c]]));
            substep_columns(&jac, constants, |_, _, _| 0.0, h, &mut col, k1);
            for i in 0..NX {
                a[i][c] = col[i][0];
            }
        }
        if NU == 1 && ND == 1 {
            // One input and one disturbance (the Furuta models, the cart-pole): B and Bd side
            // by side.
            let mut cols: [[f64; 2]; NX] = core::array::from_fn(|i| [bu[i][0], bd[i][0]]);
            let k1 =
                first.then(|| core::array::from_fn(|i| [jac[0].dfdu[i][0], jac[0].dfdd[i][0]]));
            let b = |j: &generated::Jacobians<NX, NU, ND>, i: usize, w: usize| {
                if w == 0 {
                    j.dfdu[i][0]
                } else {
                    j.dfdd[i][0]
                }
            };
            substep_columns(&jac, constants, b, h, &mut cols, k1);
            for i in 0..NX {
                [bu[i][0], bd[i][0]] = cols[i];
            }
        } else {
            substep_single_columns(&jac, constants, h, first, &mut bu, |j| &j.dfdu);
            substep_single_columns(&jac, constants, h, first, &mut bd, |j| &j.dfdd);
        }
    }
    Discretised {
        x_next: x,
        a,
        b: bu,
        bd,
    }
}
