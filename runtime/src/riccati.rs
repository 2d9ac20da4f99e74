//! Stagewise methods for the sparse multiple-shooting QP, a primal active set and a primal-dual
//! interior-point method, one Riccati recursion per step (HPIPM's approach): `O(Hp)` per
//! iteration where the
//! condensed back ends are `O(Hp^2)` to condense and `O(Hp^3)` to factorise, and no state
//! elimination, whose Hessian becomes numerically indefinite over long horizons of an unstable
//! system (the Furuta pendulum at `Hp >= 40`: the condensed active set then hands the QP to
//! Clarabel).
//!
//! # The stage form
//!
//! The sparse QP's variables are regrouped by stage `i = 0..=Hp`: `z(i) = [xa(i); c(i)]` with
//! the augmented state `xa(i) = [dx(i); m(i)]` (`m(i)` the move in force before stage `i`,
//! `dv(b(i-1))`; `m(0) = 0`, the increment of the input applied last, which is fixed) and the
//! stage controls `c(i)`: the move `dv(j)` when stage `i` starts block `j` (move blocking: a
//! blocked stage has none, its move is `m(i)`), then the slacks of stage `i`'s soft bounds.
//! The dynamics are `xa(i+1) = F(i) z(i) + f(i)`: `dx(i+1) = A(i) dx(i) + B(i) u(i) + defect`,
//! `m(i+1) = u(i)` (`u(i)` the stage's move, `c`'s first part or `m(i)`). Every entry of the
//! sparse Hessian `P` and every inequality row couples variables that one stage holds (the
//! rate cost `dv(j) - dv(j-1)` is `u - m` at the block start, the terminal cost on
//! `[x(Hp); v(Hc-1)]` is on `xa(Hp)`, an output term on `[x(i); v(b(i))]` is on `z(i)`):
//! [`Riccati::new`] assigns each to the first such stage and refuses a QP where there is none
//! (`None`: the QP layer keeps the condensed path). Every feature of the OCP fits: input,
//! input-rate, hard and soft state bounds, hard and soft output bounds (their linearised rows),
//! output cost terms, terminal cost and move blocking.
//!
//! # The methods
//!
//! First a primal active-set method on the input bounds with every slack fixed at zero
//! (`Riccati::solve_box`), conclusive when every other row (input-rate, state, output bounds)
//! holds at its solution: their multipliers are then zero, the slack bounds' the penalty's
//! gradient, and the KKT conditions of the whole QP hold. With such rows it gets a few
//! iterations only (`BOX_CAP_WITH_OTHER_ROWS`). The method:
//! each iteration one Riccati factorisation of the LQ problem with the active moves fixed
//! (their coupling moved into the gradient and the dynamics' affine term), the bound
//! multipliers from the gradient of the Lagrangian with the costates `P(i+1) xa(i+1) + p(i+1)`;
//! warm-started from the bounds the shifted iterate is on, and from a feasible point near the
//! subspace minimiser of that set (its moves clipped to the bounds, the states rolled out with
//! them). Should it fail (a Cholesky breakdown, the iteration cap, a violated other row) the
//! interior-point method solves the QP:
//!
//! Mehrotra's predictor-corrector on `min 1/2 z' H z + g' z`, dynamics, `C z + t = b`,
//! `t >= 0` (`C`, `b` the sparse QP's inequality rows: Clarabel's nonnegative cone), with
//! multipliers `lambda >= 0`. With `W = diag(lambda / t)` each Newton step is the equality
//! constrained LQ problem with Hessian `H + C' W C` (stagewise: each row lives in one stage)
//! and the gradient `r_d + C' ((lambda r_p - r_c) / t)` (`r_d` the dual residual), solved for
//! the step with homogeneous dynamics (they hold at every iterate from the first LQ solution
//! on); the costates of the dynamics come from the recursion (`P(i+1) xa(i+1) + p(i+1)`) and
//! take the same step, so the dual residual needs no backward pass through the unstable
//! dynamics, which would amplify its rounding over a long horizon. The predictor and the
//! corrector share one factorisation. The LQ problem is solved by the Riccati recursion on
//! `xa`: `M = H(i) + F' P(i+1) F`, `K = -M_cc^-1 M_cx`, `P(i) = M_xx + M_xc K`, one Cholesky of
//! the small `M_cc` per stage. After convergence the step and multipliers are written in the
//! sparse QP's layout and sign convention (`P d + q + A' z = 0`), so the SQP sees no
//! difference from the other back ends: the continuity rows' multipliers are those costates
//! (for the same reason: a backward recursion through `A(i)'` would amplify the rounding of
//! the late stages), the active-set method's come from the backward recursion of
//! [`crate::condensing::Condensing::expand`].

use crate::active_set::cholesky_substitute;
use crate::condensing::{p_times_add, SparseView};
use crate::qp_status::QpStatus;
use alloc::vec;
use alloc::vec::Vec;

const NONE: usize = usize::MAX;

/// Iteration cap of the active-set method when the QP has rows it only checks (state,
/// input-rate and output bounds): a warm-started RTI step needs one or two.
const BOX_CAP_WITH_OTHER_ROWS: u32 = 6;

/// Iteration cap of the interior-point method (below `QpSettings::max_iterations` when that
/// is larger).
const IPM_CAP: u32 = 50;

