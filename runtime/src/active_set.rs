//! Exact active-set methods for the condensed QP (states eliminated by
//! [`crate::condensing::Condensing`]): `min 1/2 y' H y + g' y` over the moves and slacks `y`,
//! `H` positive definite. A primal method when every inequality is an input bound (a box on
//! the moves), warm-started from the bounds the iterate already sits on; otherwise
//! Goldfarb and Idnani's dual method on the condensed rows `(A_in S) y <= b_c` (input-rate,
//! hard and soft state bounds, `s >= 0`). The inequality multipliers are returned in the sparse
//! QP's sign convention (Clarabel's: `P d + q + A' z = 0`, `z >= 0`); the condensing module
//! expands the step and recovers the costates, so the SQP's KKT residual, line search and step
//! are the same for every back end.

use crate::condensing::Condensing;
use alloc::vec;
use alloc::vec::Vec;

const NONE: usize = usize::MAX;

/// `a . b` over the shorter length, in four interleaved sums (independent additions where
/// one running sum waits on each previous one).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `big.max(|t|)` for a `big` that is not NaN, as one compare-and-select (`maxsd`, paired
/// in SIMD registers) where `f64::max`'s NaN handling takes four instructions: the same
/// result, since `|t| > big` is false for a NaN `t` and `f64::max` ignores a NaN too.
#[inline(always)]
fn max_abs(big: f64, t: f64) -> f64 {
    let a = t.abs();
    if a > big {
        a
    } else {
        big
    }
}

/// A row's nonzero columns `lo..hi` and its largest entry (NaN if an entry is not finite).
fn row_span(row: &[f64]) -> (usize, usize, f64) {
    let Some(lo) = row.iter().position(|&t| t != 0.0) else {
        return (0, 0, 0.0);
    };
    let hi = row.iter().rposition(|&t| t != 0.0).map_or(lo, |k| k + 1);
    let mut big = 0.0f64;
    for &t in &row[lo..hi] {
        if !t.is_finite() {
            return (lo, hi, f64::NAN);
        }
        big = max_abs(big, t);
    }
    (lo, hi, big)
}

/// The nonzero columns of `row` within `lo..hi` (all of its nonzeros are there) and its
/// largest entry (NaN if an entry is not finite).
fn span_within(row: &[f64], lo: usize, hi: usize) -> (usize, usize, f64) {
    let part = &row[lo..hi];
    let Some(a) = part.iter().position(|&t| t != 0.0) else {
        return (0, 0, 0.0);
    };
    let b = part.iter().rposition(|&t| t != 0.0).map_or(a, |k| k + 1);
    let mut big = 0.0f64;
    for &t in &part[a..b] {
        if !t.is_finite() {
            return (lo + a, lo + b, f64::NAN);
        }
        big = max_abs(big, t);
    }
    (lo + a, lo + b, big)
}

/// `sqrt(x^2 + y^2)` for a Givens rotation: one division and one square root, without the
/// overflow of the squares.
#[inline]
fn givens_norm(x: f64, y: f64) -> f64 {
    let (a, b) = (x.abs(), y.abs());
    let (big, small) = if a >= b { (a, b) } else { (b, a) };
    if big == 0.0 {
        return 0.0;
    }
    let r = small / big;
    big * crate::math::sqrt(1.0 + r * r)
}

/// Workspace of the condensed active-set methods (all buffers allocated once).
#[derive(Clone, Debug)]
pub(crate) struct ActiveSet {
    /// Number of condensed variables (moves and slacks).
    n: usize,
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Active state per variable: 0 free, -1 at lower, +1 at upper.
    active: Vec<i8>,
    /// The solution `y`.
    pub x: Vec<f64>,
    trial: Vec<f64>,
    grad: Vec<f64>,
    chol: Vec<f64>,
    rhs: Vec<f64>,
    free: Vec<usize>,
    /// General inequalities `C y >= c0` (row-major `m_ineq x n`), for the general method.
    c: Vec<f64>,
    c0: Vec<f64>,
    /// Per general inequality: its normal's nonzero columns `lo..hi` and largest entry.
    span: Vec<(usize, usize, f64)>,
    /// Multipliers of the general inequalities (0 when inactive).
    u: Vec<f64>,
    /// Active general inequalities, in order of addition.
    act: Vec<usize>,
    /// Cholesky factor of `H` (row-major, lower).
    hchol: Vec<f64>,
    /// The box method's Cholesky factor of the whole `H` (lower triangle, row-major), from its
    /// positive-definiteness check ([`Self::definite`]): the first iteration of a solve with
    /// every bound free solves with it instead of factorising `H` again.
    box_factor: Vec<f64>,
    /// `J = L^-T Q` (column-major `n x n`) of the dual method.
    work_y: Vec<f64>,
    /// `R` (row-major `n x n`, upper triangular in its first `q` rows and columns).
    work_s: Vec<f64>,
    work_h: Vec<f64>,
    work_z: Vec<f64>,
    work_r: Vec<f64>,
    /// Dimension of the dual method's current QP (`n`, or the reduced QP's).
    nd: usize,
    /// The dual method's rows' spans and whether each is active.
    span_d: Vec<(usize, usize, f64)>,
    in_act: Vec<bool>,
    /// The reduced QP of [`Self::reduced`]: per variable its fixing bound row (or `NONE`),
    /// `H_FF`, `g_F`, the rows over the free variables (stride `n_free`), their `c0`, and
    /// their rows in the whole QP.
    fixed_row: Vec<usize>,
    hred: Vec<f64>,
    gred: Vec<f64>,
    cred: Vec<f64>,
    c0red: Vec<f64>,
    rmap: Vec<usize>,
    /// Per variable, the number of free ones before it; the reduced rows' spans.
    fpos: Vec<usize>,
    span_red: Vec<(usize, usize, f64)>,
    /// Scratch of the Householder reflection; per variable, whether `H` couples it to none.
    work_hh: Vec<f64>,
    decoupled: Vec<bool>,
    /// Per row of the whole QP, whether the iterate is on it; per row of the reduced QP, the
    /// same (the dual method's warm start); `x0` of the warm start.
    at_bound: Vec<bool>,
    guess: Vec<bool>,
    trial_d: Vec<f64>,
    /// Inequality multipliers in the sparse QP's convention (one per inequality row).
    pub z_in: Vec<f64>,
    /// Active-set iterations of the last solve.
    pub iterations: u32,
    /// What [`Self::prepare`] computed from `H` and `A_in S` alone, for the condensation
    /// [`Condensing::generation`] `gen`: `prepared` when it is the current one. `h_finite`;
    /// `h_definite` (the box method's check that `H` is positive definite); the rows' `span`
    /// and `span_nan` (an entry of `A_in S` not finite); `decoupled`.
    gen: u64,
    prepared: Option<u64>,
    h_finite: bool,
    h_definite: bool,
    span_nan: bool,
    /// The reduced QP's rows (`free`, `fpos`, `hred`, `cred`, `span_red`, `rmap`) were built
    /// for condensation `red_gen` with the fixed variables `red_fixed`; `red_factored`: whether
    /// `red_chol`, `red_linv` hold the Cholesky factor and `L^-T` of that `H_FF`.
    /// `red_rows`: per row of the whole QP other than the fixed bounds, in order, (row, its
    /// reduced row or `NONE` if no free variable is left in it, end of its entries in
    /// `red_terms`), the fixed variables with a nonzero entry in it, whose terms move into `c0`.
    red_gen: Option<u64>,
    red_fixed: Vec<usize>,
    red_factored: bool,
    red_chol: Vec<f64>,
    red_linv: Vec<f64>,
    red_rows: Vec<(usize, usize, usize)>,
    red_terms: Vec<usize>,
    /// Whether the last solve used the preparation's data, and its factor of the reduced QP.
    pub used_preparation: (bool, bool),
}

