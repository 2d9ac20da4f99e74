//! Euler-Lagrange derivation: from `T(q, q̇)` and `V(q)` to the mass matrix, the forward
//! dynamics and their exact Jacobians, all as graph nodes.
//!
//! With `p = ∂T/∂q̇`:
//!
//! ```text
//! M(q)      = ∂²T/∂q̇∂q̇
//! h(q, q̇)   = (∂²T/∂q̇∂q) q̇ − ∂T/∂q + ∂V/∂q + b ∘ q̇
//! M q̈       = B u + B_d d − h      (closed-form inverse for n <= 2, unrolled LDLᵀ beyond)
//! ∂q̈/∂z     = M⁻¹ (∂(B u + B_d d − h)/∂z − (∂M/∂z) q̈)   for z in (q, q̇, u, d)
//! ```
//!
//! The Jacobian reuses the factorisation of `M` and the accelerations `q̈` as shared nodes, so
//! the combined function costs little more than the dynamics (the alternative, differentiating
//! the symbolic `q̈` itself, produces quotient-rule terms with more operations).

use crate::diff::{diff, diff_memo};
use crate::graph::{ExprId, Func, Graph, Node, SymbolId};
use crate::parse::{Expr, Parsed, Symbol};
use crate::spec::{CoordinateKind, Located, Quantity, Spec, SpecError, SpecErrors};
use std::collections::HashMap;

/// How parameters appear in the derived expressions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamMode {
    /// The spec's values are folded in as constants (fastest code).
    Folded,
    /// Each base parameter is a symbol read at run time; derived parameters are expanded.
    Symbolic,
}

/// The derived model: every output of the generated functions as a node of one graph.
#[derive(Clone, Debug)]
pub struct Derivation {
    /// How parameters appear.
    pub mode: ParamMode,
    /// State symbols in state order (`q0, q0_dot, q1, ...`).
    pub state: Vec<SymbolId>,
    /// Input symbols.
    pub inputs: Vec<SymbolId>,
    /// Disturbance symbols.
    pub disturbances: Vec<SymbolId>,
    /// Base parameter symbols (empty when folded).
    pub params: Vec<SymbolId>,
    /// `xdot`, length `NX`.
    pub xdot: Vec<ExprId>,
    /// `d xdot / d x`, row-major `NX x NX`.
    pub dfdx: Vec<Vec<ExprId>>,
    /// `d xdot / d u`, `NX x NU`.
    pub dfdu: Vec<Vec<ExprId>>,
    /// `d xdot / d d`, `NX x ND`.
    pub dfdd: Vec<Vec<ExprId>>,
    /// `M(q)`, `NQ x NQ`.
    pub mass: Vec<Vec<ExprId>>,
    /// `T`.
    pub kinetic: ExprId,
    /// `V`.
    pub potential: ExprId,
    /// `T + V`.
    pub energy: ExprId,
    /// The outputs `y(x, u)`: the energy (output 0, the same node as `energy`), then the spec's
    /// `[outputs]` in file order. Filled by [`derive_outputs`].
    pub outputs: Vec<ExprId>,
    /// `d y / d x`, `NY x NX`.
    pub dydx: Vec<Vec<ExprId>>,
    /// `d y / d u`, `NY x NU`.
    pub dydu: Vec<Vec<ExprId>>,
}

/// Both derivations of a spec in one graph, plus the spec.
#[derive(Clone, Debug)]
pub struct Model {
    /// The checked spec.
    pub spec: Spec,
    /// The graph holding every expression.
    pub graph: Graph,
    /// Parameters folded to constants.
    pub folded: Derivation,
    /// Parameters as run-time symbols.
    pub symbolic: Derivation,
    /// Each coordinate's kind: the spec's, or for a plain name the rule of
    /// [the spec docs](crate::spec#coordinate-kinds).
    pub kinds: Vec<CoordinateKind>,
}

impl Model {
    /// The checks only a derived model allows (run on the simplified model): `T` quadratic in
    /// the velocities, every constant finite, and at sampled configurations `M(q)` positive
    /// definite and `V(q)` finite.
    pub fn check(&self) -> Result<(), SpecErrors> {
        self.check_velocities_in_kinetic()?;
        self.check_quadratic_kinetic()?;
        self.check_finite_constants()?;
        self.check_sampled_configurations()
    }

