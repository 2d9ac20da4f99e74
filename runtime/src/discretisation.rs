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
//! first substep (`S = I`) needs no product at all; a column of `A` whose column of `J_x` is
//! zero everywhere (a cyclic coordinate, `theta0` of the Furuta models, the cart position)
//! stays a unit column and is not propagated. [`rk4_with_state_input_sensitivities`] (the
//! SQP's linearisation) leaves `Bd` out: 4 propagated columns instead of 5 for the shipped
//! models (`[A, B, Bd]` has 6), two SSE2 pairs. The operations that remain run in the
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
    let (x_next, a, b, bd) =
        propagate::<M, NX, NU, ND, true>(model, x, u, d, ts, substeps, 1, &mut |_, _, _, _| {});
    Discretised { x_next, a, b, bd }
}

/// The discrete map over one interval with its state and input sensitivities only (what the
/// SQP's linearisation needs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateInputSensitivities<const NX: usize, const NU: usize> {
    /// `x+ = Phi(x, u, d)`.
    pub x_next: [f64; NX],
    /// `A = dx+/dx`, row-major: `a[i][j] = d x+_i / d x_j`.
    pub a: [[f64; NX]; NX],
    /// `B = dx+/du`.
    pub b: [[f64; NU]; NX],
}

/// [`rk4_with_sensitivities`] without `Bd = dx+/dd`: `x+`, `A` and `B`, the same bit for bit,
/// with the disturbance columns not propagated (the SQP's linearisation never reads them).
///
/// # Panics
/// If `substeps == 0` (programmer misuse; [`crate::OcpDefinition::validate`] rejects it).
pub fn rk4_with_state_input_sensitivities<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
) -> StateInputSensitivities<NX, NU>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    let (x_next, a, b, _) =
        propagate::<M, NX, NU, ND, false>(model, x, u, d, ts, substeps, 1, &mut |_, _, _, _| {});
    StateInputSensitivities { x_next, a, b }
}

/// [`rk4_with_state_input_sensitivities`] (the same `x+`, `A`, `B`, bit for bit), also handing
/// `at_point(k, p)` the state at the interval's interior points `t + k ts / points`
/// (`k = 1..points`, in order) with its sensitivities `p.a = d x(t_k) / d x`,
/// `p.b = d x(t_k) / d u` (`p.x_next` is the point's state). `points = 1`: no interior points.
///
/// A point on the substep grid (`k substeps` a multiple of `points`) is the state after that
/// many substeps. A point inside substep `s` (of length `h = ts / substeps`), at fraction
/// `theta` of it, is one RK4 step of length `theta h` from the state at the start of substep
/// `s` (its first stage is the substep's own). Its sensitivities are propagated through that
/// step exactly, as the substeps' are: the points and their Jacobians are exact derivatives of
/// this discrete map, never finite differences. The output bounds at interior points
/// ([`crate::OcpDefinition::output_bound_points`]) are built on it.
///
/// # Panics
/// If `substeps == 0` or `points == 0` (programmer misuse; [`crate::OcpDefinition::validate`]
/// rejects both).
#[allow(clippy::too_many_arguments)]
pub fn rk4_with_state_input_sensitivities_at_points<
    M,
    const NX: usize,
    const NU: usize,
    const ND: usize,
>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
    points: usize,
    mut at_point: impl FnMut(usize, &StateInputSensitivities<NX, NU>),
) -> StateInputSensitivities<NX, NU>
where
    M: Model<NX, NU, ND> + ?Sized,
{
    assert!(points > 0, "rk4 at points: points must be at least 1");
    let mut report = |k: usize, x: &[f64; NX], a: &[[f64; NX]; NX], b: &[[f64; NU]; NX]| {
        at_point(
            k,
            &StateInputSensitivities {
                x_next: *x,
                a: *a,
                b: *b,
            },
        )
    };
    let (x_next, a, b, _) =
        propagate::<M, NX, NU, ND, false>(model, x, u, d, ts, substeps, points, &mut report);
    StateInputSensitivities { x_next, a, b }
}

/// A column of `[A, B, Bd]` that the propagation carries.
#[derive(Clone, Copy)]
enum Column {
    /// Column `j` of `A`.
    State(usize),
    /// Column `j` of `B`.
    Input(usize),
    /// Column `j` of `Bd`.
    Disturbance(usize),
}

/// The columns of `A` that change over an interval, `states[..n]`: column `j` stays the unit
/// column `e_j` when column `j` of `df/dx` is zero everywhere by the model's
/// [`Model::DFDX_CONSTANTS`] (no `xdot` depends on `x_j`: a cyclic coordinate), since then
/// every stage derivative of that column is `J_x e_j = 0`.
struct StateColumns<const NX: usize> {
    states: [usize; NX],
    n: usize,
}