/// Outcome of the condensed solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CondensedStatus {
    Solved,
    Infeasible,
    MaxIterations,
    NumericalError,
}

impl ActiveSet {
    /// `n` condensed variables, `n_in` inequality rows.
    pub fn new(n: usize, n_in: usize) -> Self {
        ActiveSet {
            n,
            lo: vec![f64::NEG_INFINITY; n],
            hi: vec![f64::INFINITY; n],
            active: vec![0; n],
            x: vec![0.0; n],
            trial: vec![0.0; n],
            grad: vec![0.0; n],
            chol: vec![0.0; n * n],
            rhs: vec![0.0; n],
            free: Vec::with_capacity(n),
            c: vec![0.0; n_in * n],
            c0: vec![0.0; n_in],
            u: vec![0.0; n_in],
            span: vec![(0, 0, 0.0); n_in],
            act: Vec::with_capacity(n + 1),
            hchol: vec![0.0; n * n],
            box_factor: vec![0.0; n * n],
            work_y: vec![0.0; n * n],
            work_s: vec![0.0; n * n],
            work_h: vec![0.0; n],
            work_z: vec![0.0; n],
            work_r: vec![0.0; n + 1],
            nd: n,
            span_d: vec![(0, 0, 0.0); n_in],
            in_act: vec![false; n_in],
            fixed_row: vec![NONE; n],
            hred: vec![0.0; n * n],
            gred: vec![0.0; n],
            cred: vec![0.0; n_in * n],
            c0red: vec![0.0; n_in],
            rmap: Vec::with_capacity(n_in),
            fpos: vec![0; n + 1],
            span_red: vec![(0, 0, 0.0); n_in],
            work_hh: vec![0.0; n],
            decoupled: vec![false; n],
            at_bound: vec![false; n_in],
            guess: vec![false; n_in],
            trial_d: vec![0.0; n],
            z_in: vec![0.0; n_in],
            iterations: 0,
            gen: 0,
            prepared: None,
            h_finite: false,
            h_definite: false,
            span_nan: false,
            red_gen: None,
            red_fixed: vec![NONE; n],
            red_factored: false,
            red_chol: vec![0.0; n * n],
            red_linv: vec![0.0; n * n],
            red_rows: Vec::with_capacity(n_in),
            red_terms: Vec::with_capacity(n_in * n),
            used_preparation: (false, false),
        }
    }

    /// Drops what [`Self::prepare`] computed, so that the next solve computes it itself.
    pub fn forget_preparation(&mut self) {
        self.prepared = None;
        self.red_gen = None;
        self.red_factored = false;
    }

    /// The work of [`Self::solve`] that depends on the linearisation only (`H` and `A_in S`
    /// of `cond`), done in the RTI preparation right after [`Condensing::lhs`] so that the
    /// feedback starts from it: whether `H` is finite; for the box method, whether it is
    /// positive definite, with its Cholesky factor (an iteration with every bound free, the
    /// usual one near the upright, then solves without a factorisation); for the general
    /// method, the rows' spans, the variables `H` decouples, and the reduced QP of
    /// [`Self::reduced`] at the fixed bounds the iterate is on (`b_in`: the sparse QP's
    /// inequality right-hand sides, as in [`Self::solve`]) with its `H_FF` factorised. The
    /// solve uses each of them only if `cond` has not been condensed again since and, for
    /// the reduced QP, if the feedback fixes the same variables; otherwise it computes them
    /// itself. The results are the same bit for bit either way:
    /// the same operations on the same data, in the same order.
    pub fn prepare<const NX: usize, const NU: usize>(
        &mut self,
        cond: &Condensing<NX, NU>,
        general: bool,
        b_in: &[f64],
    ) {
        self.gen = cond.generation;
        self.h_finite = cond.h.iter().all(|t| t.is_finite());
        self.prepared = Some(self.gen);
        if !self.h_finite {
            return;
        }
        if !general {
            self.h_definite = self.definite(&cond.h);
            return;
        }
        self.row_spans(cond);
        self.decouple(&cond.h);
        if self.span_nan {
            return;
        }
        // The slack rows' `c0` is `-b_in` (they have no state term): the fixed bounds the
        // feedback will find unless that differs.
        for (c0, b) in self.c0.iter_mut().zip(b_in) {
            *c0 = -b;
        }
        if self.fix_bounds(&cond.h, &cond.ain_s) == 0 {
            return;
        }
        self.reduced_rows(&cond.h, &cond.ain_s);
        let nf = self.free.len();
        let chol = &mut self.red_chol[..nf * nf];
        chol.copy_from_slice(&self.hred[..nf * nf]);
        if cholesky_factor(chol, nf) {
            lower_inverse(chol, &mut self.red_linv[..nf * nf], nf);
            self.red_factored = true;
        }
    }

    /// Whether `H` is numerically positive definite (its Cholesky factorisation succeeds),
    /// keeping the factor in `box_factor` for [`Self::active_set`].
    fn definite(&mut self, h: &[f64]) -> bool {
        self.box_factor.copy_from_slice(h);
        cholesky_factor(&mut self.box_factor, self.n)
    }

