//! The condensed form of the multiple-shooting QP.
//!
//! With `y = [dv; ds]` (moves and slacks) the linearised dynamics give every state increment
//! as `dx(i) = T(i) y + t(i)` (`T(0) = 0`, `t(0) = x_hat - x(0)`,
//! `T(i+1) = A(i) T(i) + B(i) E(b(i))`, `t(i+1) = A(i) t(i) + c(i)`), so the sparse QP's step is
//! `d = S y + s` with `S = [T; I]`, `s = [t; 0]`. Clarabel then solves
//! `min 1/2 y' (S'PS) y + (S'(P s + q))' y` subject to the inequality rows `A_in S y <= b_in -
//! A_in s`: `Hc * NU + slacks` variables instead of `(Hp+1) NX + Hc NU + slacks`. The step is
//! expanded back to `d`, and the equality multipliers are recovered by the backward
//! (adjoint) recursion of the sparse QP's stationarity in the states, so the SQP's KKT
//! residual and merit function work unchanged. Everything is built from the sparse QP's own
//! arrays (same `P`, `q`, `A`, `b`), so the two forms solve the same problem.

use crate::qp::QpStatus;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};

/// The sparse QP's arrays, borrowed.
pub(crate) struct SparseView<'a> {
    pub p: &'a CscMatrix<f64>,
    pub a: &'a CscMatrix<f64>,
    pub q: &'a [f64],
    pub b: &'a [f64],
    pub idx_a: &'a [usize],
    pub idx_b: &'a [usize],
    /// Index of the first non-state variable (`(Hp+1) NX`).
    pub v_offset: usize,
    /// The free move of each stage `0..Hp` (move blocking).
    pub stage_moves: &'a [usize],
}

/// Workspace of the condensed solve (all buffers allocated once).
pub(crate) struct Condensed {
    nx: usize,
    nu: usize,
    hp: usize,
    n_var: usize,
    n_in: usize,
    n_eq: usize,
    n_y: usize,
    /// `T`, row-major `(Hp+1) NX x n_y`.
    t_mat: Vec<f64>,
    t_vec: Vec<f64>,
    w: Vec<f64>,
    col: Vec<f64>,
    pcol: Vec<f64>,
    g: Vec<f64>,
    /// Dense `S'PS`, column-major.
    h: Vec<f64>,
    p_c: CscMatrix<f64>,
    a_c: CscMatrix<f64>,
    /// `nzval` index of `A_c[ri][k]` at `k * n_in + ri` (`usize::MAX`: structurally zero).
    a_map: Vec<usize>,
    b_c: Vec<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// The expanded step `d`.
    pub step: Vec<f64>,
    /// All multipliers of the sparse QP (equalities, then inequalities).
    pub z: Vec<f64>,
    pub has_solution: bool,
    pub iterations: u32,
}

/// `y = P x` for `P` given by its upper triangle.
fn symmetric_mul(p: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    for c in 0..p.n {
        for idx in p.colptr[c]..p.colptr[c + 1] {
            let (r, v) = (p.rowval[idx], p.nzval[idx]);
            y[r] += v * x[c];
            if r != c {
                y[c] += v * x[r];
            }
        }
    }
}

fn dense_upper_csc(n: usize) -> CscMatrix<f64> {
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::new();
    for c in 0..n {
        rowval.extend(0..c + 1);
        colptr[c + 1] = rowval.len();
    }
    let nnz = rowval.len();
    CscMatrix::new(n, n, colptr, rowval, vec![0.0; nnz])
}

impl Condensed {
    /// Allocates the workspace; the pattern of `A_in S` follows from the sparse `a`'s pattern
    /// (a row on the state of stage `i` depends on the moves of stages `0..i`).
    pub fn new(
        dims: (usize, usize, usize),
        stage_moves: &[usize],
        a: &CscMatrix<f64>,
        n_var: usize,
        n_in: usize,
        n_eq: usize,
    ) -> Self {
        let (nx, nu, hp) = dims;
        let x_end = (hp + 1) * nx;
        let n_y = n_var - x_end;
        let mut mask = vec![false; n_in * n_y];
        for c in 0..n_var {
            for idx in a.colptr[c]..a.colptr[c + 1] {
                let r = a.rowval[idx];
                if r < n_eq {
                    continue;
                }
                let ri = r - n_eq;
                if c < x_end {
                    let stage = c / nx;
                    if stage > 0 {
                        let last_move = stage_moves[stage - 1];
                        for k in 0..(last_move + 1) * nu {
                            mask[k * n_in + ri] = true;
                        }
                    }
                } else {
                    mask[(c - x_end) * n_in + ri] = true;
                }
            }
        }
        let mut colptr = vec![0usize; n_y + 1];
        let mut rowval = Vec::new();
        let mut a_map = vec![usize::MAX; n_in * n_y];
        for k in 0..n_y {
            for ri in 0..n_in {
                if mask[k * n_in + ri] {
                    a_map[k * n_in + ri] = rowval.len();
                    rowval.push(ri);
                }
            }
            colptr[k + 1] = rowval.len();
        }
        let nnz = rowval.len();
        let a_c = CscMatrix::new(n_in, n_y, colptr, rowval, vec![0.0; nnz]);
        Condensed {
            nx,
            nu,
            hp,
            n_var,
            n_in,
            n_eq,
            n_y,
            t_mat: vec![0.0; x_end * n_y],
            t_vec: vec![0.0; x_end],
            w: vec![0.0; n_var],
            col: vec![0.0; n_var],
            pcol: vec![0.0; n_var],
            g: vec![0.0; n_y],
            h: vec![0.0; n_y * n_y],
            p_c: dense_upper_csc(n_y),
            a_c,
            a_map,
            b_c: vec![0.0; n_in],
            solver: None,
            step: vec![0.0; n_var],
            z: vec![0.0; n_eq + n_in],
            has_solution: false,
            iterations: 0,
        }
    }

