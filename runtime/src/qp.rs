//! The sparse multiple-shooting Gauss-Newton QP, assembled once for Clarabel and then updated
//! in place.
//!
//! Variables (all increments on the current iterate `w = (x(0..=Hp), v(0..Hc), s)`):
//! `dx(0), ..., dx(Hp)`, the free moves `dv(0), ..., dv(Hc-1)` (stage `i` uses
//! `v(min(i, Hc-1))`), then one slack per soft state bound and stage `1..=Hp`.
//! Objective `1/2 d' P d + q' d` with `P` the Hessian of `J` (constant: `J` is an exact
//! quadratic, the Gauss-Newton approximation only drops the constraints' curvature) and `q`
//! the gradient of `J` at `w`. Constraints in Clarabel's form `A d + s = b`:
//! a zero cone for `dx(0) = x_hat - x(0)` and the linearised continuity
//! `dx(i+1) - A(i) dx(i) - B(i) dv(b(i)) = Phi(x(i), u(i)) - x(i+1)`; a nonnegative cone for the
//! input, input-rate, hard and soft state bounds and `s >= 0`.
//!
//! The sparsity pattern is built once (every entry that can ever be nonzero is structural, so
//! values change without changing the pattern); `P` changes only with output cost terms
//! (their Gauss-Newton blocks `2 w J' J`, rewritten at every linearisation; without them `P`
//! is constant), and each update writes
//! `q`, `b` and the `A(i)`, `B(i)` entries of `A` through precomputed indices. Clarabel is
//! created on the first solve (so that its equilibration sees representative data) with
//! presolve off and structural zeros kept, then updated with `update_q/A/b`.

use crate::active_set::{ActiveSet, CondensedStatus};
#[cfg(feature = "clarabel")]
use crate::condensed::Condensed;
use crate::condensing::{Condensing, SparseView};
#[cfg(not(feature = "clarabel"))]
use crate::csc::CscMatrix;
use crate::feedback::Gains;
use crate::outputs::OutputData;
use crate::problem::{OcpDefinition, OutputCost, Softening};
pub use crate::qp_status::QpStatus;
use crate::riccati::Riccati;
use alloc::vec;
use alloc::vec::Vec;
#[cfg(feature = "clarabel")]
use clarabel::algebra::CscMatrix;
#[cfg(feature = "clarabel")]
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SupportedConeT,
};

/// Which QP Clarabel solves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpForm {
    /// The sparse multiple-shooting QP (states and moves; banded KKT system).
    Sparse,
    /// The condensed QP: states eliminated by the linearised dynamics, leaving the moves and
    /// slacks (dense, `Hc * NU + slacks` variables, inequality rows only). The step and all
    /// multipliers are expanded back to the sparse variables, so the SQP sees no difference.
    Condensed,
}

/// Settings of the QP solver (Clarabel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QpSettings {
    /// Sparse or condensed.
    pub form: QpForm,
    /// Interior-point iteration cap.
    pub max_iterations: u32,
    /// Absolute and relative duality-gap and feasibility tolerance.
    pub tolerance: f64,
    /// Cap on Clarabel's iterative-refinement steps per linear solve (0 disables refinement).
    pub refinement_steps: u32,
    /// Solve the condensed QP (states eliminated) by an exact active-set method instead of by
    /// Clarabel: a primal method when the only inequalities are input bounds, Goldfarb and
    /// Idnani's dual method for input-rate, hard and soft state bounds (the slacks are
    /// condensed variables). Same solution and multipliers, a fraction of the time. Clarabel
    /// solves the QP in the chosen [`QpForm`] when the active set degenerates or hits its
    /// iteration cap, and for soft bounds with a zero quadratic weight (the condensed
    /// Hessian is then only semidefinite).
    pub condensed_box: bool,
    /// The switch between the condensed active set and the stagewise methods with a Riccati
    /// recursion ([`QpBackend::Riccati`]): with `condensed_box` on, a QP whose prediction horizon
    /// is at least this long has the Riccati methods, first when its only inequalities are
    /// input bounds (or its soft bounds have no quadratic weight, or `riccati_all_rows`), else
    /// as the condensed active set's fallback; Clarabel on the sparse QP comes after them.
    /// `usize::MAX` keeps the condensed path for every horizon, `0` has the Riccati methods at
    /// every horizon. See the crate docs for the measurements behind the default.
    pub riccati_min_horizon: usize,
    /// From `riccati_min_horizon` on, the Riccati method is tried first for QPs whose only
    /// inequalities are input bounds, and after the condensed active set (as its fallback,
    /// before Clarabel) for the others (rate, state, output bounds); with this on it is tried
    /// first for every QP. Off by default: which is faster depends on the QP (see the crate
    /// docs).
    pub riccati_all_rows: bool,
}

impl QpSettings {
    /// Default of [`QpSettings::riccati_min_horizon`].
    pub const RICCATI_MIN_HORIZON: usize = 25;
}

impl Default for QpSettings {
    fn default() -> Self {
        QpSettings {
            form: QpForm::Condensed,
            max_iterations: 100,
            tolerance: 1e-9,
            refinement_steps: 10,
            condensed_box: true,
            riccati_min_horizon: QpSettings::RICCATI_MIN_HORIZON,
            riccati_all_rows: false,
        }
    }
}

/// Which solver gave the last QP solution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpBackend {
    /// No solve yet, or the last one failed before a solver finished.
    None,
    /// The exact active-set methods on the condensed QP.
    ActiveSet,
    /// Clarabel on the condensed QP.
    ClarabelCondensed,
    /// Clarabel on the sparse QP.
    ClarabelSparse,
    /// The stagewise interior-point method with a Riccati recursion on the sparse QP.
    Riccati,
}

/// The rows of output bound `ob` at stage (or interval) `i` and interior point `point`
/// (0: the node): its upper row, then its lower row, each where it is finite, numbered on from
/// `n_out_rows`.
fn push_output_rows(
    rows: &mut Vec<IneqRow>,
    i: usize,
    ob: &crate::problem::OutputBound,
    slack: Option<usize>,
    n_out_rows: &mut usize,
    point: usize,
) {
    if ob.upper.is_finite() {
        rows.push(IneqRow::OutputUpper {
            i,
            k: ob.output,
            hi: ob.upper,
            slack,
            row: *n_out_rows,
            point,
        });
        *n_out_rows += 1;
    }
    if ob.lower.is_finite() {
        rows.push(IneqRow::OutputLower {
            i,
            k: ob.output,
            lo: ob.lower,
            slack,
            row: *n_out_rows,
            point,
        });
        *n_out_rows += 1;
    }
}