    /// Every velocity must occur in `T`: a coordinate without inertia has a zero row and column
    /// in `M` (it is no degree of freedom of the mechanism, or its mass was left out).
    fn check_velocities_in_kinetic(&self) -> Result<(), SpecErrors> {
        let d = &self.folded;
        for k in 0..self.spec.coordinates.len() {
            if !self.graph.depends_on(d.kinetic, d.state[2 * k + 1]) {
                return Err(SpecErrors(vec![self.spec.error_at(
                    &self.spec.kinetic,
                    format!(
                        "the velocity `{}` of coordinate `{}` does not occur in the kinetic \
                         energy (with these parameter values): the mass matrix has a zero row \
                         and column for it; every coordinate needs inertia",
                        self.spec.velocity(k),
                        self.spec.coordinates[k]
                    ),
                )]));
            }
        }
        Ok(())
    }

    /// `T` must be quadratic in the velocities: `M = d2T/dqdot2` may depend on `q` only (the
    /// generated `mass_matrix(q)` has no velocities to read).
    fn check_quadratic_kinetic(&self) -> Result<(), SpecErrors> {
        let d = &self.folded;
        for (i, row) in d.mass.iter().enumerate() {
            for (j, &m) in row.iter().enumerate() {
                for k in 0..self.spec.coordinates.len() {
                    if self.graph.depends_on(m, d.state[2 * k + 1]) {
                        return Err(SpecErrors(vec![self.spec.error_at(
                            &self.spec.kinetic,
                            format!(
                                "the kinetic energy must be quadratic in the velocities, but \
                                 its second derivative d2T/(d{} d{}) depends on `{}`",
                                self.spec.velocity(i),
                                self.spec.velocity(j),
                                self.spec.velocity(k)
                            ),
                        )]));
                    }
                }
            }
        }
        Ok(())
    }

    /// Every constant of the derived model must be finite (an overflow or a division by zero
    /// among the parameters would be written into the code as infinity or NaN).
    fn check_finite_constants(&self) -> Result<(), SpecErrors> {
        let outputs = self.folded.all_outputs();
        for n in self.graph.reachable(&outputs) {
            if let Some(v) = self.graph.as_const(n) {
                if !v.is_finite() {
                    return Err(SpecErrors(vec![self.spec.error_at(
                        &self.spec.kinetic,
                        format!(
                            "the derived dynamics contain the constant {v}: the energies' \
                             coefficients overflow or divide by zero with these parameter values"
                        ),
                    )]));
                }
            }
        }
        Ok(())
    }

    /// The configurations the checks sample: a grid over each coordinate's range (the spec's
    /// `range`, else `[-pi, pi]`; 5 values each over the first 4 coordinates, at most 625
    /// points, the default range's offset by 0.1 per coordinate), and the special angles
    /// (multiples of pi/4, where `sin` and `cos` vanish or repeat, moved into a coordinate's
    /// range when it has one) for every coordinate at once and for each coordinate alone on 25
    /// of the grid's points.
    fn sample_configurations(&self) -> Vec<Vec<f64>> {
        use std::f64::consts::PI;
        let n = self.spec.coordinates.len();
        let range = |i: usize| self.spec.ranges.get(i).copied().flatten();
        let inside = |i: usize, v: f64| range(i).map_or(v, |(lo, hi)| v.clamp(lo, hi));
        let steps = 5usize;
        let total = steps.pow(n.min(4) as u32);
        let mut points = Vec::new();
        for k in 0..total {
            let mut rest = k;
            let mut q = vec![0.0; n];
            for (i, qi) in q.iter_mut().enumerate() {
                // Past the fourth coordinate: 0, or the range's midpoint.
                let t = (i < 4).then(|| {
                    let idx = rest % steps;
                    rest /= steps;
                    idx as f64 / (steps - 1) as f64
                });
                *qi = match (range(i), t) {
                    (Some((lo, hi)), t) => lo + (hi - lo) * t.unwrap_or(0.5),
                    (None, Some(t)) => -PI + 2.0 * PI * t + 0.1 * i as f64,
                    (None, None) => 0.0,
                };
            }
            points.push(q);
        }
        let special: Vec<f64> = (-4..=4).map(|k| k as f64 * PI / 4.0).collect();
        for &s in &special {
            points.push((0..n).map(|i| inside(i, s)).collect());
        }
        let base: Vec<Vec<f64>> = points.iter().take(25).cloned().collect();
        for q in &base {
            for i in 0..n {
                for &s in &special {
                    let mut p = q.clone();
                    p[i] = inside(i, s);
                    points.push(p);
                }
            }
        }
        points
    }