/// The stage-form QP, its Riccati factorisation and the interior-point iterates (all buffers
/// allocated once, in [`Riccati::new`]).
pub(crate) struct Riccati {
    nx: usize,
    nu: usize,
    /// `NX + NU`: the augmented state.
    nxa: usize,
    hp: usize,
    n_eq: usize,
    n_in: usize,
    /// Stage controls per stage `0..=Hp`.
    nc: Vec<usize>,
    /// Whether stage `i` starts a block (has a move among its controls).
    starts: Vec<bool>,
    /// Offsets of `z(i)` in the flat `z` (`Hp + 2` entries).
    zoff: Vec<usize>,
    /// Offsets of the stage blocks `nz(i)^2` (Hessians), `nxa x nz(i)` (`F`), `nc(i) x nxa`
    /// (`K`), `nc(i)^2` (Cholesky factors).
    hoff: Vec<usize>,
    foff: Vec<usize>,
    koff: Vec<usize>,
    loff: Vec<usize>,
    /// Flat `z` index of each sparse variable (its first representation; `dx(0)` too).
    home: Vec<usize>,
    /// `P`'s entries: (flat Hessian index, mirrored index or `NONE` on the diagonal, `nzval`
    /// index).
    p_map: Vec<(usize, usize, usize)>,
    /// Inequality rows: entries `(flat z index, A nzval index, sparse column)` from
    /// `row_ptr[r]..row_ptr[r+1]`.
    row_ptr: Vec<usize>,
    row_ent: Vec<(usize, usize, usize)>,
    /// Entry values of the rows (copied from `A` at each solve).
    row_val: Vec<f64>,
    /// Stage of each row and the rows of each stage (`stage_rows[stage_ptr[i]..]`).
    stage_ptr: Vec<usize>,
    stage_rows: Vec<usize>,
    /// The stage Hessians and gradients of the QP, and the Newton system's.
    h0: Vec<f64>,
    g0: Vec<f64>,
    hw: Vec<f64>,
    gw: Vec<f64>,
    /// `F(i)` and `f(i)` (`nxa` per stage `0..Hp`).
    fm: Vec<f64>,
    fv: Vec<f64>,
    /// `xa(0) = [dx(0); 0]`.
    x0: Vec<f64>,
    /// The factorisation: `P(i)` (`nxa^2`, stages `0..=Hp`), `K(i)`, `chol(M_cc)`; and the
    /// vector pass: `p(i)`, `k(i)`.
    pm: Vec<f64>,
    km: Vec<f64>,
    lm: Vec<f64>,
    pv: Vec<f64>,
    kv: Vec<f64>,
    /// Per stage `0..Hp`, the columns of `F(i)` that can be nonzero (`nxa` of them: the
    /// state's, then the input's), the only ones its factorisation reads; the structural
    /// zeros of `F` (the slacks', and the move in force at a block start) are left out.
    fcols: Vec<usize>,
    /// Scratch: `M` (`nz_max^2`), `F` on those columns and `P F` (`nxa x nxa` each), vectors.
    mm: Vec<f64>,
    pf: Vec<f64>,
    wv: Vec<f64>,
    mv: Vec<f64>,
    /// Interior-point iterates: `z`, the LQ solution, `t`, `lambda`, their steps, residuals.
    z: Vec<f64>,
    zn: Vec<f64>,
    t: Vec<f64>,
    lam: Vec<f64>,
    dt: Vec<f64>,
    dl: Vec<f64>,
    rp: Vec<f64>,
    rc: Vec<f64>,
    /// Per-row coefficient of the Newton gradient (`g + C' rg`).
    rg: Vec<f64>,
    bb: Vec<f64>,
    cz: Vec<f64>,
    /// Per-row weight applied in the gradient (`C' w`).
    rw: Vec<f64>,
    /// Multipliers of the stage form's dynamics, `nxa` per stage `0..Hp`.
    pi: Vec<f64>,
    /// The dual residual, and the costates of the last LQ solution.
    rd: Vec<f64>,
    dpi: Vec<f64>,
    /// The sparse step and all multipliers of the last solve (equalities, then inequalities).
    pub step: Vec<f64>,
    pub mult: Vec<f64>,
    /// Work vector of the sparse QP's size (the expansion of the multipliers).
    w: Vec<f64>,
    /// Interior-point (or active-set) iterations of the last solve.
    pub iterations: u32,
    /// When every inequality row is an input bound: the bounded moves (flat `z` index), their
    /// bounds, the active side (0 free, -1 lower, +1 upper) and per row (bounded move, side).
    box_vars: Vec<usize>,
    box_lo: Vec<f64>,
    box_hi: Vec<f64>,
    box_active: Vec<i8>,
    box_rows: Vec<(usize, i8)>,
    /// Per row: 0 a move bound, 1 a slack bound (`box_rows` holds its slack's flat index),
    /// 2 any other.
    row_kind: Vec<u8>,
    box_mu: Vec<f64>,
    /// The unmodified `F`, `f` while the active set fixes moves.
    fm0: Vec<f64>,
    fv0: Vec<f64>,
    /// Per flat `z` index: whether the factorised `hw`, `fm` have it fixed (valid while
    /// `box_factored`), and the fixed set wanted (scratch of `subspace_minimiser`).
    fixed: Vec<bool>,
    want: Vec<bool>,
    /// Whether `hw`, `fm` and the factorisation are the active-set method's with `fixed`.
    box_factored: bool,
}