    /// Each row's span of `A_in S` and whether an entry is not finite.
    fn row_spans<const NX: usize, const NU: usize>(&mut self, cond: &Condensing<NX, NU>) {
        let n = self.n;
        match &cond.row_spans {
            Some(spans) => {
                for (r, (sp, &(lo, hi))) in self.span.iter_mut().zip(spans).enumerate() {
                    *sp = span_within(&cond.ain_s[r * n..(r + 1) * n], lo, hi);
                }
            }
            None => {
                for (r, sp) in self.span.iter_mut().enumerate() {
                    *sp = row_span(&cond.ain_s[r * n..(r + 1) * n]);
                }
            }
        }
        self.span_nan = self.span.iter().any(|sp| sp.2.is_nan());
    }

    /// Per variable, whether `H` couples it to no other.
    fn decouple(&mut self, h: &[f64]) {
        let n = self.n;
        for (k, dk) in self.decoupled.iter_mut().enumerate() {
            let row = &h[k * n..(k + 1) * n];
            *dk = row[..k].iter().chain(&row[k + 1..]).all(|&t| t == 0.0);
        }
    }

    /// Solves the condensed QP of `cond` (its `h`, `g`, `ain_s`, `b_c`). `rows`: per inequality
    /// row, (condensed variable, +1 upper / -1 lower) when every inequality is an input bound
    /// (the box method), else empty (the general method).
    ///
    /// `b_in`: the sparse QP's inequality right-hand sides (`b` past the equality rows): a
    /// row with `b = 0`, which the iterate is on (after a full RTI step and the shift, the
    /// previous solution's active rows), starts the general method's active set.
    pub fn solve<const NX: usize, const NU: usize>(
        &mut self,
        cond: &Condensing<NX, NU>,
        rows: &[(usize, i8)],
        b_in: &[f64],
    ) -> CondensedStatus {
        self.gen = cond.generation;
        let prepared = self.prepared == Some(self.gen);
        self.used_preparation = (prepared, false);
        let h_finite = if prepared {
            self.h_finite
        } else {
            cond.h.iter().all(|t| t.is_finite())
        };
        if !h_finite || cond.g.iter().any(|t| !t.is_finite()) {
            return CondensedStatus::NumericalError;
        }
        self.z_in.iter_mut().for_each(|t| *t = 0.0);
        if rows.is_empty() {
            for (g, &b) in self.at_bound.iter_mut().zip(b_in) {
                *g = b.abs() <= 1e-9;
            }
            return self.general(cond);
        }
        // Box bounds on y from the inequality rows (b = hi - v for upper, v - lo for lower).
        self.lo.iter_mut().for_each(|t| *t = f64::NEG_INFINITY);
        self.hi.iter_mut().for_each(|t| *t = f64::INFINITY);
        for (r, &(var, side)) in rows.iter().enumerate() {
            let bv = cond.b_c[r];
            if side > 0 {
                self.hi[var] = self.hi[var].min(bv);
            } else {
                self.lo[var] = self.lo[var].max(-bv);
            }
        }
        if self.lo.iter().chain(&self.hi).any(|t| t.is_nan())
            || self.lo.iter().zip(&self.hi).any(|(l, h)| l > h)
        {
            return CondensedStatus::NumericalError;
        }
        // The method assumes H positive definite (a unique minimiser); the warm start never
        // factorises all of H, so check it here: if H is not numerically positive definite
        // (an ill-conditioned long horizon), the QP layer solves this QP with Clarabel.
        let definite = if prepared {
            self.h_definite
        } else {
            self.definite(&cond.h)
        };
        if !definite {
            return CondensedStatus::NumericalError;
        }
        // Warm-started first; should that fail (a free subset's factorisation breaks down on an
        // ill-conditioned H, or the iteration cap), cold-started from clamp(0) with every bound
        // free, before the QP layer falls back to Clarabel.
        let mut status = self.active_set(&cond.h, &cond.g, true);
        if status != CondensedStatus::Solved {
            let warm_iterations = self.iterations;
            status = self.active_set(&cond.h, &cond.g, false);
            self.iterations += warm_iterations;
        }
        if status != CondensedStatus::Solved {
            return status;
        }
        // Multipliers of the active bounds from the reduced gradient.
        self.gradient(&cond.h, &cond.g);
        for (r, &(var, side)) in rows.iter().enumerate() {
            self.z_in[r] = if self.active[var] == side {
                (-(side as f64) * self.grad[var]).max(0.0)
            } else {
                0.0
            };
        }
        CondensedStatus::Solved
    }

    /// Goldfarb and Idnani's dual active-set method (Math. Prog. 27, 1983) for general
    /// inequalities `C y >= c0` (each sparse row `A_r d <= b_r` condensed), in the numerically
    /// stable form of their paper: `J = L^-T Q` and the upper triangular `R` of
    /// `L^-1 N = Q [R; 0]` (`H = L L'`, `N` the active normals) are updated by Givens rotations
    /// when a constraint is added or dropped, `O(n^2)` per change instead of a refactorisation.
    ///
    /// First on the reduced QP with every decoupled bounded variable (a soft bound's slack
    /// with its `s >= 0`) fixed at its bound ([`Self::reduced`]): conclusive when the fixed
    /// bounds' multipliers come out nonnegative (every soft bound's multiplier below its
    /// penalty's gradient, the exact penalty's usual case), else the whole QP.
    fn general<const NX: usize, const NU: usize>(
        &mut self,
        cond: &Condensing<NX, NU>,
    ) -> CondensedStatus {
        let n = self.n;
        let m_ineq = self.c0.len();
        // C = -(A_in S), c0 = -b_c: read from the condensing by the reduced QP, copied for
        // the whole QP's method.
        if self.prepared != Some(self.gen) {
            self.row_spans(cond);
            self.decouple(&cond.h);
        }
        if self.span_nan || cond.b_c.iter().any(|t| !t.is_finite()) {
            return CondensedStatus::NumericalError;
        }
        for (c0, b) in self.c0.iter_mut().zip(&cond.b_c) {
            *c0 = -b;
        }
        self.iterations = 0;
        if let Some(status) = self.reduced(&cond.h, &cond.g, &cond.ain_s) {
            return status;
        }
        // (The whole QP's iterations count on from the reduced QP's.)
        for (c, a) in self.c.iter_mut().zip(&cond.ain_s) {
            *c = -a;
        }
        let (c, c0) = (core::mem::take(&mut self.c), core::mem::take(&mut self.c0));
        let status = self.dual(n, (&c, &c0), (&cond.h, &cond.g), true, (false, false));
        (self.c, self.c0) = (c, c0);
        if status == CondensedStatus::Solved {
            for (z, &u) in self.z_in.iter_mut().zip(&self.u[..m_ineq]) {
                *z = u.max(0.0);
            }
        }
        status
    }