    #[inline]
    fn a_entry(&self, v: &SparseView<'_>, i: usize, k: usize, l: usize) -> f64 {
        -v.a.nzval[v.idx_a[(i * self.nx + k) * self.nx + l]]
    }

    #[inline]
    fn b_entry(&self, v: &SparseView<'_>, i: usize, k: usize, m: usize) -> f64 {
        -v.a.nzval[v.idx_b[(i * self.nx + k) * self.nu + m]]
    }

    /// Condenses, solves and expands.
    pub fn solve(&mut self, v: &SparseView<'_>, settings: &DefaultSettings<f64>) -> QpStatus {
        let (nx, nu, hp, n_y) = (self.nx, self.nu, self.hp, self.n_y);
        let x_end = v.v_offset;
        self.has_solution = false;
        // T and t by the forward recursion.
        self.t_mat[..nx * n_y].iter_mut().for_each(|e| *e = 0.0);
        self.t_vec[..nx].copy_from_slice(&v.b[..nx]);
        for i in 0..hp {
            let bj = v.stage_moves[i];
            for k in 0..nx {
                let row = (i + 1) * nx + k;
                let mut tv = v.b[nx + i * nx + k];
                for l in 0..nx {
                    tv += self.a_entry(v, i, k, l) * self.t_vec[i * nx + l];
                }
                self.t_vec[row] = tv;
                for c in 0..n_y {
                    let mut acc = 0.0;
                    for l in 0..nx {
                        acc += self.a_entry(v, i, k, l) * self.t_mat[(i * nx + l) * n_y + c];
                    }
                    self.t_mat[row * n_y + c] = acc;
                }
                for m in 0..nu {
                    self.t_mat[row * n_y + bj * nu + m] += self.b_entry(v, i, k, m);
                }
            }
        }
        // g = S'(P s + q).
        self.col[..x_end].copy_from_slice(&self.t_vec);
        self.col[x_end..].iter_mut().for_each(|e| *e = 0.0);
        symmetric_mul(v.p, &self.col, &mut self.w);
        for (w, q) in self.w.iter_mut().zip(v.q) {
            *w += q;
        }
        for k in 0..n_y {
            let mut acc = self.w[x_end + k];
            for x in 0..x_end {
                acc += self.t_mat[x * n_y + k] * self.w[x];
            }
            self.g[k] = acc;
        }
        // H = S'PS, column by column.
        for j in 0..n_y {
            for x in 0..x_end {
                self.col[x] = self.t_mat[x * n_y + j];
            }
            self.col[x_end..].iter_mut().for_each(|e| *e = 0.0);
            self.col[x_end + j] = 1.0;
            symmetric_mul(v.p, &self.col, &mut self.pcol);
            for k in 0..n_y {
                let mut acc = self.pcol[x_end + k];
                for x in 0..x_end {
                    acc += self.t_mat[x * n_y + k] * self.pcol[x];
                }
                self.h[j * n_y + k] = acc;
            }
        }
        // Inequalities: A_in S y <= b_in - A_in s.
        let n_in = self.n_in;
        self.a_c.nzval.iter_mut().for_each(|e| *e = 0.0);
        self.b_c.copy_from_slice(&v.b[self.n_eq..]);
        for c in 0..self.n_var {
            for idx in v.a.colptr[c]..v.a.colptr[c + 1] {
                let r = v.a.rowval[idx];
                if r < self.n_eq {
                    continue;
                }
                let (ri, val) = (r - self.n_eq, v.a.nzval[idx]);
                if c < x_end {
                    for k in 0..n_y {
                        let at = self.a_map[k * n_in + ri];
                        if at != usize::MAX {
                            self.a_c.nzval[at] += val * self.t_mat[c * n_y + k];
                        }
                    }
                    self.b_c[ri] -= val * self.t_vec[c];
                } else {
                    self.a_c.nzval[self.a_map[(c - x_end) * n_in + ri]] += val;
                }
            }
        }
        // P_c: the upper triangle of H, column by column.
        let mut idx = 0;
        for j in 0..n_y {
            for i in 0..=j {
                self.p_c.nzval[idx] = 0.5 * (self.h[j * n_y + i] + self.h[i * n_y + j]);
                idx += 1;
            }
        }
        let status = if n_in == 0 {
            self.iterations = 0;
            self.solve_unconstrained()
        } else {
            self.solve_clarabel(settings)
        };
        if !status.is_usable() {
            return status;
        }
        // Expand the step: d = S y + s.
        for x in 0..x_end {
            let mut acc = self.t_vec[x];
            for k in 0..n_y {
                acc += self.t_mat[x * n_y + k] * self.step[x_end + k];
            }
            self.step[x] = acc;
        }
        // Multipliers: r = P d + q + A_in' mu on the states, then the adjoint recursion.
        symmetric_mul(v.p, &self.step, &mut self.pcol);
        for (r, q) in self.pcol.iter_mut().zip(v.q) {
            *r += q;
        }
        for c in 0..x_end {
            for idx in v.a.colptr[c]..v.a.colptr[c + 1] {
                let r = v.a.rowval[idx];
                if r >= self.n_eq {
                    self.pcol[c] += v.a.nzval[idx] * self.z[r];
                }
            }
        }
        // lambda(i) multiplies continuity row block i (z[nx + i nx ..]); the initial rows z[..nx].
        for l in 0..nx {
            self.z[nx + (hp - 1) * nx + l] = -self.pcol[hp * nx + l];
        }
        for i in (0..hp).rev() {
            // Column block x(i): lambda(i-1) (or the initial rows for i = 0) = -r + A(i)' lambda(i).
            let target = if i == 0 { 0 } else { nx + (i - 1) * nx };
            for l in 0..nx {
                let mut acc = -self.pcol[i * nx + l];
                for k in 0..nx {
                    acc += self.a_entry(v, i, k, l) * self.z[nx + i * nx + k];
                }
                self.z[target + l] = acc;
            }
        }
        let finite = self.step.iter().chain(&self.z).all(|e| e.is_finite());
        if !finite {
            return QpStatus::NumericalError;
        }
        self.has_solution = true;
        status
    }