impl Riccati {
    /// The stage form of the sparse QP with dimensions `(NX, NU, Hp, Hc)`, `stage_moves` (the
    /// move of each stage `0..Hp`), `n_soft` slacks per stage `1..=Hp`, `P`'s pattern (upper
    /// triangle, CSC) and `A`'s (equality rows first: `(Hp + 1) NX` of them). `None` if some
    /// entry of `P` or row of `A` couples variables no stage holds together.
    pub fn new(
        dims: (usize, usize, usize, usize),
        stage_moves: &[usize],
        n_soft: usize,
        p: (&[usize], &[usize]),
        a: (&[usize], &[usize]),
        m_rows: usize,
    ) -> Option<Self> {
        let (nx, nu, hp, hc) = dims;
        let nxa = nx + nu;
        let x_end = (hp + 1) * nx;
        let n_var = x_end + hc * nu + hp * n_soft;
        let n_eq = x_end;
        let n_in = m_rows - n_eq;
        // Block starts and ends.
        let mut starts = vec![false; hp + 1];
        let mut block_start = vec![0usize; hc];
        for i in 0..hp {
            if i == 0 || stage_moves[i] != stage_moves[i - 1] {
                starts[i] = true;
                block_start[stage_moves[i]] = i;
            }
        }
        let block_end = |j: usize| if j + 1 < hc { block_start[j + 1] } else { hp };
        let nc: Vec<usize> = (0..=hp)
            .map(|i| if starts[i] { nu } else { 0 } + if i >= 1 { n_soft } else { 0 })
            .collect();
        let nz = |i: usize| nxa + nc[i];
        let mut zoff = vec![0usize; hp + 2];
        let (mut hoff, mut foff, mut koff, mut loff) = (
            vec![0usize; hp + 2],
            vec![0usize; hp + 1],
            vec![0usize; hp + 2],
            vec![0usize; hp + 2],
        );
        for i in 0..=hp {
            zoff[i + 1] = zoff[i] + nz(i);
            hoff[i + 1] = hoff[i] + nz(i) * nz(i);
            koff[i + 1] = koff[i] + nc[i] * nxa;
            loff[i + 1] = loff[i] + nc[i] * nc[i];
            if i < hp {
                foff[i + 1] = foff[i] + nxa * nz(i);
            }
        }
        // The stages holding each sparse variable (an interval) and its local index there.
        let interval = |var: usize| -> (usize, usize) {
            if var < x_end {
                (var / nx, var / nx)
            } else if var < x_end + hc * nu {
                let j = (var - x_end) / nu;
                (block_start[j], block_end(j))
            } else {
                let i = (var - x_end - hc * nu) / n_soft.max(1) + 1;
                (i, i)
            }
        };
        let local = |i: usize, var: usize| -> usize {
            if var < x_end {
                var % nx
            } else if var < x_end + hc * nu {
                let (j, m) = ((var - x_end) / nu, (var - x_end) % nu);
                if i == block_start[j] {
                    nxa + m
                } else {
                    nx + m
                }
            } else {
                let b = (var - x_end - hc * nu) % n_soft.max(1);
                nxa + if starts[i] { nu } else { 0 } + b
            }
        };
        let home: Vec<usize> = (0..n_var)
            .map(|v| {
                let (lo, _) = interval(v);
                zoff[lo] + local(lo, v)
            })
            .collect();
        let mut p_map = Vec::new();
        for c in 0..n_var {
            for idx in p.0[c]..p.0[c + 1] {
                let r = p.1[idx];
                let ((l1, h1), (l2, h2)) = (interval(r), interval(c));
                let (lo, hi) = (l1.max(l2), h1.min(h2));
                if lo > hi {
                    return None;
                }
                let n = nz(lo);
                let (a, b) = (local(lo, r), local(lo, c));
                if r == c {
                    p_map.push((hoff[lo] + a * n + a, NONE, idx));
                } else {
                    p_map.push((hoff[lo] + a * n + b, hoff[lo] + b * n + a, idx));
                }
            }
        }
        // Inequality rows, gathered per row from A's columns.
        let mut per_row: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_in];
        for c in 0..n_var {
            for idx in a.0[c]..a.0[c + 1] {
                let r = a.1[idx];
                if r >= n_eq {
                    per_row[r - n_eq].push((c, idx));
                }
            }
        }
        let mut row_ptr = vec![0usize; n_in + 1];
        let mut row_ent = Vec::new();
        let mut row_stage = vec![0usize; n_in];
        for (r, ents) in per_row.iter().enumerate() {
            let (mut lo, mut hi) = (0usize, hp);
            for &(c, _) in ents {
                let (l, h) = interval(c);
                lo = lo.max(l);
                hi = hi.min(h);
            }
            if lo > hi {
                return None;
            }
            row_stage[r] = lo;
            for &(c, idx) in ents {
                row_ent.push((zoff[lo] + local(lo, c), idx, c));
            }
            row_ptr[r + 1] = row_ent.len();
        }
        let mut stage_ptr = vec![0usize; hp + 2];
        for &s in &row_stage {
            stage_ptr[s + 1] += 1;
        }
        for i in 0..=hp {
            stage_ptr[i + 1] += stage_ptr[i];
        }
        let mut fill = stage_ptr.clone();
        let mut stage_rows = vec![0usize; n_in];
        for (r, &s) in row_stage.iter().enumerate() {
            stage_rows[fill[s]] = r;
            fill[s] += 1;
        }
        // The rows the active-set method handles: bounds on a move (one entry, +-1: kind 0)
        // and slack bounds `s >= 0` (one entry on a slack: kind 1); any other row (kind 2) it
        // only checks at its solution.
        let mut box_vars: Vec<usize> = Vec::new();
        let mut box_rows = Vec::new();
        let mut row_kind = Vec::new();
        for r in 0..n_in {
            let ents = &row_ent[row_ptr[r]..row_ptr[r + 1]];
            let (flat, _, col) = ents[0];
            let local = flat - zoff[row_stage[r]];
            if ents.len() == 1 && col >= x_end && col < x_end + hc * nu && local >= nxa {
                let k = match box_vars.iter().position(|&f| f == flat) {
                    Some(k) => k,
                    None => {
                        box_vars.push(flat);
                        box_vars.len() - 1
                    }
                };
                box_rows.push((k, 0i8));
                row_kind.push(0u8);
            } else if ents.len() == 1 && col >= x_end + hc * nu {
                box_rows.push((flat, 0));
                row_kind.push(1);
            } else {
                box_rows.push((0, 0));
                row_kind.push(2);
            }
        }
        let nb = box_vars.len();
        let nz_max = (0..=hp).map(nz).max().unwrap_or(nxa);
        let n_z = zoff[hp + 1];
        // `F(i)`'s columns that `load` can make nonzero: `dx(i)`'s and the stage's move (`m(i)`
        // off a block start, the new move at one).
        let fcols: Vec<usize> = (0..hp)
            .flat_map(|i| {
                let ucol = if starts[i] { nxa } else { nx };
                (0..nx).chain(ucol..ucol + nu)
            })
            .collect();
        Some(Riccati {
            nx,
            nu,
            nxa,
            hp,
            n_eq,
            n_in,
            starts,
            zoff,
            hoff: hoff.clone(),
            foff: foff.clone(),
            koff: koff.clone(),
            loff: loff.clone(),
            home,
            p_map,
            row_val: vec![0.0; row_ent.len()],
            row_ptr,
            row_ent,
            stage_ptr,
            stage_rows,
            h0: vec![0.0; hoff[hp + 1]],
            g0: vec![0.0; n_z],
            hw: vec![0.0; hoff[hp + 1]],
            gw: vec![0.0; n_z],
            fm: vec![0.0; foff[hp]],
            fv: vec![0.0; hp * nxa],
            x0: vec![0.0; nxa],
            pm: vec![0.0; (hp + 1) * nxa * nxa],
            km: vec![0.0; koff[hp + 1]],
            lm: vec![0.0; loff[hp + 1]],
            pv: vec![0.0; (hp + 1) * nxa],
            kv: vec![0.0; n_z],
            mm: vec![0.0; nz_max * nz_max],
            fcols,
            pf: vec![0.0; 2 * nxa * nxa],
            wv: vec![0.0; nz_max],
            mv: vec![0.0; nz_max],
            z: vec![0.0; n_z],
            zn: vec![0.0; n_z],
            t: vec![0.0; n_in],
            lam: vec![0.0; n_in],
            dt: vec![0.0; n_in],
            dl: vec![0.0; n_in],
            rp: vec![0.0; n_in],
            rc: vec![0.0; n_in],
            rg: vec![0.0; n_in],
            bb: vec![0.0; n_in],
            cz: vec![0.0; n_in],
            rw: vec![0.0; n_in],
            pi: vec![0.0; hp * nxa],
            rd: vec![0.0; n_z],
            dpi: vec![0.0; hp * nxa],
            step: vec![0.0; n_var],
            mult: vec![0.0; m_rows],
            w: vec![0.0; n_var],
            nc,
            iterations: 0,
            box_lo: vec![0.0; nb],
            box_hi: vec![0.0; nb],
            box_active: vec![0; nb],
            box_mu: vec![0.0; nb],
            // `solve_box` runs for any inequality row (also with no move bounds).
            fm0: if n_in > 0 {
                vec![0.0; foff[hp]]
            } else {
                Vec::new()
            },
            fv0: if n_in > 0 {
                vec![0.0; hp * nxa]
            } else {
                Vec::new()
            },
            fixed: vec![false; if n_in > 0 { n_z } else { 0 }],
            want: vec![false; if n_in > 0 { n_z } else { 0 }],
            box_factored: false,
            box_vars,
            box_rows,
            row_kind,
        })
    }

    #[inline]
    fn nz(&self, i: usize) -> usize {
        self.nxa + self.nc[i]
    }

    /// Copies the QP's data into the stage form: `H(i)`, `g(i)` from `P`, `q`; `F(i)`, `f(i)`
    /// from `A(i)`, `B(i)` and the defects; `xa(0)`; the rows' values and bounds.
    fn load(&mut self, v: &SparseView<'_>) {
        let (nx, nu, nxa, hp) = (self.nx, self.nu, self.nxa, self.hp);
        self.h0.iter_mut().for_each(|t| *t = 0.0);
        for &(a, b, idx) in &self.p_map {
            let val = v.p_nzval[idx];
            self.h0[a] += val;
            if b != NONE {
                self.h0[b] += val;
            }
        }
        self.g0.iter_mut().for_each(|t| *t = 0.0);
        for (var, &h) in self.home.iter().enumerate() {
            self.g0[h] += v.q[var];
        }
        self.fm.iter_mut().for_each(|t| *t = 0.0);
        self.fv.iter_mut().for_each(|t| *t = 0.0);
        for i in 0..hp {
            let n = self.nz(i);
            let f = &mut self.fm[self.foff[i]..self.foff[i] + nxa * n];
            let ucol = if self.starts[i] { nxa } else { nx };
            for k in 0..nx {
                for l in 0..nx {
                    f[k * n + l] = -v.a_nzval[v.idx_a[(i * nx + k) * nx + l]];
                }
                for m in 0..nu {
                    f[k * n + ucol + m] = -v.a_nzval[v.idx_b[(i * nx + k) * nu + m]];
                }
            }
            for m in 0..nu {
                f[(nx + m) * n + ucol + m] = 1.0;
            }
            for k in 0..nx {
                self.fv[i * nxa + k] = v.b[nx + i * nx + k];
            }
        }
        self.x0[..nx].copy_from_slice(&v.b[..nx]);
        for (val, &(_, idx, _)) in self.row_val.iter_mut().zip(&self.row_ent) {
            *val = v.a_nzval[idx];
        }
        self.bb.copy_from_slice(&v.b[self.n_eq..]);
    }

    /// `cz = C z` for the flat `z` given.
    fn rows_times(&mut self, z: &[f64], out_dt: bool) {
        for r in 0..self.n_in {
            let mut s = 0.0;
            for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                s += self.row_val[e] * z[self.row_ent[e].0];
            }
            if out_dt {
                self.dt[r] = s;
            } else {
                self.cz[r] = s;
            }
        }
    }

    /// `hw = h0 + C' diag(d) C` (with `d = rw`), `gw = g0 + C' g` for row weights `g = rc`.
    fn newton_hessian(&mut self) {
        self.hw.copy_from_slice(&self.h0);
        for i in 0..=self.hp {
            let n = self.nz(i);
            let (z0, h0) = (self.zoff[i], self.hoff[i]);
            for &r in &self.stage_rows[self.stage_ptr[i]..self.stage_ptr[i + 1]] {
                let d = self.rw[r];
                for e1 in self.row_ptr[r]..self.row_ptr[r + 1] {
                    let (a, va) = (self.row_ent[e1].0 - z0, self.row_val[e1] * d);
                    for e2 in self.row_ptr[r]..self.row_ptr[r + 1] {
                        let b = self.row_ent[e2].0 - z0;
                        self.hw[h0 + a * n + b] += va * self.row_val[e2];
                    }
                }
            }
        }
    }

    /// `gw = base + C' rg` (`base`: `g0` for the first solve, the dual residual after).
    fn newton_gradient(&mut self, first: bool) {
        if first {
            self.gw.copy_from_slice(&self.g0);
        } else {
            self.gw.copy_from_slice(&self.rd);
        }
        for r in 0..self.n_in {
            let g = self.rg[r];
            for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                self.gw[self.row_ent[e].0] += self.row_val[e] * g;
            }
        }
    }

    /// The Riccati factorisation of the LQ problem with the stage Hessians `hw`.
    fn factor(&mut self) -> bool {
        self.factor_from(self.hp)
    }

    /// The Riccati factorisation of stages `top` down to 0 (the stages after `top` kept from
    /// the last factorisation: the backward recursion of stage `i` reads stages `i..=Hp` only).
    fn factor_from(&mut self, top: usize) -> bool {
        let (nxa, hp) = (self.nxa, self.hp);
        for i in (0..=top.min(hp)).rev() {
            let (n, nc) = (self.nz(i), self.nc[i]);
            let (done, rest) = self.pm.split_at_mut((i + 1) * nxa * nxa);
            let p_out = &mut done[i * nxa * nxa..];
            let p_next = if i < hp {
                Some(&rest[..nxa * nxa])
            } else {
                None
            };
            let stage = StageFactor {
                h: &self.hw[self.hoff[i]..self.hoff[i] + n * n],
                f: if i < hp {
                    &self.fm[self.foff[i]..self.foff[i] + nxa * n]
                } else {
                    &[]
                },
                p_next,
                fcols: if i < hp {
                    &self.fcols[i * nxa..(i + 1) * nxa]
                } else {
                    &[]
                },
                mm: &mut self.mm[..n * n],
                pf: &mut self.pf[..2 * nxa * nxa],
                l: &mut self.lm[self.loff[i]..self.loff[i] + nc * nc],
                k: &mut self.km[self.koff[i]..self.koff[i] + nc * nxa],
                col: &mut self.wv[..nc],
                p_out,
            };
            let ok = run_stage(stage, nxa, n);
            if !ok {
                return false;
            }
        }
        true
    }

    /// The LQ solution for the gradients `gw` with the last factorisation, into `zn` (after the
    /// first solve the dynamics are homogeneous, `zn` the step); the costates into `dpi`.
    fn solve_lq(&mut self) {
        let (nxa, hp) = (self.nxa, self.hp);
        for i in (0..=hp).rev() {
            let (n, nc, z0) = (self.nz(i), self.nc[i], self.zoff[i]);
            let (pv_done, pv_rest) = self.pv.split_at_mut((i + 1) * nxa);
            let next = if i < hp {
                Some(StageNext {
                    p: &self.pm[(i + 1) * nxa * nxa..(i + 2) * nxa * nxa],
                    pv: &pv_rest[..nxa],
                    f: &self.fm[self.foff[i]..self.foff[i] + nxa * n],
                    fv: &self.fv[i * nxa..(i + 1) * nxa],
                })
            } else {
                None
            };
            let stage = StageBackward {
                g: &self.gw[z0..z0 + n],
                next,
                l: &self.lm[self.loff[i]..self.loff[i] + nc * nc],
                k: &self.km[self.koff[i]..self.koff[i] + nc * nxa],
                m: &mut self.mv[..n],
                w: &mut self.wv[..nxa],
                kv: &mut self.kv[z0..z0 + nc],
                pv: &mut pv_done[i * nxa..],
            };
            run_stage(stage, nxa, n);
        }
        // Forward: xa(0) fixed, c(i) = K xa(i) + k(i), xa(i+1) = F z(i) + f(i).
        self.zn[..nxa].copy_from_slice(&self.x0);
        for i in 0..=hp {
            let (n, nc, z0, z1) = (self.nz(i), self.nc[i], self.zoff[i], self.zoff[i + 1]);
            let (zi, znext) = self.zn.split_at_mut(z1);
            let next = if i < hp {
                Some(StageForwardNext {
                    p: &self.pm[(i + 1) * nxa * nxa..(i + 2) * nxa * nxa],
                    pv: &self.pv[(i + 1) * nxa..(i + 2) * nxa],
                    f: &self.fm[self.foff[i]..self.foff[i] + nxa * n],
                    fv: &self.fv[i * nxa..(i + 1) * nxa],
                    xa: &mut znext[..nxa],
                    costate: &mut self.dpi[i * nxa..(i + 1) * nxa],
                })
            } else {
                None
            };
            let stage = StageForward {
                k: &self.km[self.koff[i]..self.koff[i] + nc * nxa],
                kv: &self.kv[z0..z0 + nc],
                z: &mut zi[z0..],
                next,
            };
            run_stage(stage, nxa, n);
        }
    }

    /// The dual residual at (`z`, `lambda`, `pi`), into `rd` (zero on the fixed `xa(0)`), and
    /// its infinity norm: `H z + g + C' lambda + F' pi(i) - [pi(i-1); 0]` per stage.
    fn dual_residual(&mut self) -> f64 {
        let (nxa, hp) = (self.nxa, self.hp);
        let mut res = 0.0f64;
        for i in 0..=hp {
            let (n, z0, h0) = (self.nz(i), self.zoff[i], self.hoff[i]);
            let v = &mut self.mv[..n];
            for a in 0..n {
                let mut s = self.g0[z0 + a];
                for b in 0..n {
                    s += self.h0[h0 + a * n + b] * self.z[z0 + b];
                }
                v[a] = s;
            }
            for &r in &self.stage_rows[self.stage_ptr[i]..self.stage_ptr[i + 1]] {
                for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                    v[self.row_ent[e].0 - z0] += self.row_val[e] * self.lam[r];
                }
            }
            if i < hp {
                let f = &self.fm[self.foff[i]..self.foff[i] + nxa * n];
                for k in 0..nxa {
                    let pk = self.pi[i * nxa + k];
                    for (t, fv) in v.iter_mut().zip(&f[k * n..(k + 1) * n]) {
                        *t += fv * pk;
                    }
                }
            }
            if i >= 1 {
                for k in 0..nxa {
                    v[k] -= self.pi[(i - 1) * nxa + k];
                }
            } else {
                v[..nxa].iter_mut().for_each(|t| *t = 0.0);
            }
            for a in 0..n {
                res = res.max(v[a].abs());
                self.rd[z0 + a] = v[a];
            }
        }
        res
    }

    /// Solves the QP (`v`: the sparse QP's data). `tol`: absolute tolerance on the duality
    /// measure and the residuals (scaled by the data's size); `max_iter`: iteration cap.
    pub fn solve(&mut self, v: &SparseView<'_>, tol: f64, max_iter: u32) -> QpStatus {
        self.load(v);
        self.iterations = 0;
        // Slice by slice, without short-circuit (the chained iterator was a per-element
        // branch; this loop vectorises).
        let finite = |s: &[f64]| s.iter().fold(true, |ok, t| ok & t.is_finite());
        let data = [
            &self.h0,
            &self.g0,
            &self.fm,
            &self.fv,
            &self.x0,
            &self.row_val,
            &self.bb,
        ];
        if !data.iter().all(|s| finite(s)) {
            return QpStatus::NumericalError;
        }
        if self.n_in > 0 {
            // The active-set method on the move bounds, the slacks at zero; conclusive when
            // every other row holds at its solution.
            if let Some(status) = self.solve_box(v) {
                return status;
            }
            let box_iterations = self.iterations;
            self.load(v);
            let status = self.solve_ipm(v, tol, max_iter);
            self.iterations += box_iterations;
            return status;
        }
        self.solve_ipm(v, tol, max_iter)
    }

    fn solve_ipm(&mut self, v: &SparseView<'_>, tol: f64, max_iter: u32) -> QpStatus {
        self.iterations = 0;
        let m = self.n_in;
        // Start: the LQ solution with unit row weights, then t and lambda from its margins
        // (below).
        self.rw.iter_mut().for_each(|t| *t = 1.0);
        self.rg.iter_mut().for_each(|t| *t = 0.0);
        self.newton_hessian();
        self.newton_gradient(true);
        if !self.factor() {
            return QpStatus::NumericalError;
        }
        self.solve_lq();
        self.z.copy_from_slice(&self.zn);
        self.pi.copy_from_slice(&self.dpi);
        // From here on the LQ problems are in the steps: the dynamics homogeneous.
        self.fv.iter_mut().for_each(|t| *t = 0.0);
        self.x0.iter_mut().for_each(|t| *t = 0.0);
        if m == 0 {
            self.iterations = 1;
            return self.finish(v, true);
        }
        let zz = core::mem::take(&mut self.z);
        self.rows_times(&zz, false);
        self.z = zz;
        // The initial point of CVXOPT's `coneqp` (Vandenberghe): with the margins
        // `th = b - C z` of that solution (negative on a violated row), `t = th` and
        // `lambda = -th`, each shifted by `1 + its largest negative entry` where it has one.
        // Then `t` is small and `lambda` large on the rows the LQ solution violates or nearly
        // meets, the other way round on the slack ones: a start near the central path, where
        // `t = max(th, 1)` with `lambda = 1` took Mehrotra's first 5 to 7 steps with step
        // lengths of 1e-3 to 1e-1 on the cart-pole's swing-up QPs (17 iterations a QP against
        // 10 to 11 from here).
        let (mut t_shift, mut lam_shift) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for r in 0..m {
            let th = self.bb[r] - self.cz[r];
            t_shift = t_shift.max(-th);
            lam_shift = lam_shift.max(th);
        }
        let t_shift = if t_shift >= 0.0 { 1.0 + t_shift } else { 0.0 };
        let lam_shift = if lam_shift >= 0.0 {
            1.0 + lam_shift
        } else {
            0.0
        };
        for r in 0..m {
            let th = self.bb[r] - self.cz[r];
            self.t[r] = th + t_shift;
            self.lam[r] = -th + lam_shift;
        }
        let scale = 1.0
            + self
                .g0
                .iter()
                .chain(&self.bb)
                .fold(0.0f64, |a, t| a.max(t.abs()));
        loop {
            // Residuals.
            let zz = core::mem::take(&mut self.z);
            self.rows_times(&zz, false);
            self.z = zz;
            let mut rp_norm = 0.0f64;
            let mut mu = 0.0;
            for r in 0..m {
                self.rp[r] = self.cz[r] + self.t[r] - self.bb[r];
                rp_norm = rp_norm.max(self.rp[r].abs());
                mu += self.t[r] * self.lam[r];
            }
            mu /= m as f64;
            let rd = self.dual_residual();
            if !(mu.is_finite() && rd.is_finite() && rp_norm.is_finite()) {
                return QpStatus::NumericalError;
            }
            if mu <= tol && rp_norm <= tol * scale && rd <= tol * scale {
                return self.finish(v, true);
            }
            // Mehrotra's method takes 10 to 25 iterations on these QPs; far past that it is
            // not converging (an ill-posed linearisation): stop and let the caller decide.
            if self.iterations >= max_iter.min(IPM_CAP) {
                return QpStatus::MaxIterations;
            }
            self.iterations += 1;
            // The Newton matrix: W = lambda / t.
            for r in 0..m {
                self.rw[r] = self.lam[r] / self.t[r];
            }
            self.newton_hessian();
            if !self.factor() {
                return QpStatus::NumericalError;
            }
            // Predictor: r_c = t lambda, the row gradient (lambda r_p - r_c) / t.
            for r in 0..m {
                self.rc[r] = self.t[r] * self.lam[r];
                self.rg[r] = self.rw[r] * self.rp[r] - self.lam[r];
            }
            self.newton_gradient(false);
            self.solve_lq();
            let alpha_aff = self.directions(false);
            let mut mu_aff = 0.0;
            for r in 0..m {
                mu_aff +=
                    (self.t[r] + alpha_aff * self.dt[r]) * (self.lam[r] + alpha_aff * self.dl[r]);
            }
            mu_aff /= m as f64;
            let ratio = mu_aff / mu;
            let sigma = ratio * ratio * ratio;
            // Corrector: r_c = t lambda + dt dl - sigma mu.
            for r in 0..m {
                self.rc[r] = self.t[r] * self.lam[r] + self.dt[r] * self.dl[r] - sigma * mu;
                self.rg[r] = (self.lam[r] * self.rp[r] - self.rc[r]) / self.t[r];
            }
            self.newton_gradient(false);
            self.solve_lq();
            let alpha = self.directions(true);
            let alpha = (0.995 * alpha).min(1.0);
            for (z, dz) in self.z.iter_mut().zip(&self.zn) {
                *z += alpha * dz;
            }
            for (p, dp) in self.pi.iter_mut().zip(&self.dpi) {
                *p += alpha * dp;
            }
            for r in 0..m {
                self.t[r] += alpha * self.dt[r];
                self.lam[r] += alpha * self.dl[r];
            }
        }
    }
}