    /// At every sampled configuration: `M(q)` symmetric positive definite (an LDLᵀ, with its
    /// pivots compared with the largest diagonal entry seen anywhere, so that a matrix that
    /// only becomes singular at a point, like `cos(q)^2` at pi/2, is caught), and `V(q)` finite
    /// (no division by zero, no `sqrt` or `ln` of a negative number).
    fn check_sampled_configurations(&self) -> Result<(), SpecErrors> {
        let n = self.spec.coordinates.len();
        let mut flat: Vec<ExprId> = self.folded.mass.iter().flatten().copied().collect();
        flat.push(self.folded.potential);
        let ev = crate::eval::Evaluator::new(&self.graph, &flat);
        let mut env = vec![0.0; self.graph.symbol_count()];
        let points = self.sample_configurations();
        let mut values = Vec::with_capacity(points.len());
        for q in &points {
            for (i, qi) in q.iter().enumerate() {
                env[self.folded.state[2 * i].index()] = *qi;
            }
            values.push(ev.run(&self.graph, &env));
        }
        let at = |q: &[f64]| -> String {
            self.spec
                .coordinates
                .iter()
                .zip(q)
                .map(|(c, v)| format!("{c} = {v:.4}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        for (q, v) in points.iter().zip(&values) {
            let potential = v[n * n];
            if !potential.is_finite() {
                return Err(SpecErrors(vec![self.spec.error_at(
                    &self.spec.potential,
                    format!(
                        "the potential energy is {potential} at {} (a division by zero, or \
                         sqrt or ln of a negative number)",
                        at(q)
                    ),
                )]));
            }
        }
        let mut scale = vec![0.0f64; n];
        for v in &values {
            for (j, s) in scale.iter_mut().enumerate() {
                if v[j * n + j].is_finite() {
                    *s = s.max(v[j * n + j].abs());
                }
            }
        }
        // A linear coordinate without a range is sampled over [-pi, pi], which a length may
        // never reach (a radius at 0): say how to give it its range.
        let range_hint = self
            .kinds
            .iter()
            .zip(&self.spec.ranges)
            .zip(&self.spec.coordinates)
            .find(|((k, r), _)| **k == CoordinateKind::Linear && r.is_none())
            .map(|(_, c)| {
                format!(
                    " (if the mechanism never reaches this configuration, give the coordinate \
                     its range, e.g. {{ name = \"{c}\", kind = \"linear\", range = [0.1, 1.0] }}: \
                     without one the check samples [-pi, pi])"
                )
            })
            .unwrap_or_default();
        for (q, v) in points.iter().zip(&values) {
            if let Err(why) = ldl_check(&v[..n * n], n, &scale) {
                return Err(SpecErrors(vec![self.spec.error_at(
                    &self.spec.kinetic,
                    format!(
                        "the mass matrix d2T/dqdot2 is not positive definite at {}: {why}{}",
                        at(q),
                        range_hint
                    ),
                )]));
            }
        }
        Ok(())
    }
}

/// An LDLᵀ of the `n x n` matrix `m` (row-major); a pivot at or below `1e-10` times the scale
/// of its diagonal entry (`scale[j]`, the largest seen over all the checked points) is a
/// singular matrix.
fn ldl_check(m: &[f64], n: usize, scale: &[f64]) -> Result<(), String> {
    if let Some(k) = m.iter().position(|v| !v.is_finite()) {
        return Err(format!("M[{}][{}] = {}", k / n, k % n, m[k]));
    }
    let a = |i: usize, j: usize| m[i * n + j];
    for i in 0..n {
        for j in 0..i {
            let (x, y) = (a(i, j), a(j, i));
            if (x - y).abs() > 1e-12 * (x.abs() + y.abs() + 1e-300) {
                return Err(format!(
                    "not symmetric (M[{i}][{j}] = {x}, M[{j}][{i}] = {y})"
                ));
            }
        }
    }
    let mut l = vec![0.0; n * n];
    let mut dvals = vec![0.0; n];
    for j in 0..n {
        let mut dj = a(j, j);
        for k in 0..j {
            dj -= l[j * n + k] * l[j * n + k] * dvals[k];
        }
        let scale = scale[j].max(a(j, j).abs()).max(1e-300);
        if dj.is_nan() || dj <= 1e-10 * scale {
            return Err(format!("pivot {j} of its LDL^T factorisation is {dj:e}"));
        }
        dvals[j] = dj;
        for i in j + 1..n {
            let mut v = a(i, j);
            for k in 0..j {
                v -= l[i * n + k] * l[j * n + k] * dvals[k];
            }
            l[i * n + j] = v / dj;
        }
    }
    Ok(())
}

/// How `M x = w` is solved symbolically: a closed-form inverse (adjugate over determinant)
/// for one or two coordinates, an unrolled LDLᵀ beyond. For two coordinates the closed form
/// needs one division where LDLᵀ needs two in sequence, at the same count of multiplies and
/// adds per right-hand side.
enum Solver {
    /// Entries of `M⁻¹` (symmetric, row-major), for `n <= 2`.
    Inverse(Vec<Vec<ExprId>>),
    /// `L` (unit lower) and the reciprocals of `D`.
    Ldl {
        l: Vec<Vec<ExprId>>,
        dinv: Vec<ExprId>,
    },
}

fn factor(g: &mut Graph, m: &[Vec<ExprId>]) -> Solver {
    let n = m.len();
    if n == 1 {
        return Solver::Inverse(vec![vec![g.powi(m[0][0], -1)]]);
    }
    if n == 2 {
        let a = g.mul(m[0][0], m[1][1]);
        let b = g.mul(m[0][1], m[1][0]);
        let det = g.sub(a, b);
        let inv_det = g.powi(det, -1);
        let i00 = g.mul(m[1][1], inv_det);
        let i11 = g.mul(m[0][0], inv_det);
        let off = g.mul(m[0][1], inv_det);
        let i01 = g.neg(off);
        return Solver::Inverse(vec![vec![i00, i01], vec![i01, i11]]);
    }
    let zero = g.zero();
    let mut l = vec![vec![zero; n]; n];
    let mut d = vec![zero; n];
    let mut dinv = vec![zero; n];
    for j in 0..n {
        let mut terms = vec![m[j][j]];
        for k in 0..j {
            let ljk2 = g.powi(l[j][k], 2);
            let t = g.mul(ljk2, d[k]);
            terms.push(g.neg(t));
        }
        d[j] = g.sum(&terms);
        dinv[j] = g.powi(d[j], -1);
        for i in j + 1..n {
            let mut terms = vec![m[i][j]];
            for k in 0..j {
                let t = g.product(&[l[i][k], l[j][k], d[k]]);
                terms.push(g.neg(t));
            }
            let s = g.sum(&terms);
            l[i][j] = g.mul(s, dinv[j]);
        }
    }
    Solver::Ldl { l, dinv }
}

fn solve(g: &mut Graph, f: &Solver, rhs: &[ExprId]) -> Vec<ExprId> {
    let n = rhs.len();
    let (l, dinv) = match f {
        Solver::Inverse(inv) => {
            return (0..n)
                .map(|i| {
                    let terms: Vec<ExprId> = (0..n).map(|j| g.mul(inv[i][j], rhs[j])).collect();
                    g.sum(&terms)
                })
                .collect()
        }
        Solver::Ldl { l, dinv } => (l, dinv),
    };
    let mut y = rhs.to_vec();
    for i in 0..n {
        let mut terms = vec![rhs[i]];
        for k in 0..i {
            let t = g.mul(l[i][k], y[k]);
            terms.push(g.neg(t));
        }
        y[i] = g.sum(&terms);
    }
    let z: Vec<ExprId> = (0..n).map(|i| g.mul(y[i], dinv[i])).collect();
    let mut x = z.clone();
    for i in (0..n).rev() {
        let mut terms = vec![z[i]];
        for k in i + 1..n {
            let t = g.mul(l[k][i], x[k]);
            terms.push(g.neg(t));
        }
        x[i] = g.sum(&terms);
    }
    x
}

/// The deepest energy or damping expression a spec may give (after its derived parameters are
/// substituted): see [`crate::parse::MAX_NESTING`].
pub const MAX_DEPTH: usize = 300;

/// The parameters as graph nodes in one [`ParamMode`].
struct ParamNodes {
    /// Per `spec.parameters`: a constant (folded) or a symbol.
    base: Vec<ExprId>,
    /// Per `spec.derived`: its expression in terms of `base`.
    derived: Vec<ExprId>,
    /// The base parameters' symbols (empty when folded).
    symbols: Vec<SymbolId>,
}

/// Builds a parsed expression into `g` with the parameters' nodes.
fn lower(spec: &Spec, g: &mut Graph, e: &Expr, params: &ParamNodes) -> ExprId {
    e.lower(g, &mut |g, s| match *s {
        Symbol::Parameter(i) => params.base[i],
        Symbol::Derived(i) => params.derived[i],
        Symbol::Coordinate(i) => g.sym(&spec.coordinates[i]),
        Symbol::Velocity(i) => g.sym(&spec.velocity(i)),
        Symbol::Input(k) => g.sym(&spec.inputs[k].0),
    })
}

/// Parameters as graph nodes: constants (folded) or symbols; derived ones expanded in terms of
/// them. Folded, a derived parameter's value is checked (finite; positive for a mass or an
/// inertia).
fn parameter_nodes(
    p: &Parsed,
    g: &mut Graph,
    mode: ParamMode,
    errors: &mut Vec<SpecError>,
) -> ParamNodes {
    let spec = &p.spec;
    let mut params = ParamNodes {
        base: Vec::new(),
        derived: Vec::new(),
        symbols: Vec::new(),
    };
    for par in &spec.parameters {
        let e = match mode {
            ParamMode::Folded => g.constant(par.value),
            ParamMode::Symbolic => {
                let s = g.symbol_id(&par.name);
                params.symbols.push(s);
                g.sym_id(s)
            }
        };
        params.base.push(e);
    }
    for (dp, expr) in spec.derived.iter().zip(&p.derived) {
        let e = lower(spec, g, expr, &params);
        if mode == ParamMode::Folded {
            let q = Quantity::of_unit(&dp.unit);
            match g.as_const(e) {
                Some(v) if !v.is_finite() => {
                    errors.push(spec.error_at(&dp.expr, "the value is not finite"))
                }
                Some(v) if v <= 0.0 && q != Quantity::Other => errors.push(spec.error_at(
                    &dp.expr,
                    format!(
                        "{} must be positive, but this evaluates to {v}",
                        if q == Quantity::Mass {
                            "a mass"
                        } else {
                            "an inertia"
                        }
                    ),
                )),
                _ => {}
            }
        }
        params.derived.push(e);
    }
    params
}

/// The energies and the damping of one form, as graph nodes.
struct Energies {
    kinetic: ExprId,
    potential: ExprId,
    /// Per coordinate.
    damping: Vec<Option<ExprId>>,
}

/// Builds the energies and the damping into `g` and checks them: not deeper than
/// [`MAX_DEPTH`] (the later passes recurse over an expression's depth, and derived parameters
/// substituted into each other can nest deeper than any one string), and, folded, no negative
/// damping coefficient.
fn energies(
    p: &Parsed,
    g: &mut Graph,
    mode: ParamMode,
    params: &ParamNodes,
    errors: &mut Vec<SpecError>,
) -> Energies {
    let spec = &p.spec;
    let kinetic = lower(spec, g, &p.kinetic, params);
    let potential = lower(spec, g, &p.potential, params);
    let damping: Vec<Option<ExprId>> = p
        .damping
        .iter()
        .map(|d| d.as_ref().map(|e| lower(spec, g, e, params)))
        .collect();
    let located: Vec<(ExprId, &Located)> = [(kinetic, &spec.kinetic), (potential, &spec.potential)]
        .into_iter()
        .chain(
            damping
                .iter()
                .zip(&spec.damping)
                .filter_map(|(e, l)| Some(((*e)?, l.as_ref()?))),
        )
        .collect();
    for (e, loc) in located {
        let depth = g.depth(e);
        if depth > MAX_DEPTH {
            errors.push(spec.error_at(
                loc,
                format!(
                    "the expression (with its derived parameters substituted) is {depth} \
                     levels deep, more than the {MAX_DEPTH} this engine supports"
                ),
            ));
        }
    }
    // A negative damping coefficient creates energy: a sign mistake.
    if mode == ParamMode::Folded {
        for (d, loc) in damping.iter().zip(&spec.damping) {
            if let (Some(d), Some(loc)) = (d, loc) {
                if let Some(v) = g.as_const(*d).filter(|v| *v < 0.0) {
                    errors.push(spec.error_at(
                        loc,
                        format!(
                            "the damping coefficient is {v}: it must be >= 0 (a negative one \
                             feeds energy into the motion)"
                        ),
                    ));
                }
            }
        }
    }
    Energies {
        kinetic,
        potential,
        damping,
    }
}

/// Symbolic derivatives with one memo per variable, shared by every step of a derivation.
#[derive(Default)]
struct Differentiator {
    memo: HashMap<SymbolId, HashMap<ExprId, ExprId>>,
}

impl Differentiator {
    fn d(&mut self, g: &mut Graph, e: ExprId, s: SymbolId) -> ExprId {
        diff_memo(g, e, s, self.memo.entry(s).or_default())
    }
}

/// The variables of the dynamics: coordinates, velocities, inputs, disturbances.
struct Variables {
    q: Vec<SymbolId>,
    qd: Vec<SymbolId>,
    inputs: Vec<SymbolId>,
    dists: Vec<SymbolId>,
}

fn variables(spec: &Spec, g: &mut Graph) -> Variables {
    let n = spec.coordinates.len();
    let names = |v: &[(String, usize)]| v.iter().map(|(name, _)| name.clone()).collect::<Vec<_>>();
    let ids = |g: &mut Graph, names: &[String]| names.iter().map(|c| g.symbol_id(c)).collect();
    Variables {
        q: ids(g, &spec.coordinates),
        qd: ids(g, &(0..n).map(|i| spec.velocity(i)).collect::<Vec<_>>()),
        inputs: ids(g, &names(&spec.inputs)),
        dists: ids(g, &names(&spec.disturbances)),
    }
}

/// Euler-Lagrange: the mass matrix `M_ij = d2T/dqd_i dqd_j` and the right-hand side
/// `B u + B_d d - h` with `h_i = sum_j dp_i/dq_j qd_j - dT/dq_i + dV/dq_i + b_i qd_i`.
fn euler_lagrange(
    spec: &Spec,
    g: &mut Graph,
    e: &Energies,
    v: &Variables,
    d: &mut Differentiator,
) -> (Vec<Vec<ExprId>>, Vec<ExprId>) {
    let n = v.q.len();
    // Generalized momenta p_i = dT/dqd_i and mass matrix M_ij = dp_i/dqd_j.
    let momenta: Vec<ExprId> = v.qd.iter().map(|&s| d.d(g, e.kinetic, s)).collect();
    let mass: Vec<Vec<ExprId>> = (0..n)
        .map(|i| (0..n).map(|j| d.d(g, momenta[i], v.qd[j])).collect())
        .collect();
    let qd_nodes: Vec<ExprId> = v.qd.iter().map(|&s| g.sym_id(s)).collect();
    let mut rhs = Vec::with_capacity(n);
    for i in 0..n {
        let mut terms = Vec::new();
        for (&qj, &qdj) in v.q.iter().zip(&qd_nodes) {
            let dpdq = d.d(g, momenta[i], qj);
            let t = g.mul(dpdq, qdj);
            terms.push(g.neg(t));
        }
        terms.push(d.d(g, e.kinetic, v.q[i]));
        let dv = d.d(g, e.potential, v.q[i]);
        terms.push(g.neg(dv));
        if let Some(b) = e.damping[i] {
            let t = g.mul(b, qd_nodes[i]);
            terms.push(g.neg(t));
        }
        for (forces, syms) in [(&spec.inputs, &v.inputs), (&spec.disturbances, &v.dists)] {
            for (k, (_, c)) in forces.iter().enumerate() {
                if *c == i {
                    terms.push(g.sym_id(syms[k]));
                }
            }
        }
        rhs.push(g.sum(&terms));
    }
    (mass, rhs)
}

/// The Jacobians of `xdot` with respect to the state, the inputs and the disturbances, one
/// column per variable: `d qdd/dz = M^-1 (d rhs/dz - (dM/dz) qdd)`, reusing the factorisation.
struct Jacobian<'a> {
    mass: &'a [Vec<ExprId>],
    rhs: &'a [ExprId],
    qdd: &'a [ExprId],
    fac: &'a Solver,
}

impl Jacobian<'_> {
    /// Column of `d qdd / dz` for one variable `z`.
    fn column(&self, g: &mut Graph, d: &mut Differentiator, z: SymbolId) -> Vec<ExprId> {
        let n = self.rhs.len();
        let mut w = Vec::with_capacity(n);
        for i in 0..n {
            let mut terms = vec![d.d(g, self.rhs[i], z)];
            for j in 0..n {
                let dm = d.d(g, self.mass[i][j], z);
                let t = g.mul(dm, self.qdd[j]);
                terms.push(g.neg(t));
            }
            w.push(g.sum(&terms));
        }
        if w.iter().all(|&e| g.as_const(e) == Some(0.0)) {
            return w;
        }
        solve(g, self.fac, &w)
    }