    /// The QP with the variables that `H` does not couple to any other and that have a lower
    /// bound row of their own (a soft bound's slack, `s >= 0`) fixed at that bound where the
    /// iterate is on it (the slack zero), solved by [`Self::dual`] over the other variables
    /// (the moves: half the variables of a QP with one soft bound per stage, and none of the
    /// slack bounds to add). Its solution solves the whole QP when every fixed bound's
    /// multiplier, from its variable's row of stationarity, is nonnegative; the variables of
    /// negative ones are freed (their bounds rows of the reduced QP) and the reduced QP solved
    /// again from the last one's active rows, until none is negative. `Some(Solved)` with `x`, `z_in` written then; `None` when
    /// the QP has no such variable, every one has been freed, or a reduced QP fails (the
    /// whole QP next).
    fn reduced(&mut self, h: &[f64], g: &[f64], a: &[f64]) -> Option<CondensedStatus> {
        let mut n_fixed = self.fix_bounds(h, a);
        while n_fixed > 0 {
            if !self.reduced_solve(h, g, a) {
                return None;
            }
            // Free the variables of negative multipliers.
            let mut freed = 0;
            for k in 0..self.n {
                let r = self.fixed_row[k];
                if r != NONE && self.z_in[r] < 0.0 {
                    self.fixed_row[k] = NONE;
                    freed += 1;
                }
            }
            if freed == 0 {
                self.x.copy_from_slice(&self.trial);
                return Some(CondensedStatus::Solved);
            }
            n_fixed -= freed;
            // The next reduced QP starts from this one's active rows (it differs by the freed
            // variables only).
            self.at_bound.iter_mut().for_each(|t| *t = false);
            for &rr in &self.act {
                self.at_bound[self.rmap[rr]] = true;
            }
        }
        None
    }

    /// The variables [`Self::reduced`] fixes first, into `fixed_row` (their bound row; `NONE`
    /// for the others) with `trial` zero: each decoupled variable with a lower bound row of
    /// its own that the iterate is on (`c0 = 0`: the slack at zero, where an RTI step leaves
    /// most of them); a slack the iterate has positive stays free. Returns their number.
    fn fix_bounds(&mut self, h: &[f64], a: &[f64]) -> usize {
        let n = self.n;
        self.fixed_row.iter_mut().for_each(|t| *t = NONE);
        let mut n_fixed = 0;
        for r in 0..self.c0.len() {
            let (lo, hi, _) = self.span[r];
            if hi != lo + 1 || self.fixed_row[lo] != NONE {
                continue;
            }
            let (k, ck) = (lo, -a[r * n + lo]);
            if ck > 0.0 && self.decoupled[k] && h[k * n + k] > 0.0 && self.c0[r] == 0.0 {
                self.fixed_row[k] = r;
                self.trial[k] = 0.0;
                n_fixed += 1;
            }
        }
        n_fixed
    }

    /// The matrices of the reduced QP with the variables of `fixed_row` fixed: `free`,
    /// `fpos`, `H_FF` (`hred`), the rows over the free variables (`cred`, `span_red`, `rmap`)
    /// and, for `c0`, `red_rows` and `red_terms`. Recorded for the current condensation and
    /// this `fixed_row` (not yet factorised).
    fn reduced_rows(&mut self, h: &[f64], a: &[f64]) {
        let n = self.n;
        let m_ineq = self.c0.len();
        self.free.clear();
        self.free
            .extend((0..n).filter(|&k| self.fixed_row[k] == NONE));
        let nf = self.free.len();
        // H_FF (no coupling to the fixed variables), the rows over F; a row left without
        // free variables is kept for its c0 check.
        for (a, &i) in self.free.iter().enumerate() {
            for (b, &j) in self.free.iter().enumerate() {
                self.hred[a * nf + b] = h[i * n + j];
            }
        }
        // fpos[k]: the number of free variables before k.
        let mut count = 0;
        for k in 0..n {
            self.fpos[k] = count;
            if self.fixed_row[k] == NONE {
                count += 1;
            }
        }
        self.fpos[n] = count;
        self.rmap.clear();
        self.red_rows.clear();
        self.red_terms.clear();
        // The usual case: the free variables are the first `nf` (the moves; the slacks
        // fixed), so a row's free part is one contiguous run.
        let prefix = self.fpos[nf] == nf;
        for r in 0..m_ineq {
            let (lo, hi, _) = self.span[r];
            if hi == lo + 1 && self.fixed_row[lo] == r {
                continue;
            }
            let row = &a[r * n..(r + 1) * n];
            let rr = self.rmap.len();
            let (flo, fhi) = (self.fpos[lo], self.fpos[hi]);
            let dst = &mut self.cred[rr * nf..(rr + 1) * nf];
            let mut big = 0.0f64;
            if prefix {
                // The free run `lo..hi` below `nf` (empty for a row on fixed variables only),
                // then the fixed columns.
                let f_end = hi.min(nf);
                let f_start = lo.min(f_end);
                for (d, &t) in dst[f_start..f_end].iter_mut().zip(&row[f_start..f_end]) {
                    *d = -t;
                    big = max_abs(big, t);
                }
                for (k, &t) in row.iter().enumerate().take(hi).skip(lo.max(f_end)) {
                    if t != 0.0 {
                        self.red_terms.push(k);
                    }
                }
            } else {
                for (k, &t) in row.iter().enumerate().take(hi).skip(lo) {
                    if self.fixed_row[k] != NONE {
                        if t != 0.0 {
                            self.red_terms.push(k);
                        }
                    } else {
                        dst[self.fpos[k]] = -t;
                        big = max_abs(big, t);
                    }
                }
            }
            if big == 0.0 {
                self.red_rows.push((r, NONE, self.red_terms.len()));
                continue;
            }
            self.span_red[rr] = (flo, fhi, big);
            self.rmap.push(r);
            self.red_rows.push((r, rr, self.red_terms.len()));
        }
        self.red_gen = Some(self.gen);
        self.red_fixed.copy_from_slice(&self.fixed_row);
        self.red_factored = false;
    }