/// A per-stage kernel of the Riccati recursion, written once for run-time sizes
/// (`nxa` states and `n` variables of the stage).
trait StageKernel {
    type Out;
    /// The kernel (`#[inline(always)]` in each implementation, so that [`run_stage`]'s arms
    /// get it with constant sizes).
    fn body(self, nxa: usize, n: usize) -> Self::Out;
}

/// `y = b + A x` for `A` row-major `y.len() x x.len()`, each row summed in column order (the
/// stage kernels' matrix-vector products; inlined into them with constant sizes).
#[inline(always)]
fn affine(y: &mut [f64], a: &[f64], b: &[f64], x: &[f64]) {
    let n = x.len();
    for (r, yr) in y.iter_mut().enumerate() {
        let mut s = b[r];
        for c in 0..n {
            s += a[r * n + c] * x[c];
        }
        *yr = s;
    }
}

/// Runs `stage` with its sizes as constants for the common ones (those of the Furuta
/// pendulum's and the cart-pole's OCPs), else as they are.
fn run_stage<S: StageKernel>(stage: S, nxa: usize, n: usize) -> S::Out {
    match (nxa, n) {
        (5, 5) => stage.body(5, 5),
        (5, 6) => stage.body(5, 6),
        (5, 7) => stage.body(5, 7),
        (7, 7) => stage.body(7, 7),
        (7, 8) => stage.body(7, 8),
        _ => stage.body(nxa, n),
    }
}

