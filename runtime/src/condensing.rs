//! State elimination for both condensed QP back ends (Clarabel on the condensed QP in
//! [`crate::condensed`], the exact active-set methods in [`crate::active_set`]): written once.
//!
//! With `y = [dv; ds]` (moves and slacks) the linearised dynamics give every state increment
//! as `dx(i) = G(i) y + e(i)`, with `e(0) = dx(0)` (the initial-condition rows), `G(0) = 0`,
//! `e(i+1) = A(i) e(i) + c(i)` (`c(i)` the continuity defect) and
//! `G(i+1) = A(i) G(i) + B(i) E(b(i))` (`E(j)` the selector of move `j`, `b(i)` the free move of
//! stage `i`). With `S = [G; I]` the sparse QP's step is `d = S y + [e; 0]` and its objective
//! `1/2 d' P d + q' d` becomes `1/2 y' H y + g' y` with `H = S' P S`, `g = S'(P [e; 0] + q)`;
//! the inequality rows `A_in d <= b_in` become `(A_in S) y <= b_in - A_in [e; 0]`.
//!
//! The work is split as RTI splits it: [`Condensing::lhs`] (`G`, `H`, `A_in S`: everything that
//! depends on the linearisation only, run in the preparation) and [`Condensing::rhs`] (`e`, `g`
//! and the condensed bounds, which depend on the measured state). `G(i)` is stored with only
//! its nonzero columns touched (stage `i` depends on the moves of stages `0..i`), and `H` is
//! accumulated stage by stage over those columns (`O(Hp^3 NX)`), or from `Hp = 16` on by a
//! backward recursion on the state blocks' cost-to-go (`O(Hp^2 NX + Hp NX^3)`,
//! [`Condensing::stage_hessian_backward`]). After a back end has solved for `y` and the
//! inequality multipliers, [`Condensing::expand`] gives the sparse step and recovers the
//! equality multipliers (the costates) by the backward recursion of the sparse QP's
//! stationarity in the states, in Clarabel's sign convention (`P d + q + A' z = 0`).

use alloc::vec;
use alloc::vec::Vec;

/// The sparse QP's arrays, borrowed (`P`'s upper triangle as CSC, `A`'s values).
pub(crate) struct SparseView<'a> {
    pub p_colptr: &'a [usize],
    pub p_rowval: &'a [usize],
    pub p_nzval: &'a [f64],
    pub a_nzval: &'a [f64],
    pub q: &'a [f64],
    pub b: &'a [f64],
    /// `nzval` index of `-A(i)[k][l]`, flat `(i * NX + k) * NX + l`.
    pub idx_a: &'a [usize],
    /// `nzval` index of `-B(i)[k][m]`, flat `(i * NX + k) * NU + m`.
    pub idx_b: &'a [usize],
    /// The prediction gains `K(i)[m][l]`, flat `(i NU + m) NX + l`, with pre-stabilised
    /// predictions (empty otherwise).
    pub gains: &'a [f64],
}

/// Pre-stabilised predictions ([`crate::PredictionFeedback`]): the sparse QP has one input per
/// stage, and the condensed variables are the offsets `dw` and the slacks. With
/// `du(i) = K(i) dx(i) + E(c(i)) dw` the whole sparse step is `d = S y + s0`, `S` kept dense
/// (`n_var x n_y`): `dx(i+1)` rows `A(i) dx(i) + B(i) du(i)` of `S`, `du(i)` rows
/// `K(i) G(i) + E(c(i))`, slack rows the identity; `s0` the same recursion on the initial
/// increment and the defects.
#[derive(Clone, Debug)]
struct FeedbackMap {
    /// The offset block of each stage `0..Hp`.
    offsets: Vec<usize>,
    /// Number of offset variables (blocks times `NU`).
    n_w: usize,
    /// `S`, row-major `n_var x n_y`.
    s: Vec<f64>,
    /// `s0` (`n_var`).
    s0: Vec<f64>,
    /// `P S`, row-major `n_var x n_y`.
    ps: Vec<f64>,
}