    /// One reduced QP of [`Self::reduced`] with the variables of `fixed_row` fixed at
    /// `trial`: the full solution into `trial`, the multipliers into `z_in` (a fixed bound's
    /// negative, the others clipped at zero). False if the dual method fails. Its matrices
    /// (and `H_FF`'s factor) are those of [`Self::prepare`] when it fixed the same variables
    /// of the same condensation.
    fn reduced_solve(&mut self, h: &[f64], g: &[f64], a: &[f64]) -> bool {
        let n = self.n;
        if self.red_gen != Some(self.gen) || self.red_fixed != self.fixed_row {
            self.reduced_rows(h, a);
        }
        let nf = self.free.len();
        for (a, &i) in self.free.iter().enumerate() {
            self.gred[a] = g[i];
        }
        // The rows' c0 with the fixed variables' terms moved in; a row without free
        // variables is checked here.
        let mut t0 = 0;
        for &(r, rr, t1) in &self.red_rows {
            let mut c0 = self.c0[r];
            for &k in &self.red_terms[t0..t1] {
                c0 += a[r * n + k] * self.trial[k];
            }
            t0 = t1;
            if rr == NONE {
                if c0 > 1e-10 * (1.0 + c0.abs()) {
                    return false;
                }
                continue;
            }
            self.c0red[rr] = c0;
            self.guess[rr] = self.at_bound[r];
        }
        let mr = self.rmap.len();
        let (hr, gr) = (
            core::mem::take(&mut self.hred),
            core::mem::take(&mut self.gred),
        );
        let (cr, c0r) = (
            core::mem::take(&mut self.cred),
            core::mem::take(&mut self.c0red),
        );
        let status = self.dual(
            nf,
            (&cr[..mr * nf], &c0r[..mr]),
            (&hr[..nf * nf], &gr[..nf]),
            false,
            (true, self.red_factored),
        );
        (self.hred, self.gred, self.cred, self.c0red) = (hr, gr, cr, c0r);
        if status != CondensedStatus::Solved {
            return false;
        }
        // The full y and multipliers; each fixed bound's from its variable's stationarity
        // `H_kk y_k + g_k = sum_r C_rk u_r`.
        for (a, &i) in self.free.iter().enumerate() {
            self.trial[i] = self.x[a];
        }
        self.z_in.iter_mut().for_each(|t| *t = 0.0);
        for (rr, &r) in self.rmap.iter().enumerate() {
            self.z_in[r] = self.u[rr].max(0.0);
        }
        self.grad.copy_from_slice(g);
        for k in 0..n {
            if self.fixed_row[k] != NONE {
                self.grad[k] += h[k * n + k] * self.trial[k];
            }
        }
        for &r in &self.rmap {
            let z = self.z_in[r];
            if z != 0.0 {
                let (lo, hi, _) = self.span[r];
                for k in lo..hi {
                    self.grad[k] += a[r * n + k] * z;
                }
            }
        }
        for k in 0..n {
            let r = self.fixed_row[k];
            if r == NONE {
                continue;
            }
            let mu = -self.grad[k] / a[r * n + k];
            let scale = 1e-9 * (1.0 + g[k].abs() + (h[k * n + k] * self.trial[k]).abs());
            self.z_in[r] = if mu < -scale { mu } else { mu.max(0.0) };
        }
        true
    }