    /// The rows of `xdot` (`qd_i`, `qdd_i` interleaved) differentiated by each of `vars`: the
    /// `qd` rows are 1 at their own velocity (when `vars` is the state) and 0 elsewhere.
    fn matrix(
        &self,
        g: &mut Graph,
        d: &mut Differentiator,
        vars: &[SymbolId],
        qd: &[SymbolId],
    ) -> Vec<Vec<ExprId>> {
        let (zero, one) = (g.zero(), g.one());
        let n = self.rhs.len();
        let mut m = vec![vec![zero; vars.len()]; 2 * n];
        for (j, &z) in vars.iter().enumerate() {
            let col = self.column(g, d, z);
            for i in 0..n {
                m[2 * i][j] = if z == qd[i] { one } else { zero };
                m[2 * i + 1][j] = col[i];
            }
        }
        m
    }
}

/// Derives the dynamics of one form of the model into `g` (not yet simplified: that is the
/// next stage's work); the outputs are left empty for [`derive_outputs`].
pub fn derive_dynamics(
    p: &Parsed,
    g: &mut Graph,
    mode: ParamMode,
) -> Result<Derivation, SpecErrors> {
    let spec = &p.spec;
    let mut errors: Vec<SpecError> = Vec::new();
    let params = parameter_nodes(p, g, mode, &mut errors);
    let e = energies(p, g, mode, &params, &mut errors);
    if !errors.is_empty() {
        errors.sort_by_key(|e| (e.line, e.column));
        errors.dedup();
        return Err(SpecErrors(errors));
    }
    let v = variables(spec, g);
    let mut d = Differentiator::default();
    let (mass, rhs) = euler_lagrange(spec, g, &e, &v, &mut d);
    let fac = factor(g, &mass);
    let qdd = solve(g, &fac, &rhs);

    let n = v.q.len();
    let state: Vec<SymbolId> = (0..n).flat_map(|i| [v.q[i], v.qd[i]]).collect();
    let mut xdot = Vec::with_capacity(2 * n);
    for (&qd, &a) in v.qd.iter().zip(&qdd) {
        xdot.push(g.sym_id(qd));
        xdot.push(a);
    }
    let jac = Jacobian {
        mass: &mass,
        rhs: &rhs,
        qdd: &qdd,
        fac: &fac,
    };
    let dfdx = jac.matrix(g, &mut d, &state, &v.qd);
    let dfdu = jac.matrix(g, &mut d, &v.inputs, &v.qd);
    let dfdd = jac.matrix(g, &mut d, &v.dists, &v.qd);
    let energy = g.add(e.kinetic, e.potential);
    Ok(Derivation {
        mode,
        state,
        inputs: v.inputs,
        disturbances: v.dists,
        params: params.symbols,
        xdot,
        dfdx,
        dfdu,
        dfdd,
        mass,
        kinetic: e.kinetic,
        potential: e.potential,
        energy,
        outputs: Vec::new(),
        dydx: Vec::new(),
        dydu: Vec::new(),
    })
}

