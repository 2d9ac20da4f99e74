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
//! accumulated stage by stage over those columns. After a back end has solved for `y` and the
//! inequality multipliers, [`Condensing::expand`] gives the sparse step and recovers the
//! equality multipliers (the costates) by the backward recursion of the sparse QP's
//! stationarity in the states, in Clarabel's sign convention (`P d + q + A' z = 0`).

/// The sparse QP's arrays, borrowed (CSC for `P`, upper triangle, and `A`).
pub(crate) struct SparseView<'a> {
    pub p_colptr: &'a [usize],
    pub p_rowval: &'a [usize],
    pub p_nzval: &'a [f64],
    pub a_colptr: &'a [usize],
    pub a_rowval: &'a [usize],
    pub a_nzval: &'a [f64],
    pub q: &'a [f64],
    pub b: &'a [f64],
    /// `nzval` index of `-A(i)[k][l]`, flat `(i * NX + k) * NX + l`.
    pub idx_a: &'a [usize],
    /// `nzval` index of `-B(i)[k][m]`, flat `(i * NX + k) * NU + m`.
    pub idx_b: &'a [usize],
}

/// The condensed QP and the buffers of the elimination (all allocated once).
#[derive(Clone, Debug)]
pub(crate) struct Condensing {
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
    /// `P S`, row-major `n_var x n_y`.
    ps: Vec<f64>,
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
    /// Whether `H` and `A_in S` are those of the current linearisation.
    pub lhs_ready: bool,
    /// The sparse step `d` of the last [`Self::expand`].
    pub step: Vec<f64>,
    /// All multipliers of the sparse QP (equalities, then inequalities).
    pub z: Vec<f64>,
}

