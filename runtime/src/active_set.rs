//! The condensed QP for the common case where the only inequalities are bounds on the input
//! moves: the states are eliminated through the linearised dynamics, leaving a dense,
//! strictly convex QP in the `Hc * NU` moves with box constraints, solved exactly by a primal
//! active-set method. Its solution and multipliers are returned in the sparse QP's layout and
//! sign convention (Clarabel's: `P d + q + A' z = 0`, `z >= 0` on the inequality rows), so the
//! SQP's KKT residual, line search and step are the same for both paths.
//!
//! Elimination: `dx(i) = e(i) + G(i) dv` with `e(0) = dx(0)`, `G(0) = 0`,
//! `e(i+1) = A(i) e(i) + c(i)`, `G(i+1) = A(i) G(i) + B(i) S(b(i))` (`c(i)` the continuity defect,
//! `S(j)` the selector of move `j`). With `M = [G; I]` and `d = M dv + [e; 0]` the sparse QP's
//! `1/2 d' P d + q' d` becomes `1/2 dv' H dv + g' dv` with `H = M' P M`, `g = M'(P [e; 0] + q)`.
//! The equality multipliers follow from the state columns of the stationarity condition by a
//! backward recursion (the costates).

use alloc::vec;
use alloc::vec::Vec;

/// Workspace of the condensed box-constrained QP (all buffers allocated once).
#[derive(Clone, Debug)]
pub(crate) struct CondensedBox {
    nx: usize,
    hp: usize,
    /// Number of condensed variables (`Hc * NU`).
    n: usize,
    /// Number of sparse variables (`(Hp + 1) NX + Hc NU`).
    n_var: usize,
    /// Free move of stage `i`: `min(i, Hc - 1)`.
    block: Vec<usize>,
    nu: usize,
    /// `M` (n_var x n), column-major.
    m: Vec<f64>,
    /// `[e; 0]` (n_var).
    e: Vec<f64>,
    /// `P M` (n_var x n), column-major.
    pm: Vec<f64>,
    /// `P [e; 0] + q` (n_var).
    pe: Vec<f64>,
    h: Vec<f64>,
    g: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Active state per variable: 0 free, -1 at lower, +1 at upper.
    active: Vec<i8>,
    x: Vec<f64>,
    trial: Vec<f64>,
    grad: Vec<f64>,
    chol: Vec<f64>,
    rhs: Vec<f64>,
    free: Vec<usize>,
    /// General inequalities `C dv >= c0` (row-major `m_ineq x n`), for the general method.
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
    /// The sparse step `d` (n_var).
    pub step: Vec<f64>,
    /// Multipliers in the sparse layout (rows of the sparse QP).
    pub z: Vec<f64>,
    /// Active-set iterations of the last solve.
    pub iterations: u32,
}

/// What the condensed solve needs from the sparse QP.
pub(crate) struct SparseView<'a> {
    /// Upper triangle of `P`, CSC.
    pub p_colptr: &'a [usize],
    pub p_rowval: &'a [usize],
    pub p_nzval: &'a [f64],
    pub q: &'a [f64],
    pub b: &'a [f64],
    /// `A(i)[k][l]` for flat `(i * NX + k) * NX + l`.
    pub a_of: &'a dyn Fn(usize) -> f64,
    /// `B(i)[k][m]` for flat `(i * NX + k) * NU + m`.
    pub b_of: &'a dyn Fn(usize) -> f64,
    /// The sparse `A`, CSC (for the inequality rows and `A' z`).
    pub a_colptr: &'a [usize],
    pub a_rowval: &'a [usize],
    pub a_nzval: &'a [f64],
    /// Per inequality row: (condensed variable, +1 upper / -1 lower) when every inequality is
    /// an input bound (the box method), else empty (the general method).
    pub rows: &'a [(usize, i8)],
    pub n_eq: usize,
}

/// Outcome of the condensed solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CondensedStatus {
    Solved,
    Infeasible,
    MaxIterations,
    NumericalError,
}