/// `y`, then `dydx` and `dydu` row-major.
fn output_slots<'a>(
    y: &'a mut [ExprId],
    dydx: &'a mut [Vec<ExprId>],
    dydu: &'a mut [Vec<ExprId>],
) -> impl Iterator<Item = &'a mut ExprId> {
    y.iter_mut()
        .chain(dydx.iter_mut().chain(dydu.iter_mut()).flatten())
}

impl Derivation {
    /// The outputs `y`, then `dydx` and `dydu` row-major, as slots to rewrite.
    pub fn output_slots_mut(&mut self) -> Vec<&mut ExprId> {
        output_slots(&mut self.outputs, &mut self.dydx, &mut self.dydu).collect()
    }

    /// Every output node, in a fixed order (xdot, dfdx, dfdu, dfdd, mass, T, V, E, then the
    /// [`output_slots_mut`](Self::output_slots_mut)).
    pub fn outputs_mut(&mut self) -> Vec<&mut ExprId> {
        let mut v: Vec<&mut ExprId> = Vec::new();
        v.extend(self.xdot.iter_mut());
        for m in [
            &mut self.dfdx,
            &mut self.dfdu,
            &mut self.dfdd,
            &mut self.mass,
        ] {
            for row in m.iter_mut() {
                v.extend(row.iter_mut());
            }
        }
        v.push(&mut self.kinetic);
        v.push(&mut self.potential);
        v.push(&mut self.energy);
        v.extend(output_slots(
            &mut self.outputs,
            &mut self.dydx,
            &mut self.dydu,
        ));
        v
    }

