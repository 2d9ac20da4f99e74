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
use crate::spec::{parse_located, CoordinateKind, Scope, Spec, SpecError, SpecErrors};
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
    /// Derives both forms of the model and checks it (masses, inertias, positive definiteness
    /// of the mass matrix over a grid of configurations).
    pub fn derive(spec: Spec) -> Result<Model, SpecErrors> {
        let mut g = Graph::new();
        // The outputs' errors are reported with the energies' (all errors of a file together).
        let out_errors = output_errors(&spec);
        let mut folded = match derive(&spec, &mut g, ParamMode::Folded) {
            Ok(d) => d,
            Err(SpecErrors(mut e)) => {
                e.extend(out_errors);
                e.sort_by_key(|e| (e.line, e.column));
                e.dedup();
                return Err(SpecErrors(e));
            }
        };
        let mut symbolic = derive(&spec, &mut g, ParamMode::Symbolic)?;
        // After both dynamics, so that the dynamics' nodes (and the code printed from them) are
        // the same with or without outputs.
        derive_outputs(&spec, &mut g, &mut folded)?;
        derive_outputs(&spec, &mut g, &mut symbolic)?;
        let kinds = coordinate_kinds(&spec);
        let model = Model {
            spec,
            graph: g,
            folded,
            symbolic,
            kinds,
        };
        model.check_quadratic_kinetic()?;
        model.check_finite_constants()?;
        model.check_sampled_configurations()?;
        Ok(model)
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

    /// The configurations the checks sample: a grid over `[-pi, pi]` per coordinate (5 values
    /// each over the first 4 coordinates, at most 625 points, offset by 0.1 per coordinate),
    /// and the special angles (multiples of pi/4, where `sin` and `cos` vanish or repeat) for
    /// every coordinate at once and for each coordinate alone on 25 of the grid's points.
    fn sample_configurations(&self) -> Vec<Vec<f64>> {
        use std::f64::consts::PI;
        let n = self.spec.coordinates.len();
        let steps = 5usize;
        let total = steps.pow(n.min(4) as u32);
        let mut points = Vec::new();
        for k in 0..total {
            let mut rest = k;
            let mut q = vec![0.0; n];
            for (i, qi) in q.iter_mut().enumerate().take(n.min(4)) {
                let idx = rest % steps;
                rest /= steps;
                *qi = -PI + 2.0 * PI * idx as f64 / (steps - 1) as f64 + 0.1 * i as f64;
            }
            points.push(q);
        }
        let special: Vec<f64> = (-4..=4).map(|k| k as f64 * PI / 4.0).collect();
        for &s in &special {
            points.push(vec![s; n]);
        }
        let base: Vec<Vec<f64>> = points.iter().take(25).cloned().collect();
        for q in &base {
            for i in 0..n {
                for &s in &special {
                    let mut p = q.clone();
                    p[i] = s;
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
        for (q, v) in points.iter().zip(&values) {
            if let Err(why) = ldl_check(&v[..n * n], n, &scale) {
                return Err(SpecErrors(vec![self.spec.error_at(
                    &self.spec.kinetic,
                    format!(
                        "the mass matrix d2T/dqdot2 is not positive definite at {}: {why}",
                        at(q)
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

/// Parameters as graph nodes: constants (folded) or symbols; derived ones expanded in terms of
/// them. Returns the map by name and the base parameters' symbols (empty when folded).
fn parameter_nodes(
    spec: &Spec,
    g: &mut Graph,
    mode: ParamMode,
    errors: &mut Vec<SpecError>,
) -> (HashMap<String, ExprId>, Vec<SymbolId>) {
    let mut params: HashMap<String, ExprId> = HashMap::new();
    let mut param_syms = Vec::new();
    for p in &spec.parameters {
        let e = match mode {
            ParamMode::Folded => g.constant(p.value),
            ParamMode::Symbolic => {
                let s = g.symbol_id(&p.name);
                param_syms.push(s);
                g.sym_id(s)
            }
        };
        params.insert(p.name.clone(), e);
    }
    for dp in &spec.derived {
        if let Some(e) = parse_located(spec, g, &dp.expr, Scope::Parameters, &params, errors) {
            if mode == ParamMode::Folded {
                let v = g.as_const(e);
                let q = crate::spec::Quantity::of_unit(&dp.unit);
                match v {
                    Some(v) if !v.is_finite() => {
                        errors.push(spec.error_at(&dp.expr, "the value is not finite"))
                    }
                    Some(v) if v <= 0.0 && q != crate::spec::Quantity::Other => {
                        errors.push(spec.error_at(
                            &dp.expr,
                            format!(
                                "{} must be positive, but this evaluates to {v}",
                                if q == crate::spec::Quantity::Mass {
                                    "a mass"
                                } else {
                                    "an inertia"
                                }
                            ),
                        ))
                    }
                    _ => {}
                }
            }
            params.insert(dp.name.clone(), e);
        }
    }
    (params, param_syms)
}

/// Derives one form of the model into `g`.
pub fn derive(spec: &Spec, g: &mut Graph, mode: ParamMode) -> Result<Derivation, SpecErrors> {
    let mut errors: Vec<SpecError> = Vec::new();
    let n = spec.coordinates.len();

    let (params, param_syms) = parameter_nodes(spec, g, mode, &mut errors);
    let kinetic = parse_located(spec, g, &spec.kinetic, Scope::State, &params, &mut errors);
    let potential = parse_located(
        spec,
        g,
        &spec.potential,
        Scope::Configuration,
        &params,
        &mut errors,
    );
    let damping: Vec<Option<ExprId>> = spec
        .damping
        .iter()
        .map(|d| {
            d.as_ref().and_then(|loc| {
                parse_located(spec, g, loc, Scope::Configuration, &params, &mut errors)
            })
        })
        .collect();
    // The later passes (the emitter, the printer) recurse over an expression's depth: bound it.
    // Derived parameters substituted into each other can nest deeper than any one string.
    let located = [(kinetic, &spec.kinetic), (potential, &spec.potential)]
        .into_iter()
        .chain(
            damping
                .iter()
                .zip(&spec.damping)
                .filter_map(|(e, l)| Some((*e, l.as_ref()?))),
        );
    for (e, loc) in located {
        if let Some(e) = e {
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
    if !errors.is_empty() {
        return Err(SpecErrors(errors));
    }
    let (kinetic, potential) = (kinetic.expect("checked"), potential.expect("checked"));

    let q: Vec<SymbolId> = spec.coordinates.iter().map(|c| g.symbol_id(c)).collect();
    let qd: Vec<SymbolId> = (0..n).map(|i| g.symbol_id(&spec.velocity(i))).collect();
    let inputs: Vec<SymbolId> = spec
        .inputs
        .iter()
        .map(|(name, _)| g.symbol_id(name))
        .collect();
    let dists: Vec<SymbolId> = spec
        .disturbances
        .iter()
        .map(|(name, _)| g.symbol_id(name))
        .collect();

    let mut memo_by_sym: HashMap<SymbolId, HashMap<ExprId, ExprId>> = HashMap::new();
    let mut d = |g: &mut Graph, e: ExprId, s: SymbolId| {
        diff_memo(g, e, s, memo_by_sym.entry(s).or_default())
    };

    // Generalized momenta p_i = dT/dqd_i and mass matrix M_ij = dp_i/dqd_j.
    let momenta: Vec<ExprId> = qd.iter().map(|&s| d(g, kinetic, s)).collect();
    let mass: Vec<Vec<ExprId>> = (0..n)
        .map(|i| (0..n).map(|j| d(g, momenta[i], qd[j])).collect())
        .collect();
    let qd_nodes: Vec<ExprId> = qd.iter().map(|&s| g.sym_id(s)).collect();
    // h_i = sum_j dp_i/dq_j qd_j - dT/dq_i + dV/dq_i + b_i qd_i
    let mut rhs = Vec::with_capacity(n);
    for i in 0..n {
        let mut terms = Vec::new();
        for j in 0..n {
            let dpdq = d(g, momenta[i], q[j]);
            let t = g.mul(dpdq, qd_nodes[j]);
            terms.push(g.neg(t));
        }
        terms.push(d(g, kinetic, q[i]));
        let dv = d(g, potential, q[i]);
        terms.push(g.neg(dv));
        if let Some(b) = damping[i] {
            let t = g.mul(b, qd_nodes[i]);
            terms.push(g.neg(t));
        }
        for (k, (_, c)) in spec.inputs.iter().enumerate() {
            if *c == i {
                terms.push(g.sym_id(inputs[k]));
            }
        }
        for (k, (_, c)) in spec.disturbances.iter().enumerate() {
            if *c == i {
                terms.push(g.sym_id(dists[k]));
            }
        }
        rhs.push(g.sum(&terms));
    }
    let fac = factor(g, &mass);
    let qdd = solve(g, &fac, &rhs);

    let nx = 2 * n;
    let state: Vec<SymbolId> = (0..n).flat_map(|i| [q[i], qd[i]]).collect();
    let mut xdot = Vec::with_capacity(nx);
    for i in 0..n {
        xdot.push(qd_nodes[i]);
        xdot.push(qdd[i]);
    }

    // Column of d qdd / dz for one variable z.
    let mut column = |g: &mut Graph, z: SymbolId| -> Vec<ExprId> {
        let mut w = Vec::with_capacity(n);
        for i in 0..n {
            let mut terms = vec![d(g, rhs[i], z)];
            for j in 0..n {
                let dm = d(g, mass[i][j], z);
                let t = g.mul(dm, qdd[j]);
                terms.push(g.neg(t));
            }
            w.push(g.sum(&terms));
        }
        if w.iter().all(|&e| g.as_const(e) == Some(0.0)) {
            return w;
        }
        solve(g, &fac, &w)
    };
    let zero = g.zero();
    let one = g.one();
    let mut dfdx = vec![vec![zero; nx]; nx];
    for (j, &z) in state.iter().enumerate() {
        let col = column(g, z);
        for i in 0..n {
            dfdx[2 * i][j] = if z == qd[i] { one } else { zero };
            dfdx[2 * i + 1][j] = col[i];
        }
    }
    let mut dfdu = vec![vec![zero; inputs.len()]; nx];
    for (k, &z) in inputs.iter().enumerate() {
        let col = column(g, z);
        for i in 0..n {
            dfdu[2 * i + 1][k] = col[i];
        }
    }
    let mut dfdd = vec![vec![zero; dists.len()]; nx];
    for (k, &z) in dists.iter().enumerate() {
        let col = column(g, z);
        for i in 0..n {
            dfdd[2 * i + 1][k] = col[i];
        }
    }
    let energy = g.add(kinetic, potential);
    let mut der = Derivation {
        mode,
        state,
        inputs,
        disturbances: dists,
        params: param_syms,
        xdot,
        dfdx,
        dfdu,
        dfdd,
        mass,
        kinetic,
        potential,
        energy,
        outputs: Vec::new(),
        dydx: Vec::new(),
        dydu: Vec::new(),
    };
    crate::simplify::simplify_derivation(g, &mut der);
    Ok(der)
}

impl Derivation {
    /// Every output node, in a fixed order (xdot, dfdx, dfdu, dfdd, mass, T, V, E).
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
        v.extend(self.outputs.iter_mut());
        for row in self.dydx.iter_mut().chain(self.dydu.iter_mut()) {
            v.extend(row.iter_mut());
        }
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

/// The errors of the spec's `[outputs]` expressions alone (unknown symbols, a disturbance in an
/// output, syntax), found by parsing them into a scratch graph.
pub fn output_errors(spec: &Spec) -> Vec<SpecError> {
    let mut g = Graph::new();
    let mut ignored = Vec::new();
    let (params, _) = parameter_nodes(spec, &mut g, ParamMode::Symbolic, &mut ignored);
    let mut errors = Vec::new();
    for o in &spec.outputs {
        parse_located(spec, &mut g, &o.expr, Scope::Output, &params, &mut errors);
    }
    errors
}

/// The kind of every coordinate: the spec's where it gives one, else `Angle` when the coordinate
/// occurs in the energies, the damping or the outputs and [`periodic_in`] all of them, else
/// `Linear`. The expressions are parsed into a scratch graph (parameters as symbols, so a
/// parameter in a trigonometric argument, `sin(k*phi)`, does not count as an integer).
fn coordinate_kinds(spec: &Spec) -> Vec<CoordinateKind> {
    let mut g = Graph::new();
    let mut ignored = Vec::new();
    let (params, _) = parameter_nodes(spec, &mut g, ParamMode::Symbolic, &mut ignored);
    let mut located = vec![
        (&spec.kinetic, Scope::State),
        (&spec.potential, Scope::Configuration),
    ];
    located.extend(
        spec.damping
            .iter()
            .flatten()
            .map(|l| (l, Scope::Configuration)),
    );
    located.extend(spec.outputs.iter().map(|o| (&o.expr, Scope::Output)));
    let roots: Vec<ExprId> = located
        .into_iter()
        .filter_map(|(loc, scope)| parse_located(spec, &mut g, loc, scope, &params, &mut ignored))
        .collect();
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
/// `dy/du` (symbolic derivatives, simplified like the dynamics): the energy first, then the
/// spec's `[outputs]`.
pub fn derive_outputs(spec: &Spec, g: &mut Graph, der: &mut Derivation) -> Result<(), SpecErrors> {
    let mut errors = Vec::new();
    let (params, _) = parameter_nodes(spec, g, der.mode, &mut errors);
    let mut y = vec![der.energy];
    for o in &spec.outputs {
        if let Some(e) = parse_located(spec, g, &o.expr, Scope::Output, &params, &mut errors) {
            y.push(e);
        }
    }
    if !errors.is_empty() {
        return Err(SpecErrors(errors));
    }
    let mut memo_by_sym: HashMap<SymbolId, HashMap<ExprId, ExprId>> = HashMap::new();
    let mut d = |g: &mut Graph, e: ExprId, s: SymbolId| {
        diff_memo(g, e, s, memo_by_sym.entry(s).or_default())
    };
    let dydx: Vec<Vec<ExprId>> = y
        .iter()
        .map(|&yk| der.state.iter().map(|&s| d(g, yk, s)).collect())
        .collect();
    let dydu: Vec<Vec<ExprId>> = y
        .iter()
        .map(|&yk| der.inputs.iter().map(|&s| d(g, yk, s)).collect())
        .collect();
    let (nx, nu) = (der.state.len(), der.inputs.len());
    let mut roots = y.clone();
    roots.extend(dydx.iter().flatten());
    roots.extend(dydu.iter().flatten());
    let (new, _) = crate::simplify::simplify_all(g, &roots, &crate::simplify::Limits::default());
    let new = crate::simplify::factor_sums(g, &new);
    let ny = y.len();
    der.outputs = new[..ny].to_vec();
    der.dydx = (0..ny)
        .map(|k| new[ny + k * nx..ny + (k + 1) * nx].to_vec())
        .collect();
    der.dydu = (0..ny)
        .map(|k| new[ny + ny * nx + k * nu..ny + ny * nx + (k + 1) * nu].to_vec())
        .collect();
    Ok(())
}
