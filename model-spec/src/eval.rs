//! Exact numeric evaluation of graph nodes at a point: the run-time interpreter of the
//! expression graph (what `furuta eval --spec` uses, and the reference the emitted code is
//! tested against).

use crate::graph::{ExprId, Graph, Node};

/// Evaluates integer powers the way the emitted code does (repeated multiplication for small
/// exponents), so the interpreter and the generated code round alike.
pub fn powi(x: f64, n: i32) -> f64 {
    match n {
        0 => 1.0,
        1 => x,
        2 => x * x,
        3 => x * x * x,
        4 => {
            let x2 = x * x;
            x2 * x2
        }
        -1 => 1.0 / x,
        -2 => 1.0 / (x * x),
        _ => x.powi(n),
    }
}

/// Evaluates one node given the values of its children (`value(child)`).
pub fn eval_node(g: &Graph, node: &Node, env: &[f64], value: impl Fn(ExprId) -> f64) -> f64 {
    match node {
        Node::Const(b) => f64::from_bits(*b),
        Node::Sym(s) => env[s.index()],
        Node::Add(xs) => xs.iter().map(|&x| value(x)).sum(),
        Node::Mul(xs) => xs.iter().map(|&x| value(x)).product(),
        Node::Pow(b, e) => match g.as_const(*e) {
            Some(n) if n.fract() == 0.0 && n.abs() < 64.0 => powi(value(*b), n as i32),
            _ => value(*b).powf(value(*e)),
        },
        Node::Func(f, a) => f.apply(value(*a)),
    }
}

/// Evaluates `roots` at the point `env` (indexed by [`crate::graph::SymbolId`]; symbols not
/// given are an error of the caller: `env` must cover every symbol the roots reach).
pub fn eval(g: &Graph, roots: &[ExprId], env: &[f64]) -> Vec<f64> {
    Evaluator::new(g, roots).run(g, env)
}

/// A reusable evaluation plan: the nodes reachable from a set of roots, in dependency order.
#[derive(Clone, Debug)]
pub struct Evaluator {
    order: Vec<ExprId>,
    roots: Vec<ExprId>,
}

impl Evaluator {
    /// Plans the evaluation of `roots`.
    pub fn new(g: &Graph, roots: &[ExprId]) -> Self {
        Evaluator {
            order: g.reachable(roots),
            roots: roots.to_vec(),
        }
    }

    /// Evaluates the roots at `env`.
    pub fn run(&self, g: &Graph, env: &[f64]) -> Vec<f64> {
        let mut vals = vec![f64::NAN; g.len()];
        for &n in &self.order {
            let v = eval_node(g, g.node(n), env, |c| vals[c.index()]);
            vals[n.index()] = v;
        }
        self.roots.iter().map(|r| vals[r.index()]).collect()
    }
}