/// `y += P x` for the symmetric `P` given by its upper triangle (CSC).
fn p_times_add(v: &SparseView<'_>, x: &[f64], y: &mut [f64]) {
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

impl Condensing {
    /// `dims = (NX, NU, Hp)`; `stage_moves[i]` is the free move of stage `i`, nondecreasing
    /// from 0 with steps of at most one.
    pub fn new(
        dims: (usize, usize, usize),
        stage_moves: &[usize],
        n_var: usize,
        n_in: usize,
    ) -> Self {
        let (nx, nu, hp) = dims;
        let x_end = (hp + 1) * nx;
        let n_y = n_var - x_end;
        let mut ncol = vec![0usize; hp + 1];
        for i in 1..=hp {
            ncol[i] = ((stage_moves[i - 1] + 1) * nu).max(ncol[i - 1]).min(n_y);
        }
        Condensing {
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
            ps: vec![0.0; n_var * n_y],
            w: vec![0.0; n_var],
            h: vec![0.0; n_y * n_y],
            g: vec![0.0; n_y],
            ain_s: vec![0.0; n_in * n_y],
            b_c: vec![0.0; n_in],
            lhs_ready: false,
            step: vec![0.0; n_var],
            z: vec![0.0; x_end + n_in],
        }
    }

    /// Index of the first state variable (`0`) past the states: the first move.
    #[inline]
    pub fn x_end(&self) -> usize {
        self.n_eq
    }

    /// `G`, `H = S' P S` and `A_in S` from the linearisation (`A(i)`, `B(i)` in `A`, and `P`).
    pub fn lhs(&mut self, v: &SparseView<'_>) {
        let (nx, nu, hp, n_y) = (self.nx, self.nu, self.hp, self.n_y);
        let x_end = self.x_end();
        for (t, &idx) in self.a_dyn.iter_mut().zip(v.idx_a) {
            *t = -v.a_nzval[idx];
        }
        for (t, &idx) in self.b_dyn.iter_mut().zip(v.idx_b) {
            *t = -v.a_nzval[idx];
        }
        // G(i+1) = A(i) G(i) + B(i) E(b(i)) over the nonzero columns (G(0) = 0 stays zero).
        for i in 0..hp {
            let (nc, nc1) = (self.ncol[i], self.ncol[i + 1]);
            let bj = self.stage_moves[i];
            for k in 0..nx {
                let row = ((i + 1) * nx + k) * n_y;
                let arow = &self.a_dyn[(i * nx + k) * nx..(i * nx + k + 1) * nx];
                for c in 0..nc1 {
                    let mut s = 0.0;
                    if c < nc {
                        for (l, &a) in arow.iter().enumerate() {
                            s += a * self.gm[(i * nx + l) * n_y + c];
                        }
                    }
                    self.gm[row + c] = s;
                }
                for m in 0..nu {
                    self.gm[row + bj * nu + m] += self.b_dyn[(i * nx + k) * nu + m];
                }
            }
        }
        // P S, row by row of the sparse variables: state row x of stage i has S's row G(x)
        // (nonzero in columns 0..ncol[i]), row x_end + c the unit vector e_c.
        self.ps.iter_mut().for_each(|t| *t = 0.0);
        let (gm, ps, ncol) = (&self.gm, &mut self.ps, &self.ncol);
        let s_row_add = |ps: &mut [f64], target: usize, src: usize, val: f64| {
            if src < x_end {
                let nc = ncol[src / nx];
                let (t, s) = (&mut ps[target * n_y..target * n_y + nc], &gm[src * n_y..]);
                for (tc, sc) in t.iter_mut().zip(s) {
                    *tc += val * sc;
                }
            } else {
                ps[target * n_y + src - x_end] += val;
            }
        };
        for c in 0..self.n_var {
            for idx in v.p_colptr[c]..v.p_colptr[c + 1] {
                let (r, val) = (v.p_rowval[idx], v.p_nzval[idx]);
                s_row_add(ps, r, c, val);
                if r != c {
                    s_row_add(ps, c, r, val);
                }
            }
        }
        // H = S' (P S): upper triangle, then mirrored.
        self.h.iter_mut().for_each(|t| *t = 0.0);
        for x in nx..x_end {
            let nc = self.ncol[x / nx];
            let (grow, prow) = (&self.gm[x * n_y..x * n_y + n_y], &self.ps[x * n_y..]);
            for r in 0..nc {
                let gr = grow[r];
                if gr == 0.0 {
                    continue;
                }
                let hrow = &mut self.h[r * n_y..(r + 1) * n_y];
                for c in r..n_y {
                    hrow[c] += gr * prow[c];
                }
            }
        }
        for r in 0..n_y {
            let prow = &self.ps[(x_end + r) * n_y..(x_end + r + 1) * n_y];
            for c in r..n_y {
                self.h[r * n_y + c] += prow[c];
            }
        }
        for r in 0..n_y {
            for c in r + 1..n_y {
                self.h[c * n_y + r] = self.h[r * n_y + c];
            }
        }
        // A_in S.
        self.ain_s.iter_mut().for_each(|t| *t = 0.0);
        for c in 0..self.n_var {
            for idx in v.a_colptr[c]..v.a_colptr[c + 1] {
                let r = v.a_rowval[idx];
                if r < self.n_eq {
                    continue;
                }
                let (ri, val) = (r - self.n_eq, v.a_nzval[idx]);
                let row = &mut self.ain_s[ri * n_y..(ri + 1) * n_y];
                if c < x_end {
                    let nc = self.ncol[c / nx];
                    for (t, s) in row[..nc].iter_mut().zip(&self.gm[c * n_y..]) {
                        *t += val * s;
                    }
                } else {
                    row[c - x_end] += val;
                }
            }
        }
        self.lhs_ready = true;
    }

    /// `e`, `g` and `b_in - A_in [e; 0]` from `b` (initial state, defects, bounds) and `q`.
    pub fn rhs(&mut self, v: &SparseView<'_>) {
        let (nx, hp, n_y) = (self.nx, self.hp, self.n_y);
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
        for c in 0..x_end {
            for idx in v.a_colptr[c]..v.a_colptr[c + 1] {
                let r = v.a_rowval[idx];
                if r >= self.n_eq {
                    self.b_c[r - self.n_eq] -= v.a_nzval[idx] * self.e[c];
                }
            }
        }
    }

    /// The sparse step `d = S y + [e; 0]` and all multipliers, from the condensed solution `y`
    /// and the inequality multipliers `z_in` (Clarabel's sign, `>= 0`). Returns whether
    /// everything is finite.
    pub fn expand(&mut self, v: &SparseView<'_>, y: &[f64], z_in: &[f64]) -> bool {
        let (nx, hp, n_y) = (self.nx, self.hp, self.n_y);
        let x_end = self.x_end();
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
        self.z[self.n_eq..].copy_from_slice(z_in);
        // r = P d + q + A_in' z_in on the state columns.
        self.w.copy_from_slice(v.q);
        p_times_add(v, &self.step, &mut self.w);
        for c in 0..x_end {
            for idx in v.a_colptr[c]..v.a_colptr[c + 1] {
                let r = v.a_rowval[idx];
                if r >= self.n_eq {
                    self.w[c] += v.a_nzval[idx] * self.z[r];
                }
            }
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
}
