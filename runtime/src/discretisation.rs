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

/// Sensitivity of a stage point with respect to the interval's `(x, u, d)`.
#[derive(Clone, Copy)]
struct Sens<const NX: usize, const NU: usize, const ND: usize> {
    x: [[f64; NX]; NX],
    u: [[f64; NU]; NX],
    d: [[f64; ND]; NX],
}

impl<const NX: usize, const NU: usize, const ND: usize> Sens<NX, NU, ND> {
    fn identity() -> Self {
        let mut x = [[0.0; NX]; NX];
        for (i, row) in x.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        Sens {
            x,
            u: [[0.0; NU]; NX],
            d: [[0.0; ND]; NX],
        }
    }

    /// `self + c * k`.
    #[inline(always)]
    fn axpy(&self, c: f64, k: &Self) -> Self {
        let mut out = *self;
        for i in 0..NX {
            for j in 0..NX {
                out.x[i][j] += c * k.x[i][j];
            }
            for j in 0..NU {
                out.u[i][j] += c * k.u[i][j];
            }
            for j in 0..ND {
                out.d[i][j] += c * k.d[i][j];
            }
        }
        out
    }

    /// The first stage's derivative sensitivity when `S` is the identity (the first substep):
    /// `J_x I + [0, J_u, J_d] = [J_x, J_u, J_d]`, no product needed.
    #[inline(always)]
    fn stage_at_identity(jac: &generated::Jacobians<NX, NU, ND>) -> Self {
        Sens {
            x: jac.dfdx,
            u: jac.dfdu,
            d: jac.dfdd,
        }
    }

    /// Stage derivative sensitivity: `J_x S + [0, J_u, J_d]`.
    ///
    /// `constants` is the model's [`Model::DFDX_CONSTANTS`]: an entry of `J_x` known to be
    /// `0` everywhere (a cyclic coordinate, a decoupled rate) is skipped, one known to be `1`
    /// (the position rows `xdot_i = x_{i+1}` of a mechanical state `[q_0, q_0_dot, ...]`) adds
    /// the row of `S` without a multiply, the others multiply. The pattern is a constant of the
    /// model type, so after inlining the choice costs nothing. The sums run in the order of the
    /// plain product, so the result is the plain product's bit for bit (up to the sign of a
    /// zero) for finite `S`.
    #[inline(always)]
    fn stage(
        jac: &generated::Jacobians<NX, NU, ND>,
        constants: &[[Option<f64>; NX]; NX],
        s: &Self,
    ) -> Self {
        debug_assert!(
            (0..NX).all(|i| (0..NX).all(|l| constants[i][l].is_none_or(|c| c == jac.dfdx[i][l]))),
            "the model's DFDX_CONSTANTS disagree with its jacobians"
        );
        let mut out = Sens {
            x: [[0.0; NX]; NX],
            u: jac.dfdu,
            d: jac.dfdd,
        };
        for i in 0..NX {
            for l in 0..NX {
                match constants[i][l] {
                    Some(0.0) => {}
                    Some(1.0) => {
                        for j in 0..NX {
                            out.x[i][j] += s.x[l][j];
                        }
                        for j in 0..NU {
                            out.u[i][j] += s.u[l][j];
                        }
                        for j in 0..ND {
                            out.d[i][j] += s.d[l][j];
                        }
                    }
                    _ => {
                        let f = jac.dfdx[i][l];
                        for j in 0..NX {
                            out.x[i][j] += f * s.x[l][j];
                        }
                        for j in 0..NU {
                            out.u[i][j] += f * s.u[l][j];
                        }
                        for j in 0..ND {
                            out.d[i][j] += f * s.d[l][j];
                        }
                    }
                }
            }
        }
        out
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
    let mut s = Sens::<NX, NU, ND>::identity();
    for step in 0..substeps {
        let j1 = model.jacobians(&x, u, d);
        let s1 = if step == 0 {
            Sens::stage_at_identity(&j1)
        } else {
            Sens::stage(&j1, &M::DFDX_CONSTANTS, &s)
        };
        let x2 = add_scaled(&x, 0.5 * h, &j1.xdot);
        let sx2 = s.axpy(0.5 * h, &s1);
        let j2 = model.jacobians(&x2, u, d);
        let s2 = Sens::stage(&j2, &M::DFDX_CONSTANTS, &sx2);
        let x3 = add_scaled(&x, 0.5 * h, &j2.xdot);
        let sx3 = s.axpy(0.5 * h, &s2);
        let j3 = model.jacobians(&x3, u, d);
        let s3 = Sens::stage(&j3, &M::DFDX_CONSTANTS, &sx3);
        let x4 = add_scaled(&x, h, &j3.xdot);
        let sx4 = s.axpy(h, &s3);
        let j4 = model.jacobians(&x4, u, d);
        let s4 = Sens::stage(&j4, &M::DFDX_CONSTANTS, &sx4);
        for i in 0..NX {
            x[i] += h / 6.0 * (j1.xdot[i] + 2.0 * j2.xdot[i] + 2.0 * j3.xdot[i] + j4.xdot[i]);
        }
        s = s
            .axpy(h / 6.0, &s1)
            .axpy(h / 3.0, &s2)
            .axpy(h / 3.0, &s3)
            .axpy(h / 6.0, &s4);
    }
    Discretised {
        x_next: x,
        a: s.x,
        b: s.u,
        bd: s.d,
    }
}
