//! A model's outputs ([`generated::Outputs`]) with their count erased, for the solver.
//!
//! [`generated::Outputs`] has the number of outputs `NY` as a const parameter. The solver
//! would have to carry it (and every user of the solver with it) although only the OCP's
//! output terms need it; [`OutputEval`] keeps the two functions it needs as plain function
//! pointers instead, made once from the model's implementation by [`OutputEval::new`].
//! Models without outputs never need one ([`crate::SqpSolver::new`]).

use generated::Outputs;

/// Writes all outputs and their Jacobians at `(x, u)` into slices of length `NY`.
type JacobiansFn<M, const NX: usize, const NU: usize> =
    fn(&M, &[f64; NX], &[f64; NU], &mut [f64], &mut [[f64; NX]], &mut [[f64; NU]]);

/// The outputs of a model `M` with `NX` states and `NU` inputs, their number erased.
pub struct OutputEval<M, const NX: usize, const NU: usize> {
    ny: usize,
    name: fn(usize) -> &'static str,
    value: fn(&M, &[f64; NX], &[f64; NU], usize) -> f64,
    jacobians: JacobiansFn<M, NX, NU>,
}

impl<M, const NX: usize, const NU: usize> Clone for OutputEval<M, NX, NU> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<M, const NX: usize, const NU: usize> Copy for OutputEval<M, NX, NU> {}

impl<M, const NX: usize, const NU: usize> core::fmt::Debug for OutputEval<M, NX, NU> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("OutputEval").field("ny", &self.ny).finish()
    }
}

fn name_of<M, const NX: usize, const NU: usize, const NY: usize>(k: usize) -> &'static str
where
    M: Outputs<NX, NU, NY>,
{
    M::NAMES.get(k).copied().unwrap_or("")
}

fn value_of<M, const NX: usize, const NU: usize, const NY: usize>(
    m: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    k: usize,
) -> f64
where
    M: Outputs<NX, NU, NY>,
{
    m.outputs(x, u).get(k).copied().unwrap_or(f64::NAN)
}

fn jacobians_of<M, const NX: usize, const NU: usize, const NY: usize>(
    m: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    y: &mut [f64],
    dydx: &mut [[f64; NX]],
    dydu: &mut [[f64; NU]],
) where
    M: Outputs<NX, NU, NY>,
{
    let j = m.output_jacobians(x, u);
    y.copy_from_slice(&j.y);
    dydx.copy_from_slice(&j.dydx);
    dydu.copy_from_slice(&j.dydu);
}

impl<M, const NX: usize, const NU: usize> OutputEval<M, NX, NU> {
    /// The outputs of `model`'s type (the value only fixes the type).
    pub fn new<const NY: usize>(_model: &M) -> Self
    where
        M: Outputs<NX, NU, NY>,
    {
        OutputEval {
            ny: NY,
            name: name_of::<M, NX, NU, NY>,
            value: value_of::<M, NX, NU, NY>,
            jacobians: jacobians_of::<M, NX, NU, NY>,
        }
    }

    /// The number of outputs.
    pub fn len(&self) -> usize {
        self.ny
    }

    /// Whether the model has no outputs.
    pub fn is_empty(&self) -> bool {
        self.ny == 0
    }

    /// The name of output `k` (empty past the end).
    pub fn name(&self, k: usize) -> &'static str {
        (self.name)(k)
    }

    /// The index of the output called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        (0..self.ny).find(|&k| self.name(k) == name)
    }

    /// Output `k` at `(x, u)` (NaN past the end).
    pub fn value(&self, model: &M, x: &[f64; NX], u: &[f64; NU], k: usize) -> f64 {
        (self.value)(model, x, u, k)
    }

    /// All outputs and their Jacobians at `(x, u)` into slices of length [`Self::len`].
    pub(crate) fn jacobians(
        &self,
        model: &M,
        x: &[f64; NX],
        u: &[f64; NU],
        y: &mut [f64],
        dydx: &mut [[f64; NX]],
        dydu: &mut [[f64; NU]],
    ) {
        (self.jacobians)(model, x, u, y, dydx, dydu)
    }
}

/// The model's outputs along the iterate (stages `0..=Hp`).
pub(crate) struct OutputData<'a, const NX: usize, const NU: usize> {
    pub ny: usize,
    pub y: &'a [f64],
    pub dydx: &'a [[f64; NX]],
    pub dydu: &'a [[f64; NU]],
    /// Interior points per interval (`output_bound_points - 1`), and the outputs there with
    /// their Jacobians on `(x(i), u(i))`, flat `(i * interior + p - 1) * ny + k` for interval
    /// `i = 0..Hp` and point `p = 1..=interior` (empty when `interior = 0`).
    pub interior: usize,
    pub point_y: &'a [f64],
    pub point_dydx: &'a [[f64; NX]],
    pub point_dydu: &'a [[f64; NU]],
}

impl<const NX: usize, const NU: usize> OutputData<'_, NX, NU> {
    /// Output `k` and its Jacobians at stage `i` (`point = 0`) or at interval `i`'s interior
    /// point `point`.
    #[inline]
    pub(crate) fn at(&self, i: usize, point: usize, k: usize) -> (f64, &[f64; NX], &[f64; NU]) {
        if point == 0 {
            let f = i * self.ny + k;
            (self.y[f], &self.dydx[f], &self.dydu[f])
        } else {
            let f = (i * self.interior + point - 1) * self.ny + k;
            (self.point_y[f], &self.point_dydx[f], &self.point_dydu[f])
        }
    }
}