/// What a row of the nonnegative cone bounds; `b` is recomputed from it at every update.
#[derive(Clone, Copy, Debug)]
enum IneqRow {
    /// `dv(j)[m] <= hi - v(j)[m]`.
    InputUpper { j: usize, m: usize, hi: f64 },
    /// `-dv(j)[m] <= v(j)[m] - lo`.
    InputLower { j: usize, m: usize, lo: f64 },
    /// `dv(j) - dv(j-1) <= hi - (v(j) - v(j-1))` (`v(-1)` the previous input).
    RateUpper { j: usize, m: usize, hi: f64 },
    /// `-(dv(j) - dv(j-1)) <= (v(j) - v(j-1)) - lo`.
    RateLower { j: usize, m: usize, lo: f64 },
    /// `dx(i)[k] (- ds) <= hi - x(i)[k] (+ s)`.
    StateUpper {
        i: usize,
        k: usize,
        hi: f64,
        slack: Option<usize>,
    },
    /// `-dx(i)[k] (- ds) <= x(i)[k] - lo (+ s)`.
    StateLower {
        i: usize,
        k: usize,
        lo: f64,
        slack: Option<usize>,
    },
    /// `J dx(i) (- ds) <= hi - y_k(i) (+ s)` for output `k` (`J = [dy/dx, dy/du]` on `x(i)`
    /// and the move of stage `i`; its entries from `out_idx[row * (NX + NU)..]`). `point`: 0 at
    /// the node, `p >= 1` at interval `i`'s interior point `p` (`y` and `J` there, on the same
    /// variables); on interval 0 the point's `J_x dx(0)` is not in `A` but moved into `b` by
    /// [`SparseQp::set_initial_state`] (`dx(0)` is fixed), so that the row holds the move and
    /// stage 1's slack only, variables one Riccati stage holds together.
    OutputUpper {
        i: usize,
        k: usize,
        hi: f64,
        slack: Option<usize>,
        row: usize,
        point: usize,
    },
    /// `-J dx(i) (- ds) <= y_k(i) - lo (+ s)`.
    OutputLower {
        i: usize,
        k: usize,
        lo: f64,
        slack: Option<usize>,
        row: usize,
        point: usize,
    },
    /// `-ds <= s`.
    SlackNonnegative { slack: usize },
}

/// One entry of a matrix in triplet form, before compression.
#[derive(Clone, Copy)]
enum Value {
    Const(f64),
    /// `-A(i)[k][l]`.
    DynA(usize, usize, usize),
    /// `-B(i)[k][m]`.
    DynB(usize, usize, usize),
    /// Entry `c` of output row `row`'s Jacobian (flat `row * (NX + NU) + c`).
    Out(usize),
}

/// Compresses triplets to CSC (duplicates summed). Returns the matrix and, per triplet, its
/// index into `nzval`.
fn compress(m: usize, n: usize, triplets: &[(usize, usize, f64)]) -> (CscMatrix<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..triplets.len()).collect();
    order.sort_by_key(|&t| (triplets[t].1, triplets[t].0));
    let mut colptr = vec![0usize; n + 1];
    let mut rowval = Vec::with_capacity(triplets.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(triplets.len());
    let mut map = vec![0usize; triplets.len()];
    let mut last: Option<(usize, usize)> = None;
    for &t in &order {
        let (r, c, v) = triplets[t];
        if last == Some((r, c)) {
            *nzval.last_mut().expect("duplicate follows an entry") += v;
        } else {
            rowval.push(r);
            nzval.push(v);
            colptr[c + 1] += 1;
            last = Some((r, c));
        }
        map[t] = nzval.len() - 1;
    }
    for c in 0..n {
        colptr[c + 1] += colptr[c];
    }
    (CscMatrix::new(m, n, colptr, rowval, nzval), map)
}

/// Variable offsets of the sparse QP.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Layout<const NX: usize, const NU: usize> {
    pub hp: usize,
    pub hc: usize,
    pub n_soft: usize,
}

impl<const NX: usize, const NU: usize> Layout<NX, NU> {
    #[inline]
    pub fn x(&self, i: usize) -> usize {
        i * NX
    }
    #[inline]
    pub fn v(&self, j: usize) -> usize {
        (self.hp + 1) * NX + j * NU
    }
    /// Slack of soft bound `b` at stage `i` (`1..=Hp`), as an index among the slacks.
    #[inline]
    pub fn slack_index(&self, i: usize, b: usize) -> usize {
        (i - 1) * self.n_soft + b
    }
    #[inline]
    pub fn s(&self, slack: usize) -> usize {
        (self.hp + 1) * NX + self.hc * NU + slack
    }
    /// Column of entry `r` of the terminal cost's `[x(Hp); v(Hc - 1)]`.
    #[inline]
    pub fn terminal_column(&self, r: usize) -> usize {
        if r < NX {
            self.x(self.hp) + r
        } else {
            self.v(self.hc - 1) + r - NX
        }
    }

    pub fn n_slack(&self) -> usize {
        self.hp * self.n_soft
    }
    pub fn n_var(&self) -> usize {
        self.s(self.n_slack())
    }
}

/// The linearisation point and data the QP needs (borrowed from the SQP workspace).
pub(crate) struct QpData<'a, const NX: usize, const NU: usize> {
    pub xs: &'a [[f64; NX]],
    pub vs: &'a [[f64; NU]],
    pub slacks: &'a [f64],
    pub phi: &'a [[f64; NX]],
    pub a: &'a [[[f64; NX]; NX]],
    pub b: &'a [[[f64; NU]; NX]],
    pub reference: &'a [[f64; NX]],
    pub u_prev: &'a [f64; NU],
    /// The outputs and their Jacobians at stages `0..=Hp` (flat `i * ny + k`), when the OCP
    /// has output terms.
    pub outputs: Option<OutputData<'a, NX, NU>>,
}