    /// `y` followed by `dydx` and `dydu`, row-major: the outputs of `outputs_jacobians`.
    pub fn output_jacobian_outputs(&self) -> Vec<ExprId> {
        let mut v = self.outputs.clone();
        for m in [&self.dydx, &self.dydu] {
            v.extend(m.iter().flatten().copied());
        }
        v
    }

    /// Every output: `xdot`, the Jacobians, `M`, `T`, `V` and `T + V`.
    pub fn all_outputs(&self) -> Vec<ExprId> {
        let mut v = self.jacobian_outputs();
        v.extend(self.mass.iter().flatten().copied());
        v.extend([self.kinetic, self.potential, self.energy]);
        v
    }

    /// `xdot` followed by the Jacobians, row-major: the outputs of `dynamics_jacobians`.
    pub fn jacobian_outputs(&self) -> Vec<ExprId> {
        let mut v = self.xdot.clone();
        for m in [&self.dfdx, &self.dfdu, &self.dfdd] {
            v.extend(m.iter().flatten().copied());
        }
        v
    }
}

/// The kind of every coordinate: the spec's where it gives one, else `Angle` when the coordinate
/// occurs in the energies, the damping or the outputs and [`periodic_in`] all of them, else
/// `Linear`. The expressions are built into a scratch graph (parameters as symbols, so a
/// parameter in a trigonometric argument, `sin(k*phi)`, does not count as an integer).
pub fn coordinate_kinds(p: &Parsed) -> Vec<CoordinateKind> {
    let spec = &p.spec;
    let mut g = Graph::new();
    let params = parameter_nodes(p, &mut g, ParamMode::Symbolic, &mut Vec::new());
    let exprs = [&p.kinetic, &p.potential]
        .into_iter()
        .chain(p.damping.iter().flatten())
        .chain(&p.outputs);
    let roots: Vec<ExprId> = exprs.map(|e| lower(spec, &mut g, e, &params)).collect();
    spec.coordinates
        .iter()
        .zip(&spec.kinds)
        .map(|(name, kind)| {
            kind.unwrap_or_else(|| {
                let s = g.symbol_id(name);
                let occurs = roots.iter().any(|&r| g.depends_on(r, s));
                if occurs && roots.iter().all(|&r| periodic_in(&mut g, r, s)) {
                    CoordinateKind::Angle
                } else {
                    CoordinateKind::Linear
                }
            })
        })
        .collect()
}