/// The data of stage `i + 1` that the backward vector pass of stage `i < Hp` reads.
struct StageNext<'a> {
    p: &'a [f64],
    pv: &'a [f64],
    f: &'a [f64],
    fv: &'a [f64],
}

/// One stage of the backward vector pass: `m = g + F' (P(i+1) f(i) + p(i+1))`,
/// `k(i) = -M_cc^-1 m_c`, `p(i) = m_x + K' m_c` (as [`StageFactor`]: one body, specialised for
/// the common sizes).
struct StageBackward<'a> {
    g: &'a [f64],
    next: Option<StageNext<'a>>,
    l: &'a [f64],
    k: &'a [f64],
    m: &'a mut [f64],
    w: &'a mut [f64],
    kv: &'a mut [f64],
    pv: &'a mut [f64],
}

impl StageKernel for StageBackward<'_> {
    type Out = ();

    #[inline(always)]
    fn body(self, nxa: usize, n: usize) {
        let nc = n - nxa;
        let m = &mut self.m[..n];
        m.copy_from_slice(&self.g[..n]);
        if let Some(next) = self.next {
            // m += F' (P(i+1) f(i) + p(i+1)).
            let (p, pv, fvec) = (&next.p[..nxa * nxa], &next.pv[..nxa], &next.fv[..nxa]);
            let w = &mut self.w[..nxa];
            affine(w, p, pv, fvec);
            let f = &next.f[..nxa * n];
            for k in 0..nxa {
                let wk = w[k];
                let fk = &f[k * n..(k + 1) * n];
                for c in 0..n {
                    m[c] += fk[c] * wk;
                }
            }
        }
        let kv = &mut self.kv[..nc];
        for a in 0..nc {
            kv[a] = -m[nxa + a];
        }
        cholesky_substitute(&self.l[..nc * nc], kv, nc);
        let k = &self.k[..nc * nxa];
        let pv = &mut self.pv[..nxa];
        for x in 0..nxa {
            let mut s = m[x];
            for a in 0..nc {
                s += k[a * nxa + x] * m[nxa + a];
            }
            pv[x] = s;
        }
    }
}