/// The sparse QP with its Clarabel solver.
pub(crate) struct SparseQp<const NX: usize, const NU: usize> {
    pub layout: Layout<NX, NU>,
    p: CscMatrix<f64>,
    a: CscMatrix<f64>,
    pub q: Vec<f64>,
    pub b: Vec<f64>,
    #[cfg(feature = "clarabel")]
    cones: Vec<SupportedConeT<f64>>,
    n_eq: usize,
    rows: Vec<IneqRow>,
    /// `nzval` index of `A(i)[k][l]`, flat `(i * NX + k) * NX + l`.
    idx_a: Vec<usize>,
    /// `nzval` index of `B(i)[k][m]`, flat `(i * NX + k) * NU + m`.
    idx_b: Vec<usize>,
    /// Per-stage cost weights used by `q`.
    q_weight: [[f64; NX]; NX],
    r_weight: [[f64; NU]; NU],
    terminal: Option<Vec<f64>>,
    input_reference: [f64; NU],
    soft_weights: Vec<(f64, f64)>,
    /// The output cost terms and the move of each stage (for the output terms).
    output_costs: Vec<OutputCost>,
    stage_moves: Vec<usize>,
    /// `P` without the output costs' Gauss-Newton terms (when there are output costs).
    p_const: Vec<f64>,
    /// Stages `1..=Hp` with output costs, and per such stage the `nzval` indices of the upper
    /// triangle of the block on `[x(i); v(b(i))]` (row-major over `r <= c`).
    gn_stages: Vec<usize>,
    gn_idx: Vec<usize>,
    /// `nzval` indices of the output rows' Jacobian entries, `NX + NU` per row.
    out_idx: Vec<usize>,
    /// Scratch `[dy/dx, dy/du]` of one output.
    jz: Vec<f64>,
    /// The interior-point rows on interval 0 (indices among the inequality rows), with, per
    /// such row, its coefficients on `dx(0)` and its `b` at `dx(0) = 0` (written by
    /// [`Self::linearise`], used by [`Self::set_initial_state`]).
    x0_rows: Vec<usize>,
    x0_coef: Vec<[f64; NX]>,
    x0_base: Vec<f64>,
    #[cfg(feature = "clarabel")]
    settings: DefaultSettings<f64>,
    #[cfg(feature = "clarabel")]
    solver: Option<DefaultSolver<f64>>,
    /// The state elimination, shared by the condensed back ends (when either is used).
    condensing: Option<Condensing<NX, NU>>,
    /// Clarabel on the condensed QP (when `QpForm::Condensed`).
    #[cfg(feature = "clarabel")]
    condensed: Option<Condensed>,
    /// Its solution: the condensed variables and the inequality multipliers.
    #[cfg(feature = "clarabel")]
    condensed_y: Vec<f64>,
    #[cfg(feature = "clarabel")]
    condensed_z: Vec<f64>,
    /// Whether the last solve gave a usable solution.
    pub status: QpStatus,
    /// Interior-point (or active-set) iterations of the last solve.
    pub iterations: u32,
    /// The active-set methods on the condensed QP, when eligible and enabled.
    dense: Option<ActiveSet>,
    /// Per inequality row: (condensed variable, +1 upper / -1 lower) for the condensed path.
    box_rows: Vec<(usize, i8)>,
    /// Whether the last solve's step and multipliers are the condensing's expansion.
    last_condensed: bool,
    /// The stagewise interior-point method (long horizons, see `riccati_min_horizon`).
    riccati: Option<Riccati>,
    /// Whether the Riccati method is tried first (else after the condensed active set).
    riccati_first: bool,
    /// Whether the last solve's step and multipliers are the Riccati method's.
    last_riccati: bool,
    /// Tolerance and iteration cap of the interior-point methods.
    tolerance: f64,
    max_iterations: u32,
    /// Which solver gave the last solution.
    pub backend: QpBackend,
    /// The prediction gains of pre-stabilised predictions (none: the moves are free).
    gains: Option<Gains<NX, NU>>,
    /// Output costs only outside the feedback region.
    output_costs_outside: bool,
}

/// The sparse QP's arrays as the condensing reads them.
fn sparse_view<'a, const NX: usize, const NU: usize>(
    p: &'a CscMatrix<f64>,
    a: &'a CscMatrix<f64>,
    q: &'a [f64],
    b: &'a [f64],
    (idx_a, idx_b): (&'a [usize], &'a [usize]),
    gains: &'a Option<Gains<NX, NU>>,
) -> SparseView<'a> {
    SparseView {
        gains: gains.as_ref().map_or(&[], |g| &g.k),
        p_colptr: &p.colptr,
        p_rowval: &p.rowval,
        p_nzval: &p.nzval,
        a_nzval: &a.nzval,
        q,
        b,
        idx_a,
        idx_b,
    }
}