impl CondensedBox {
    /// `stage_moves[i]`: the free move of stage `i` (move blocking), nondecreasing from 0.
    pub fn new(nx: usize, nu: usize, hp: usize, stage_moves: &[usize], m_rows: usize) -> Self {
        let hc = stage_moves.last().map_or(0, |&j| j + 1);
        let n = hc * nu;
        let n_eq = nx * (hp + 1);
        let n_var = (hp + 1) * nx + n;
        CondensedBox {
            nx,
            hp,
            n,
            n_var,
            block: stage_moves.to_vec(),
            nu,
            m: vec![0.0; n_var * n],
            e: vec![0.0; n_var],
            pm: vec![0.0; n_var * n],
            pe: vec![0.0; n_var],
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            lo: vec![f64::NEG_INFINITY; n],
            hi: vec![f64::INFINITY; n],
            active: vec![0; n],
            x: vec![0.0; n],
            trial: vec![0.0; n],
            grad: vec![0.0; n],
            chol: vec![0.0; n * n],
            rhs: vec![0.0; n],
            free: Vec::with_capacity(n),
            c: vec![0.0; m_rows.saturating_sub(n_eq) * n],
            c0: vec![0.0; m_rows.saturating_sub(n_eq)],
            u: vec![0.0; m_rows.saturating_sub(n_eq)],
            act: Vec::with_capacity(n),
            hchol: vec![0.0; n * n],
            work_y: vec![0.0; n * n],
            work_s: vec![0.0; n * n],
            work_h: vec![0.0; n],
            work_z: vec![0.0; n],
            work_r: vec![0.0; n],
            step: vec![0.0; n_var],
            z: vec![0.0; m_rows],
            iterations: 0,
        }
    }

    /// `y = P x` for the symmetric `P` stored as its upper triangle.
    fn p_times(v: &SparseView<'_>, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|t| *t = 0.0);
        for c in 0..x.len() {
            for idx in v.p_colptr[c]..v.p_colptr[c + 1] {
                let r = v.p_rowval[idx];
                let val = v.p_nzval[idx];
                y[r] += val * x[c];
                if r != c {
                    y[c] += val * x[r];
                }
            }
        }
    }

    pub fn solve(&mut self, v: &SparseView<'_>) -> CondensedStatus {
        let (nx, nu, hp, n, n_var) = (self.nx, self.nu, self.hp, self.n, self.n_var);
        // Elimination: e and G (as the state rows of M), then the identity rows of M.
        self.m.iter_mut().for_each(|t| *t = 0.0);
        self.e.iter_mut().for_each(|t| *t = 0.0);
        self.e[..nx].copy_from_slice(&v.b[..nx]);
        for i in 0..hp {
            let (cur, next) = (i * nx, (i + 1) * nx);
            let bj = self.block[i];
            for k in 0..nx {
                let mut s = v.b[nx + i * nx + k];
                for l in 0..nx {
                    s += (v.a_of)((i * nx + k) * nx + l) * self.e[cur + l];
                }
                self.e[next + k] = s;
                for col in 0..n {
                    let mut s = 0.0;
                    for l in 0..nx {
                        s += (v.a_of)((i * nx + k) * nx + l) * self.m[col * n_var + cur + l];
                    }
                    if col / nu == bj {
                        s += (v.b_of)((i * nx + k) * nu + col % nu);
                    }
                    self.m[col * n_var + next + k] = s;
                }
            }
        }
        let v0 = (hp + 1) * nx;
        for col in 0..n {
            self.m[col * n_var + v0 + col] = 1.0;
        }
        // H = M' P M, g = M' (P e + q).
        for col in 0..n {
            let (mc, pmc) = (
                &self.m[col * n_var..(col + 1) * n_var],
                &mut self.pm[col * n_var..(col + 1) * n_var],
            );
            Self::p_times(v, mc, pmc);
        }
        Self::p_times(v, &self.e, &mut self.pe);
        for (t, qv) in self.pe.iter_mut().zip(v.q) {
            *t += qv;
        }
        for r in 0..n {
            for c in 0..n {
                let mut s = 0.0;
                for k in 0..n_var {
                    s += self.m[r * n_var + k] * self.pm[c * n_var + k];
                }
                self.h[r * n + c] = s;
            }
            let mut s = 0.0;
            for k in 0..n_var {
                s += self.m[r * n_var + k] * self.pe[k];
            }
            self.g[r] = s;
        }
        // Symmetrise against round-off.
        for r in 0..n {
            for c in r + 1..n {
                let avg = 0.5 * (self.h[r * n + c] + self.h[c * n + r]);
                self.h[r * n + c] = avg;
                self.h[c * n + r] = avg;
            }
        }
        if v.rows.is_empty() {
            let status = self.general(v);
            if status != CondensedStatus::Solved {
                return status;
            }
            return self.recover(v);
        }
        // Box bounds on dv from the inequality rows (b = hi - v for upper, v - lo for lower).
        self.lo.iter_mut().for_each(|t| *t = f64::NEG_INFINITY);
        self.hi.iter_mut().for_each(|t| *t = f64::INFINITY);
        for (r, &(var, side)) in v.rows.iter().enumerate() {
            let bv = v.b[v.n_eq + r];
            if side > 0 {
                self.hi[var] = self.hi[var].min(bv);
            } else {
                self.lo[var] = self.lo[var].max(-bv);
            }
        }
        if self
            .h
            .iter()
            .chain(&self.g)
            .chain(&self.lo)
            .chain(&self.hi)
            .any(|t| t.is_nan())
            || self.lo.iter().zip(&self.hi).any(|(l, h)| l > h)
        {
            return CondensedStatus::NumericalError;
        }
        let status = self.active_set();
        if status != CondensedStatus::Solved {
            return status;
        }
        self.recover(v)
    }