/// The condensed QP and the buffers of the elimination (all allocated once).
#[derive(Clone, Debug)]
// nx, nu and n_in are read by the Clarabel condensed form only.
#[cfg_attr(not(feature = "clarabel"), allow(dead_code))]
pub(crate) struct Condensing<const NX: usize, const NU: usize> {
    pub nx: usize,
    pub nu: usize,
    pub hp: usize,
    /// Number of sparse variables.
    pub n_var: usize,
    /// Number of equality rows (`(Hp + 1) NX`), the first rows of `A`.
    pub n_eq: usize,
    /// Number of inequality rows.
    pub n_in: usize,
    /// Number of condensed variables (moves and slacks).
    pub n_y: usize,
    /// The free move of each stage `0..Hp`.
    stage_moves: Vec<usize>,
    /// Number of possibly nonzero columns of `G(i)`, per stage `0..=Hp`.
    ncol: Vec<usize>,
    /// `A(i)` (flat `(i NX + k) NX + l`) and `B(i)` (flat `(i NX + k) NU + m`), copied out of
    /// the sparse `A` by [`Self::lhs`].
    a_dyn: Vec<f64>,
    b_dyn: Vec<f64>,
    /// `G`, row-major `(Hp + 1) NX x n_y`.
    gm: Vec<f64>,
    /// `e` (`(Hp + 1) NX`).
    e: Vec<f64>,
    /// `P`'s state blocks per stage `0..=Hp` (full, symmetric), flat `(i NX + k) NX + l`.
    q_blocks: Vec<f64>,
    /// `P`'s entries between a state (first) and a condensed variable (second).
    cross: Vec<(usize, usize, f64)>,
    /// `P`'s entries between states of different stages (none for a stage-wise cost).
    coupled: Vec<(usize, usize, f64)>,
    /// `P`'s block of the condensed variables (the constant part of `H`), row-major.
    h_const: Vec<f64>,
    /// The columns of `G(i)` and of `Q(i) G(i)` of one stage (`n_y` each).
    gcol: Vec<[f64; NX]>,
    qgcol: Vec<[f64; NX]>,
    /// Whether [`Self::lhs`] forms `sum_i G(i)' Q(i) G(i)` by the backward recursion
    /// ([`Self::stage_hessian_backward`], from [`BACKWARD_MIN_HORIZON`] on) instead of stage
    /// by stage.
    pub backward: bool,
    /// Per stage `t` and input `m`, `v = M(t+1) B(t) e_m` and `w = A(t)' v` of the backward
    /// recursion (flat `t NU + m`).
    v_cols: Vec<[f64; NX]>,
    w_cols: Vec<[f64; NX]>,
    /// Work vector of `n_var`.
    w: Vec<f64>,
    /// `H = S' P S`, dense symmetric, row-major `n_y x n_y`.
    pub h: Vec<f64>,
    /// `g = S'(P [e; 0] + q)`.
    pub g: Vec<f64>,
    /// `A_in S`, row-major `n_in x n_y`.
    pub ain_s: Vec<f64>,
    /// `b_in - A_in [e; 0]`.
    pub b_c: Vec<f64>,
    /// The inequality rows' entries of `A` on states: (row among the inequalities, state
    /// variable, `nzval` index).
    in_states: Vec<(usize, usize, usize)>,
    /// The same on condensed variables: (row, condensed variable, `nzval` index).
    in_ys: Vec<(usize, usize, usize)>,
    /// Per inequality row, the columns `lo..hi` of `A_in S` that can be nonzero (none with
    /// pre-stabilised predictions, whose rows are dense).
    pub row_spans: Option<Vec<(usize, usize)>>,
    /// Whether `H` and `A_in S` are those of the current linearisation.
    pub lhs_ready: bool,
    /// Counts the condensations of `H` and `A_in S` ([`Self::lhs`]): what a back end computed
    /// from them in the preparation is current while this is unchanged.
    pub generation: u64,
    /// The sparse step `d` of the last [`Self::expand`].
    pub step: Vec<f64>,
    /// All multipliers of the sparse QP (equalities, then inequalities).
    pub z: Vec<f64>,
    /// Pre-stabilised predictions (none: the moves are the condensed variables).
    feedback: Option<FeedbackMap>,
}

/// From this prediction horizon on, [`Condensing::lhs`] forms `H` by the backward recursion
/// ([`Condensing::stage_hessian_backward`]); below it stage by stage, whose column-wise
/// `NX x NX` products in registers cost less while the horizon is short.
pub(crate) const BACKWARD_MIN_HORIZON: usize = 16;

/// Stage `i`'s `NX x NX` block of `blocks` (flat `(i NX + k) NX + l`: `a_dyn`, `q_blocks`).
#[inline(always)]
fn stage_block<const NX: usize>(blocks: &[f64], i: usize) -> [[f64; NX]; NX] {
    let b = &blocks[i * NX * NX..(i + 1) * NX * NX];
    core::array::from_fn(|k| core::array::from_fn(|l| b[k * NX + l]))
}

/// `dst += a src`, elementwise over the shorter length.
#[inline(always)]
fn axpy(dst: &mut [f64], a: f64, src: &[f64]) {
    for (d, t) in dst.iter_mut().zip(src) {
        *d += a * t;
    }
}

