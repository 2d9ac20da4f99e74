//! Simplification beyond the canonical forms of the smart constructors: a small table of
//! named, sound rewrite rules applied bottom-up until nothing changes, with an explicit
//! iteration bound and stop reason (in the spirit of egg's `Runner`).
//!
//! The constructors already do constant folding, neutral/absorbing elements, collection of
//! equal terms and factors and the parity rules `sin-neg`, `cos-neg`, `tan-neg`, `ln-exp`.
//! `sin(2a)` is never produced by differentiation and is left as written.

use crate::graph::{ExprId, Func, Graph, Node};
use crate::lagrange::Derivation;
use std::collections::HashMap;

/// A named rewrite rule applied to a freshly rebuilt node.
pub struct Rule {
    /// Name, egg style.
    pub name: &'static str,
    /// What it does, as an identity.
    pub identity: &'static str,
    /// Tries the rule on a node; returns the replacement when it applies.
    pub apply: fn(&mut Graph, ExprId) -> Option<ExprId>,
}

/// The rule table.
pub fn rules() -> Vec<Rule> {
    vec![Rule {
        name: "pythagorean",
        identity: "a*R*sin(t)^2 + b*R*cos(t)^2 = b*R + (a - b)*R*sin(t)^2",
        apply: pythagorean,
    }]
}

/// Why simplification stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// A pass changed nothing.
    Saturated,
    /// The iteration bound was reached first.
    IterationLimit(usize),
}

/// Bounds for [`simplify_all`].
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Maximum number of whole passes.
    pub iterations: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { iterations: 8 }
    }
}

/// Splits a term into (coefficient, non-constant factors).
fn factors_of(g: &mut Graph, t: ExprId) -> (f64, Vec<ExprId>) {
    let (c, rest) = g.split_coeff(t);
    match rest {
        None => (c, vec![]),
        Some(r) => match g.node(r) {
            Node::Mul(fs) => (c, fs.to_vec()),
            _ => (c, vec![r]),
        },
    }
}

/// Argument `a` when `f` is `trig(a)^2`.
fn trig_square(g: &Graph, f: ExprId, which: Func) -> Option<ExprId> {
    match g.node(f) {
        Node::Pow(b, e) if g.as_const(*e) == Some(2.0) => match g.node(*b) {
            Node::Func(h, a) if *h == which => Some(*a),
            _ => None,
        },
        _ => None,
    }
}

fn pythagorean(g: &mut Graph, id: ExprId) -> Option<ExprId> {
    let Node::Add(terms) = g.node(id).clone() else {
        return None;
    };
    let parts: Vec<(f64, Vec<ExprId>)> = terms.iter().map(|&t| factors_of(g, t)).collect();
    for (i, (ci, fi)) in parts.iter().enumerate() {
        for (k, &f) in fi.iter().enumerate() {
            let Some(arg) = trig_square(g, f, Func::Sin) else {
                continue;
            };
            let rest_i: Vec<ExprId> = fi
                .iter()
                .enumerate()
                .filter(|(m, _)| *m != k)
                .map(|(_, &x)| x)
                .collect();
            let ri = g.product(&rest_i);
            for (j, (cj, fj)) in parts.iter().enumerate() {
                if j == i {
                    continue;
                }
                for (m, &h) in fj.iter().enumerate() {
                    if trig_square(g, h, Func::Cos) != Some(arg) {
                        continue;
                    }
                    let rest_j: Vec<ExprId> = fj
                        .iter()
                        .enumerate()
                        .filter(|(x, _)| *x != m)
                        .map(|(_, &x)| x)
                        .collect();
                    let rj = g.product(&rest_j);
                    if ri != rj {
                        continue;
                    }
                    // ci*R*s^2 + cj*R*c^2 = cj*R + (ci - cj)*R*s^2
                    let mut out: Vec<ExprId> = terms
                        .iter()
                        .enumerate()
                        .filter(|(x, _)| *x != i && *x != j)
                        .map(|(_, &t)| t)
                        .collect();
                    out.push(g.scale(*cj, ri));
                    let s2 = f;
                    let t = g.mul(ri, s2);
                    out.push(g.scale(ci - cj, t));
                    return Some(g.sum(&out));
                }
            }
        }
    }
    None
}

/// Rebuilds `roots` bottom-up through the constructors, applying the rule table at every node,
/// until a pass changes nothing or the limit is reached. Returns the new roots.
pub fn simplify_all(g: &mut Graph, roots: &[ExprId], limits: &Limits) -> (Vec<ExprId>, StopReason) {
    let table = rules();
    let mut current = roots.to_vec();
    for _ in 0..limits.iterations {
        let mut memo: HashMap<ExprId, ExprId> = HashMap::new();
        let next: Vec<ExprId> = current
            .iter()
            .map(|&r| {
                g.rebuild(r, &mut memo, &mut |g, node, kids| {
                    let mut id = g.build(node, kids);
                    for rule in &table {
                        if let Some(new) = (rule.apply)(g, id) {
                            id = new;
                        }
                    }
                    id
                })
            })
            .collect();
        if next == current {
            return (next, StopReason::Saturated);
        }
        current = next;
    }
    (current, StopReason::IterationLimit(limits.iterations))
}

/// Simplifies every output of a derivation in place.
pub fn simplify_derivation(g: &mut Graph, der: &mut Derivation) -> StopReason {
    let mut outs = der.outputs_mut();
    let roots: Vec<ExprId> = outs.iter().map(|r| **r).collect();
    let (new, stop) = simplify_all(g, &roots, &Limits::default());
    for (slot, v) in outs.iter_mut().zip(new) {
        **slot = v;
    }
    stop
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::parse_expr;

    macro_rules! simplifies {
        ($($src:expr => $want:expr),* $(,)?) => {
            $({
                let mut g = Graph::new();
                let a = parse_expr(&mut g, $src).unwrap();
                let b = parse_expr(&mut g, $want).unwrap();
                let (r, _) = simplify_all(&mut g, &[a], &Limits::default());
                assert_eq!(r[0], b, "{} should simplify to {}, got {}", $src, $want, crate::parse::print(&g, r[0]));
            })*
        };
    }

    #[test]
    fn rule_table_cases() {
        simplifies! {
            "sin(x)^2 + cos(x)^2" => "1",
            "3*y*sin(x)^2 + 3*y*cos(x)^2 + z" => "3*y + z",
            "a*sin(x)^2 + b*cos(x)^2" => "a*sin(x)^2 + b*cos(x)^2",
            "2*sin(x)^2 + 5*cos(x)^2" => "5 - 3*sin(x)^2",
            "sin(-x)" => "-sin(x)",
            "cos(-2*x)" => "cos(2*x)",
            "x*y/x" => "y",
            "x + x + x" => "3*x",
            "(x*y)^2/x" => "x*y^2",
            "0*sin(x) + 1*x^1" => "x",
            "ln(exp(x + 1))" => "x + 1",
            "sin(2*x)" => "sin(2*x)",
        }
    }
}