    /// The dual method on `min 1/2 y' h y + g' y`, `c y >= c0` over `nd` variables (`h`, `c`
    /// row-major with stride `nd`): the solution in `x[..nd]`, the multipliers in `u[..rows]`.
    /// `slack_start`: add the bounds on variables `h` does not couple, violated at the
    /// unconstrained minimiser, up front. `warm`: start from the rows of `guess` instead
    /// ([`Self::warm_start`]). `factored`: `red_chol` and `red_linv` hold `h`'s Cholesky
    /// factor and `L^-T` (the reduced QP's, from [`Self::prepare`]).
    fn dual(
        &mut self,
        nd: usize,
        (c, c0): (&[f64], &[f64]),
        (h, g): (&[f64], &[f64]),
        slack_start: bool,
        (warm, factored): (bool, bool),
    ) -> CondensedStatus {
        let n = nd;
        self.nd = nd;
        let m_ineq = c0.len();
        if warm {
            // The reduced QP's spans, written with its rows.
            self.span_d[..m_ineq].copy_from_slice(&self.span_red[..m_ineq]);
        } else {
            for (r, sp) in self.span_d.iter_mut().take(m_ineq).enumerate() {
                *sp = self.span[r];
            }
        }
        // Cholesky of H; unconstrained minimiser; J = L^-T (upper triangular, row-major).
        for (t, g) in self.x.iter_mut().zip(g) {
            *t = -g;
        }
        if factored {
            self.used_preparation.1 = true;
            cholesky_substitute(&self.red_chol[..n * n], &mut self.x[..n], n);
            self.work_y[..n * n].copy_from_slice(&self.red_linv[..n * n]);
        } else {
            let hchol = &mut self.hchol[..n * n];
            hchol.copy_from_slice(h);
            if !cholesky_solve(hchol, &mut self.x[..n], n) {
                return CondensedStatus::NumericalError;
            }
            lower_inverse(&self.hchol[..n * n], &mut self.work_y[..n * n], n);
        }
        self.u[..m_ineq].iter_mut().for_each(|t| *t = 0.0);
        self.act.clear();
        let max_iter = self.iterations as usize + 10 * (n + m_ineq) + 20;
        let slack = |x: &[f64], r: usize, (lo, hi, _): (usize, usize, f64)| {
            dot(&c[r * n + lo..r * n + hi], &x[lo..hi]) - c0[r]
        };
        if warm {
            let (c, c0) = (c, c0);
            self.warm_start((c, c0), m_ineq);
        }
        // Warm start: a bound on a variable that H does not couple to any other (a soft
        // bound's slack, `s >= 0`), violated at the unconstrained minimiser, is what the method
        // would add first without moving any other variable or multiplier: add every such
        // bound up front (the variable at its bound, its multiplier from its own row of
        // stationarity, J and R updated as for any addition), skipping the per-iteration
        // search and dual steps. One bound per variable; any further one is left to the loop.
        self.active[..n].iter_mut().for_each(|t| *t = 0);
        self.in_act[..m_ineq].iter_mut().for_each(|t| *t = false);
        for r in 0..m_ineq {
            let (lo, hi, _) = self.span_d[r];
            if !slack_start || hi != lo + 1 || self.active[lo] != 0 {
                continue;
            }
            let k = lo;
            let hrow = &h[k * n..(k + 1) * n];
            let decoupled = hrow.iter().enumerate().all(|(m, &t)| m == k || t == 0.0);
            let ck = c[r * n + k];
            if !decoupled || slack(&self.x, r, self.span_d[r]) >= 0.0 {
                continue;
            }
            self.active[k] = 1;
            self.x[k] = c0[r] / ck;
            self.u[r] = ((hrow[k] * self.x[k] + g[k]) / ck).max(0.0);
            for (jj, d) in self.work_h[..n].iter_mut().enumerate() {
                *d = ck * self.work_y[jj * n + k];
            }
            self.add_active(r);
        }
        loop {
            // The most violated inactive constraint (relative to its normal's size).
            let mut p = None;
            let mut worst = 0.0;
            for r in 0..m_ineq {
                let sp = self.span_d[r];
                let s = slack(&self.x, r, sp);
                let norm = sp.2;
                if s < -1e-10 * (1.0 + norm + c0[r].abs())
                    && s / (1.0 + norm) < worst
                    && !self.in_act[r]
                {
                    worst = s / (1.0 + norm);
                    p = Some(r);
                }
            }
            let Some(p) = p else {
                return CondensedStatus::Solved;
            };
            let mut up = 0.0;
            loop {
                self.iterations += 1;
                if self.iterations as usize > max_iter {
                    return CondensedStatus::MaxIterations;
                }
                let q = self.act.len();
                if q > n {
                    return CondensedStatus::NumericalError;
                }
                // d = J' n_p (over n_p's nonzeros); z = J2 d2; r = R^-1 d1.
                let (j, d) = (&self.work_y[..n * n], &mut self.work_h[..n]);
                let (lo, hi, _) = self.span_d[p];
                let cp = &c[p * n + lo..p * n + hi];
                for (jj, dt) in d.iter_mut().enumerate() {
                    *dt = dot(&j[jj * n + lo..jj * n + hi], cp);
                }
                let z = &mut self.work_z[..n];
                z.iter_mut().for_each(|t| *t = 0.0);
                for jj in q..n {
                    let dj = d[jj];
                    for (zt, jt) in z.iter_mut().zip(&j[jj * n..(jj + 1) * n]) {
                        *zt += dj * jt;
                    }
                }
                // r = R^-1 d1 by columns (R upper triangular, row-major with stride n): no
                // chain of dependent subtractions per entry.
                let r = &mut self.work_r[..q];
                let rm = &self.work_s;
                r.copy_from_slice(&d[..q]);
                for a in (0..q).rev() {
                    let ra = r[a] / rm[a * n + a];
                    r[a] = ra;
                    for b in 0..a {
                        r[b] -= rm[b * n + a] * ra;
                    }
                }
                let d_norm2: f64 = d.iter().map(|t| t * t).sum();
                let z_cp: f64 = d[q..].iter().map(|t| t * t).sum();
                // Largest dual step keeping the active multipliers nonnegative.
                let mut t2 = f64::INFINITY;
                let mut drop = None;
                for a in 0..q {
                    if r[a] > 0.0 {
                        let t = self.u[self.act[a]] / r[a];
                        if t < t2 {
                            t2 = t;
                            drop = Some(a);
                        }
                    }
                }
                let dependent = z_cp <= 1e-12 * d_norm2.max(f64::MIN_POSITIVE);
                if dependent {
                    let Some(a) = drop else {
                        return CondensedStatus::Infeasible;
                    };
                    for b in 0..q {
                        let jb = self.act[b];
                        self.u[jb] -= t2 * self.work_r[b];
                    }
                    up += t2;
                    self.drop_active(a);
                    continue;
                }
                let t1 = -slack(&self.x, p, self.span_d[p]) / z_cp;
                let t = t1.min(t2).max(0.0);
                for k in 0..n {
                    self.x[k] += t * self.work_z[k];
                }
                for b in 0..q {
                    let jb = self.act[b];
                    self.u[jb] -= t * self.work_r[b];
                }
                up += t;
                if t1 <= t2 {
                    self.u[p] = up;
                    self.add_active(p);
                    break;
                }
                if let Some(a) = drop {
                    self.drop_active(a);
                }
            }
        }
    }

    /// Starts the dual method from the rows of `guess` (`x` the unconstrained minimiser, no
    /// row active): adds each whose normal is independent of those added before (`J`, `R`
    /// updated as for any addition, no step), then solves for the minimiser on the active
    /// rows as equalities, `x = x0 + J1 w`, `w = R^-T (c0_A - N' x0)`, and their multipliers
    /// `u = R^-1 w`, dropping the most negative one until none is: the pair is then one the
    /// method could have reached (the minimiser subject to those rows, with nonnegative
    /// multipliers), and it goes on from there.
    fn warm_start(&mut self, (c, c0): (&[f64], &[f64]), m_ineq: usize) {
        let n = self.nd;
        for p in 0..m_ineq {
            if !self.guess[p] || self.act.len() >= n {
                continue;
            }
            let q = self.act.len();
            let (lo, hi, _) = self.span_d[p];
            let cp = &c[p * n + lo..p * n + hi];
            let (j, d) = (&self.work_y[..n * n], &mut self.work_h[..n]);
            for (jj, dt) in d.iter_mut().enumerate() {
                *dt = dot(&j[jj * n + lo..jj * n + hi], cp);
            }
            let d_norm2: f64 = d.iter().map(|t| t * t).sum();
            let z_cp: f64 = d[q..].iter().map(|t| t * t).sum();
            if z_cp <= 1e-10 * d_norm2.max(f64::MIN_POSITIVE) {
                continue;
            }
            self.add_active(p);
        }
        // x0, kept in trial_d.
        self.trial_d[..n].copy_from_slice(&self.x[..n]);
        loop {
            let q = self.act.len();
            if q == 0 {
                return;
            }
            // R' w = c0_A - N' x0 (R' lower triangular), then u = R^-1 w.
            let rm = &self.work_s;
            let w = &mut self.work_z[..q];
            for a in 0..q {
                let p = self.act[a];
                let (lo, hi, _) = self.span_d[p];
                let mut t = c0[p] - dot(&c[p * n + lo..p * n + hi], &self.trial_d[lo..hi]);
                for b in 0..a {
                    t -= rm[b * n + a] * w[b];
                }
                w[a] = t / rm[a * n + a];
            }
            let u = &mut self.work_r[..q];
            u.copy_from_slice(w);
            for a in (0..q).rev() {
                let ua = u[a] / rm[a * n + a];
                u[a] = ua;
                for b in 0..a {
                    u[b] -= rm[b * n + a] * ua;
                }
            }
            let mut worst = 0.0;
            let mut drop = None;
            for (a, &ua) in u.iter().enumerate() {
                if ua < worst {
                    worst = ua;
                    drop = Some(a);
                }
            }
            if let Some(a) = drop {
                self.drop_active(a);
                continue;
            }
            // x = x0 + J1 w (J column-major: column a of J is work_y[a n..]).
            self.x[..n].copy_from_slice(&self.trial_d[..n]);
            for a in 0..q {
                let wa = self.work_z[a];
                for (x, jv) in self.x[..n].iter_mut().zip(&self.work_y[a * n..(a + 1) * n]) {
                    *x += wa * jv;
                }
                self.u[self.act[a]] = self.work_r[a];
            }
            return;
        }
    }

