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
    /// Multipliers of the general inequalities (0 when inactive).
    u: Vec<f64>,
    /// Active general inequalities, in order of addition.
    act: Vec<usize>,
    /// Cholesky factor of `H` (row-major, lower).
    hchol: Vec<f64>,
    work_y: Vec<f64>,
    work_s: Vec<f64>,
    work_h: Vec<f64>,
    work_z: Vec<f64>,
    work_r: Vec<f64>,
    /// Inequality multipliers in the sparse QP's convention (one per inequality row).
    pub z_in: Vec<f64>,
    /// Active-set iterations of the last solve.
    pub iterations: u32,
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
            act: Vec::with_capacity(n + 1),
            hchol: vec![0.0; n * n],
            work_y: vec![0.0; n * (n + 1)],
            work_s: vec![0.0; (n + 1) * (n + 1)],
            work_h: vec![0.0; n],
            work_z: vec![0.0; n],
            work_r: vec![0.0; n + 1],
            z_in: vec![0.0; n_in],
            iterations: 0,
        }
    }

    /// Solves the condensed QP of `cond` (its `h`, `g`, `ain_s`, `b_c`). `rows`: per inequality
    /// row, (condensed variable, +1 upper / -1 lower) when every inequality is an input bound
    /// (the box method), else empty (the general method).
    pub fn solve(&mut self, cond: &Condensing, rows: &[(usize, i8)]) -> CondensedStatus {
        if cond.h.iter().chain(&cond.g).any(|t| !t.is_finite()) {
            return CondensedStatus::NumericalError;
        }
        self.z_in.iter_mut().for_each(|t| *t = 0.0);
        if rows.is_empty() {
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
        let status = self.active_set(&cond.h, &cond.g);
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
    /// inequalities `C dv >= c0` (each sparse row `A_r d <= b_r` condensed), with the
    /// projections recomputed from `H`'s Cholesky factor at each step (`n` is small).
    fn general(&mut self, cond: &Condensing) -> CondensedStatus {
        let n = self.n;
        let m_ineq = self.c0.len();
        // C = -(A_in S), c0 = -b_c.
        for (c, a) in self.c.iter_mut().zip(&cond.ain_s) {
            *c = -a;
        }
        for (c0, b) in self.c0.iter_mut().zip(&cond.b_c) {
            *c0 = -b;
        }
        if self.c.iter().chain(&self.c0).any(|t| !t.is_finite()) {
            return CondensedStatus::NumericalError;
        }
        // Cholesky of H; unconstrained minimiser.
        self.hchol.copy_from_slice(&cond.h);
        for (t, g) in self.x.iter_mut().zip(&cond.g) {
            *t = -g;
        }
        if !cholesky_solve(&mut self.hchol, &mut self.x, n) {
            return CondensedStatus::NumericalError;
        }
        self.u.iter_mut().for_each(|t| *t = 0.0);
        self.act.clear();
        let max_iter = 10 * (n + m_ineq) + 20;
        self.iterations = 0;
        let slack = |c: &[f64], c0: &[f64], x: &[f64], r: usize| -> f64 {
            let mut s = -c0[r];
            for k in 0..n {
                s += c[r * n + k] * x[k];
            }
            s
        };
        loop {
            // The most violated inactive constraint (relative to its normal's size).
            let mut p = None;
            let mut worst = 0.0;
            for r in 0..m_ineq {
                if self.act.contains(&r) {
                    continue;
                }
                let norm = (0..n).map(|k| self.c[r * n + k].abs()).fold(0.0, f64::max);
                let s = slack(&self.c, &self.c0, &self.x, r);
                if s < -1e-10 * (1.0 + norm + self.c0[r].abs()) && s / (1.0 + norm) < worst {
                    worst = s / (1.0 + norm);
                    p = Some(r);
                }
            }
            let Some(p) = p else {
                for (z, &u) in self.z_in.iter_mut().zip(&self.u) {
                    *z = u.max(0.0);
                }
                return CondensedStatus::Solved;
            };
            let mut up = 0.0;
            loop {
                self.iterations += 1;
                if self.iterations as usize > max_iter {
                    return CondensedStatus::MaxIterations;
                }
                let q = self.act.len();
                // At most n linearly independent constraints can be active; more means the
                // active set became degenerate (e.g. an input bound and a rate bound on the same
                // move). The workspace holds n columns: report a numerical failure (the QP layer
                // then solves this QP with Clarabel) instead of indexing past it.
                if q > n {
                    return CondensedStatus::NumericalError;
                }
                // h = H^{-1} c_p; Y = H^{-1} N; S = N' Y; r = S^{-1} N' h; z = h - Y r.
                self.work_h.copy_from_slice(&self.c[p * n..(p + 1) * n]);
                cholesky_substitute(&self.hchol, &mut self.work_h, n);
                for (a, &j) in self.act.iter().enumerate() {
                    let col = &mut self.work_y[a * n..(a + 1) * n];
                    col.copy_from_slice(&self.c[j * n..(j + 1) * n]);
                    cholesky_substitute(&self.hchol, col, n);
                }
                for (a, &ja) in self.act.iter().enumerate() {
                    let mut t = 0.0;
                    for k in 0..n {
                        t += self.c[ja * n + k] * self.work_h[k];
                    }
                    self.work_r[a] = t;
                    for b in 0..q {
                        let mut t = 0.0;
                        for k in 0..n {
                            t += self.c[ja * n + k] * self.work_y[b * n + k];
                        }
                        self.work_s[a * q + b] = t;
                    }
                }
                if q > 0 && !cholesky_solve(&mut self.work_s[..q * q], &mut self.work_r[..q], q) {
                    return CondensedStatus::NumericalError;
                }
                for k in 0..n {
                    let mut t = self.work_h[k];
                    for a in 0..q {
                        t -= self.work_y[a * n + k] * self.work_r[a];
                    }
                    self.work_z[k] = t;
                }
                let cp_h: f64 = (0..n).map(|k| self.c[p * n + k] * self.work_h[k]).sum();
                let z_cp: f64 = (0..n).map(|k| self.c[p * n + k] * self.work_z[k]).sum();
                // Largest dual step keeping the active multipliers nonnegative.
                let mut t2 = f64::INFINITY;
                let mut drop = None;
                for a in 0..q {
                    if self.work_r[a] > 0.0 {
                        let t = self.u[self.act[a]] / self.work_r[a];
                        if t < t2 {
                            t2 = t;
                            drop = Some(a);
                        }
                    }
                }
                let dependent = z_cp <= 1e-12 * cp_h.max(f64::MIN_POSITIVE);
                if dependent {
                    let Some(a) = drop else {
                        return CondensedStatus::Infeasible;
                    };
                    for b in 0..q {
                        let j = self.act[b];
                        self.u[j] -= t2 * self.work_r[b];
                    }
                    up += t2;
                    let j = self.act.remove(a);
                    self.u[j] = 0.0;
                    continue;
                }
                let t1 = -slack(&self.c, &self.c0, &self.x, p) / z_cp;
                let t = t1.min(t2).max(0.0);
                for k in 0..n {
                    self.x[k] += t * self.work_z[k];
                }
                for b in 0..q {
                    let j = self.act[b];
                    self.u[j] -= t * self.work_r[b];
                }
                up += t;
                if t1 <= t2 {
                    self.u[p] = up;
                    self.act.push(p);
                    break;
                }
                if let Some(a) = drop {
                    let j = self.act.remove(a);
                    self.u[j] = 0.0;
                }
            }
        }
    }

    /// Primal active-set method from the feasible point `clamp(0)` (no change of the iterate's
    /// moves), warm-started with the bounds that point is on: after a full RTI step and a shift
    /// they are the previous solution's active bounds.
    fn active_set(&mut self, h: &[f64], g: &[f64]) -> CondensedStatus {
        let n = self.n;
        for i in 0..n {
            self.x[i] = 0.0f64.clamp(self.lo[i], self.hi[i]);
            self.active[i] = if self.x[i] == self.hi[i] {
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
                for (b, &j) in self.free.iter().enumerate() {
                    self.chol[a * nf + b] = h[i * n + j];
                }
            }
            if !cholesky_solve(&mut self.chol[..nf * nf], &mut self.rhs[..nf], nf) {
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

/// Solves `S y = rhs` in place for a symmetric positive definite `S` (row-major `n x n`,
/// overwritten by its Cholesky factor). Returns false if `S` is not positive definite.
pub(crate) fn cholesky_solve(s: &mut [f64], rhs: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = s[j * n + j];
        for k in 0..j {
            d -= s[j * n + k] * s[j * n + k];
        }
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        s[j * n + j] = d;
        for i in j + 1..n {
            let mut t = s[i * n + j];
            for k in 0..j {
                t -= s[i * n + k] * s[j * n + k];
            }
            s[i * n + j] = t / d;
        }
    }
    cholesky_substitute(s, rhs, n);
    true
}

/// `x <- (L L')^{-1} x` in place, for the Cholesky factor `L` (row-major, lower).
fn cholesky_substitute(l: &[f64], x: &mut [f64], n: usize) {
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