/// Rows `src` and `dst` (distinct) of the row-major matrix `m` with `n` columns.
#[inline(always)]
fn two_rows(m: &mut [f64], n: usize, src: usize, dst: usize) -> (&[f64], &mut [f64]) {
    if src < dst {
        let (a, b) = m.split_at_mut(dst * n);
        (&a[src * n..(src + 1) * n], &mut b[..n])
    } else {
        let (a, b) = m.split_at_mut(src * n);
        (&b[..n], &mut a[dst * n..(dst + 1) * n])
    }
}

/// `y += P x` for the symmetric `P` given by its upper triangle (CSC).
pub(crate) fn p_times_add(v: &SparseView<'_>, x: &[f64], y: &mut [f64]) {
    for c in 0..x.len() {
        for idx in v.p_colptr[c]..v.p_colptr[c + 1] {
            let (r, val) = (v.p_rowval[idx], v.p_nzval[idx]);
            y[r] += val * x[c];
            if r != c {
                y[c] += val * x[r];
            }
        }
    }
}

impl<const NX: usize, const NU: usize> Condensing<NX, NU> {
    /// `dims = (NX, NU, Hp)`; `stage_moves[i]` is the free move of stage `i`, nondecreasing
    /// from 0 with steps of at most one. `P` (upper triangle, CSC) is the sparse QP's
    /// Hessian: it is sorted here into stage blocks, state-move terms and the moves' own block
    /// ([`Self::set_hessian`], again whenever `P` changes).
    ///
    /// `offsets`: with pre-stabilised predictions, the offset block of each stage (the sparse
    /// QP then has one input per stage, `stage_moves` the identity).
    pub fn new(
        dims: (usize, usize, usize),
        stage_moves: &[usize],
        p: (&[usize], &[usize], &[f64]),
        a: (&[usize], &[usize]),
        (n_var, n_in): (usize, usize),
        offsets: Option<&[usize]>,
    ) -> Self {
        let (nx, nu, hp) = dims;
        let x_end = (hp + 1) * nx;
        let feedback = offsets.map(|o| {
            let n_w = (o.iter().copied().max().unwrap_or(0) + 1) * nu;
            let n_y = n_w + n_var - x_end - hp * nu;
            FeedbackMap {
                offsets: o.to_vec(),
                n_w,
                s: vec![0.0; n_var * n_y],
                s0: vec![0.0; n_var],
                ps: vec![0.0; n_var * n_y],
            }
        });
        let n_y = match &feedback {
            Some(f) => f.n_w + n_var - x_end - hp * nu,
            None => n_var - x_end,
        };
        let mut ncol = vec![0usize; hp + 1];
        for i in 1..=hp {
            ncol[i] = ((stage_moves[i - 1] + 1) * nu).max(ncol[i - 1]).min(n_y);
        }
        let q_blocks = vec![0.0; (hp + 1) * nx * nx];
        let (cross, coupled) = (Vec::new(), Vec::new());
        let h_const = vec![0.0; n_y * n_y];
        let (mut in_states, mut in_ys) = (Vec::new(), Vec::new());
        for c in 0..n_var {
            for idx in a.0[c]..a.0[c + 1] {
                let r = a.1[idx];
                if r >= x_end {
                    if c < x_end {
                        in_states.push((r - x_end, c, idx));
                    } else {
                        in_ys.push((r - x_end, c - x_end, idx));
                    }
                }
            }
        }
        // Each row's possibly nonzero columns of `A_in S` (without pre-stabilised predictions):
        // a state entry's `G` columns, a condensed variable's own.
        let row_spans = feedback.is_none().then(|| {
            let mut spans = vec![(usize::MAX, 0usize); n_in];
            let nx_stage = |x: usize| x / nx;
            for &(r, x, _) in &in_states {
                let nc = ncol[nx_stage(x)];
                if nc > 0 {
                    spans[r] = (0, spans[r].1.max(nc));
                }
            }
            for &(r, y, _) in &in_ys {
                spans[r] = (spans[r].0.min(y), spans[r].1.max(y + 1));
            }
            spans
                .into_iter()
                .map(|(lo, hi)| if lo > hi { (0, 0) } else { (lo, hi) })
                .collect()
        });
        let mut cond = Condensing {
            row_spans,
            in_states,
            in_ys,
            q_blocks,
            cross,
            coupled,
            h_const,
            gcol: vec![[0.0; NX]; n_y],
            qgcol: vec![[0.0; NX]; n_y],
            backward: hp >= BACKWARD_MIN_HORIZON,
            v_cols: vec![[0.0; NX]; hp * nu],
            w_cols: vec![[0.0; NX]; hp * nu],
            nx,
            nu,
            hp,
            n_var,
            n_eq: x_end,
            n_in,
            n_y,
            stage_moves: stage_moves.to_vec(),
            ncol,
            a_dyn: vec![0.0; hp * nx * nx],
            b_dyn: vec![0.0; hp * nx * nu],
            gm: vec![0.0; x_end * n_y],
            e: vec![0.0; x_end],
            w: vec![0.0; n_var],
            h: vec![0.0; n_y * n_y],
            g: vec![0.0; n_y],
            ain_s: vec![0.0; n_in * n_y],
            b_c: vec![0.0; n_in],
            lhs_ready: false,
            generation: 0,
            step: vec![0.0; n_var],
            z: vec![0.0; x_end + n_in],
            feedback,
        };
        cond.set_hessian(p);
        cond
    }