/// What the forward pass of stage `i < Hp` reads and writes of stage `i + 1`.
struct StageForwardNext<'a> {
    p: &'a [f64],
    pv: &'a [f64],
    f: &'a [f64],
    fv: &'a [f64],
    xa: &'a mut [f64],
    costate: &'a mut [f64],
}

/// One stage of the forward pass: `c(i) = K xa(i) + k(i)`, `xa(i+1) = F z(i) + f(i)` and the
/// costate `P(i+1) xa(i+1) + p(i+1)` (one body, specialised for the common sizes).
struct StageForward<'a> {
    k: &'a [f64],
    kv: &'a [f64],
    z: &'a mut [f64],
    next: Option<StageForwardNext<'a>>,
}

impl StageKernel for StageForward<'_> {
    type Out = ();

    #[inline(always)]
    fn body(self, nxa: usize, n: usize) {
        let nc = n - nxa;
        let z = &mut self.z[..n];
        let (zx, zc) = z.split_at_mut(nxa);
        affine(zc, &self.k[..nc * nxa], &self.kv[..nc], zx);
        if let Some(next) = self.next {
            let xa = &mut next.xa[..nxa];
            affine(xa, &next.f[..nxa * n], &next.fv[..nxa], z);
            let costate = &mut next.costate[..nxa];
            affine(costate, &next.p[..nxa * nxa], &next.pv[..nxa], xa);
        }
    }
}

/// One stage of the Riccati factorisation: `M = H + F' P(i+1) F`, `chol(M_cc)`,
/// `K = -M_cc^-1 M_cx`, `P(i) = M_xx + M_xc K`. `F' P F` is formed on `F`'s `nxa` columns that
/// can be nonzero (`fcols`: a slack's column and the move in force at a block start are zero
/// in `F`, and so are their rows and columns of `F' P F`), and `F' P F` and `P(i)` on their
/// upper triangles, mirrored (symmetric by construction). The body is written once and inlined
/// by [`run_stage`] for the common sizes, where the constant dimensions remove the bounds
/// checks and let the loops unroll.
struct StageFactor<'a> {
    h: &'a [f64],
    f: &'a [f64],
    fcols: &'a [usize],
    p_next: Option<&'a [f64]>,
    mm: &'a mut [f64],
    pf: &'a mut [f64],
    l: &'a mut [f64],
    k: &'a mut [f64],
    col: &'a mut [f64],
    p_out: &'a mut [f64],
}

impl StageKernel for StageFactor<'_> {
    type Out = bool;

    #[inline(always)]
    fn body(self, nxa: usize, n: usize) -> bool {
        let nc = n - nxa;
        let mm = &mut self.mm[..n * n];
        mm.copy_from_slice(&self.h[..n * n]);
        if let Some(p) = self.p_next {
            // Ft = F on its columns `fcols` (nxa x nxa), PF = P(i+1) Ft, M += Ft' PF there.
            let p = &p[..nxa * nxa];
            let f = &self.f[..nxa * n];
            let cols = &self.fcols[..nxa];
            let (ft, pf) = self.pf.split_at_mut(nxa * nxa);
            let pf = &mut pf[..nxa * nxa];
            for r in 0..nxa {
                for (j, &c) in cols.iter().enumerate() {
                    ft[r * nxa + j] = f[r * n + c];
                }
            }
            for r in 0..nxa {
                for c in 0..nxa {
                    let mut s = 0.0;
                    for k in 0..nxa {
                        s += p[r * nxa + k] * ft[k * nxa + c];
                    }
                    pf[r * nxa + c] = s;
                }
            }
            for a in 0..nxa {
                for b in a..nxa {
                    let mut s = 0.0;
                    for k in 0..nxa {
                        s += ft[k * nxa + a] * pf[k * nxa + b];
                    }
                    let (ca, cb) = (cols[a], cols[b]);
                    mm[ca * n + cb] += s;
                    if a != b {
                        mm[cb * n + ca] += s;
                    }
                }
            }
        }
        // chol(M_cc) (inlined: `nc` is a constant here); K = -M_cc^-1 M_cx by a forward and
        // a backward substitution on all of M_cx's columns at once, with the diagonal's
        // inverses; P(i) = M_xx + M_xc K.
        let l = &mut self.l[..nc * nc];
        let dinv = &mut self.col[..nc];
        for i in 0..nc {
            for j in 0..=i {
                let mut t = mm[(nxa + i) * n + nxa + j];
                for q in 0..j {
                    t -= l[i * nc + q] * l[j * nc + q];
                }
                if j < i {
                    l[i * nc + j] = t * dinv[j];
                } else {
                    if !(t > 0.0 && t.is_finite()) {
                        return false;
                    }
                    let d = crate::math::sqrt(t);
                    l[i * nc + i] = d;
                    dinv[i] = 1.0 / d;
                }
            }
        }
        let k = &mut self.k[..nc * nxa];
        for a in 0..nc {
            for x in 0..nxa {
                let mut t = -mm[(nxa + a) * n + x];
                for b in 0..a {
                    t -= l[a * nc + b] * k[b * nxa + x];
                }
                k[a * nxa + x] = t * dinv[a];
            }
        }
        for a in (0..nc).rev() {
            for x in 0..nxa {
                let mut t = k[a * nxa + x];
                for b in a + 1..nc {
                    t -= l[b * nc + a] * k[b * nxa + x];
                }
                k[a * nxa + x] = t * dinv[a];
            }
        }
        let p = &mut self.p_out[..nxa * nxa];
        for r in 0..nxa {
            for c in r..nxa {
                let mut s = mm[r * n + c];
                for a in 0..nc {
                    s += mm[r * n + nxa + a] * k[a * nxa + c];
                }
                p[r * nxa + c] = s;
                p[c * nxa + r] = s;
            }
        }
        true
    }
}

impl Riccati {
    /// From the LQ solution `zn = dz`: `dt = -r_p - C dz`, `dl = (-r_c - lambda dt) / t`
    /// (for the predictor, `r_c = t lambda`: `dl = -lambda - W dt`); returns the largest step
    /// in `(0, 1]` keeping `t` and `lambda` nonnegative.
    fn directions(&mut self, corrector: bool) -> f64 {
        self.direction_dt();
        for r in 0..self.n_in {
            self.dl[r] = if corrector {
                (-self.rc[r] - self.lam[r] * self.dt[r]) / self.t[r]
            } else {
                -self.lam[r] - self.rw[r] * self.dt[r]
            };
        }
        self.max_step()
    }

