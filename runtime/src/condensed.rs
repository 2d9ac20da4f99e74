//! Clarabel on the condensed QP (states eliminated by [`crate::condensing::Condensing`]):
//! `min 1/2 y' H y + g' y` subject to `(A_in S) y <= b_c`, `Hc * NU + slacks` variables
//! instead of `(Hp+1) NX + Hc NU + slacks`. The pattern of `A_in S` follows from the sparse
//! `A`'s (a row on the state of stage `i` depends on the moves of stages `0..i`), so Clarabel
//! keeps its factorisation pattern; the solution goes back through
//! [`crate::condensing::Condensing::expand`].

use crate::condensing::Condensing;
use crate::qp_status::QpStatus;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};

/// Clarabel's condensed problem (all buffers allocated once).
pub(crate) struct Condensed {
    n_in: usize,
    n_y: usize,
    p_c: CscMatrix<f64>,
    a_c: CscMatrix<f64>,
    /// `nzval` index of `A_c[ri][k]` at `ri * n_y + k` (`usize::MAX`: structurally zero).
    a_map: Vec<usize>,
    solver: Option<DefaultSolver<f64>>,
    /// Cholesky factor of `H` when there are no inequality rows.
    chol: Vec<f64>,
    pub iterations: u32,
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
    /// For the condensing `cond` of the sparse QP whose `A` has the pattern `a_colptr`,
    /// `a_rowval` (equality rows first); `dense`: every row that has an entry is dense in `y`
    /// (pre-stabilised predictions).
    pub fn new<const NX: usize, const NU: usize>(
        cond: &Condensing<NX, NU>,
        stage_moves: &[usize],
        a_colptr: &[usize],
        a_rowval: &[usize],
        dense: bool,
    ) -> Self {
        let (nx, nu, n_y, n_in, n_eq) = (cond.nx, cond.nu, cond.n_y, cond.n_in, cond.n_eq);
        let x_end = cond.x_end();
        let mut mask = vec![false; n_in * n_y];
        for c in 0..cond.n_var {
            for &r in &a_rowval[a_colptr[c]..a_colptr[c + 1]] {
                if r < n_eq {
                    continue;
                }
                let ri = r - n_eq;
                if dense {
                    // Pre-stabilised predictions: every row may depend on every offset.
                    mask[ri * n_y..(ri + 1) * n_y]
                        .iter_mut()
                        .for_each(|t| *t = true);
                } else if c < x_end {
                    let stage = c / nx;
                    if stage > 0 {
                        let last_move = stage_moves[stage - 1];
                        for k in 0..((last_move + 1) * nu).min(n_y) {
                            mask[ri * n_y + k] = true;
                        }
                    }
                } else {
                    mask[ri * n_y + c - x_end] = true;
                }
            }
        }
        let mut colptr = vec![0usize; n_y + 1];
        let mut rowval = Vec::new();
        let mut a_map = vec![usize::MAX; n_in * n_y];
        for k in 0..n_y {
            for ri in 0..n_in {
                if mask[ri * n_y + k] {
                    a_map[ri * n_y + k] = rowval.len();
                    rowval.push(ri);
                }
            }
            colptr[k + 1] = rowval.len();
        }
        let nnz = rowval.len();
        Condensed {
            n_in,
            n_y,
            p_c: dense_upper_csc(n_y),
            a_c: CscMatrix::new(n_in, n_y, colptr, rowval, vec![0.0; nnz]),
            a_map,
            solver: None,
            chol: vec![0.0; n_y * n_y],
            iterations: 0,
        }
    }

    /// Solves the condensed QP of `cond` (lhs and rhs done); on success writes `y` to `y` and
    /// the inequality multipliers to `z_in`.
    pub fn solve<const NX: usize, const NU: usize>(
        &mut self,
        cond: &Condensing<NX, NU>,
        settings: &DefaultSettings<f64>,
        y: &mut [f64],
        z_in: &mut [f64],
    ) -> QpStatus {
        let n_y = self.n_y;
        if self.n_in == 0 {
            self.iterations = 0;
            self.chol.copy_from_slice(&cond.h);
            for (t, gv) in y.iter_mut().zip(&cond.g) {
                *t = -gv;
            }
            return if crate::active_set::cholesky_solve(&mut self.chol, y, n_y) {
                QpStatus::Solved
            } else {
                QpStatus::NumericalError
            };
        }
        let mut idx = 0;
        for j in 0..n_y {
            for i in 0..=j {
                self.p_c.nzval[idx] = cond.h[i * n_y + j];
                idx += 1;
            }
        }
        for (t, &at) in cond.ain_s.iter().zip(&self.a_map) {
            if at != usize::MAX {
                self.a_c.nzval[at] = *t;
            }
        }
        let status = self.solve_clarabel(cond, settings);
        if let Some(solver) = &self.solver {
            self.iterations = solver.solution.iterations;
            if status.is_usable() {
                y.copy_from_slice(&solver.solution.x);
                z_in.copy_from_slice(&solver.solution.z);
            }
        }
        status
    }

    fn solve_clarabel<const NX: usize, const NU: usize>(
        &mut self,
        cond: &Condensing<NX, NU>,
        settings: &DefaultSettings<f64>,
    ) -> QpStatus {
        match &mut self.solver {
            Some(solver) => {
                let ok = solver.update_P(&self.p_c.nzval).is_ok()
                    && solver.update_q(&cond.g).is_ok()
                    && solver.update_A(&self.a_c.nzval).is_ok()
                    && solver.update_b(&cond.b_c).is_ok();
                if !ok {
                    return QpStatus::SetupFailed;
                }
                solver.solve();
                let st = QpStatus::from_clarabel(solver.solution.status);
                if matches!(st, QpStatus::NumericalError | QpStatus::MaxIterations) {
                    // The equilibration was computed on the first data; the condensed Hessian's
                    // scale changes with the linearisation. Rebuild once on fresh data.
                    self.solver = None;
                    return self.solve_clarabel(cond, settings);
                }
                st
            }
            None => {
                let cones = [SupportedConeT::NonnegativeConeT(self.n_in)];
                match DefaultSolver::new(
                    &self.p_c,
                    &cond.g,
                    &self.a_c,
                    &cond.b_c,
                    &cones,
                    settings.clone(),
                ) {
                    Ok(mut solver) => {
                        solver.solve();
                        let st = QpStatus::from_clarabel(solver.solution.status);
                        self.solver = Some(solver);
                        st
                    }
                    Err(_) => QpStatus::SetupFailed,
                }
            }
        }
    }
}