    /// Sorts the sparse QP's Hessian `P` (upper triangle, CSC, the pattern given to
    /// [`Self::new`]) into stage blocks, state-move terms and the moves' own block. [`Self::new`]
    /// does it once; the QP calls it again before [`Self::lhs`] when `P` changes with the
    /// linearisation (output cost terms). No allocation: the pattern, hence the number of
    /// entries of each kind, is fixed.
    pub fn set_hessian(&mut self, p: (&[usize], &[usize], &[f64])) {
        if self.feedback.is_some() {
            // Pre-stabilised predictions read P from the sparse QP directly.
            return;
        }
        let (nx, n_y, x_end) = (self.nx, self.n_y, self.n_eq);
        let (p_colptr, p_rowval, p_nzval) = p;
        self.q_blocks.iter_mut().for_each(|t| *t = 0.0);
        self.h_const.iter_mut().for_each(|t| *t = 0.0);
        self.cross.clear();
        self.coupled.clear();
        for c in 0..self.n_var {
            for idx in p_colptr[c]..p_colptr[c + 1] {
                let (r, val) = (p_rowval[idx], p_nzval[idx]);
                match (r < x_end, c < x_end) {
                    (true, true) if r / nx == c / nx => {
                        let (i, k, l) = (r / nx, r % nx, c % nx);
                        self.q_blocks[(i * nx + k) * nx + l] = val;
                        self.q_blocks[(i * nx + l) * nx + k] = val;
                    }
                    (true, true) => self.coupled.push((r, c, val)),
                    (true, false) => self.cross.push((r, c - x_end, val)),
                    (false, true) => self.cross.push((c, r - x_end, val)),
                    (false, false) => {
                        let (a, b) = (r - x_end, c - x_end);
                        self.h_const[a * n_y + b] = val;
                        self.h_const[b * n_y + a] = val;
                    }
                }
            }
        }
    }

    /// Index of the first state variable (`0`) past the states: the first move.
    #[inline]
    pub fn x_end(&self) -> usize {
        self.n_eq
    }