    /// Adds constraint `p` (whose `d = J' n_p` is in `work_h`): reflects `d`'s components
    /// `q..n` onto component `q` (the same orthogonal change of `J`'s columns `q..n`, which keeps
    /// `J = L^-T Q`) and appends `d[..=q]` as `R`'s new column.
    fn add_active(&mut self, p: usize) {
        let (n, q) = (self.nd, self.act.len());
        let (j, d, rm) = (&mut self.work_y, &mut self.work_h, &mut self.work_s);
        // One nonzero beyond q (a bound on a variable H does not couple): a swap of two of
        // J's columns past the active ones (any orthogonal change of those keeps J = L^-T Q)
        // instead of a chain of rotations.
        let mut beyond = (q..n).filter(|&k| d[k] != 0.0);
        if let (Some(m), None) = (beyond.next(), beyond.next()) {
            if m != q {
                let (left, right) = j.split_at_mut(m * n);
                left[q * n..(q + 1) * n].swap_with_slice(&mut right[..n]);
                d.swap(q, m);
            }
        }
        // Then one Householder reflection of d's components q..n onto component q, the same
        // on J's columns q..n: J2 <- J2 (I - beta v v') (no chain of dependent rotations).
        let tail = &mut d[q..n];
        if tail.len() > 1 && tail[1..].iter().any(|&t| t != 0.0) {
            let norm = crate::math::sqrt(dot(tail, tail));
            let alpha = if tail[0] > 0.0 { -norm } else { norm };
            tail[0] -= alpha;
            let vv = dot(tail, tail);
            if vv > 0.0 {
                let beta = 2.0 / vv;
                let w = &mut self.work_hh[..n];
                w.iter_mut().for_each(|t| *t = 0.0);
                for (a, &va) in tail.iter().enumerate() {
                    if va != 0.0 {
                        let col = &j[(q + a) * n..(q + a + 1) * n];
                        for (t, cv) in w.iter_mut().zip(col) {
                            *t += va * cv;
                        }
                    }
                }
                for (a, &va) in tail.iter().enumerate() {
                    if va != 0.0 {
                        let f = beta * va;
                        let col = &mut j[(q + a) * n..(q + a + 1) * n];
                        for (cv, t) in col.iter_mut().zip(w.iter()) {
                            *cv -= f * t;
                        }
                    }
                }
            }
            tail[0] = alpha;
            tail[1..].iter_mut().for_each(|t| *t = 0.0);
        }
        for a in 0..=q {
            rm[a * n + q] = d[a];
        }
        self.act.push(p);
        self.in_act[p] = true;
    }

    /// Drops the `a`-th active constraint (multiplier set to 0): removes `R`'s column `a` and
    /// restores its triangular form by rotations of rows `a..q` (the same on `J`'s columns).
    fn drop_active(&mut self, a: usize) {
        let (n, q) = (self.nd, self.act.len());
        let jdx = self.act.remove(a);
        self.u[jdx] = 0.0;
        self.in_act[jdx] = false;
        let (j, rm) = (&mut self.work_y, &mut self.work_s);
        for col in a..q - 1 {
            for row in 0..=col + 1 {
                rm[row * n + col] = rm[row * n + col + 1];
            }
        }
        for k in a..q - 1 {
            let (x, y) = (rm[k * n + k], rm[(k + 1) * n + k]);
            if y == 0.0 {
                continue;
            }
            let h = givens_norm(x, y);
            let (c, s) = (x / h, y / h);
            for col in k..q - 1 {
                let (ra, rb) = (rm[k * n + col], rm[(k + 1) * n + col]);
                rm[k * n + col] = c * ra + s * rb;
                rm[(k + 1) * n + col] = -s * ra + c * rb;
            }
            let (left, right) = j.split_at_mut((k + 1) * n);
            rotate(&mut left[k * n..], &mut right[..n], c, s);
        }
    }