    /// `H^{-1} x` in place, from the stored Cholesky factor.
    fn h_solve(hchol: &[f64], x: &mut [f64], n: usize) {
        for i in 0..n {
            let mut t = x[i];
            for k in 0..i {
                t -= hchol[i * n + k] * x[k];
            }
            x[i] = t / hchol[i * n + i];
        }
        for i in (0..n).rev() {
            let mut t = x[i];
            for k in i + 1..n {
                t -= hchol[k * n + i] * x[k];
            }
            x[i] = t / hchol[i * n + i];
        }
    }

    /// Goldfarb and Idnani's dual active-set method (Math. Prog. 27, 1983) for general
    /// inequalities `C dv >= c0` (each sparse row `A_r d <= b_r` condensed), with the
    /// projections recomputed from `H`'s Cholesky factor at each step (`n` is small).
    fn general(&mut self, v: &SparseView<'_>) -> CondensedStatus {
        let (n, n_var, n_eq) = (self.n, self.n_var, v.n_eq);
        let m_ineq = self.c0.len();
        // C = -(A_ineq M), c0 = -(b - A_ineq e).
        self.c.iter_mut().for_each(|t| *t = 0.0);
        for r in 0..m_ineq {
            self.c0[r] = -v.b[n_eq + r];
        }
        for col in 0..n_var {
            for idx in v.a_colptr[col]..v.a_colptr[col + 1] {
                let row = v.a_rowval[idx];
                if row < n_eq {
                    continue;
                }
                let (r, val) = (row - n_eq, v.a_nzval[idx]);
                for k in 0..n {
                    self.c[r * n + k] -= val * self.m[k * n_var + col];
                }
                self.c0[r] += val * self.e[col];
            }
        }
        if self
            .h
            .iter()
            .chain(&self.g)
            .chain(&self.c)
            .chain(&self.c0)
            .any(|t| !t.is_finite())
        {
            return CondensedStatus::NumericalError;
        }
        // Cholesky of H; unconstrained minimiser.
        self.hchol.copy_from_slice(&self.h);
        for (t, g) in self.x.iter_mut().zip(&self.g) {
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
                Self::h_solve(&self.hchol, &mut self.work_h, n);
                for (a, &j) in self.act.iter().enumerate() {
                    let col = &mut self.work_y[a * n..(a + 1) * n];
                    col.copy_from_slice(&self.c[j * n..(j + 1) * n]);
                    Self::h_solve(&self.hchol, col, n);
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

    /// Primal active-set method from the feasible point `clamp(0)`.
    fn active_set(&mut self) -> CondensedStatus {
        let n = self.n;
        for i in 0..n {
            self.x[i] = 0.0f64.clamp(self.lo[i], self.hi[i]);
            self.active[i] = 0;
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
                let mut s = -self.g[i];
                for j in 0..n {
                    if self.active[j] != 0 {
                        s -= self.h[i * n + j] * self.x[j];
                    }
                }
                self.rhs[a] = s;
                for (b, &j) in self.free.iter().enumerate() {
                    self.chol[a * nf + b] = self.h[i * n + j];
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
            self.gradient();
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
            let scale = 1e-12 * (1.0 + self.g.iter().fold(0.0f64, |m, t| m.max(t.abs())));
            match release {
                Some(i) if -worst > scale => self.active[i] = 0,
                _ => return CondensedStatus::Solved,
            }
        }
    }

    fn gradient(&mut self) {
        let n = self.n;
        for i in 0..n {
            let mut s = self.g[i];
            for j in 0..n {
                s += self.h[i * n + j] * self.x[j];
            }
            self.grad[i] = s;
        }
    }

    /// The sparse step `d = M dv + e` and the multipliers in the sparse convention.
    fn recover(&mut self, v: &SparseView<'_>) -> CondensedStatus {
        let (nx, hp, n, n_var) = (self.nx, self.hp, self.n, self.n_var);
        for k in 0..n_var {
            let mut s = self.e[k];
            for col in 0..n {
                s += self.m[col * n_var + k] * self.x[col];
            }
            self.step[k] = s;
        }
        // Inequality multipliers (Clarabel's sign): the box method's from the reduced
        // gradient, the general method's directly.
        self.z.iter_mut().for_each(|t| *t = 0.0);
        if v.rows.is_empty() {
            for (r, &u) in self.u.iter().enumerate() {
                self.z[v.n_eq + r] = u.max(0.0);
            }
        } else {
            self.gradient();
            for (r, &(var, side)) in v.rows.iter().enumerate() {
                self.z[v.n_eq + r] = if self.active[var] == side {
                    (-(side as f64) * self.grad[var]).max(0.0)
                } else {
                    0.0
                };
            }
        }
        // w = P d + q + A_ineq' z_ineq (reuse pe).
        Self::p_times(v, &self.step, &mut self.pe);
        for (t, qv) in self.pe.iter_mut().zip(v.q) {
            *t += qv;
        }
        for col in 0..n_var {
            for idx in v.a_colptr[col]..v.a_colptr[col + 1] {
                let row = v.a_rowval[idx];
                if row >= v.n_eq {
                    self.pe[col] += v.a_nzval[idx] * self.z[row];
                }
            }
        }
        // Costates: row block c(i) (continuity i, rows nx + i nx ..) has +I on x(i+1) and
        // -A(i) on x(i); column x(i+1): w + z_c(i) - A(i+1)' z_c(i+1) = 0.
        for i in (0..hp).rev() {
            let row = nx + i * nx;
            for k in 0..nx {
                let mut s = -self.pe[(i + 1) * nx + k];
                if i + 1 < hp {
                    let next = nx + (i + 1) * nx;
                    for l in 0..nx {
                        s += (v.a_of)(((i + 1) * nx + l) * nx + k) * self.z[next + l];
                    }
                }
                self.z[row + k] = s;
            }
        }
        // Initial-state rows: column x(0): w + z_init - A(0)' z_c(0) = 0.
        for k in 0..nx {
            let mut s = -self.pe[k];
            for l in 0..nx {
                s += (v.a_of)(l * nx + k) * self.z[nx + l];
            }
            self.z[k] = s;
        }
        if self.step.iter().chain(&self.z).all(|t| t.is_finite()) {
            CondensedStatus::Solved
        } else {
            CondensedStatus::NumericalError
        }
    }
}

/// Solves `S y = rhs` in place for a symmetric positive definite `S` (row-major `n x n`,
/// overwritten by its Cholesky factor). Returns false if `S` is not positive definite.
fn cholesky_solve(s: &mut [f64], rhs: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = s[j * n + j];
        for k in 0..j {
            d -= s[j * n + k] * s[j * n + k];
        }
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = crate::math::sqrt(d);
        s[j * n + j] = d;
        for i in j + 1..n {
            let mut t = s[i * n + j];
            for k in 0..j {
                t -= s[i * n + k] * s[j * n + k];
            }
            s[i * n + j] = t / d;
        }
    }
    for i in 0..n {
        let mut t = rhs[i];
        for k in 0..i {
            t -= s[i * n + k] * rhs[k];
        }
        rhs[i] = t / s[i * n + i];
    }
    for i in (0..n).rev() {
        let mut t = rhs[i];
        for k in i + 1..n {
            t -= s[k * n + i] * rhs[k];
        }
        rhs[i] = t / s[i * n + i];
    }
    true
}