impl<const NX: usize, const NU: usize> SparseQp<NX, NU> {
    /// Builds the pattern for `ocp` (validated) and the resolved terminal matrix. `gains`: the
    /// prediction gains when `ocp` has [`OcpDefinition::prediction_feedback`] (its QP is then
    /// always condensed onto the offsets).
    pub fn new(
        ocp: &OcpDefinition<NX, NU>,
        terminal: Option<Vec<f64>>,
        qp: &QpSettings,
        gains: Option<Gains<NX, NU>>,
    ) -> Self {
        let hp = ocp.prediction_horizon;
        let hc = ocp.moves();
        let stage_moves = ocp.stage_moves();
        let soft: Vec<_> = ocp
            .state_bounds
            .iter()
            .map(|sb| sb.softening)
            .chain(ocp.outputs.bounds.iter().map(|ob| ob.softening))
            .filter_map(|softening| match softening {
                Softening::Soft {
                    linear_weight,
                    quadratic_weight,
                } => Some((linear_weight, quadratic_weight)),
                Softening::Hard => None,
            })
            .collect();
        let layout = Layout::<NX, NU> {
            hp,
            hc,
            n_soft: soft.len(),
        };
        let n = layout.n_var();

        // P: the constant Hessian of J, upper triangle.
        let mut pt: Vec<(usize, usize, f64)> = Vec::new();
        let add_block = |pt: &mut Vec<(usize, usize, f64)>,
                         r0: usize,
                         c0: usize,
                         rows: usize,
                         cols: usize,
                         w: &dyn Fn(usize, usize) -> f64| {
            for r in 0..rows {
                for c in 0..cols {
                    let (row, col) = (r0 + r, c0 + c);
                    let val = w(r, c);
                    if row <= col && val != 0.0 {
                        pt.push((row, col, 2.0 * val));
                    }
                }
            }
        };
        let q_w = ocp.state_weight;
        let r_w = ocp.input_rate_weight;
        for i in 1..=hp {
            if i == hp && terminal.is_some() {
                continue;
            }
            add_block(&mut pt, layout.x(i), layout.x(i), NX, NX, &|r, c| q_w[r][c]);
        }
        if let Some(t) = &terminal {
            let nz = NX + NU;
            let (xh, vl) = (layout.x(hp), layout.v(hc - 1));
            add_block(&mut pt, xh, xh, NX, NX, &|r, c| t[r * nz + c]);
            add_block(&mut pt, xh, vl, NX, NU, &|r, c| t[r * nz + NX + c]);
            add_block(&mut pt, vl, vl, NU, NU, &|r, c| t[(NX + r) * nz + NX + c]);
        }
        for j in 0..hc {
            add_block(&mut pt, layout.v(j), layout.v(j), NU, NU, &|r, c| r_w[r][c]);
            if j >= 1 {
                add_block(
                    &mut pt,
                    layout.v(j - 1),
                    layout.v(j - 1),
                    NU,
                    NU,
                    &|r, c| r_w[r][c],
                );
                add_block(&mut pt, layout.v(j - 1), layout.v(j), NU, NU, &|r, c| {
                    -r_w[r][c]
                });
            }
        }
        for i in 1..=hp {
            for (bi, &(_, l2)) in soft.iter().enumerate() {
                let s = layout.s(layout.slack_index(i, bi));
                // Always structural (even for a zero weight) so that P has the slack's column.
                pt.push((s, s, 2.0 * l2));
            }
        }
        // The output costs' Gauss-Newton blocks on [x(i); v(b(i))]: structural zeros, written
        // at every linearisation.
        let nz = NX + NU;
        let zg = |i: usize, r: usize| {
            if r < NX {
                layout.x(i) + r
            } else {
                layout.v(ocp.block_of(i)) + r - NX
            }
        };
        let gn_stages: Vec<usize> = (1..=hp)
            .filter(|&i| ocp.outputs.costs.iter().any(|c| c.stages.contains(i, hp)))
            .collect();
        for &i in &gn_stages {
            for r in 0..nz {
                for c in r..nz {
                    pt.push((zg(i, r), zg(i, c), 0.0));
                }
            }
        }
        let (p, _) = compress(n, n, &pt);
        let find = |row: usize, col: usize| {
            (p.colptr[col]..p.colptr[col + 1])
                .find(|&idx| p.rowval[idx] == row)
                .expect("the Gauss-Newton block is structural")
        };
        let mut gn_idx = Vec::with_capacity(gn_stages.len() * nz * (nz + 1) / 2);
        for &i in &gn_stages {
            for r in 0..nz {
                for c in r..nz {
                    gn_idx.push(find(zg(i, r), zg(i, c)));
                }
            }
        }
        let p_const = if gn_stages.is_empty() {
            Vec::new()
        } else {
            p.nzval.clone()
        };

        // A: equalities, then inequalities.
        let mut at: Vec<(usize, usize, Value)> = Vec::new();
        for k in 0..NX {
            at.push((k, layout.x(0) + k, Value::Const(1.0)));
        }
        for i in 0..hp {
            let base = NX + i * NX;
            let bj = ocp.block_of(i);
            for k in 0..NX {
                at.push((base + k, layout.x(i + 1) + k, Value::Const(1.0)));
                for l in 0..NX {
                    at.push((base + k, layout.x(i) + l, Value::DynA(i, k, l)));
                }
                for m in 0..NU {
                    at.push((base + k, layout.v(bj) + m, Value::DynB(i, k, m)));
                }
            }
        }
        let n_eq = NX * (hp + 1);
        let mut rows = Vec::new();
        if let Some(bounds) = &ocp.input_bounds {
            for j in 0..hc {
                for m in 0..NU {
                    if bounds.upper[m].is_finite() {
                        rows.push(IneqRow::InputUpper {
                            j,
                            m,
                            hi: bounds.upper[m],
                        });
                    }
                    if bounds.lower[m].is_finite() {
                        rows.push(IneqRow::InputLower {
                            j,
                            m,
                            lo: bounds.lower[m],
                        });
                    }
                }
            }
        }
        if let Some(bounds) = &ocp.input_rate_bounds {
            for j in 0..hc {
                for m in 0..NU {
                    if bounds.upper[m].is_finite() {
                        rows.push(IneqRow::RateUpper {
                            j,
                            m,
                            hi: bounds.upper[m],
                        });
                    }
                    if bounds.lower[m].is_finite() {
                        rows.push(IneqRow::RateLower {
                            j,
                            m,
                            lo: bounds.lower[m],
                        });
                    }
                }
            }
        }
        // Hard output bounds also at stage 0, where the applied move acts: an output of the
        // input (the motor's power) is bounded there too. (An output of the state alone is
        // fixed there by the measurement: a hard bound on it must hold at the measurement.)
        for ob in &ocp.outputs.bounds {
            if ob.softening != Softening::Hard {
                continue;
            }
            let row = rows
                .iter()
                .filter(|r| matches!(r, IneqRow::OutputUpper { .. } | IneqRow::OutputLower { .. }))
                .count();
            if ob.upper.is_finite() {
                rows.push(IneqRow::OutputUpper {
                    i: 0,
                    k: ob.output,
                    hi: ob.upper,
                    slack: None,
                    row,
                    point: 0,
                });
            }
            if ob.lower.is_finite() {
                let row = row + usize::from(ob.upper.is_finite());
                rows.push(IneqRow::OutputLower {
                    i: 0,
                    k: ob.output,
                    lo: ob.lower,
                    slack: None,
                    row,
                    point: 0,
                });
            }
        }
        for i in 1..=hp {
            let mut soft_idx = 0;
            for sb in &ocp.state_bounds {
                let slack = match sb.softening {
                    Softening::Hard => None,
                    Softening::Soft { .. } => {
                        soft_idx += 1;
                        Some(layout.slack_index(i, soft_idx - 1))
                    }
                };
                if sb.upper.is_finite() {
                    rows.push(IneqRow::StateUpper {
                        i,
                        k: sb.index,
                        hi: sb.upper,
                        slack,
                    });
                }
                if sb.lower.is_finite() {
                    rows.push(IneqRow::StateLower {
                        i,
                        k: sb.index,
                        lo: sb.lower,
                        slack,
                    });
                }
                if let Some(s) = slack {
                    rows.push(IneqRow::SlackNonnegative { slack: s });
                }
            }
            let mut n_out_rows = rows
                .iter()
                .filter(|r| matches!(r, IneqRow::OutputUpper { .. } | IneqRow::OutputLower { .. }))
                .count();
            for ob in &ocp.outputs.bounds {
                let slack = match ob.softening {
                    Softening::Hard => None,
                    Softening::Soft { .. } => {
                        soft_idx += 1;
                        Some(layout.slack_index(i, soft_idx - 1))
                    }
                };
                push_output_rows(&mut rows, i, ob, slack, &mut n_out_rows, 0);
                if let Some(s) = slack {
                    rows.push(IneqRow::SlackNonnegative { slack: s });
                }
            }
        }
        // Output bounds at the interior points of every interval `i = 0..Hp`, after every other
        // row (so that with one point per interval the rows are the same): hard ones as they
        // are, soft ones with the slack of stage `max(i, 1)`, the stage whose node shares the
        // interval's start state and move (see `OutputBound`).
        let mut n_out_rows = rows
            .iter()
            .filter(|r| matches!(r, IneqRow::OutputUpper { .. } | IneqRow::OutputLower { .. }))
            .count();
        let n_soft_states = ocp
            .state_bounds
            .iter()
            .filter(|sb| sb.softening != Softening::Hard)
            .count();
        for i in 0..hp {
            for point in 1..ocp.output_bound_points {
                let mut soft_idx = n_soft_states;
                for ob in &ocp.outputs.bounds {
                    let slack = match ob.softening {
                        Softening::Hard => None,
                        Softening::Soft { .. } => {
                            soft_idx += 1;
                            Some(layout.slack_index(i.max(1), soft_idx - 1))
                        }
                    };
                    push_output_rows(&mut rows, i, ob, slack, &mut n_out_rows, point);
                }
            }
        }
        let x0_rows: Vec<usize> = rows
            .iter()
            .enumerate()
            .filter(|(_, r)| {
                matches!(r, IneqRow::OutputUpper { i: 0, point, .. }
                    | IneqRow::OutputLower { i: 0, point, .. } if *point > 0)
            })
            .map(|(r, _)| r)
            .collect();
        for (r, row) in rows.iter().enumerate() {
            let r = n_eq + r;
            match *row {
                IneqRow::InputUpper { j, m, .. } => {
                    at.push((r, layout.v(j) + m, Value::Const(1.0)))
                }
                IneqRow::InputLower { j, m, .. } => {
                    at.push((r, layout.v(j) + m, Value::Const(-1.0)))
                }
                IneqRow::RateUpper { j, m, .. } | IneqRow::RateLower { j, m, .. } => {
                    let sign = if matches!(row, IneqRow::RateUpper { .. }) {
                        1.0
                    } else {
                        -1.0
                    };
                    at.push((r, layout.v(j) + m, Value::Const(sign)));
                    if j >= 1 {
                        at.push((r, layout.v(j - 1) + m, Value::Const(-sign)));
                    }
                }
                IneqRow::StateUpper { i, k, slack, .. }
                | IneqRow::StateLower { i, k, slack, .. } => {
                    let sign = if matches!(row, IneqRow::StateUpper { .. }) {
                        1.0
                    } else {
                        -1.0
                    };
                    at.push((r, layout.x(i) + k, Value::Const(sign)));
                    if let Some(s) = slack {
                        at.push((r, layout.s(s), Value::Const(-1.0)));
                    }
                }
                IneqRow::OutputUpper {
                    i,
                    slack,
                    row,
                    point,
                    ..
                }
                | IneqRow::OutputLower {
                    i,
                    slack,
                    row,
                    point,
                    ..
                } => {
                    // On interval 0 the interior points' dx(0) part goes to b.
                    let first = if i == 0 && point > 0 { NX } else { 0 };
                    for c in first..nz {
                        at.push((r, zg(i, c), Value::Out(row * nz + c)));
                    }
                    if let Some(s) = slack {
                        at.push((r, layout.s(s), Value::Const(-1.0)));
                    }
                }
                IneqRow::SlackNonnegative { slack } => {
                    at.push((r, layout.s(slack), Value::Const(-1.0)))
                }
            }
        }
        let n_out_rows = rows
            .iter()
            .filter(|r| matches!(r, IneqRow::OutputUpper { .. } | IneqRow::OutputLower { .. }))
            .count();
        let m_rows = n_eq + rows.len();
        let numeric: Vec<(usize, usize, f64)> = at
            .iter()
            .map(|&(r, c, v)| (r, c, if let Value::Const(x) = v { x } else { 0.0 }))
            .collect();
        let (a, map) = compress(m_rows, n, &numeric);
        let mut idx_a = vec![0usize; hp * NX * NX];
        let mut idx_b = vec![0usize; hp * NX * NU];
        let mut out_idx = vec![0usize; n_out_rows * nz];
        for (t, &(_, _, v)) in at.iter().enumerate() {
            match v {
                Value::DynA(i, k, l) => idx_a[(i * NX + k) * NX + l] = map[t],
                Value::DynB(i, k, m) => idx_b[(i * NX + k) * NU + m] = map[t],
                Value::Out(f) => out_idx[f] = map[t],
                Value::Const(_) => {}
            }
        }
        let box_rows: Vec<(usize, i8)> = rows
            .iter()
            .filter_map(|row| match *row {
                IneqRow::InputUpper { j, m, .. } => Some((j * NU + m, 1)),
                IneqRow::InputLower { j, m, .. } => Some((j * NU + m, -1)),
                _ => None,
            })
            .collect();
        // The active-set methods need a positive definite condensed Hessian: with soft bounds,
        // a positive quadratic slack weight.
        let eligible = soft.iter().all(|&(_, l2)| l2 > 0.0);
        let n_in = m_rows - n_eq;
        // Pre-stabilised predictions: the offset block of every stage; the QP is condensed
        // onto the offsets (and slacks), its input bounds general rows.
        let offsets: Option<Vec<usize>> = ocp.prediction_feedback.as_ref().map(|pf| {
            let layout = OcpDefinition::<NX, NU> {
                control_horizon: pf.offsets.clone(),
                ..ocp.clone()
            };
            layout.stage_moves()
        });
        let feedback = offsets.is_some() && gains.is_some();
        let form = if feedback { QpForm::Condensed } else { qp.form };
        let n_y = match &offsets {
            Some(o) if feedback => {
                (o.iter().copied().max().unwrap_or(0) + 1) * NU + layout.n_slack()
            }
            _ => n - layout.v(0),
        };
        // Long horizons: the stagewise interior-point method on the sparse QP, in place of the
        // condensing (its fallback is Clarabel on the sparse QP); not with pre-stabilised
        // predictions, which the condensing maps onto the offsets.
        let riccati = if qp.condensed_box && hp >= qp.riccati_min_horizon && !feedback {
            Riccati::new(
                (NX, NU, hp, hc),
                &stage_moves,
                layout.n_soft,
                (&p.colptr, &p.rowval),
                (&a.colptr, &a.rowval),
                m_rows,
            )
        } else {
            None
        };
        // The Riccati method first when every inequality is an input bound (its active set
        // then needs one factorisation per warm-started step) or for every QP with
        // `riccati_all_rows`; otherwise the condensed active set first and the Riccati method
        // as its fallback (with rate or state rows active the interior-point method's 10 or
        // more Riccati passes can cost more than the dual active set's changes, see the crate
        // docs).
        let all_input_bounds = rows
            .iter()
            .all(|r| matches!(r, IneqRow::InputUpper { .. } | IneqRow::InputLower { .. }));
        let riccati_first =
            riccati.is_some() && (all_input_bounds || qp.riccati_all_rows || !eligible);
        let dense =
            (qp.condensed_box && eligible && !riccati_first).then(|| ActiveSet::new(n_y, n_in));
        // The box method only when every inequality is an input bound on a free move; else the
        // general one.
        let box_rows = if box_rows.len() == rows.len() && !feedback {
            box_rows
        } else {
            Vec::new()
        };
        let condensing =
            ((form == QpForm::Condensed && !riccati_first) || dense.is_some()).then(|| {
                Condensing::new(
                    (NX, NU, hp),
                    &stage_moves,
                    (&p.colptr, &p.rowval, &p.nzval),
                    (&a.colptr, &a.rowval),
                    (n, n_in),
                    offsets.as_deref().filter(|_| feedback),
                )
            });
        #[cfg(feature = "clarabel")]
        let condensed = match (&condensing, form) {
            (Some(c), QpForm::Condensed) => Some(Condensed::new(
                c,
                &stage_moves,
                &a.colptr,
                &a.rowval,
                feedback,
            )),
            _ => None,
        };
        #[cfg(feature = "clarabel")]
        let mut cones = vec![SupportedConeT::ZeroConeT(n_eq)];
        #[cfg(feature = "clarabel")]
        if !rows.is_empty() {
            cones.push(SupportedConeT::NonnegativeConeT(rows.len()));
        }
        #[cfg(feature = "clarabel")]
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(qp.max_iterations)
            .tol_gap_abs(qp.tolerance)
            .tol_gap_rel(qp.tolerance)
            .tol_feas(qp.tolerance)
            .iterative_refinement_enable(qp.refinement_steps > 0)
            .iterative_refinement_max_iter(qp.refinement_steps.max(1))
            .build()
            .expect("static Clarabel settings are valid");
        SparseQp {
            layout,
            p,
            a,
            q: vec![0.0; n],
            b: vec![0.0; m_rows],
            #[cfg(feature = "clarabel")]
            cones,
            n_eq,
            rows,
            idx_a,
            idx_b,
            q_weight: q_w,
            r_weight: r_w,
            terminal,
            input_reference: ocp.input_reference,
            soft_weights: soft,
            output_costs: ocp.outputs.costs.clone(),
            stage_moves,
            p_const,
            gn_stages,
            gn_idx,
            out_idx,
            jz: vec![0.0; nz],
            x0_coef: vec![[0.0; NX]; x0_rows.len()],
            x0_base: vec![0.0; x0_rows.len()],
            x0_rows,
            #[cfg(feature = "clarabel")]
            settings,
            #[cfg(feature = "clarabel")]
            solver: None,
            condensing,
            #[cfg(feature = "clarabel")]
            condensed,
            #[cfg(feature = "clarabel")]
            condensed_y: vec![0.0; n_y],
            #[cfg(feature = "clarabel")]
            condensed_z: vec![0.0; n_in],
            dense,
            box_rows,
            last_condensed: false,
            riccati,
            riccati_first,
            last_riccati: false,
            tolerance: qp.tolerance,
            max_iterations: qp.max_iterations,
            backend: QpBackend::None,
            gains: gains.filter(|_| feedback),
            output_costs_outside: ocp
                .prediction_feedback
                .as_ref()
                .is_some_and(|pf| pf.output_costs_outside),
            status: QpStatus::SetupFailed,
            iterations: 0,
        }
    }