    fn direction_dt(&mut self) {
        for r in 0..self.n_in {
            let mut s = 0.0;
            for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                let idx = self.row_ent[e].0;
                s += self.row_val[e] * self.zn[idx];
            }
            self.dt[r] = -self.rp[r] - s;
        }
    }

    fn max_step(&self) -> f64 {
        let mut alpha = 1.0f64;
        for r in 0..self.n_in {
            if self.dt[r] < 0.0 {
                alpha = alpha.min(-self.t[r] / self.dt[r]);
            }
            if self.dl[r] < 0.0 {
                alpha = alpha.min(-self.lam[r] / self.dl[r]);
            }
        }
        alpha
    }

    /// The sparse step from `z`, the inequality multipliers from `lambda`, the equality
    /// multipliers of the continuity rows from the costates `pi` (`costates`: the
    /// interior-point method's, which take its steps) or else by the backward recursion of
    /// the sparse stationarity in the states, and those of the initial-state rows from the
    /// stationarity in `x(0)`.
    ///
    /// The recursion runs through `A(i)'` from the end of the horizon, so over a long horizon
    /// of an unstable system it amplifies the rounding in the stationarity of the late
    /// stages: at Hp = 80 on the Furuta pendulum its multipliers differed from Clarabel's by up
    /// to 1.1e-5 of the largest (`tests/riccati.rs` allows 1e-5), the interior-point method's
    /// own costates by 1.2e-7.
    fn finish(&mut self, v: &SparseView<'_>, costates: bool) -> QpStatus {
        let (nx, hp, n_eq) = (self.nx, self.hp, self.n_eq);
        for (var, &h) in self.home.iter().enumerate() {
            self.step[var] = self.z[h];
        }
        for r in 0..self.n_in {
            self.mult[n_eq + r] = self.lam[r].max(0.0);
        }
        // w = P d + q + A_in' z_in on the state columns.
        self.w.copy_from_slice(v.q);
        p_times_add(v, &self.step, &mut self.w);
        for r in 0..self.n_in {
            let lam = self.mult[n_eq + r];
            for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                let (_, idx, col) = self.row_ent[e];
                self.w[col] += v.a_nzval[idx] * lam;
            }
        }
        // Continuity block i (rows nx + i nx ..) has +I on x(i+1) and -A(i) on x(i). Column
        // x(i+1): w + z_c(i) - A(i+1)' z_c(i+1) = 0; column x(0): w + z_init - A(0)' z_c(0) = 0.
        // The stage form's stationarity in x(i+1) has `- pi(i) + A(i+1)' pi(i+1)` there:
        // `z_c(i) = -pi(i)` on the state part.
        // With the costates the recursion runs for column x(0) only (i = 0).
        let top = if costates {
            let nxa = self.nxa;
            for i in 0..hp {
                for l in 0..nx {
                    self.mult[nx + i * nx + l] = -self.pi[i * nxa + l];
                }
            }
            1
        } else {
            for l in 0..nx {
                self.mult[nx + (hp - 1) * nx + l] = -self.w[hp * nx + l];
            }
            hp
        };
        for i in (0..top).rev() {
            let target = if i == 0 { 0 } else { nx + (i - 1) * nx };
            for l in 0..nx {
                let mut acc = -self.w[i * nx + l];
                for k in 0..nx {
                    acc -= v.a_nzval[v.idx_a[(i * nx + k) * nx + l]] * self.mult[nx + i * nx + k];
                }
                self.mult[target + l] = acc;
            }
        }
        if self.step.iter().chain(&self.mult).all(|t| t.is_finite()) {
            QpStatus::Solved
        } else {
            QpStatus::NumericalError
        }
    }
}