impl<const NX: usize> StateColumns<NX> {
    const fn of(constants: &[[Option<f64>; NX]; NX]) -> Self {
        let mut states = [0; NX];
        let mut n = 0;
        let mut j = 0;
        while j < NX {
            let mut i = 0;
            let mut zero = true;
            while i < NX {
                zero &= matches!(constants[i][j], Some(c) if c == 0.0);
                i += 1;
            }
            if !zero {
                states[n] = j;
                n += 1;
            }
            j += 1;
        }
        StateColumns { states, n }
    }
}

/// The sensitivities being propagated, with what one substep needs of the stages.
struct Propagation<'a, const NX: usize, const NU: usize, const ND: usize> {
    jac: &'a [generated::Jacobians<NX, NU, ND>; 4],
    constants: &'a [[Option<f64>; NX]; NX],
    h: f64,
    /// The first substep, where the columns are those of `[I, 0, 0]`.
    first: bool,
    a: &'a mut [[f64; NX]; NX],
    bu: &'a mut [[f64; NU]; NX],
    bd: &'a mut [[f64; ND]; NX],
}

impl<const NX: usize, const NU: usize, const ND: usize> Propagation<'_, NX, NU, ND> {
    /// One RK4 substep of the `W` columns `cols` side by side, read from and written back to
    /// `a`, `bu`, `bd`. The kinds of `cols` are constants at every call site, so after
    /// inlining the choices below cost nothing.
    #[inline(always)]
    fn substep<const W: usize>(&mut self, cols: [Column; W]) {
        // The columns' entries of `[0, J_u, J_d]` at a stage.
        let b = |j: &generated::Jacobians<NX, NU, ND>, i: usize, w: usize| match cols[w] {
            Column::State(_) => 0.0,
            Column::Input(c) => j.dfdu[i][c],
            Column::Disturbance(c) => j.dfdd[i][c],
        };
        // (Loops, not `core::array::from_fn` or `bool::then`, whose closures here are not
        // always inlined.)
        let mut s = [[0.0; W]; NX];
        for i in 0..NX {
            for w in 0..W {
                s[i][w] = match cols[w] {
                    Column::State(c) => self.a[i][c],
                    Column::Input(c) => self.bu[i][c],
                    Column::Disturbance(c) => self.bd[i][c],
                };
            }
        }
        // In the first substep the first stage derivative is the column of
        // `[J_x, J_u, J_d]` itself. Not for a pair of columns of two kinds (at most two an
        // interval, at the boundaries): with that shortcut on the pair of column 3 of `A` with
        // `B`, rustc 1.95 at opt-level 3 gave `rk4_with_state_input_sensitivities` on
        // `furuta_simplified::Params` a column 3 of `A` 2 % off (right at opt-level 2, in
        // debug, or with `-C llvm-args=-vectorize-slp=false`: a miscompile in LLVM's SLP
        // vectoriser, it seems; `tests/rk4_sensitivities.rs` catches it).
        let jac = self.jac;
        let mixed =
            W == 2 && core::mem::discriminant(&cols[0]) != core::mem::discriminant(&cols[W - 1]);
        let k1 = if self.first && !mixed {
            let mut k1 = [[0.0; W]; NX];
            for i in 0..NX {
                for w in 0..W {
                    k1[i][w] = match cols[w] {
                        Column::State(c) => jac[0].dfdx[i][c],
                        _ => b(&jac[0], i, w),
                    };
                }
            }
            Some(k1)
        } else {
            None
        };
        substep_columns(jac, self.constants, b, self.h, &mut s, k1);
        for i in 0..NX {
            for w in 0..W {
                match cols[w] {
                    Column::State(c) => self.a[i][c] = s[i][w],
                    Column::Input(c) => self.bu[i][c] = s[i][w],
                    Column::Disturbance(c) => self.bd[i][c] = s[i][w],
                }
            }
        }
    }

    /// One RK4 substep of every carried column: the changing columns of `A` ([`StateColumns`]),
    /// then those of `B`, then (`with_bd`) those of `Bd`, two by two in that order (one
    /// SSE2 register per row), the last alone when their count is odd. Each group's kinds
    /// are fixed (states with states, inputs with inputs, ..., and the one mixed pair at a
    /// boundary), so that no kind is chosen at run time.
    #[inline(always)]
    fn substep_all(&mut self, columns: &StateColumns<NX>, with_bd: bool) {
        use Column::{Disturbance, Input, State};
        let (st, n) = (&columns.states, columns.n);
        for p in 0..n / 2 {
            self.substep([State(st[2 * p]), State(st[2 * p + 1])]);
        }
        let nd = if with_bd { ND } else { 0 };
        // `e`: the next input (`e < NU`) or disturbance (`e - NU`) column.
        let mut e = 0;
        if n % 2 == 1 {
            let last = State(st[n - 1]);
            if NU > 0 {
                self.substep([last, Input(0)]);
            } else if nd > 0 {
                self.substep([last, Disturbance(0)]);
            } else {
                self.substep([last]);
            }
            e = 1;
        }
        while e + 1 < NU {
            self.substep([Input(e), Input(e + 1)]);
            e += 2;
        }
        if e < NU {
            if nd > 0 {
                self.substep([Input(e), Disturbance(0)]);
                e += 2;
            } else {
                self.substep([Input(e)]);
                e += 1;
            }
        }
        while e + 1 < NU + nd {
            self.substep([Disturbance(e - NU), Disturbance(e + 1 - NU)]);
            e += 2;
        }
        if e < NU + nd {
            self.substep([Disturbance(e - NU)]);
        }
    }
}