    /// Whether the output cost terms are off at a stage with planned state `x` and reference
    /// `r` ([`crate::PredictionFeedback::output_costs_outside`]).
    pub fn output_cost_off(&self, x: &[f64; NX], r: &[f64; NX]) -> bool {
        self.output_costs_outside && self.gains.as_ref().is_some_and(|g| g.inside(x, r))
    }

    /// The feedback part of the input at `(x, r)` of pre-stabilised predictions with the
    /// reference LQR gain (`None` otherwise): see `Gains::policy`.
    /// `pumped`: the energy pump's energy and phase at `x` ([`crate::EnergyPump`]).
    pub fn feedback_policy(
        &self,
        x: &[f64; NX],
        r: &[f64; NX],
        pumped: Option<(f64, f64)>,
    ) -> Option<[f64; NU]> {
        self.gains.as_ref().and_then(|g| g.policy(x, r, pumped))
    }

    /// Number of variables and constraints.
    pub fn dims(&self) -> (usize, usize) {
        (self.layout.n_var(), self.b.len())
    }

    /// Writes `q`, `b` (with `x_hat = x(0)`, i.e. a zero initial increment: call
    /// [`Self::set_initial_state`] for the feedback) and the dynamic entries of `A`.
    pub fn linearise(&mut self, data: &QpData<'_, NX, NU>) {
        let l = self.layout;
        let (hp, hc) = (l.hp, l.hc);
        // A(i), B(i).
        for i in 0..hp {
            for k in 0..NX {
                for j in 0..NX {
                    self.a.nzval[self.idx_a[(i * NX + k) * NX + j]] = -data.a[i][k][j];
                }
                for m in 0..NU {
                    self.a.nzval[self.idx_b[(i * NX + k) * NU + m]] = -data.b[i][k][m];
                }
            }
        }
        // q: gradient of J at the iterate.
        self.q.iter_mut().for_each(|v| *v = 0.0);
        for i in 1..=hp {
            if i == hp && self.terminal.is_some() {
                continue;
            }
            let e: [f64; NX] = core::array::from_fn(|c| data.xs[i][c] - data.reference[i][c]);
            self.add_state_gradient(i, &e, 2.0);
        }
        if let Some(t) = &self.terminal {
            let nz = NX + NU;
            let (xh, vl) = (&data.xs[hp], &data.vs[hc - 1]);
            for r in 0..nz {
                let mut g = 0.0;
                for c in 0..NX {
                    g += t[r * nz + c] * (xh[c] - data.reference[hp][c]);
                }
                for c in 0..NU {
                    g += t[r * nz + NX + c] * (vl[c] - self.input_reference[c]);
                }
                self.q[l.terminal_column(r)] += 2.0 * g;
            }
        }
        for j in 0..hc {
            let prev = if j == 0 { *data.u_prev } else { data.vs[j - 1] };
            for r in 0..NU {
                let mut g = 0.0;
                for c in 0..NU {
                    g += self.r_weight[r][c] * (data.vs[j][c] - prev[c]);
                }
                self.q[l.v(j) + r] += 2.0 * g;
                if j >= 1 {
                    self.q[l.v(j - 1) + r] -= 2.0 * g;
                }
            }
        }
        for i in 1..=hp {
            for (bi, &(l1, l2)) in self.soft_weights.iter().enumerate() {
                let s = l.slack_index(i, bi);
                self.q[l.s(s)] += l1 + 2.0 * l2 * data.slacks[s];
            }
        }
        // Output costs w (y - r)^2: P gets 2 w J' J on [x(i); v(b(i))], q gets 2 w J' (y - r).
        let nz = NX + NU;
        let ntri = nz * (nz + 1) / 2;
        if let Some(out) = &data.outputs {
            if !self.gn_stages.is_empty() {
                self.p.nzval.copy_from_slice(&self.p_const);
            }
            for (si, &i) in self.gn_stages.iter().enumerate() {
                let mv = if i < hp { self.stage_moves[i] } else { hc - 1 };
                let off = self.output_cost_off(&data.xs[i], &data.reference[i]);
                for c in &self.output_costs {
                    if !c.stages.contains(i, hp) || off {
                        continue;
                    }
                    let f = i * out.ny + c.output;
                    self.jz[..NX].copy_from_slice(&out.dydx[f]);
                    self.jz[NX..].copy_from_slice(&out.dydu[f]);
                    let res = out.y[f] - c.reference;
                    let w2 = 2.0 * c.weight;
                    let mut t = si * ntri;
                    for r in 0..nz {
                        for cc in r..nz {
                            self.p.nzval[self.gn_idx[t]] += w2 * self.jz[r] * self.jz[cc];
                            t += 1;
                        }
                        let col = if r < NX { l.x(i) + r } else { l.v(mv) + r - NX };
                        self.q[col] += w2 * self.jz[r] * res;
                    }
                }
            }
        }
        // b: equalities.
        for k in 0..NX {
            self.b[k] = 0.0;
        }
        for i in 0..hp {
            for k in 0..NX {
                self.b[NX + i * NX + k] = data.phi[i][k] - data.xs[i + 1][k];
            }
        }
        // b: inequalities.
        for r in 0..self.rows.len() {
            let row = self.rows[r];
            let prev_of = |j: usize, m: usize| {
                if j == 0 {
                    data.u_prev[m]
                } else {
                    data.vs[j - 1][m]
                }
            };
            self.b[self.n_eq + r] = match row {
                IneqRow::InputUpper { j, m, hi } => hi - data.vs[j][m],
                IneqRow::InputLower { j, m, lo } => data.vs[j][m] - lo,
                IneqRow::RateUpper { j, m, hi } => hi - (data.vs[j][m] - prev_of(j, m)),
                IneqRow::RateLower { j, m, lo } => (data.vs[j][m] - prev_of(j, m)) - lo,
                IneqRow::StateUpper { i, k, hi, slack } => {
                    hi - data.xs[i][k] + slack.map_or(0.0, |s| data.slacks[s])
                }
                IneqRow::StateLower { i, k, lo, slack } => {
                    data.xs[i][k] - lo + slack.map_or(0.0, |s| data.slacks[s])
                }
                IneqRow::OutputUpper {
                    i,
                    k,
                    hi,
                    slack,
                    row,
                    point,
                } => match &data.outputs {
                    Some(out) => {
                        let (y, dydx, dydu) = out.at(i, point, k);
                        let x0 = self.write_output_row(r, (i, point, row), (dydx, dydu), 1.0);
                        let b = hi - y + slack.map_or(0.0, |s| data.slacks[s]);
                        if let Some(t) = x0 {
                            self.x0_base[t] = b;
                        }
                        b
                    }
                    None => f64::NAN,
                },
                IneqRow::OutputLower {
                    i,
                    k,
                    lo,
                    slack,
                    row,
                    point,
                } => match &data.outputs {
                    Some(out) => {
                        let (y, dydx, dydu) = out.at(i, point, k);
                        let x0 = self.write_output_row(r, (i, point, row), (dydx, dydu), -1.0);
                        let b = y - lo + slack.map_or(0.0, |s| data.slacks[s]);
                        if let Some(t) = x0 {
                            self.x0_base[t] = b;
                        }
                        b
                    }
                    None => f64::NAN,
                },
                IneqRow::SlackNonnegative { slack } => data.slacks[slack],
            };
        }
        // The condensed Hessian and rows depend on the linearisation only: condense them here
        // (the RTI preparation), leaving the measurement-dependent part to the solve.
        if let Some(g) = &mut self.gains {
            g.update(
                (data.a, data.b),
                data.xs,
                data.vs,
                data.reference,
                data.outputs.as_ref(),
            );
        }
        if let Some(c) = &mut self.condensing {
            if !self.gn_stages.is_empty() {
                c.set_hessian((&self.p.colptr, &self.p.rowval, &self.p.nzval));
            }
            c.lhs(&sparse_view(
                &self.p,
                &self.a,
                &self.q,
                &self.b,
                (&self.idx_a, &self.idx_b),
                &self.gains,
            ));
            // And what the active-set methods take from H and A_in S alone.
            if let Some(dense) = &mut self.dense {
                dense.prepare(c, self.box_rows.is_empty(), &self.b[self.n_eq..]);
            }
        }
    }