    /// `G`, `H = S' P S` and `A_in S` from the linearisation (`A(i)`, `B(i)` in `A`, and `P`).
    pub fn lhs(&mut self, v: &SparseView<'_>) {
        let (nx, nu, hp, n_y) = (NX, NU, self.hp, self.n_y);
        for (t, &idx) in self.a_dyn.iter_mut().zip(v.idx_a) {
            *t = -v.a_nzval[idx];
        }
        for (t, &idx) in self.b_dyn.iter_mut().zip(v.idx_b) {
            *t = -v.a_nzval[idx];
        }
        if self.feedback.is_some() {
            self.lhs_feedback(v);
            return;
        }
        // G(i+1) = A(i) G(i) + B(i) E(b(i)) over the nonzero columns (G(0) = 0 stays zero),
        // column by column (a fixed-size NX x NX product per column, held in registers).
        for i in 0..hp {
            let (nc, nc1) = (self.ncol[i], self.ncol[i + 1]);
            let bj = self.stage_moves[i];
            let a = stage_block::<NX>(&self.a_dyn, i);
            let (done, next) = self.gm.split_at_mut((i + 1) * nx * n_y);
            let gi = &done[i * nx * n_y..];
            for c in 0..nc {
                let g: [f64; NX] = core::array::from_fn(|l| gi[l * n_y + c]);
                for k in 0..NX {
                    let mut t = 0.0;
                    for l in 0..NX {
                        t += a[k][l] * g[l];
                    }
                    next[k * n_y + c] = t;
                }
            }
            for k in 0..NX {
                next[k * n_y + nc..k * n_y + nc1].fill(0.0);
                for m in 0..nu {
                    next[k * n_y + bj * nu + m] += self.b_dyn[(i * nx + k) * nu + m];
                }
            }
        }
        // H = P_yy + sum_i G(i)' Q(i) G(i) + the state-move and cross-stage terms of P: the
        // upper triangle, then mirrored. Per stage the columns of G(i) and Q(i) G(i) as
        // NX-arrays, so that each entry of H is one NX-term dot product (O(Hp^3) in all);
        // over long horizons by the backward recursion (O(Hp^2)).
        self.h.copy_from_slice(&self.h_const);
        if self.backward {
            self.stage_hessian_backward();
        } else {
            self.stage_hessian_by_stage();
        }
        // A state-move entry p of P (state x, condensed variable y) adds p G(x)[r] to H[r][y]
        // and H[y][r] (twice on the diagonal).
        for &(x, y, val) in &self.cross {
            let nc = self.ncol[x / nx];
            for r in 0..nc {
                let t = val * self.gm[x * n_y + r];
                let (a, b) = (r.min(y), r.max(y));
                self.h[a * n_y + b] += if r == y { 2.0 * t } else { t };
            }
        }
        // An entry p between states x1 and x2 of different stages adds
        // p (G(x1)[r] G(x2)[c] + G(x2)[r] G(x1)[c]).
        for &(x1, x2, val) in &self.coupled {
            for r in 0..n_y {
                for c in r..n_y {
                    let (g1, g2) = (&self.gm[x1 * n_y..], &self.gm[x2 * n_y..]);
                    self.h[r * n_y + c] += val * (g1[r] * g2[c] + g2[r] * g1[c]);
                }
            }
        }
        for r in 0..n_y {
            for c in r + 1..n_y {
                self.h[c * n_y + r] = self.h[r * n_y + c];
            }
        }
        // A_in S: only each row's span is ever written (zero beyond it from the allocation).
        match &self.row_spans {
            Some(spans) => {
                for (row, &(lo, hi)) in self.ain_s.chunks_exact_mut(n_y).zip(spans) {
                    row[lo..hi].fill(0.0);
                }
            }
            None => self.ain_s.fill(0.0),
        }
        for &(ri, x, idx) in &self.in_states {
            let (val, nc) = (v.a_nzval[idx], self.ncol[x / nx]);
            let row = &mut self.ain_s[ri * n_y..ri * n_y + nc];
            for (t, s) in row.iter_mut().zip(&self.gm[x * n_y..]) {
                *t += val * s;
            }
        }
        for &(ri, y, idx) in &self.in_ys {
            self.ain_s[ri * n_y + y] += v.a_nzval[idx];
        }
        self.lhs_ready = true;
        self.generation = self.generation.wrapping_add(1);
    }

    /// Adds `sum_i G(i)' Q(i) G(i)` (the stage blocks `Q(i) = q_blocks`, `i = 1..=Hp`) to the
    /// upper triangle of `h` stage by stage, with `G` from [`Self::lhs`]: per stage the columns
    /// of `G(i)` and `Q(i) G(i)` as `NX`-arrays, so that each entry is one `NX`-term product.
    fn stage_hessian_by_stage(&mut self) {
        let (nx, n_y) = (NX, self.n_y);
        for i in 1..=self.hp {
            let nc = self.ncol[i];
            let q = stage_block::<NX>(&self.q_blocks, i);
            let gi = &self.gm[i * nx * n_y..(i + 1) * nx * n_y];
            for c in 0..nc {
                let g: [f64; NX] = core::array::from_fn(|l| gi[l * n_y + c]);
                self.gcol[c] = g;
                self.qgcol[c] = core::array::from_fn(|k| {
                    let mut t = 0.0;
                    for l in 0..NX {
                        t += q[k][l] * g[l];
                    }
                    t
                });
            }
            for r in 0..nc {
                let gr = &self.gcol[r];
                let hrow = &mut self.h[r * n_y + r..r * n_y + nc];
                for (t, qg) in hrow.iter_mut().zip(&self.qgcol[r..nc]) {
                    let mut d = 0.0;
                    for k in 0..NX {
                        d += gr[k] * qg[k];
                    }
                    *t += d;
                }
            }
        }
    }