    fn solve_clarabel(&mut self, settings: &DefaultSettings<f64>) -> QpStatus {
        let x_end = self.n_var - self.n_y;
        let status = match &mut self.solver {
            Some(solver) => {
                let ok = solver.update_P(&self.p_c.nzval).is_ok()
                    && solver.update_q(&self.g).is_ok()
                    && solver.update_A(&self.a_c.nzval).is_ok()
                    && solver.update_b(&self.b_c).is_ok();
                if !ok {
                    return QpStatus::SetupFailed;
                }
                solver.solve();
                let st = QpStatus::from_clarabel(solver.solution.status);
                if matches!(st, QpStatus::NumericalError | QpStatus::MaxIterations) {
                    // The equilibration was computed on the first data; the condensed Hessian's
                    // scale changes with the linearisation. Rebuild once on fresh data.
                    self.solver = None;
                    return self.solve_clarabel(settings);
                }
                st
            }
            None => {
                let cones = [SupportedConeT::NonnegativeConeT(self.n_in)];
                match DefaultSolver::new(
                    &self.p_c,
                    &self.g,
                    &self.a_c,
                    &self.b_c,
                    &cones,
                    settings.clone(),
                ) {
                    Ok(mut solver) => {
                        solver.solve();
                        let st = QpStatus::from_clarabel(solver.solution.status);
                        self.solver = Some(solver);
                        st
                    }
                    Err(_) => return QpStatus::SetupFailed,
                }
            }
        };
        if let Some(solver) = &self.solver {
            self.iterations = solver.solution.iterations;
            if status.is_usable() {
                self.step[x_end..].copy_from_slice(&solver.solution.x);
                self.z[self.n_eq..].copy_from_slice(&solver.solution.z);
            }
        }
        status
    }

    /// No inequality rows: `H y = -g` by an in-place Cholesky factorisation of `H`.
    fn solve_unconstrained(&mut self) -> QpStatus {
        let n = self.n_y;
        let x_end = self.n_var - n;
        let h = &mut self.h;
        for j in 0..n {
            let mut d = h[j * n + j];
            for k in 0..j {
                d -= h[k * n + j] * h[k * n + j];
            }
            if d.is_nan() || d <= 0.0 {
                return QpStatus::NumericalError;
            }
            let d = d.sqrt();
            h[j * n + j] = d;
            for i in j + 1..n {
                let mut s = h[i * n + j];
                for k in 0..j {
                    s -= h[k * n + i] * h[k * n + j];
                }
                // Store L(i, j) at h[j * n + i] (column j of L, row i).
                h[j * n + i] = s / d;
            }
        }
        // Forward (L w = -g) and backward (L' y = w) substitution.
        let y = &mut self.step[x_end..];
        for i in 0..n {
            let mut s = -self.g[i];
            for k in 0..i {
                s -= h[k * n + i] * y[k];
            }
            y[i] = s / h[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for k in i + 1..n {
                s -= h[i * n + k] * y[k];
            }
            y[i] = s / h[i * n + i];
        }
        QpStatus::Solved
    }
}