    /// Writes output row `r`'s (among the inequalities; `(stage, point, output row)`)
    /// Jacobian `sign [dy/dx, dy/du]` into `A`; for an interior point of interval 0, whose
    /// `dx(0)` part is not in `A`, into `x0_coef` instead, returning its index there.
    fn write_output_row(
        &mut self,
        r: usize,
        (i, point, row): (usize, usize, usize),
        (dydx, dydu): (&[f64; NX], &[f64; NU]),
        sign: f64,
    ) -> Option<usize> {
        let nz = NX + NU;
        for m in 0..NU {
            self.a.nzval[self.out_idx[row * nz + NX + m]] = sign * dydu[m];
        }
        if i == 0 && point > 0 {
            let t = self.x0_rows.binary_search(&r).ok()?;
            self.x0_coef[t] = core::array::from_fn(|c| sign * dydx[c]);
            Some(t)
        } else {
            for c in 0..NX {
                self.a.nzval[self.out_idx[row * nz + c]] = sign * dydx[c];
            }
            None
        }
    }

    /// Adds `shift` to the defect of interval `i` (`Phi(x(i), u(i)) - x(i+1)`, the right-hand
    /// side of its continuity rows), e.g. a disturbance change to first order.
    pub fn move_defect(&mut self, i: usize, shift: &[f64; NX]) {
        for k in 0..NX {
            self.b[NX + i * NX + k] += shift[k];
        }
    }