    /// Adds `sum_i G(i)' Q(i) G(i)` (the stage blocks `Q(i) = q_blocks`, `i = 1..=Hp`) to the
    /// upper triangle of `h` by a backward recursion, with `G` from [`Self::lhs`].
    ///
    /// With `Phi(i, j) = A(i-1) ... A(j)` and the cost-to-go of the state blocks
    /// `M(j) = sum_{i >= j} Phi(i, j)' Q(i) Phi(i, j)`, i.e. `M(Hp) = Q(Hp)`,
    /// `M(j) = Q(j) + A(j)' M(j+1) A(j)`, and column `c` of `G` injected by `b_t = B(t) e_m` at
    /// its stages `t` (one, or a block's several under move blocking), the double sum over
    /// the injection stages `s` of `r` and `t` of `c` splits at `s <= t` and `s > t`:
    ///
    /// `H[r][c] = sum_{t inj c} G(t+1)[:, r] . M(t+1) b_t
    ///          + sum_{s inj r} G(s)[:, c] . A(s)' M(s+1) b_s`
    ///
    /// (`G(t+1)[:, r]` sums `Phi(t+1, s+1) b_s` over `s <= t`, `A(s) G(s)[:, c]` the same over
    /// `t < s`). Without blocking the second sum is zero (`c` is not yet in `G(s)`), and each
    /// entry is one `NX`-term product: `O(Hp^2 NX)` for `H` and `O(Hp NX^3)` for `M`, where the
    /// stage-by-stage sum is `O(Hp^3 NX)`. `tests/backward_condensing.rs` checks it against the
    /// stage-by-stage sum.
    fn stage_hessian_backward(&mut self) {
        let (nx, nu, hp, n_y) = (NX, self.nu, self.hp, self.n_y);
        let mut m = stage_block::<NX>(&self.q_blocks, hp);
        for t in (0..hp).rev() {
            // `m` is M(t+1).
            let a = stage_block::<NX>(&self.a_dyn, t);
            for u in 0..nu {
                let b: [f64; NX] = core::array::from_fn(|k| self.b_dyn[(t * nx + k) * nu + u]);
                let v: [f64; NX] = core::array::from_fn(|k| {
                    let mut s = 0.0;
                    for l in 0..NX {
                        s += m[k][l] * b[l];
                    }
                    s
                });
                self.w_cols[t * nu + u] = core::array::from_fn(|l| {
                    let mut s = 0.0;
                    for k in 0..NX {
                        s += a[k][l] * v[k];
                    }
                    s
                });
                self.v_cols[t * nu + u] = v;
            }
            if t == 0 {
                break;
            }
            // M(t) = Q(t) + A(t)' (M(t+1) A(t)), symmetric: the upper triangle, mirrored.
            let ma: [[f64; NX]; NX] = core::array::from_fn(|k| {
                core::array::from_fn(|l| {
                    let mut s = 0.0;
                    for j in 0..NX {
                        s += m[k][j] * a[j][l];
                    }
                    s
                })
            });
            let q = stage_block::<NX>(&self.q_blocks, t);
            for k in 0..NX {
                for l in k..NX {
                    let mut s = q[k][l];
                    for j in 0..NX {
                        s += a[j][k] * ma[j][l];
                    }
                    m[k][l] = s;
                }
            }
            for k in 0..NX {
                for l in 0..k {
                    m[k][l] = m[l][k];
                }
            }
        }
        for t in 0..hp {
            let col0 = self.stage_moves[t] * nu;
            let (before, after) = self.gm.split_at((t + 1) * nx * n_y);
            let (g0, g1) = (&before[t * nx * n_y..], &after[..nx * n_y]);
            let nc0 = self.ncol[t];
            for u in 0..nu {
                let col = col0 + u;
                if col >= n_y {
                    continue;
                }
                let v = &self.v_cols[t * nu + u];
                for r in 0..=col {
                    let mut d = 0.0;
                    for k in 0..NX {
                        d += g1[k * n_y + r] * v[k];
                    }
                    self.h[r * n_y + col] += d;
                }
                let w = &self.w_cols[t * nu + u];
                for c in col..nc0 {
                    let mut d = 0.0;
                    for k in 0..NX {
                        d += g0[k * n_y + c] * w[k];
                    }
                    self.h[col * n_y + c] += d;
                }
            }
        }
    }

    /// `e`, `g` and `b_in - A_in [e; 0]` from `b` (initial state, defects, bounds) and `q`.
    pub fn rhs(&mut self, v: &SparseView<'_>) {
        if self.feedback.is_some() {
            self.rhs_feedback(v);
            return;
        }
        let (nx, hp, n_y) = (NX, self.hp, self.n_y);
        let x_end = self.x_end();
        self.e[..nx].copy_from_slice(&v.b[..nx]);
        for i in 0..hp {
            for k in 0..nx {
                let arow = &self.a_dyn[(i * nx + k) * nx..(i * nx + k + 1) * nx];
                let mut s = v.b[nx + i * nx + k];
                for (l, &a) in arow.iter().enumerate() {
                    s += a * self.e[i * nx + l];
                }
                self.e[(i + 1) * nx + k] = s;
            }
        }
        // w = P [e; 0] + q; g = S' w.
        self.w.copy_from_slice(v.q);
        let (e, w) = (&self.e, &mut self.w);
        for c in 0..self.n_var {
            for idx in v.p_colptr[c]..v.p_colptr[c + 1] {
                let (r, val) = (v.p_rowval[idx], v.p_nzval[idx]);
                if c < x_end {
                    w[r] += val * e[c];
                }
                if r != c && r < x_end {
                    w[c] += val * e[r];
                }
            }
        }
        self.g.copy_from_slice(&self.w[x_end..]);
        for x in nx..x_end {
            let nc = self.ncol[x / nx];
            let wx = self.w[x];
            for (gc, s) in self.g[..nc].iter_mut().zip(&self.gm[x * n_y..]) {
                *gc += s * wx;
            }
        }
        self.b_c.copy_from_slice(&v.b[self.n_eq..]);
        for &(ri, x, idx) in &self.in_states {
            self.b_c[ri] -= v.a_nzval[idx] * self.e[x];
        }
    }