    /// Primal active-set method from the feasible point `clamp(0)` (no change of the iterate's
    /// moves), warm-started with the bounds that point is on: after a full RTI step and a shift
    /// they are the previous solution's active bounds.
    ///
    /// `box_factor` must hold the Cholesky factor of `h` ([`Self::solve`] calls this only
    /// after [`Self::definite`] succeeded on this `h`, in the preparation or in the solve): an
    /// iteration with every variable free solves with it. That is the factorisation the
    /// iteration would compute (`H_FF = H`, the same operations on the same data), so the
    /// result is the same bit for bit.
    fn active_set(&mut self, h: &[f64], g: &[f64], warm: bool) -> CondensedStatus {
        let n = self.n;
        for i in 0..n {
            self.x[i] = 0.0f64.clamp(self.lo[i], self.hi[i]);
            self.active[i] = if !warm {
                0
            } else if self.x[i] == self.hi[i] {
                1
            } else if self.x[i] == self.lo[i] {
                -1
            } else {
                0
            };
        }
        let max_iter = 10 * n + 20;
        self.iterations = 0;
        loop {
            self.iterations += 1;
            if self.iterations as usize > max_iter {
                return CondensedStatus::MaxIterations;
            }
            // Minimise over the free variables with the active ones fixed.
            self.free.clear();
            self.free.extend((0..n).filter(|&i| self.active[i] == 0));
            let nf = self.free.len();
            for (a, &i) in self.free.iter().enumerate() {
                let mut s = -g[i];
                for j in 0..n {
                    if self.active[j] != 0 {
                        s -= h[i * n + j] * self.x[j];
                    }
                }
                self.rhs[a] = s;
                if nf < n {
                    for (b, &j) in self.free.iter().enumerate() {
                        self.chol[a * nf + b] = h[i * n + j];
                    }
                }
            }
            if nf == n {
                cholesky_substitute(&self.box_factor, &mut self.rhs[..n], n);
            } else if !cholesky_solve(&mut self.chol[..nf * nf], &mut self.rhs[..nf], nf) {
                return CondensedStatus::NumericalError;
            }
            self.trial.copy_from_slice(&self.x);
            for (a, &i) in self.free.iter().enumerate() {
                self.trial[i] = self.rhs[a];
            }
            // Longest feasible fraction of the step towards the subspace minimiser.
            let mut alpha = 1.0f64;
            let mut blocking: Option<(usize, i8)> = None;
            for &i in &self.free {
                let p = self.trial[i] - self.x[i];
                if p > 0.0 && self.x[i] + p > self.hi[i] {
                    let a = (self.hi[i] - self.x[i]) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((i, 1));
                    }
                } else if p < 0.0 && self.x[i] + p < self.lo[i] {
                    let a = (self.lo[i] - self.x[i]) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((i, -1));
                    }
                }
            }
            let alpha = alpha.max(0.0);
            for &i in &self.free {
                self.x[i] += alpha * (self.trial[i] - self.x[i]);
            }
            if let Some((i, side)) = blocking {
                self.x[i] = if side > 0 { self.hi[i] } else { self.lo[i] };
                self.active[i] = side;
                continue;
            }
            // At the subspace minimiser: check the multipliers of the active bounds.
            self.gradient(h, g);
            let mut worst = 0.0;
            let mut release = None;
            for i in 0..n {
                // Multiplier of the active bound: grad at lower, -grad at upper; must be >= 0.
                let mu = match self.active[i] {
                    -1 => self.grad[i],
                    1 => -self.grad[i],
                    _ => continue,
                };
                if mu < worst {
                    worst = mu;
                    release = Some(i);
                }
            }
            let scale = 1e-12 * (1.0 + g.iter().fold(0.0f64, |m, t| m.max(t.abs())));
            match release {
                Some(i) if -worst > scale => self.active[i] = 0,
                _ => return CondensedStatus::Solved,
            }
        }
    }

    fn gradient(&mut self, h: &[f64], g: &[f64]) {
        let n = self.n;
        for i in 0..n {
            let mut s = g[i];
            for j in 0..n {
                s += h[i * n + j] * self.x[j];
            }
            self.grad[i] = s;
        }
    }
}

/// `(a, b) <- (c a + s b, -s a + c b)` elementwise: a Givens rotation of two columns.
fn rotate(a: &mut [f64], b: &mut [f64], c: f64, s: f64) {
    for (x, y) in a.iter_mut().zip(b.iter_mut()) {
        let (xa, yb) = (*x, *y);
        *x = c * xa + s * yb;
        *y = -s * xa + c * yb;
    }
}

/// `J = L^-T` (column-major `n x n`) for the Cholesky factor `L` (row-major, lower): column
/// `i` of `J` is row `i` of `L^-1`, and row `i` of `L^-1` is
/// `(e_i - sum_{m<i} L[i][m] row m of L^-1) / L[i][i]`.
fn lower_inverse(l: &[f64], linv: &mut [f64], n: usize) {
    linv.iter_mut().for_each(|t| *t = 0.0);
    for i in 0..n {
        let (done, rest) = linv.split_at_mut(i * n);
        let row = &mut rest[..n];
        row[i] = 1.0;
        for m in 0..i {
            let lim = l[i * n + m];
            if lim != 0.0 {
                for (t, v) in row[..=m].iter_mut().zip(&done[m * n..m * n + m + 1]) {
                    *t -= lim * v;
                }
            }
        }
        let inv = 1.0 / l[i * n + i];
        row[..=i].iter_mut().for_each(|t| *t *= inv);
    }
}

/// Solves `S y = rhs` in place for a symmetric positive definite `S` (row-major `n x n`,
/// its lower triangle overwritten by its Cholesky factor). Returns false if `S` is not
/// positive definite.
pub fn cholesky_solve(s: &mut [f64], rhs: &mut [f64], n: usize) -> bool {
    if !cholesky_factor(s, n) {
        return false;
    }
    cholesky_substitute(s, rhs, n);
    true
}

/// `S = L L'` in place (row-major `n x n`; the lower triangle and the diagonal become `L`, the
/// upper triangle is neither read nor written). Returns false if `S` is not positive definite.
pub(crate) fn cholesky_factor(s: &mut [f64], n: usize) -> bool {
    // Row by row: row i of L is zero before the first nonzero of row i of S (no fill-in to
    // the left of it), so a row with its diagonal entry only (a soft bound's slack) is free.
    for i in 0..n {
        let (done, rest) = s.split_at_mut(i * n);
        let rowi = &mut rest[..n];
        let fi = rowi[..i].iter().position(|&t| t != 0.0).unwrap_or(i);
        for j in fi..i {
            let rowj = &done[j * n..j * n + j + 1];
            let t = rowi[j]
                - rowi[fi..j]
                    .iter()
                    .zip(&rowj[fi..j])
                    .map(|(a, b)| a * b)
                    .sum::<f64>();
            rowi[j] = t / rowj[j];
        }
        let d = rowi[i] - rowi[fi..i].iter().map(|t| t * t).sum::<f64>();
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return false;
        }
        rowi[i] = crate::math::sqrt(d);
    }
    true
}

/// `x <- (L L')^{-1} x` in place, for the Cholesky factor `L` (row-major, lower). Always
/// inlined: the Riccati stage kernels call it with constant sizes.
#[inline(always)]
pub(crate) fn cholesky_substitute(l: &[f64], x: &mut [f64], n: usize) {
    for i in 0..n {
        let mut t = x[i];
        for k in 0..i {
            t -= l[i * n + k] * x[k];
        }
        x[i] = t / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut t = x[i];
        for k in i + 1..n {
            t -= l[k * n + i] * x[k];
        }
        x[i] = t / l[i * n + i];
    }
}