/// The state and its sensitivities `(x, A, B)` at an interior point `k`.
type PointFn<'a, const NX: usize, const NU: usize> =
    dyn FnMut(usize, &[f64; NX], &[[f64; NX]; NX], &[[f64; NU]; NX]) + 'a;

/// The propagation behind [`rk4_with_sensitivities`] (`WITH_BD`),
/// [`rk4_with_state_input_sensitivities`] (`Bd` left zero) and
/// [`rk4_with_state_input_sensitivities_at_points`] (`points > 1`: `at_point` at each interior
/// point, see there).
#[inline(always)]
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn propagate<M, const NX: usize, const NU: usize, const ND: usize, const WITH_BD: bool>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    ts: f64,
    substeps: usize,
    points: usize,
    at_point: &mut PointFn<'_, NX, NU>,
) -> ([f64; NX], [[f64; NX]; NX], [[f64; NU]; NX], [[f64; ND]; NX])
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
    // the stage Jacobians are known, so they go through the four stages in registers
    // ([`Propagation::substep_all`]).
    let columns = const { StateColumns::<NX>::of(&M::DFDX_CONSTANTS) };
    let mut a = [[0.0; NX]; NX];
    for (i, row) in a.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let mut bu = [[0.0; NU]; NX];
    let mut bd = [[0.0; ND]; NX];
    let constants = &M::DFDX_CONSTANTS;
    // The next interior point: at `k ts / points`, i.e. `k substeps / points` substeps in.
    let mut k = 1;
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
        // Interior points inside this substep: one RK4 step of `theta h` from its start.
        while k < points && k * substeps < (step + 1) * points {
            let hp = h * (k * substeps - step * points) as f64 / points as f64;
            let p2 = model.jacobians(&add_scaled(&x, 0.5 * hp, &j1.xdot), u, d);
            let p3 = model.jacobians(&add_scaled(&x, 0.5 * hp, &p2.xdot), u, d);
            let p4 = model.jacobians(&add_scaled(&x, hp, &p3.xdot), u, d);
            let mut xp = x;
            for i in 0..NX {
                xp[i] += hp / 6.0 * (j1.xdot[i] + 2.0 * p2.xdot[i] + 2.0 * p3.xdot[i] + p4.xdot[i]);
            }
            let (mut ap, mut bup, mut bdp) = (a, bu, bd);
            Propagation {
                jac: &[j1, p2, p3, p4],
                constants,
                h: hp,
                first: step == 0,
                a: &mut ap,
                bu: &mut bup,
                bd: &mut bdp,
            }
            .substep_all(&columns, false);
            at_point(k, &xp, &ap, &bup);
            k += 1;
        }
        for i in 0..NX {
            x[i] += h / 6.0 * (j1.xdot[i] + 2.0 * j2.xdot[i] + 2.0 * j3.xdot[i] + j4.xdot[i]);
        }
        Propagation {
            jac: &[j1, j2, j3, j4],
            constants,
            h,
            first: step == 0,
            a: &mut a,
            bu: &mut bu,
            bd: &mut bd,
        }
        .substep_all(&columns, WITH_BD);
        // An interior point on the substep grid.
        if k < points && k * substeps == (step + 1) * points {
            at_point(k, &x, &a, &bu);
            k += 1;
        }
    }
    (x, a, bu, bd)
}