    /// The sparse step `d = S y + [e; 0]` and all multipliers, from the condensed solution `y`
    /// and the inequality multipliers `z_in` (Clarabel's sign, `>= 0`). Returns whether
    /// everything is finite.
    pub fn expand(&mut self, v: &SparseView<'_>, y: &[f64], z_in: &[f64]) -> bool {
        let (nx, hp, n_y) = (NX, self.hp, self.n_y);
        let x_end = self.x_end();
        if let Some(f) = &self.feedback {
            self.step.copy_from_slice(&f.s0);
            for (r, t) in self.step.iter_mut().enumerate() {
                let row = &f.s[r * n_y..(r + 1) * n_y];
                *t += row.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
            }
        } else {
            self.step[..x_end].copy_from_slice(&self.e);
            self.step[x_end..].copy_from_slice(y);
            for x in nx..x_end {
                let nc = self.ncol[x / nx];
                let s: f64 = self.gm[x * n_y..x * n_y + nc]
                    .iter()
                    .zip(y)
                    .map(|(a, b)| a * b)
                    .sum();
                self.step[x] += s;
            }
        }
        self.z[self.n_eq..].copy_from_slice(z_in);
        // r = P d + q + A_in' z_in on the state columns.
        self.w.copy_from_slice(v.q);
        p_times_add(v, &self.step, &mut self.w);
        for &(ri, x, idx) in &self.in_states {
            self.w[x] += v.a_nzval[idx] * z_in[ri];
        }
        // Continuity block i (rows nx + i nx ..) has +I on x(i+1) and -A(i) on x(i). Column
        // x(i+1): r + z_c(i) - A(i+1)' z_c(i+1) = 0; column x(0): r + z_init - A(0)' z_c(0) = 0.
        for l in 0..nx {
            self.z[nx + (hp - 1) * nx + l] = -self.w[hp * nx + l];
        }
        for i in (0..hp).rev() {
            let target = if i == 0 { 0 } else { nx + (i - 1) * nx };
            for l in 0..nx {
                let mut acc = -self.w[i * nx + l];
                for k in 0..nx {
                    acc += self.a_dyn[(i * nx + k) * nx + l] * self.z[nx + i * nx + k];
                }
                self.z[target + l] = acc;
            }
        }
        self.step.iter().chain(&self.z).all(|t| t.is_finite())
    }
    /// [`Self::lhs`] with pre-stabilised predictions: `S`, `H = S' P S`, `A_in S`.
    fn lhs_feedback(&mut self, v: &SparseView<'_>) {
        let (nx, nu, hp, n_y, n_var) = (NX, NU, self.hp, self.n_y, self.n_var);
        let x_end = self.n_eq;
        let Some(f) = &mut self.feedback else {
            return;
        };
        let s = &mut f.s;
        s.iter_mut().for_each(|t| *t = 0.0);
        for i in 0..hp {
            let (xi, ui, xn) = (i * nx, x_end + i * nu, (i + 1) * nx);
            // du(i) rows: K(i) G(i) + E(c(i)). (Rows as slices: the loops over the few
            // columns without index checks.)
            for m in 0..nu {
                for l in 0..nx {
                    let kv = v.gains[(i * nu + m) * nx + l];
                    if kv != 0.0 {
                        let (src, dst) = two_rows(s, n_y, xi + l, ui + m);
                        axpy(dst, kv, src);
                    }
                }
                s[(ui + m) * n_y + f.offsets[i] * nu + m] += 1.0;
            }
            // dx(i+1) rows: A(i) G(i) + B(i) U(i).
            for k in 0..nx {
                for l in 0..nx {
                    let av = self.a_dyn[(i * nx + k) * nx + l];
                    let (src, dst) = two_rows(s, n_y, xi + l, xn + k);
                    axpy(dst, av, src);
                }
                for m in 0..nu {
                    let bv = self.b_dyn[(i * nx + k) * nu + m];
                    let (src, dst) = two_rows(s, n_y, ui + m, xn + k);
                    axpy(dst, bv, src);
                }
            }
        }
        let slack0 = x_end + hp * nu;
        for r in slack0..n_var {
            s[r * n_y + f.n_w + r - slack0] = 1.0;
        }
        // P S, P symmetric from its upper triangle.
        let ps = &mut f.ps;
        ps.iter_mut().for_each(|t| *t = 0.0);
        for c in 0..n_var {
            for idx in v.p_colptr[c]..v.p_colptr[c + 1] {
                let (r, val) = (v.p_rowval[idx], v.p_nzval[idx]);
                axpy(
                    &mut ps[r * n_y..(r + 1) * n_y],
                    val,
                    &s[c * n_y..(c + 1) * n_y],
                );
                if r != c {
                    axpy(
                        &mut ps[c * n_y..(c + 1) * n_y],
                        val,
                        &s[r * n_y..(r + 1) * n_y],
                    );
                }
            }
        }
        // H = S' (P S), the upper triangle, mirrored.
        self.h.iter_mut().for_each(|t| *t = 0.0);
        for r in 0..n_var {
            let (srow, psrow) = (&s[r * n_y..(r + 1) * n_y], &ps[r * n_y..(r + 1) * n_y]);
            for a in 0..n_y {
                let sa = srow[a];
                if sa != 0.0 {
                    axpy(&mut self.h[a * n_y + a..(a + 1) * n_y], sa, &psrow[a..]);
                }
            }
        }
        for a in 0..n_y {
            for b in a + 1..n_y {
                self.h[b * n_y + a] = self.h[a * n_y + b];
            }
        }
        // A_in S.
        self.ain_s.iter_mut().for_each(|t| *t = 0.0);
        let entries = self
            .in_states
            .iter()
            .map(|&(ri, x, idx)| (ri, x, idx))
            .chain(self.in_ys.iter().map(|&(ri, y, idx)| (ri, x_end + y, idx)));
        for (ri, col, idx) in entries {
            let val = v.a_nzval[idx];
            axpy(
                &mut self.ain_s[ri * n_y..(ri + 1) * n_y],
                val,
                &s[col * n_y..(col + 1) * n_y],
            );
        }
        self.lhs_ready = true;
        self.generation = self.generation.wrapping_add(1);
    }