impl Riccati {
    /// The primal active-set method when every inequality is an input bound: from the
    /// feasible point `clamp(0)` (the iterate's moves, unchanged where feasible), warm-started
    /// with the bounds that point is on (after a full RTI step and a shift, the previous
    /// solution's active bounds); each iteration one Riccati factorisation of the LQ problem
    /// with the active moves fixed. The bound multipliers are the gradient of the Lagrangian
    /// in the fixed moves (with the costates `P(i+1) xa(i+1) + p(i+1)`).
    fn solve_box(&mut self, v: &SparseView<'_>) -> Option<QpStatus> {
        let nb = self.box_vars.len();
        self.box_lo.iter_mut().for_each(|t| *t = f64::NEG_INFINITY);
        self.box_hi.iter_mut().for_each(|t| *t = f64::INFINITY);
        for (r, &(k, _)) in self.box_rows.iter().enumerate() {
            if self.row_kind[r] != 0 {
                continue;
            }
            let e = self.row_ptr[r];
            let (val, b) = (self.row_val[e], self.bb[r]);
            if val > 0.0 {
                self.box_hi[k] = self.box_hi[k].min(b / val);
            } else {
                self.box_lo[k] = self.box_lo[k].max(b / val);
            }
        }
        for r in 0..self.box_rows.len() {
            self.box_rows[r].1 = if self.row_val[self.row_ptr[r]] > 0.0 {
                1
            } else {
                -1
            };
        }
        // The slacks at zero (`-ds <= s`: `ds = -s`).
        if self
            .box_lo
            .iter()
            .zip(&self.box_hi)
            .any(|(l, h)| l > h || l.is_nan() || h.is_nan())
        {
            return Some(QpStatus::Infeasible);
        }
        self.fm0.copy_from_slice(&self.fm);
        self.fv0.copy_from_slice(&self.fv);
        // `hw`, `fm` and the factorisation are another solve's (or the interior point's).
        self.box_factored = false;
        // The feasible start: every other variable zero, the bounded moves clamped, and the
        // states by the dynamics (one pass with every bounded move fixed).
        self.z.iter_mut().for_each(|t| *t = 0.0);
        for k in 0..nb {
            // A bound the iterate is on to within rounding (an interior-point solution's
            // active bound) counts as active: fixed at the bound.
            let (lo, hi) = (self.box_lo[k], self.box_hi[k]);
            let near = |b: f64| b.abs() <= 1e-9 * (1.0 + b.abs());
            let (z0, side) = if hi <= 0.0 || near(hi) {
                (hi, 1)
            } else if lo >= 0.0 || near(lo) {
                (lo, -1)
            } else {
                (0.0, 0)
            };
            self.z[self.box_vars[k]] = z0;
            self.box_active[k] = side;
        }
        for r in 0..self.n_in {
            if self.row_kind[r] == 1 {
                self.z[self.box_rows[r].0] = -self.bb[r];
            }
        }
        let scale = 1e-12 * (1.0 + self.g0.iter().fold(0.0f64, |m, t| m.max(t.abs())));
        // With other rows, which the method only checks at the end, a few iterations: past
        // them the interior-point method is the cheaper way.
        let general = self.row_kind.contains(&2);
        let cap = if general {
            BOX_CAP_WITH_OTHER_ROWS
        } else {
            // A cold start adds each bound once and releases some: 3 per bound is ample.
            3 * nb as u32 + 20
        };
        self.iterations = 1;
        // The subspace minimiser of the warm-start active set; where it leaves a bound, the
        // moves are clipped and the states rolled out with them (a feasible start near the
        // previous plan: a rollout with every move at clamp(0) would grow with the unstable
        // dynamics over a long horizon, and the primal iterates would lose their precision).
        if !self.subspace_minimiser(false) {
            return None;
        }
        self.z.copy_from_slice(&self.zn);
        let mut clipped = false;
        for k in 0..nb {
            let flat = self.box_vars[k];
            if self.box_active[k] == 0 && self.z[flat] > self.box_hi[k] {
                self.z[flat] = self.box_hi[k];
                self.box_active[k] = 1;
                clipped = true;
            } else if self.box_active[k] == 0 && self.z[flat] < self.box_lo[k] {
                self.z[flat] = self.box_lo[k];
                self.box_active[k] = -1;
                clipped = true;
            }
        }
        let mut have = true;
        if clipped {
            self.iterations += 1;
            if !self.subspace_minimiser(true) {
                return None;
            }
            self.z.copy_from_slice(&self.zn);
            have = false;
        }
        loop {
            if !have {
                self.iterations += 1;
                if self.iterations > cap {
                    return None;
                }
                if !self.subspace_minimiser(false) {
                    return None;
                }
            }
            have = false;
            // The longest feasible fraction of the step to the subspace minimiser.
            let mut alpha = 1.0f64;
            let mut blocking = None;
            for k in 0..nb {
                if self.box_active[k] != 0 {
                    continue;
                }
                let flat = self.box_vars[k];
                let (x, p) = (self.z[flat], self.zn[flat] - self.z[flat]);
                if p > 0.0 && x + p > self.box_hi[k] {
                    let a = (self.box_hi[k] - x) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((k, 1));
                    }
                } else if p < 0.0 && x + p < self.box_lo[k] {
                    let a = (self.box_lo[k] - x) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((k, -1));
                    }
                }
            }
            let alpha = alpha.max(0.0);
            for (z, zn) in self.z.iter_mut().zip(&self.zn) {
                *z += alpha * (zn - *z);
            }
            if !self.z.iter().all(|t| t.is_finite()) {
                return None;
            }
            if let Some((k, side)) = blocking {
                self.z[self.box_vars[k]] = if side > 0 {
                    self.box_hi[k]
                } else {
                    self.box_lo[k]
                };
                self.box_active[k] = side;
                continue;
            }
            // At the subspace minimiser: the multipliers of the active bounds.
            self.pi.copy_from_slice(&self.dpi);
            let mut worst = 0.0;
            let mut release = None;
            for k in 0..nb {
                let mu = self.var_gradient(self.box_vars[k]);
                self.box_mu[k] = mu;
                // grad + side * lambda = 0: lambda = -side * grad >= 0.
                let lam = match self.box_active[k] {
                    0 => continue,
                    side => -(side as f64) * mu,
                };
                if lam < worst {
                    worst = lam;
                    release = Some(k);
                }
            }
            match release {
                Some(k) if -worst > scale => self.box_active[k] = 0,
                _ => break,
            }
        }
        // The other rows must hold (their multipliers zero); the slack bounds' multipliers are
        // the gradient in the slack (the penalty's `rho >= 0`).
        for r in 0..self.n_in {
            let (k, side) = self.box_rows[r];
            self.lam[r] = match self.row_kind[r] {
                0 if self.box_active[k] == side => (-(side as f64) * self.box_mu[k]).max(0.0),
                0 => 0.0,
                1 => {
                    let g = self.var_gradient(k);
                    if g < -scale {
                        return None;
                    }
                    g.max(0.0)
                }
                _ => {
                    let mut s = 0.0;
                    for e in self.row_ptr[r]..self.row_ptr[r + 1] {
                        s += self.row_val[e] * self.z[self.row_ent[e].0];
                    }
                    if s > self.bb[r] + 1e-10 * (1.0 + self.bb[r].abs()) {
                        return None;
                    }
                    0.0
                }
            };
        }
        Some(self.finish(v, false))
    }

    /// The LQ solution (into `zn`, costates into `dpi`) with the active bounded moves (`all`:
    /// every bounded move) and every slack fixed at their values in `z`. A fixed control's
    /// coupling moves into the gradient and the dynamics' affine term, its row and column of
    /// `H` become the identity's, its column of `F` zero, its gradient minus the value.
    ///
    /// The factorisation depends on which controls are fixed, not on their values: after the
    /// first call of a [`Riccati::solve_box`] only the stages at and before the last stage
    /// whose fixed set changed are refactorised (the backward recursion of stage `i` reads
    /// stages `i..=Hp` only), the gradients and affine terms are rebuilt in full.
    fn subspace_minimiser(&mut self, all: bool) -> bool {
        let (nxa, hp) = (self.nxa, self.hp);
        self.want.iter_mut().for_each(|t| *t = false);
        for k in 0..self.box_vars.len() {
            if all || self.box_active[k] != 0 {
                self.want[self.box_vars[k]] = true;
            }
        }
        for r in 0..self.n_in {
            if self.row_kind[r] == 1 {
                self.want[self.box_rows[r].0] = true;
            }
        }
        // The last stage whose fixed set differs from the factorised one (all of them without
        // a factorisation of this solve).
        let top = if self.box_factored {
            (0..=hp).rev().find(|&i| {
                let (z0, z1) = (self.zoff[i], self.zoff[i + 1]);
                self.want[z0..z1] != self.fixed[z0..z1]
            })
        } else {
            Some(hp)
        };
        if let Some(top) = top {
            for i in 0..=top {
                let (n, z0, h0) = (self.nz(i), self.zoff[i], self.hoff[i]);
                let hw = &mut self.hw[h0..h0 + n * n];
                hw.copy_from_slice(&self.h0[h0..h0 + n * n]);
                for a in 0..n {
                    if self.want[z0 + a] {
                        for b in 0..n {
                            hw[b * n + a] = 0.0;
                            hw[a * n + b] = 0.0;
                        }
                        hw[a * n + a] = 1.0;
                    }
                }
                if i < hp {
                    let f0 = self.foff[i];
                    let fm = &mut self.fm[f0..f0 + nxa * n];
                    fm.copy_from_slice(&self.fm0[f0..f0 + nxa * n]);
                    for a in 0..n {
                        if self.want[z0 + a] {
                            for r in 0..nxa {
                                fm[r * n + a] = 0.0;
                            }
                        }
                    }
                }
            }
            core::mem::swap(&mut self.fixed, &mut self.want);
            self.box_factored = self.factor_from(top);
            if !self.box_factored {
                return false;
            }
        }
        // The gradients and affine terms with the fixed values (the couplings from the
        // unmodified `H`, `F`).
        self.gw.copy_from_slice(&self.g0);
        self.fv.copy_from_slice(&self.fv0);
        for i in 0..=hp {
            let (n, z0, h0) = (self.nz(i), self.zoff[i], self.hoff[i]);
            for a in 0..n {
                if !self.fixed[z0 + a] {
                    continue;
                }
                let val = self.z[z0 + a];
                for b in 0..n {
                    if !self.fixed[z0 + b] {
                        self.gw[z0 + b] += self.h0[h0 + b * n + a] * val;
                    }
                }
                self.gw[z0 + a] = -val;
                if i < hp {
                    let f0 = self.foff[i];
                    for r in 0..nxa {
                        self.fv[i * nxa + r] += self.fm0[f0 + r * n + a] * val;
                    }
                }
            }
        }
        self.solve_lq();
        true
    }

    /// The gradient of the Lagrangian (without the bound) in bounded move `k`:
    /// `(H z + g)_k + (F' pi(i))_k` with the unmodified `H`, `F`.
    fn var_gradient(&self, flat: usize) -> f64 {
        let i = match self.zoff.iter().position(|&o| o > flat) {
            Some(p) => p - 1,
            None => return f64::NAN,
        };
        let (n, z0, h0, nxa) = (self.nz(i), self.zoff[i], self.hoff[i], self.nxa);
        let a = flat - z0;
        let mut s = self.g0[flat];
        for b in 0..n {
            s += self.h0[h0 + a * n + b] * self.z[z0 + b];
        }
        if i < self.hp {
            let f0 = self.foff[i];
            for r in 0..nxa {
                s += self.fm0[f0 + r * n + a] * self.pi[i * nxa + r];
            }
        }
        s
    }
}