    /// Moves the gradient for stage `i`'s state reference moved by `delta`: the state cost
    /// `(x - r)' Q (x - r)` (and at `Hp` the terminal cost on `[x - r; u - u_ref]`) is quadratic
    /// in `r`, so this is the gradient [`Self::linearise`] writes for the new reference.
    pub fn move_state_reference(&mut self, i: usize, delta: &[f64; NX]) {
        let l = self.layout;
        let hp = l.hp;
        if i == 0 || i > hp {
            return;
        }
        if i == hp {
            if let Some(t) = &self.terminal {
                let nz = NX + NU;
                for r in 0..nz {
                    let g: f64 = (0..NX).map(|c| t[r * nz + c] * delta[c]).sum();
                    self.q[l.terminal_column(r)] -= 2.0 * g;
                }
                return;
            }
        }
        self.add_state_gradient(i, delta, -2.0);
    }

    /// Adds `factor Q e` to the gradient of stage `i`'s state (the stage cost
    /// `(x - r)' Q (x - r)`: `factor = 2` with `e = x - r` writes it, `-2` with `e` a change of
    /// `r` moves it).
    fn add_state_gradient(&mut self, i: usize, e: &[f64; NX], factor: f64) {
        let off = self.layout.x(i);
        for r in 0..NX {
            let mut g = 0.0;
            for c in 0..NX {
                g += self.q_weight[r][c] * e[c];
            }
            self.q[off + r] += factor * g;
        }
    }

    /// Sets the initial-condition rows: `dx(0) = x_hat - x(0)`, and the `b` of the rows whose
    /// `dx(0)` part was moved there (the output bounds at interval 0's interior points).
    pub fn set_initial_state(&mut self, x_hat: &[f64; NX], x0: &[f64; NX]) {
        for k in 0..NX {
            self.b[k] = x_hat[k] - x0[k];
        }
        for (t, &r) in self.x0_rows.iter().enumerate() {
            let mut b = self.x0_base[t];
            for k in 0..NX {
                b -= self.x0_coef[t][k] * (x_hat[k] - x0[k]);
            }
            self.b[self.n_eq + r] = b;
        }
    }