    /// [`Self::rhs`] with pre-stabilised predictions: `s0`, `g = S'(P s0 + q)`,
    /// `b_in - A_in s0`.
    fn rhs_feedback(&mut self, v: &SparseView<'_>) {
        let (nx, nu, hp, n_y, n_var) = (NX, NU, self.hp, self.n_y, self.n_var);
        let x_end = self.n_eq;
        let Some(f) = &mut self.feedback else {
            return;
        };
        let s0 = &mut f.s0;
        s0.iter_mut().for_each(|t| *t = 0.0);
        s0[..nx].copy_from_slice(&v.b[..nx]);
        for i in 0..hp {
            let (xi, ui, xn) = (i * nx, x_end + i * nu, (i + 1) * nx);
            for m in 0..nu {
                let mut t = 0.0;
                for l in 0..nx {
                    t += v.gains[(i * nu + m) * nx + l] * s0[xi + l];
                }
                s0[ui + m] = t;
            }
            for k in 0..nx {
                let mut t = v.b[nx + i * nx + k];
                for l in 0..nx {
                    t += self.a_dyn[(i * nx + k) * nx + l] * s0[xi + l];
                }
                for m in 0..nu {
                    t += self.b_dyn[(i * nx + k) * nu + m] * s0[ui + m];
                }
                s0[xn + k] = t;
            }
        }
        self.e.copy_from_slice(&s0[..x_end]);
        // w = P s0 + q; g = S' w.
        self.w.copy_from_slice(v.q);
        p_times_add(v, s0, &mut self.w);
        self.g.iter_mut().for_each(|t| *t = 0.0);
        for r in 0..n_var {
            let wr = self.w[r];
            if wr != 0.0 {
                for (gc, sv) in self.g.iter_mut().zip(&f.s[r * n_y..(r + 1) * n_y]) {
                    *gc += sv * wr;
                }
            }
        }
        self.b_c.copy_from_slice(&v.b[self.n_eq..]);
        for &(ri, x, idx) in &self.in_states {
            self.b_c[ri] -= v.a_nzval[idx] * s0[x];
        }
        for &(ri, y, idx) in &self.in_ys {
            self.b_c[ri] -= v.a_nzval[idx] * s0[x_end + y];
        }
    }
}