/// Whether `e` is `2*pi`-periodic in the symbol `s` by its form: `s` occurs only inside `sin`,
/// `cos` or `tan` of arguments whose derivative with respect to `s` is an integer constant.
pub fn periodic_in(g: &mut Graph, e: ExprId, s: SymbolId) -> bool {
    let mut stack = vec![e];
    let mut seen = std::collections::HashSet::new();
    while let Some(n) = stack.pop() {
        if !seen.insert(n) {
            continue;
        }
        match g.node(n).clone() {
            Node::Sym(t) if t == s => return false,
            Node::Func(Func::Sin | Func::Cos | Func::Tan, a) => {
                if g.depends_on(a, s) {
                    let da = diff(g, a, s);
                    if !g.as_const(da).is_some_and(|k| k.fract() == 0.0) {
                        return false;
                    }
                }
            }
            other => other.for_each_child(|c| stack.push(c)),
        }
    }
    true
}

/// Derives the outputs `y(x, u)` of one form of the model and their exact Jacobians `dy/dx`,
/// `dy/du` (not yet simplified: that is the next stage's work): the energy first, then the
/// spec's `[outputs]`.
pub fn derive_outputs(p: &Parsed, g: &mut Graph, der: &mut Derivation) {
    // The parameters' nodes exist already (the dynamics built them): this finds them again.
    let params = parameter_nodes(p, g, der.mode, &mut Vec::new());
    let mut y = vec![der.energy];
    for e in &p.outputs {
        y.push(lower(&p.spec, g, e, &params));
    }
    let mut d = Differentiator::default();
    let dydx: Vec<Vec<ExprId>> = y
        .iter()
        .map(|&yk| der.state.iter().map(|&s| d.d(g, yk, s)).collect())
        .collect();
    let dydu: Vec<Vec<ExprId>> = y
        .iter()
        .map(|&yk| der.inputs.iter().map(|&s| d.d(g, yk, s)).collect())
        .collect();
    der.outputs = y;
    der.dydx = dydx;
    der.dydu = dydu;
}