    /// Solves the QP (creating Clarabel on the first call, updating it in place after).
    pub fn solve(&mut self) -> QpStatus {
        self.last_condensed = false;
        self.last_riccati = false;
        self.backend = QpBackend::None;
        if let (true, Some(r)) = (self.riccati_first, &mut self.riccati) {
            let view = sparse_view(
                &self.p,
                &self.a,
                &self.q,
                &self.b,
                (&self.idx_a, &self.idx_b),
                &self.gains,
            );
            let status = r.solve(&view, self.tolerance, self.max_iterations);
            self.iterations = r.iterations;
            self.backend = QpBackend::Riccati;
            if status == QpStatus::Solved {
                self.last_riccati = true;
                self.status = status;
                return status;
            }
            // Without Clarabel there is no second method: the SQP sees the failure.
            #[cfg(not(feature = "clarabel"))]
            {
                self.status = status;
                return status;
            }
        }
        if let Some(cond) = &mut self.condensing {
            let view = sparse_view(
                &self.p,
                &self.a,
                &self.q,
                &self.b,
                (&self.idx_a, &self.idx_b),
                &self.gains,
            );
            if !cond.lhs_ready {
                cond.lhs(&view);
            }
            cond.rhs(&view);
            if let Some(dense) = &mut self.dense {
                let status = dense.solve(cond, &self.box_rows, &self.b[self.n_eq..]);
                self.iterations = dense.iterations;
                match status {
                    CondensedStatus::Solved => {
                        self.status = if cond.expand(&view, &dense.x, &dense.z_in) {
                            self.last_condensed = true;
                            self.backend = QpBackend::ActiveSet;
                            QpStatus::Solved
                        } else {
                            QpStatus::NumericalError
                        };
                        return self.status;
                    }
                    CondensedStatus::Infeasible => {
                        self.backend = QpBackend::ActiveSet;
                        self.status = QpStatus::Infeasible;
                        return self.status;
                    }
                    // A degenerate active set or an iteration cap (at long horizons: a condensed
                    // Hessian no longer numerically positive definite): the Riccati method when
                    // the horizon has it, then Clarabel.
                    CondensedStatus::MaxIterations | CondensedStatus::NumericalError => {
                        if let Some(r) = &mut self.riccati {
                            let st = r.solve(&view, self.tolerance, self.max_iterations);
                            self.iterations += r.iterations;
                            if st == QpStatus::Solved {
                                self.last_riccati = true;
                                self.backend = QpBackend::Riccati;
                                self.status = st;
                                return st;
                            }
                        }
                        // Without Clarabel there is no further method: the SQP sees the failure.
                        #[cfg(not(feature = "clarabel"))]
                        {
                            self.backend = QpBackend::ActiveSet;
                            self.status = if status == CondensedStatus::MaxIterations {
                                QpStatus::MaxIterations
                            } else {
                                QpStatus::NumericalError
                            };
                            return self.status;
                        }
                    }
                }
            }
            #[cfg(feature = "clarabel")]
            if let Some(c) = &mut self.condensed {
                let mut status = c.solve(
                    cond,
                    &self.settings,
                    &mut self.condensed_y,
                    &mut self.condensed_z,
                );
                self.iterations = c.iterations;
                self.backend = QpBackend::ClarabelCondensed;
                if status.is_usable() {
                    if cond.expand(&view, &self.condensed_y, &self.condensed_z) {
                        self.last_condensed = true;
                    } else {
                        status = QpStatus::NumericalError;
                    }
                }
                self.status = status;
                return self.status;
            }
        }
        // Pre-stabilised predictions have no sparse form (it would free every input).
        if self.gains.is_some() {
            self.status = QpStatus::MaxIterations;
            return self.status;
        }
        #[cfg(feature = "clarabel")]
        {
            self.solve_sparse();
        }
        // Without Clarabel only the active-set path exists, and `SqpSolver::new` refuses an
        // OCP it cannot take: this is not reached.
        #[cfg(not(feature = "clarabel"))]
        {
            self.status = QpStatus::SetupFailed;
        }
        self.status
    }

    /// Clarabel on the sparse QP.
    #[cfg(feature = "clarabel")]
    fn solve_sparse(&mut self) {
        self.backend = QpBackend::ClarabelSparse;
        let status = match &mut self.solver {
            Some(solver) => {
                let ok = (self.gn_stages.is_empty() || solver.update_P(&self.p.nzval).is_ok())
                    && solver.update_q(&self.q).is_ok()
                    && solver.update_A(&self.a.nzval).is_ok()
                    && solver.update_b(&self.b).is_ok();
                if ok {
                    solver.solve();
                    self.iterations = solver.solution.iterations;
                    QpStatus::from_clarabel(solver.solution.status)
                } else {
                    QpStatus::SetupFailed
                }
            }
            None => match DefaultSolver::new(
                &self.p,
                &self.q,
                &self.a,
                &self.b,
                &self.cones,
                self.settings.clone(),
            ) {
                Ok(mut solver) => {
                    solver.solve();
                    self.iterations = solver.solution.iterations;
                    let status = QpStatus::from_clarabel(solver.solution.status);
                    self.solver = Some(solver);
                    status
                }
                Err(_) => QpStatus::SetupFailed,
            },
        };
        let finite = self.solver.as_ref().is_some_and(|s| {
            s.solution
                .x
                .iter()
                .chain(&s.solution.z)
                .all(|v| v.is_finite())
        });
        self.status = if status.is_usable() && !finite {
            QpStatus::NumericalError
        } else {
            status
        };
    }

    /// The primal step of the last solve.
    pub fn step(&self) -> &[f64] {
        if let (true, Some(r)) = (self.last_riccati, &self.riccati) {
            return &r.step;
        }
        if let (true, Some(c)) = (self.last_condensed, &self.condensing) {
            return &c.step;
        }
        #[cfg(feature = "clarabel")]
        if self.condensed.is_some() {
            return &[];
        }
        #[cfg(feature = "clarabel")]
        if let Some(s) = &self.solver {
            return &s.solution.x;
        }
        &[]
    }

    /// Drops what the active-set methods computed from the last condensation in the
    /// preparation, so that the next solve computes it itself (the results are the same bit
    /// for bit: `tests/prepared_active_set.rs`).
    #[doc(hidden)]
    pub fn forget_preparation(&mut self) {
        if let Some(d) = &mut self.dense {
            d.forget_preparation();
        }
    }

    /// For tests: condenses `H` by the backward recursion (`true`) or stage by stage from the
    /// next linearisation on (the default depends on the horizon).
    #[doc(hidden)]
    pub fn set_backward_condensing(&mut self, on: bool) {
        if let Some(c) = &mut self.condensing {
            c.backward = on;
            c.lhs_ready = false;
        }
    }

    /// For tests: the condensed Hessian `H` of the last condensation (row-major), if the QP
    /// is condensed.
    #[doc(hidden)]
    pub fn condensed_hessian(&self) -> Option<&[f64]> {
        self.condensing.as_ref().map(|c| &c.h[..])
    }

    /// Whether the last active-set solve used the preparation's data (`H`'s checks, the rows'
    /// spans), and its factorisation of the reduced QP.
    #[doc(hidden)]
    pub fn used_preparation(&self) -> (bool, bool) {
        self.dense
            .as_ref()
            .map_or((false, false), |d| d.used_preparation)
    }

    /// The multipliers of the last solve (Clarabel's `z`: `P d + q + A' z = 0`).
    pub fn multipliers(&self) -> &[f64] {
        if let (true, Some(r)) = (self.last_riccati, &self.riccati) {
            return &r.mult;
        }
        if let (true, Some(c)) = (self.last_condensed, &self.condensing) {
            return &c.z;
        }
        #[cfg(feature = "clarabel")]
        if self.condensed.is_some() {
            return &[];
        }
        #[cfg(feature = "clarabel")]
        if let Some(s) = &self.solver {
            return &s.solution.z;
        }
        &[]
    }

    /// KKT residual (infinity norm) of the NLP at the linearisation point with the last QP's
    /// multipliers: stationarity `grad J + A' z`, equality defects, bound violations and
    /// complementarity `z_i b_i`.
    pub fn kkt_residual(&self, stationarity: &mut [f64]) -> f64 {
        let z = self.multipliers();
        if z.len() != self.b.len() {
            return f64::INFINITY;
        }
        stationarity.copy_from_slice(&self.q);
        for c in 0..self.a.n {
            for idx in self.a.colptr[c]..self.a.colptr[c + 1] {
                stationarity[c] += self.a.nzval[idx] * z[self.a.rowval[idx]];
            }
        }
        let mut res = stationarity.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for r in 0..self.n_eq {
            res = res.max(self.b[r].abs());
        }
        for r in self.n_eq..self.b.len() {
            res = res.max((-self.b[r]).max(0.0));
            res = res.max((z[r] * self.b[r]).abs());
        }
        res
    }
}
